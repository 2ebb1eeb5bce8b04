"""Rollouts on the ``gaf_pybullet`` env: ``lerobot-eval`` command lines and their results, and the
reference controllers (``hold_still``, ``random``) on the same seeds.

A rollout result is ``{"pc_success", "n_episodes", "successes", "seeds", "clipped_steps"}`` (one entry
per episode in the lists), the input of :mod:`gaf.stats`. Used by the pipeline runner
(:mod:`gaf.pipeline`), ``scripts/reproduce.py`` and ``scripts/eval_rollouts.py``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

#: The environment's console scripts (``lerobot-train``, ``lerobot-eval``) sit beside its Python.
BIN = Path(sys.executable).parent

#: Seeds of the scripted-expert demos: training demos use TRAIN_SEED0 .. TRAIN_SEED0 + demos - 1 (every
#: task), held-out reconstruction demos TEST_SEED0 .. TEST_SEED0 + test_demos - 1, and rollouts
#: EVAL_SEED0 .. EVAL_SEED0 + eval_seeds - 1, so that no rollout starts from a demo's placement
#: (``scripts/reproduce.py``'s ``eval_seed_range`` checks it).
TRAIN_SEED0 = 0
TEST_SEED0 = 100_000
EVAL_SEED0 = 200_000
#: The reference controllers of :func:`reference_rollouts`.
REFERENCE_KINDS = ("hold_still", "random")


def reference_rollouts(
    task: str, kind: str, seeds: range, episode_length: int | None, image_size: int
) -> dict[str, Any]:
    """Success of a reference controller on ``seeds`` of ``task`` through the ``gaf_pybullet`` env.

    ``kind`` is ``hold_still`` (the action is the current EE pose and gripper opening, read from
    ``agent_pos``) or ``random`` (uniform in ``action_space``, from ``numpy.random.default_rng(seed)``).
    The env is the one ``lerobot-eval`` builds (``make_env``: same step limit, seeding and success
    test); it renders only the wrist camera because neither controller looks. An episode succeeds
    when any step reports ``is_success``, as in ``lerobot-eval``. Returns a rollout result with
    ``clipped_steps`` per episode.
    """
    import numpy as np
    from lerobot_env_gaf import make_env

    if kind not in REFERENCE_KINDS:
        raise ValueError(f"reference {kind!r}: choose hold_still or random")
    env = make_env(task, episode_length, cameras="wrist", observation_width=image_size,
                   observation_height=image_size, n_novel=0)  # fmt: skip
    successes, clipped = [], []
    try:
        for seed in seeds:
            rng = np.random.default_rng(seed)
            obs, _ = env.reset(seed=seed)
            done, ok, info = False, False, {}
            while not done:
                if kind == "hold_still":
                    act = obs["agent_pos"]
                else:
                    act = rng.uniform(env.action_space.low, env.action_space.high)
                obs, _r, term, trunc, info = env.step(act.astype(np.float32))
                ok = ok or bool(info["is_success"])
                done = term or trunc
            successes.append(ok)
            clipped.append(int(info.get("clipped_steps", 0)))
    finally:
        env.close()
    n = len(successes)
    return {
        "pc_success": 100.0 * sum(successes) / n,
        "n_episodes": n,
        "successes": successes,
        "seeds": list(seeds),
        "clipped_steps": clipped,
    }


def lerobot_eval_command(
    ckpt: Path | str,
    task: str,
    seeds: range,
    out: Path,
    image_size: int,
    n_novel: int,
    device: str = "cpu",
    env_extra: list[str] | None = None,
    episode_length: int | None = None,
    clip_log: bool = True,
) -> list[str]:
    """The ``lerobot-eval`` command of ``ckpt`` on ``seeds`` of ``task`` in the ``gaf_pybullet`` env
    (consecutive seeds: with ``--eval.batch_size=1`` episode i gets seed ``seeds.start + i``); ``clip_log``:
    the env logs each episode's clipped actions to ``out/clipped.jsonl``."""
    return [
        str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", f"--policy.device={device}",
        "--env.type=gaf_pybullet", f"--env.task={task}", f"--env.observation_width={image_size}",
        f"--env.observation_height={image_size}", f"--env.n_novel={n_novel}", *(env_extra or []),
        *([f"--env.episode_length={episode_length}"] if episode_length else []),
        *([f"--env.clip_log={out / 'clipped.jsonl'}"] if clip_log else []),
        f"--eval.n_episodes={len(seeds)}", "--eval.batch_size=1", f"--output_dir={out}", f"--seed={seeds.start}",
    ]  # fmt: skip


def read_eval_successes(out: Path, seeds: range) -> dict[str, Any]:
    """Success rate, per-episode successes, seeds and clipped steps of a :func:`lerobot_eval_command` run
    written to ``out``; ValueError when its episode count is not ``len(seeds)``."""
    info = out / "eval_info.json"
    d = json.loads(info.read_text())
    # lerobot-eval 0.6.1 keeps per-episode successes under per_task[i]["metrics"], in episode order;
    # with --eval.batch_size=1 episode i ran seed seeds.start + i.
    successes = [bool(x) for t in d.get("per_task") or [] for x in t.get("metrics", {}).get("successes") or []]
    if len(successes) != len(seeds):
        raise ValueError(f"{len(successes)} episodes in {info}, expected {len(seeds)}")
    clipped: dict[int, int] = {}
    clip_log = out / "clipped.jsonl"
    if clip_log.is_file():
        for line in clip_log.read_text().splitlines():
            rec = json.loads(line)
            clipped[rec["seed"]] = int(rec["clipped_steps"])
    return {
        "pc_success": float(d["overall"]["pc_success"]),
        "n_episodes": len(successes),
        "successes": successes,
        "seeds": list(seeds),
        "clipped_steps": [clipped.get(s) for s in seeds],
    }
