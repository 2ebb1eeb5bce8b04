#!/usr/bin/env python
"""Does a policy's commanded position follow where the task's object is? A closed-loop probe.

    .venv/bin/python scripts/probe_target_response.py --policy RF_FIT --seeds 16 --steps 16 --out PROBE

Runs ``lerobot-eval`` of ``--policy`` in this process on ``--seeds`` consecutive seeds from ``--seed0``
(episodes cut at ``--steps``), with the env's ``clip_action`` wrapped to log every raw action (TCP
position in m, world frame; ``PROBE/actions.jsonl``, one line per step, and a ``reset`` line where each
episode starts). Then, per episode, it compares the commanded x, y at its last step (an episode that
succeeds ends before ``--steps``) with the fixture's sampled placement x, y (the task's ``sample`` on
the episode's seed): across seeds, their standard deviations and the least-squares slope of command on
placement (1: the command follows the object; 0: the same command whatever the seed). Prints one line per
axis and writes ``PROBE/response.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from gaf.rollouts import EVAL_SEED0, lerobot_eval_command


def target_response(commands: np.ndarray, placements: np.ndarray) -> dict[str, dict[str, float]]:
    """Per axis (x, y) of ``commands`` and ``placements`` ``(N, 2)`` (m): their std across the N episodes,
    the slope of command on placement and their correlation (NaN where the placement does not vary)."""
    if commands.shape != placements.shape or commands.ndim != 2 or commands.shape[1] != 2 or len(commands) < 2:
        raise ValueError(f"need (N >= 2, 2) commands and placements, got {commands.shape} and {placements.shape}")
    out = {}
    for d, axis in enumerate("xy"):
        c, p = commands[:, d], placements[:, d]
        var = float(np.var(p))
        cov = float(np.mean((c - c.mean()) * (p - p.mean())))
        slope = cov / var if var > 0 else float("nan")
        # A command constant to float precision (1e-9 m) has no correlation.
        corr = cov / float(np.std(c) * np.std(p)) if np.std(c) > 1e-9 and var > 0 else float("nan")
        out[axis] = {"placement_std_m": float(np.std(p)), "command_std_m": float(np.std(c)), "slope": slope,
                     "corr": corr}  # fmt: skip
    return out


def last_commands(log: Path, episodes: int, steps: int) -> np.ndarray:
    """Commanded x, y ``(episodes, 2)`` at the last step of each episode of an ``actions.jsonl``.

    Episodes start at ``reset`` lines; an episode may end before ``steps`` (a success), never after.
    A reset with no step after it (the env's reset after the last episode) is not an episode."""
    groups: list[list[list[float]]] = []
    for line in log.read_text().splitlines():
        row = json.loads(line)
        if "reset" in row:
            groups.append([])
        elif not groups:
            raise ValueError(f"{log}: an action before the first reset line")
        else:
            groups[-1].append(row["a"])
    groups = [g for g in groups if g]
    if len(groups) != episodes or any(len(g) > steps for g in groups):
        raise ValueError(f"{log}: {len(groups)} logged episodes of {sorted({len(g) for g in groups})} steps, "
                         f"expected {episodes} episodes of at most {steps}")  # fmt: skip
    return np.array([g[-1][:2] for g in groups], dtype=np.float64)


def run_probe(args: argparse.Namespace, seeds: range) -> Path:
    """``lerobot-eval`` on ``seeds`` (:func:`gaf.rollouts.lerobot_eval_command`, run in this process) with
    every raw action logged to ``args.out / 'actions.jsonl'``."""
    import lerobot_env_gaf.env as env_module
    from lerobot.scripts.lerobot_eval import main as lerobot_eval

    log = args.out / "actions.jsonl"
    log.unlink(missing_ok=True)
    clip, reset = env_module.GafPybulletEnv.clip_action, env_module.GafPybulletEnv.reset

    def logged_reset(self, *a, **kw):  # one line where each episode starts
        with log.open("a") as f:
            f.write(json.dumps({"reset": kw.get("seed")}) + "\n")
        return reset(self, *a, **kw)

    def logged(self, action):  # the env's own clipping, then one log line of the raw action
        out, clipped = clip(self, action)
        with log.open("a") as f:
            f.write(json.dumps({"a": np.asarray(action, np.float64).reshape(-1).tolist(), "clipped": clipped}) + "\n")
        return out, clipped

    env_module.GafPybulletEnv.clip_action, env_module.GafPybulletEnv.reset = logged, logged_reset
    cmd = lerobot_eval_command(
        args.policy, args.task, seeds, args.out / "eval", args.image_size, args.n_novel,
        episode_length=args.steps, clip_log=False,
    )  # fmt: skip
    sys.argv = ["lerobot-eval", *cmd[1:]]
    try:
        lerobot_eval()
    finally:
        env_module.GafPybulletEnv.clip_action, env_module.GafPybulletEnv.reset = clip, reset
    return log


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", type=Path, required=True, help="policy checkpoint folder (lerobot-eval --policy.path)")
    ap.add_argument("--task", default="push_button")
    ap.add_argument("--seeds", type=int, default=16)
    ap.add_argument("--seed0", type=int, default=EVAL_SEED0)
    ap.add_argument("--steps", type=int, default=16, help="steps per episode (the env's episode_length)")
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--n-novel", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    if not (args.policy / "config.json").is_file():
        raise SystemExit(f"--policy {args.policy}: no config.json there (give a saved policy checkpoint folder)")
    if args.seeds < 2 or args.steps < 1:
        raise SystemExit("--seeds must be >= 2 and --steps >= 1")
    from gafsim.tasks import make_task

    args.out.mkdir(parents=True, exist_ok=True)
    seeds = range(args.seed0, args.seed0 + args.seeds)
    log = run_probe(args, seeds)
    try:
        commands = last_commands(log, args.seeds, args.steps)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    task = make_task(args.task)
    samples = [task.sample(np.random.default_rng(s)) for s in seeds]
    if not all("x" in p and "y" in p for p in samples):
        raise SystemExit(f"--task {args.task}: its placement has no x, y (parameters {sorted(samples[0])})")
    placements = np.array([[p["x"], p["y"]] for p in samples])
    response = target_response(commands, placements)
    for axis, r in response.items():
        print(f"{axis}: placement std {1e3 * r['placement_std_m']:.0f} mm, command std at step {args.steps} "
              f"{1e3 * r['command_std_m']:.0f} mm, slope {r['slope']:.2f} (1 follows the object), "
              f"corr {r['corr']:.2f}")  # fmt: skip
    result = {"policy": str(args.policy), "task": args.task, "seeds": [seeds.start, seeds.stop - 1],
              "steps": args.steps, "response": response}  # fmt: skip
    (args.out / "response.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
