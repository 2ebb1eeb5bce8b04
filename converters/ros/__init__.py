"""ROS 1 bags, ROS 2 bags and MCAP recordings (ROS 2 and Foxglove schemas) -> frame-pair datasets.

The converter interface of :mod:`converters` (``KIND``, ``DESCRIPTION``, ``detect``, ``add_arguments``,
``convert``). Modules, one concern each: ``sources`` (reading every container), ``messages``
(decoding), ``tf`` (the TF buffer), ``sync`` (time synchronisation), ``mapping`` (the YAML mapping),
``inspect`` (what a recording holds) and ``conversion`` (the two-pass conversion; not ``convert``,
which would shadow this package's ``convert`` function once imported).
"""

from __future__ import annotations

import argparse
from pathlib import Path

KIND = "ros"
DESCRIPTION = "ROS 1 .bag, ROS 2 bag folders / .db3, and .mcap (ROS 2 or Foxglove schemas)"


def detect(inputs: list[str]) -> bool:
    """True when every input is a .bag, .mcap or .db3 file or a folder with metadata.yaml."""
    from converters.ros.sources import is_recording_path

    return bool(inputs) and all(is_recording_path(Path(i)) for i in inputs)


def add_arguments(group: argparse._ArgumentGroup) -> None:
    from gafdata.commands import positive_int

    group.add_argument("--mapping", default=None, help="mapping YAML (default: what `gafdata inspect` suggests)")
    group.add_argument(
        "--fps", type=positive_int, default=None, help="output frames per second (overrides the mapping)"
    )
    group.add_argument("--task", default=None, help="task text of every episode (overrides the mapping)")
    group.add_argument(
        "--vcodec",
        choices=["copy", "h264", "hevc", "libsvtav1", "av1"],
        default="copy",
        help="video codec of the stored images: copy (default): store each JPEG camera's recorded frames as "
        "they are (MJPEG video: no decoding or re-encoding, bit-exact to the recording and the fastest, but "
        "larger files; raw, resized or undistorted cameras get h264); h264 (x264's ultrafast preset, about "
        "15x less CPU than LeRobot's AV1 at a similar size and quality), hevc, or libsvtav1 (= av1)",
    )


def convert(inputs: list[str], args: argparse.Namespace) -> Path:
    from converters.ros.conversion import convert as _convert

    return _convert(inputs, args)
