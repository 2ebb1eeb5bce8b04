"""PyBullet converter: demos recorded by ``gafdata sim`` (or anyone following docs/pybullet.md).

A demo folder holds one sub-folder per episode with a ``scene.json`` manifest, a generic-robot state
log and the URDFs it names. ``convert`` replays each log headless, renders the camera rig and writes the
frame-pair format through :class:`gafdata.writer.FramePairWriter`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

KIND = "pybullet"
DESCRIPTION = "PyBullet demos: folders of episodes with scene.json + a generic-robot state log"


def detect(inputs: list[str]) -> bool:
    """True when every input is a PyBullet demo folder (or an episode folder) with our manifest."""
    from converters.pybullet.replay import is_demo_folder

    return bool(inputs) and all(Path(i).is_dir() and is_demo_folder(i) for i in inputs)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT, e.g. 128x128") from e
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: width and height must be positive")
    return w, h


def add_arguments(group) -> None:
    group.add_argument(
        "--pybullet-cameras",
        default=None,
        help="comma-separated cameras of the rig to render (default: all, in rig order)",
    )
    group.add_argument(
        "--pybullet-size",
        type=_size,
        default=None,
        help="render size WIDTHxHEIGHT instead of the manifest's (e.g. 256x256)",
    )
    group.add_argument(
        "--pybullet-no-masks",
        action="store_true",
        help="leave out the gripper masks (for policies that read every image feature as a camera)",
    )


def shards(inputs: list[str], args: argparse.Namespace, parts: int) -> list:
    """One shard per episode folder under the inputs (``--engine ray``)."""
    from converters.pybullet.replay import require_manifests
    from gafdata.shards import Shard

    return [Shard(str(m.parent), [str(m.parent)]) for m in require_manifests([str(i) for i in inputs])]


def convert(inputs: list[str], args: argparse.Namespace) -> Path:
    from converters.pybullet.replay import convert_demos

    cams = getattr(args, "pybullet_cameras", None)
    return convert_demos(
        [str(i) for i in inputs],
        Path(args.out),
        dt_frames=getattr(args, "dt_frames", None),
        video=not getattr(args, "images", False),
        overwrite=getattr(args, "overwrite", False),
        workers=int(getattr(args, "workers", 1) or 1),
        cameras=[c.strip() for c in cams.split(",") if c.strip()] if cams else None,
        size=getattr(args, "pybullet_size", None),
        masks=not getattr(args, "pybullet_no_masks", False),
        resume=bool(getattr(args, "resume", False)),
    )
