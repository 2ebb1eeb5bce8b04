"""ROS 1 bags, ROS 2 bags and MCAP recordings (ROS 2 and Foxglove schemas) -> frame-pair datasets.

The converter interface of :mod:`converters.options`: ``KIND``, ``DESCRIPTION``, ``detect(inputs)``,
``convert(inputs, out, options: RosOptions) -> Path``, with the flags and :func:`~.cli.options_from_args`
in :mod:`converters.ros.cli` (the only module that sees argparse). No ``shards``: ``--engine ray``
converts one recording per task. Modules, one concern each: ``sources`` (the container registry and
the reader facade over ``reader_rosbags`` and ``reader_mcap``, which share ``recording`` and
``typestore``), ``messages`` (decoding), ``tf`` (the TF buffer), ``sync`` (time synchronisation),
``poses`` (camera and end-effector poses), ``mapping`` (the YAML mapping), ``inspect`` (what a
recording holds), ``collect`` (pass 1's per-stream collectors), ``planning`` (pass 1's pure steps),
``conversion`` (the two-pass conversion; not ``convert``, which would shadow this package's
``convert`` function once imported) and ``options`` (:class:`RosOptions`).
"""

from __future__ import annotations

from pathlib import Path

from converters.ros.options import RosOptions
from converters.ros.sources import container_names, is_recording_path

__all__ = ["DESCRIPTION", "KIND", "RosOptions", "convert", "detect"]

KIND = "ros"
DESCRIPTION = f"ROS and MCAP recordings: {container_names()} (ROS 1, ROS 2 or Foxglove schemas)"


def detect(inputs: list[str]) -> bool:
    """True when every input is a recording of a registered container (:data:`.sources.CONTAINERS`)."""
    return bool(inputs) and all(is_recording_path(Path(i)) for i in inputs)


def convert(inputs: list[str], out: Path, options: RosOptions) -> Path:
    """Convert the recordings ``inputs`` into the frame-pair dataset ``out`` (see
    :func:`converters.ros.conversion.convert`)."""
    from converters.ros.conversion import convert as _convert

    return _convert(inputs, out, options)
