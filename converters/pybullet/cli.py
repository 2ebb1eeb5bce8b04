"""The PyBullet converter's ``gafdata convert`` flags and the :class:`PyBulletOptions` they give."""

from __future__ import annotations

import argparse

from converters.cli import ArgumentGroup, common_options_from_args, size_wxh
from converters.pybullet.options import PyBulletOptions


def add_arguments(group: ArgumentGroup) -> None:
    """The PyBullet converter's flags (``--pybullet-*``)."""
    group.add_argument(
        "--pybullet-cameras",
        default=None,
        help="comma-separated cameras of the rig to render (default: all, in rig order)",
    )
    group.add_argument(
        "--pybullet-size",
        type=size_wxh,
        default=None,
        help="render size WIDTHxHEIGHT instead of the manifest's (e.g. 256x256)",
    )
    group.add_argument(
        "--pybullet-no-masks",
        action="store_true",
        help="leave out the gripper and robot masks and the depth maps "
        "(for policies that read every image feature as a camera)",
    )


def options_from_args(args: argparse.Namespace) -> PyBulletOptions:
    """The :class:`PyBulletOptions` of a parsed ``gafdata convert`` command line."""
    cams = [c.strip() for c in args.pybullet_cameras.split(",") if c.strip()] if args.pybullet_cameras else None
    return PyBulletOptions(
        common=common_options_from_args(args),
        cameras=tuple(cams) if cams else None,
        size=args.pybullet_size,
        masks=not args.pybullet_no_masks,
    )
