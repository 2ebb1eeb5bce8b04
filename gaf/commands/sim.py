"""``gafdata sim --task T --episodes N --out DIR``: record scripted-expert PyBullet demos."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "sim"
HELP = "record scripted-expert demos of a PyBullet task (state logs + scene manifests)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from converters.cli import positive_int

    p.add_argument("--task", required=True, help="task name (see `gafdata tasks`)")
    p.add_argument("--episodes", type=int, default=1, help="number of episodes (seeds S, S+1, ...)")
    p.add_argument("--out", required=True, type=Path, help="output demo folder")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode (default 0)")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    p.add_argument("--fps", type=positive_int, default=10, help="frame rate of the control loop and the dataset")
    p.add_argument("--size", default="128x128", help="camera image size WIDTHxHEIGHT recorded in the rig")
    p.add_argument("--novel", type=int, default=4, help="number of novel-view cameras in the rig")
    p.add_argument(
        "--end",
        choices=("success", "plan"),
        default="success",
        help="where a demo ends: at the task's success, then one Δt holding still (default, as the env ends a "
        "rollout at success), or after the expert's whole plan",
    )
    p.add_argument("--overwrite", action="store_true", help="replace --out if it is not empty")


def run(args: argparse.Namespace) -> int:
    import errno
    import os

    from converters.cli import size_wxh
    from gafdata.errors import GafDataError

    try:
        w, h = size_wxh(args.size)
    except argparse.ArgumentTypeError as e:
        raise GafDataError(f"--size {e}") from e
    if args.novel < 0:
        raise GafDataError(f"--novel {args.novel}: must be 0 or more")
    try:
        index = _record(args, w, h)
    except OSError as e:
        if e.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES):
            raise
        raise GafDataError(
            f"--out {args.out}: writing the demos failed: {os.strerror(e.errno)}; {_fix(e.errno)}"
        ) from e
    ok = sum(1 for r in index if r["success"])
    print(f"wrote {len(index)} episodes of {args.task} to {args.out} ({ok} successful)")
    return 0


def _fix(code: int) -> str:
    """What to do about a failed write of the demos."""
    import errno

    if code in (errno.ENOSPC, errno.EDQUOT):
        return "free some space or choose another --out, then rerun with --overwrite"
    return "choose an --out on a writable disk"


def _record(args: argparse.Namespace, w: int, h: int) -> list[dict]:
    from gafsim.record import record_demos

    return record_demos(
        args.task,
        args.episodes,
        args.out,
        seed=args.seed,
        fps=args.fps,
        workers=args.workers,
        width=w,
        height=h,
        n_novel=args.novel,
        overwrite=args.overwrite,
        end=args.end,
    )
