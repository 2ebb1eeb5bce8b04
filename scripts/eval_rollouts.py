#!/usr/bin/env python
"""Roll trained checkpoints out on the same unseen seeds and compare them, with intervals and exact tests.

    .venv/bin/python scripts/eval_rollouts.py --task push_button --seeds 40 --image-size 128 --n-novel 4 \\
        --arm gaf=RF/pretrained_model --arm init_action=WM/pretrained_model --out runs/rollouts

Every arm runs ``lerobot-eval`` on seeds ``seed0 .. seed0 + seeds - 1`` (default ``seed0`` is
``gaf.rollouts.EVAL_SEED0``, far from any demo seed), beside the ``hold_still`` and
``random`` reference controllers on the same seeds (``gaf.rollouts.reference_rollouts``). Prints each
success rate as ``k/n`` with its Wilson 95 % interval, and the first arm against every other by
McNemar's exact test on the paired seeds (and Fisher's, unpaired). Finished arms are kept in ``--out``
and skipped on a rerun. ``--image-size`` and ``--n-novel`` must match the training dataset's cameras;
``--inputs-only NAME`` gives arm NAME only the input cameras (LeRobot diffusion trained on them).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

from gaf.rollouts import EVAL_SEED0, REFERENCE_KINDS, lerobot_eval_command, read_eval_successes, reference_rollouts
from gaf.stats import format_p, format_rate, paired_comparison


def parse_arm(text: str) -> tuple[str, Path]:
    """``name=path`` -> (name, path)."""
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"--arm takes name=checkpoint_path, got {text!r}")
    if not Path(path).is_dir():
        raise argparse.ArgumentTypeError(f"--arm {name}: {path} is not a checkpoint folder")
    return name, Path(path)


def run_arm(name: str, ckpt: Path, args: argparse.Namespace, seeds: range) -> dict[str, Any]:
    out = args.out / name
    if not (out / "eval_info.json").is_file():
        if out.exists():
            shutil.rmtree(out)
        log = args.out / f"{name}.log"
        extra = ["--env.cameras=inputs"] if name in args.inputs_only else []
        cmd = lerobot_eval_command(ckpt, args.task, seeds, out, args.image_size, args.n_novel, env_extra=extra)
        with log.open("w") as f:
            rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT).returncode
        if rc != 0:
            raise SystemExit(f"arm {name}: lerobot-eval exited {rc}; see {log}")
    return read_eval_successes(out, seeds)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="push_button")
    ap.add_argument("--arm", type=parse_arm, action="append", required=True, help="name=checkpoint (repeatable)")
    ap.add_argument("--seeds", type=int, default=40, help="unseen seeds per arm (default 40)")
    ap.add_argument("--seed0", type=int, default=EVAL_SEED0, help=f"first seed (default {EVAL_SEED0})")
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--n-novel", type=int, default=4)
    ap.add_argument(
        "--inputs-only", action="append", default=[], metavar="NAME",
        help="arm whose env renders only the input cameras (a policy trained without novel views, e.g. diffusion)",
    )  # fmt: skip
    ap.add_argument("--references", default="hold_still,random", help="reference controllers ('' for none)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    if args.seeds < 1:
        raise SystemExit("--seeds must be >= 1")
    references = [k.strip() for k in args.references.split(",") if k.strip()]
    unknown = [k for k in references if k not in REFERENCE_KINDS]
    if unknown:  # checked before any arm runs, not after
        raise SystemExit(f"--references {args.references!r}: unknown {unknown}; choose from "
                         f"{', '.join(REFERENCE_KINDS)} (comma-separated), or '' for none")  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    seeds = range(args.seed0, args.seed0 + args.seeds)
    results: dict[str, Any] = {}
    for name, ckpt in args.arm:
        results[name] = run_arm(name, ckpt, args, seeds)
        print(f"{name}: {format_rate(results[name])}", flush=True)
    for kind in references:
        cache = args.out / f"{kind}.json"
        if cache.is_file():
            results[kind] = json.loads(cache.read_text())
        else:
            results[kind] = reference_rollouts(args.task, kind, seeds, None, args.image_size)
            cache.write_text(json.dumps(results[kind]))
        print(f"{kind}: {format_rate(results[kind])}", flush=True)
    first = args.arm[0][0]
    comparisons = {
        f"{first} vs {other}": paired_comparison(results[first], results[other]) for other in results if other != first
    }
    print(f"\n{args.task}, seeds {seeds.start}-{seeds.stop - 1}:")
    for name, r in results.items():
        print(f"  {name:>14}: {format_rate(r)}")
    for key, c in comparisons.items():
        print(f"  {key}: {c['a_only']} seeds only {first}, {c['b_only']} only the other; "
              f"McNemar p = {format_p(c['p_mcnemar'])}, Fisher p = {format_p(c['p_fisher'])}")  # fmt: skip
    report = {"task": args.task, "seeds": [seeds.start, seeds.stop - 1], "arms": results, "comparisons": comparisons}
    (args.out / "rollouts.json").write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out / 'rollouts.json'}")
    return report


if __name__ == "__main__":
    main(sys.argv[1:])
