"""``gafdata info DATASET [--json]``."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "info"
HELP = "episodes, frames, pairs, fps, dt_frames, cameras and features of a frame-pair dataset"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from converters.cli import positive_int

    p.add_argument("dataset", type=Path, help="dataset folder")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.add_argument(
        "--dt-frames", type=positive_int, default=None, help="count pairs at this Δt (default: the dataset's)"
    )


def run(args: argparse.Namespace) -> int:
    import json

    from gafdata.summary import dataset_summary, format_summary

    s = dataset_summary(args.dataset, args.dt_frames)
    print(json.dumps(s, indent=2) if args.json else format_summary(s))
    return 0
