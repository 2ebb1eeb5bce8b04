"""``gafdata push``, ``gafdata pull``, ``gafdata push-model``: share datasets and checkpoints on the Hub.

The endpoint and token are read the Hub's way (``HF_ENDPOINT``, ``HF_TOKEN``, ``hf auth login``).
"""

from __future__ import annotations

import argparse
from pathlib import Path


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


def _run_push(args: argparse.Namespace) -> int:
    from gafdata.hub import push_dataset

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
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")


def _run_pull(args: argparse.Namespace) -> int:
    from gafdata.hub import pull_dataset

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


def _run_push_model(args: argparse.Namespace) -> int:
    from gafdata.hub import push_model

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
