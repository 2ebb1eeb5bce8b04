"""LeRobot datasets (v3.0; a local folder or a Hub repo id) in, gaf frame-pair datasets out.

``gafdata convert <dataset folder | USER/NAME> --out DATASET [--calibration cams.yaml] [--urdf ROBOT.urdf]``.
See :mod:`converters.lerobot.pipeline` for what is read from where, and
:mod:`converters.lerobot.calibration` for the calibration YAML.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

KIND = "lerobot"
DESCRIPTION = (
    "an existing LeRobot dataset (folder with meta/info.json, or a Hub repo id USER/NAME); calibration from "
    "--calibration or the features' info, end-effector pose from a pose state or --urdf forward kinematics"
)

_REPO_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*/[A-Za-z0-9][A-Za-z0-9._-]*$")
_NOT_REPO_SUFFIXES = (".mcap", ".bag", ".db3", ".yaml", ".yml", ".json", ".urdf", ".pkl", ".npz", ".h5")


def detect(inputs: list[str]) -> bool:
    """One input that is a LeRobot dataset folder without ``meta/gaf.json``, or a repo id that is no path."""
    if len(inputs) != 1:
        return False
    path = Path(inputs[0])
    if path.is_dir():
        return (path / "meta" / "info.json").is_file() and not (path / "meta" / "gaf.json").is_file()
    if path.exists():
        return False
    return bool(_REPO_ID.match(inputs[0])) and path.suffix.lower() not in _NOT_REPO_SUFFIXES


def _add(group: argparse._ArgumentGroup, *flags: str, **kwargs) -> None:
    """Add an option unless another converter already defined it (then its value is shared)."""
    existing = getattr(group, "_option_string_actions", {})
    if any(f in existing for f in flags):
        return
    group.add_argument(*flags, **kwargs)


def add_arguments(group: argparse._ArgumentGroup) -> None:
    _add(
        group,
        "--calibration",
        type=Path,
        default=None,
        metavar="CAMS.yaml",
        help="camera calibration: per camera K and T_cam_from_world, or T_cam_from_ee for a wrist camera",
    )
    _add(
        group,
        "--camera-map",
        action="append",
        default=None,
        metavar="SRC=DST,...",
        help="cameras to convert and their names, e.g. observation.images.top=front (default: all)",
    )
    _add(
        group,
        "--urdf",
        type=Path,
        default=None,
        help="robot URDF: end-effector pose by forward kinematics of the joint states (headless PyBullet)",
    )
    _add(
        group, "--ee-link", default=None, help="URDF link of the end effector (default: last non-finger link)"
    )
    _add(
        group,
        "--joint-names",
        default=None,
        metavar="J1,J2,...",
        help="URDF joint held by each state element, in order ('-' skips one); default: matched by name",
    )
    _add(
        group,
        "--base-pose",
        default=None,
        metavar="X,Y,Z[,QX,QY,QZ,QW]",
        help="T_world_from_base of the robot (m, quaternion x y z w); default identity",
    )
    _add(
        group,
        "--state-key",
        default=None,
        help="feature with joint states or the pose (default observation.state)",
    )
    _add(
        group,
        "--state-is-pose",
        action="store_true",
        help="the state is already the end-effector pose (layout from --pose-layout)",
    )
    _add(
        group,
        "--pose-layout",
        default=None,
        choices=["xyz_quat", "xyz_quat_wxyz", "xyz_rotvec", "xyz_rpy"],
        help="element order of a pose state (default xyz_quat: x y z qx qy qz qw)",
    )
    _add(
        group,
        "--gripper",
        default=None,
        metavar="NAME|INDEX|none",
        help="state element with the gripper opening ('none': no gripper, written as open)",
    )
    _add(
        group,
        "--gripper-range",
        default=None,
        metavar="CLOSED,OPEN",
        help="raw gripper values when closed and fully open, mapped to 0 and 1",
    )
    _add(
        group,
        "--action",
        default=None,
        choices=["auto", "source", "next-state"],
        help="action: the source's action mapped like the state, or the next frame's pose (default auto)",
    )
    _add(
        group,
        "--masks",
        action="store_true",
        help="render Panda gripper masks at the end-effector pose into every camera",
    )
    _add(
        group,
        "--lerobot-episodes",
        default=None,
        metavar="0,2,5-7",
        help="convert only these source episodes",
    )
    _add(
        group, "--source-revision", default=None, help="branch, tag or commit of a Hub source (default main)"
    )


def shards(inputs: list[str], args: argparse.Namespace, parts: int) -> list:
    """``--engine ray``: the source's (selected) episodes in up to ``parts`` runs that follow one another,
    each converted with ``--lerobot-episodes`` set to its run."""
    from converters.lerobot.pipeline import check_arguments, single_input, source_episodes
    from gafdata.ray_engine import ranges_text, shard_groups
    from gafdata.shards import Shard

    inp = single_input(inputs)
    check_arguments(inp, args)  # argument mistakes once, before any task starts
    episodes = source_episodes(inp, getattr(args, "source_revision", None), getattr(args, "lerobot_episodes", None))
    return [
        Shard(f"{inp} episodes {ranges_text(g)}", [inp], {"lerobot_episodes": ranges_text(g)})
        for g in shard_groups(episodes, parts)
    ]


def convert(inputs: list[str], args: argparse.Namespace) -> Path:
    from converters.lerobot.pipeline import convert as _convert

    return _convert(inputs, args)
