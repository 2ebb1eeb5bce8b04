"""LeRobot datasets (v3.0; a local folder or a Hub repo id) in, gaf frame-pair datasets out.

``gafdata convert <dataset folder | USER/NAME> --out DATASET [--calibration cams.yaml] [--urdf ROBOT.urdf]``.
See :mod:`converters.lerobot.conversion` for what is read from where (its stages:
:mod:`~converters.lerobot.source`, :mod:`~converters.lerobot.pose`, :mod:`~converters.lerobot.cameras`),
:mod:`converters.lerobot.calibration` for the calibration YAML, :class:`LeRobotOptions` for the options
and :mod:`converters.lerobot.cli` for their flags.
"""

from __future__ import annotations

from pathlib import Path

from converters.lerobot.options import LeRobotOptions
from converters.lerobot.source import is_lerobot_folder, looks_like_repo_id

__all__ = ["DESCRIPTION", "KIND", "LeRobotOptions", "convert", "detect", "is_lerobot_folder", "shards"]

KIND = "lerobot"
DESCRIPTION = (
    "an existing LeRobot dataset (folder with meta/info.json, or a Hub repo id USER/NAME); calibration from "
    "--calibration or the features' info, end-effector pose from a pose state or --urdf forward kinematics"
)


def detect(inputs: list[str]) -> bool:
    """One input that is a LeRobot dataset folder without ``meta/gaf.json``, or a repo id that is no path."""
    if len(inputs) != 1:
        return False
    path = Path(inputs[0])
    if path.is_dir():
        return is_lerobot_folder(path)
    return looks_like_repo_id(inputs[0])


def shards(inputs: list[str], options: LeRobotOptions, parts: int) -> list:
    """``--engine ray``: the source's (selected) episodes in up to ``parts`` runs that follow one another,
    each converted with ``lerobot_episodes`` set to its run (:class:`gafdata.shards.Shard` options)."""
    from converters.lerobot.conversion import check_arguments
    from converters.lerobot.source import single_input, source_episodes
    from gafdata.shards import Shard, ranges_text, shard_groups

    inp = single_input(inputs)
    check_arguments(inp, options)  # argument mistakes once, before any task starts
    episodes = source_episodes(inp, options.source_revision, options.lerobot_episodes)
    return [
        Shard(f"{inp} episodes {ranges_text(g)}", [inp], {"lerobot_episodes": ranges_text(g)})
        for g in shard_groups(episodes, parts)
    ]


def convert(inputs: list[str], out: Path, options: LeRobotOptions) -> Path:
    """Convert the one LeRobot dataset of ``inputs`` into the frame-pair dataset ``out`` (see
    :func:`converters.lerobot.conversion.convert`)."""
    from converters.lerobot.conversion import convert as _convert

    return _convert(inputs, out, options)
