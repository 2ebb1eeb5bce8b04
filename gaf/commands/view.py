"""``gafdata view DATASET --out sheet.png [--episode E] [--frame F]``."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "view"
HELP = "contact sheet of one frame pair: every camera at t and t+Δt with the end effector projected"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from converters.cli import positive_int

    p.add_argument("dataset", type=Path, help="dataset folder")
    p.add_argument("--out", type=Path, required=True, help="PNG file to write")
    p.add_argument("--episode", type=int, default=0, help="episode index (default 0)")
    p.add_argument("--frame", type=int, default=0, help="frame t within the episode (default 0)")
    p.add_argument("--dt-frames", type=positive_int, default=None, help="Δt in frames (default: the dataset's)")


def run(args: argparse.Namespace) -> int:
    from gafdata.view import contact_sheet

    out = contact_sheet(args.dataset, args.out, args.episode, args.frame, args.dt_frames)
    print(f"wrote {out}")
    return 0
