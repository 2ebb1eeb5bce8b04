"""``gafdata push``, ``gafdata pull``, ``gafdata push-model``: share datasets and checkpoints on the Hub.

The endpoint and token are read the Hub's way (``HF_ENDPOINT``, ``HF_TOKEN``, ``hf auth login``); every
request times out after ``GAF_HUB_TIMEOUT`` seconds of silence (see :mod:`gaf.hub`). Ctrl-C ends the
command at once, without waiting for uploads or downloads in flight: nothing is committed.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from collections.abc import Callable
from pathlib import Path


def _exit_at_once_on_interrupt(name: str, what: str) -> Callable:
    """Wrap a command so that Ctrl-C prints one line and ends the process at once, instead of waiting for
    ``huggingface_hub``'s transfer threads (stuck on a stalled server they would hold the exit)."""

    def wrap(run: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
        @functools.wraps(run)
        def wrapper(args: argparse.Namespace) -> int:
            try:
                return run(args)
            except KeyboardInterrupt:
                from gaf.hub import interrupted_in_flight

                if not interrupted_in_flight():
                    raise  # nothing holds the exit: the CLI reports the interrupt as usual
                print(f"gafdata {name}: interrupted; {what}", file=sys.stderr, flush=True)
                sys.stdout.flush()
                os._exit(130)

        return wrapper

    return wrap


def _add_push(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path, help="local frame-pair dataset folder")
    p.add_argument("--repo-id", required=True, help="dataset repo on the Hub, USER/NAME")
    p.add_argument("--private", action="store_true", help="create the repo private")
    p.add_argument("--branch", default=None, help="push to this branch (created if missing; default main)")
    p.add_argument("--message", default=None, help="commit message")
    p.add_argument("--license", default="apache-2.0", help="license id for the card (default apache-2.0)")
    p.add_argument(
        "--no-contact-sheet", action="store_true", help="do not render and upload the card's picture"
    )


@_exit_at_once_on_interrupt("push", "nothing was committed")
def _run_push(args: argparse.Namespace) -> int:
    from gaf.hub import push_dataset

    url = push_dataset(
        args.dataset,
        args.repo_id,
        private=args.private,
        branch=args.branch,
        commit_message=args.message,
        contact_sheet=not args.no_contact_sheet,
        license=args.license,
    )
    print(f"pushed {args.dataset} -> {url}")
    return 0


def _add_pull(p: argparse.ArgumentParser) -> None:
    p.add_argument("repo_id", help="dataset repo on the Hub, USER/NAME")
    p.add_argument("--out", required=True, type=Path, help="folder to create (must not exist)")
    p.add_argument("--revision", default=None, help="branch, tag or commit (default main)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it is a gaf dataset")


@_exit_at_once_on_interrupt("pull", "nothing was written")
def _run_pull(args: argparse.Namespace) -> int:
    from gaf.hub import pull_dataset

    out = pull_dataset(args.repo_id, args.out, revision=args.revision, overwrite=args.overwrite)
    print(f"pulled {args.repo_id} -> {out} (validated)")
    return 0


def _add_push_model(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "checkpoint",
        type=Path,
        help="policy folder: lerobot-train's checkpoints/<step>/pretrained_model (or its run folder)",
    )
    p.add_argument("--repo-id", required=True, help="model repo on the Hub, USER/NAME")
    p.add_argument("--private", action="store_true", help="create the repo private")
    p.add_argument("--branch", default=None, help="push to this branch (created if missing; default main)")
    p.add_argument("--message", default=None, help="commit message")
    p.add_argument(
        "--metrics",
        action="append",
        type=Path,
        default=None,
        metavar="JSON",
        help="results for the card: lerobot-eval's eval_info.json and/or {psnr, ssim, lpips} (repeatable)",
    )


# One thin runner per command: the same shape as _run_push on purpose.
@_exit_at_once_on_interrupt("push-model", "nothing was committed")
def _run_push_model(args: argparse.Namespace) -> int:
    from gaf.hub import push_model

    url = push_model(
        args.checkpoint,
        args.repo_id,
        private=args.private,
        branch=args.branch,
        metrics_files=args.metrics,
        commit_message=args.message,
    )
    print(f"pushed {args.checkpoint} -> {url}")
    return 0


COMMANDS = [
    ("push", "upload a frame-pair dataset with its card to the Hub", _add_push, _run_push),
    ("pull", "download a frame-pair dataset from the Hub and validate it", _add_pull, _run_pull),
    (
        "push-model",
        "upload a policy checkpoint with its model card to the Hub",
        _add_push_model,
        _run_push_model,
    ),
]
