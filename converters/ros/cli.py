"""The command-line flags of the ROS / MCAP converter: the only code of :mod:`converters.ros` that sees argparse."""

from __future__ import annotations

import argparse
from pathlib import Path

from converters.cli import ArgumentGroup, common_options_from_args, positive_int
from converters.ros.options import VCODECS, RosOptions

__all__ = ["add_arguments", "options_from_args"]


def add_arguments(group: ArgumentGroup) -> None:
    """Add ``--mapping``, ``--fps``, ``--task`` and ``--vcodec`` to ``gafdata convert``."""
    group.add_argument("--mapping", default=None, help="mapping YAML (default: what `gafdata inspect` suggests)")
    group.add_argument(
        "--fps", type=positive_int, default=None, help="output frames per second (overrides the mapping)"
    )
    group.add_argument("--task", default=None, help="task text of every episode (overrides the mapping)")
    group.add_argument(
        "--vcodec",
        choices=list(VCODECS),
        default="copy",
        help="video codec of the stored images: copy (default): store each JPEG camera's recorded frames as "
        "they are (MJPEG video: no decoding or re-encoding, bit-exact to the recording and the fastest, but "
        "larger files; raw, resized or undistorted cameras get h264); h264 (x264's ultrafast preset, about "
        "15x less CPU than LeRobot's AV1 at a similar size and quality), hevc, or libsvtav1 (= av1)",
    )


def options_from_args(args: argparse.Namespace) -> RosOptions:
    """The :class:`RosOptions` of a parsed ``gafdata convert`` command line."""
    return RosOptions(
        common=common_options_from_args(args),
        mapping=Path(args.mapping) if args.mapping else None,
        fps=args.fps,
        task=args.task,
        vcodec=args.vcodec,
    )
