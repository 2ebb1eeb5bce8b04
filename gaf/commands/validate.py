"""``gafdata validate DATASET``: exit 0 when it follows the gaf profile, 1 with one line per problem."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "validate"
HELP = "check that a dataset follows the gaf profile (one line per problem, exit 1 if any)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path, help="dataset folder")
    p.add_argument(
        "--deep",
        action="store_true",
        help="decode every video frame and stored image (default: each video at its first and last frame)",
    )


def run(args: argparse.Namespace) -> int:
    from gafdata.validate import validate_dataset

    problems = validate_dataset(args.dataset, deep=args.deep)
    for line in problems:
        print(f"{args.dataset}: {line}", file=sys.stderr)
    if problems:
        return 1
    warning = _pairs_warning(args.dataset)
    if warning:
        print(f"{args.dataset}: warning: {warning}", file=sys.stderr)
    print(f"{args.dataset}: valid gaf dataset" + (" (but no frame pair at its dt_frames)" if warning else ""))
    return 0


def _pairs_warning(root: Path) -> str:
    """Why a valid dataset yields no frame pair at its ``dt_frames``, and which Δt would ("" when it has pairs)."""
    from gafdata.reader import GafDataset, pair_index

    ds = GafDataset(root)
    dt = ds.meta.dt_frames
    if len(pair_index(ds.episodes, dt)):
        return ""
    longest = max((ep.length for ep in ds.episodes), default=0)
    if longest < 2:
        return (
            f"0 frame pairs at dt_frames={dt}: every episode has at most {longest} frame; "
            "record longer episodes (a pair needs 2 frames)"
        )
    return (
        f"0 frame pairs at dt_frames={dt}: the longest episode has {longest} frames; "
        f"dt_frames 1..{longest - 1} gives pairs (FramePairs(dt_frames=...), gafdata info --dt-frames), "
        "or convert again with --dt-frames"
    )
