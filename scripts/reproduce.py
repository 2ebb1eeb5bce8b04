#!/usr/bin/env python
"""Reproduce the paper's claims on the gaf PyBullet suite and write ``docs/results.md``.

    .venv/bin/python scripts/reproduce.py --budget {smoke,cpu,gpu} [--out runs/reproduce]

Sections (each number is written by this script from a run, with the command, budget, machine, date):

1. Reconstruction: PSNR / SSIM / LPIPS of current and future novel views per task (the paper's
   Table II layout) on held-out episodes, beside the paper's RLBench figures (a different benchmark).
2. Success rates per task (Table I layout): LeRobot's ``diffusion`` policy on the same demos, GAF without
   the world model (``--policy.use_world_model=false``), GAF without refinement (the world-model stage's
   init action), and full GAF, beside two reference rows run through the same env on the same seeds
   (``hold_still``: the current EE pose; ``random``: uniform in the action box). Training on ``demos``
   demos per task, testing on ``eval_seeds`` unseen seeds (disjoint from the demos' seeds), the same
   seeds for every arm. Every rate is ``k/n`` with its Wilson 95 % interval; full GAF is compared with
   each other arm by McNemar's exact test on the paired seeds (and Fisher's exact test, unpaired).
3. Multi-task: one GAF policy trained on 4 tasks, evaluated per task.
4. Spatial generalisation: success over a grid of object positions, drawn as a picture with the
   training demos' positions.

Training: every acting arm (GAF refiner, GAF w/o world model, diffusion) trains ``policy_steps`` steps
with the same learning rate, cosine schedule and warm-up fraction; the world-model stage trains
``world_model_steps`` with the same warm-up fraction (``Budget.schedule_args``).

Budgets: ``smoke`` runs in minutes and checks the script end to end (its numbers mean nothing);
``cpu`` is what a 2-core machine does in about an hour; ``gpu`` is the full protocol (20 demos per task,
100 unseen seeds per task, all nine tasks) for a CUDA machine.

Every step is a command a user could type (``gafdata sim/convert``, ``lerobot-train``,
``lerobot-eval``); logs go to ``<out>/logs``. Finished steps are skipped on a rerun (``--fresh`` redoes
everything), so an interrupted run continues.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent

ALL_TASKS = [
    "toilet_seat_down", "open_grill", "close_grill", "close_fridge", "phone_on_base",
    "lift_lid", "close_microwave", "push_button", "close_laptop",
]  # fmt: skip
MULTI_TASKS = ["toilet_seat_down", "close_microwave", "lift_lid", "close_laptop"]
RECON_TASKS = ["close_microwave", "toilet_seat_down", "lift_lid"]

# The paper's figures (RLBench, not our suite): Table I success %, Table II reconstruction.
PAPER_SUCCESS = {
    "diffusion": {"toilet_seat_down": 39, "open_grill": 20, "close_grill": 36, "close_fridge": 16,
                  "phone_on_base": 23, "lift_lid": 81, "close_microwave": 62, "push_button": 61,
                  "close_laptop": 64},
    "gaf_no_world_model": {"toilet_seat_down": 57, "open_grill": 16, "close_grill": 49, "close_fridge": 27,
                           "phone_on_base": 31, "lift_lid": 94, "close_microwave": 79, "push_button": 58,
                           "close_laptop": 51},
    "gaf": {"toilet_seat_down": 71, "open_grill": 26, "close_grill": 55, "close_fridge": 42,
            "phone_on_base": 35, "lift_lid": 100, "close_microwave": 85, "push_button": 61,
            "close_laptop": 69},
}  # fmt: skip
PAPER_RECON = {
    "close_microwave": {"now": (27.0986, 0.7976, 0.1291), "future": (24.5881, 0.7650, 0.1489)},
    "toilet_seat_down": {"now": (28.1652, 0.7779, 0.1352), "future": (27.2951, 0.7655, 0.1456)},
    "lift_lid": {"now": (28.4912, 0.7705, 0.1286), "future": (27.0150, 0.7483, 0.1413)},
}
PAPER_MULTI = {"diffusion": [55, 50, 39, 18], "gaf": [59, 85, 57, 79]}

METHODS = [
    ("diffusion", "LeRobot diffusion (V-A baseline)"),
    ("gaf_no_world_model", "GAF w/o world model"),
    ("gaf_init_action", "GAF w/o refinement (init action)"),
    ("gaf", "GAF (full)"),
]
#: Reference rows: no learning, the same env and seeds (see ``reference_rollouts``).
REFERENCES = [
    ("hold_still", "reference: hold still (current EE pose)"),
    ("random", "reference: random (uniform in the action box)"),
]


@dataclass
class Budget:
    """Sizes of one reproduction run."""

    tasks: list[str]
    recon_tasks: list[str]
    multi_tasks: list[str]
    demos: int
    test_demos: int
    #: Unseen seeds per arm and task of the success section (paired: the same seeds for every arm).
    eval_seeds: int
    world_model_steps: int
    #: Training steps of every acting arm: GAF refiner, GAF w/o world model, LeRobot diffusion.
    policy_steps: int
    #: Peak learning rates (cosine schedule after a linear warm-up): acting arms, world-model stage.
    policy_lr: float
    world_model_lr: float
    #: Warm-up steps as a fraction of each run's steps, the same for every arm.
    warmup_fraction: float
    batch_size: int
    model_size: str
    image_size: int
    n_novel: int
    grid: int
    grid_task: str = "push_button"
    device: str = "cpu"
    #: Step limit of evaluation episodes (None: the task's own); the smoke budget cuts it short.
    eval_episode_length: int | None = None
    #: Unseen seeds per task of the multi-task section (None: ``eval_seeds``).
    multi_eval_seeds: int | None = None
    #: Extra options of the diffusion baseline (the smoke budget samples with 2 DDIM steps).
    diffusion_extra: list[str] = field(default_factory=list)
    extra_train: list[str] = field(default_factory=list)

    def warmup_steps(self, steps: int) -> int:
        """Warm-up steps of a run of ``steps`` training steps: ``warmup_fraction`` of it, at least 1."""
        return max(1, round(steps * self.warmup_fraction))

    def schedule_args(self, steps: int, lr: float) -> list[str]:
        """The LeRobot flags of the shared schedule (AdamW at ``lr``, cosine over ``steps`` after warm-up).

        Both ``gaf`` and ``diffusion`` take ``--policy.optimizer_lr`` and ``--policy.scheduler_warmup_steps``
        and build diffusers' cosine schedule over ``--steps`` from their presets; diffusion's schedule
        name is passed explicitly because it is a field there (gaf's is always cosine).
        """
        return [f"--policy.optimizer_lr={lr}", f"--policy.scheduler_warmup_steps={self.warmup_steps(steps)}"]


BUDGETS: dict[str, Budget] = {
    "smoke": Budget(
        tasks=["push_button"], recon_tasks=["push_button"], multi_tasks=["push_button", "close_laptop"],
        demos=1, test_demos=1, eval_seeds=1, world_model_steps=2, policy_steps=2, policy_lr=3e-4,
        world_model_lr=1e-3, warmup_fraction=0.1, batch_size=2, model_size="tiny", image_size=32, n_novel=1,
        grid=2, eval_episode_length=8,
        extra_train=["--policy.lpips_weight=0"],
        diffusion_extra=["--policy.noise_scheduler_type=DDIM", "--policy.num_inference_steps=2"],
    ),
    "cpu": Budget(
        # One task with 40 paired seeds per arm rather than three with 5: intervals narrow enough to
        # tell arms apart (Wilson half-width <= 0.16 at n = 40).
        tasks=["push_button"], recon_tasks=["close_microwave", "lift_lid"],
        multi_tasks=MULTI_TASKS, demos=8, test_demos=2, eval_seeds=40, multi_eval_seeds=5,
        world_model_steps=150, policy_steps=300, policy_lr=3e-4, world_model_lr=1e-3, warmup_fraction=0.1,
        batch_size=4, model_size="tiny", image_size=64, n_novel=2, grid=3, extra_train=["--policy.lpips_weight=0"],
        # LeRobot's default diffusion UNet (down_dims 512-2048, ~250M parameters, horizon 64, 100 DDPM
        # steps) runs 6-8 s per training step on 2 cores; a 4x narrower one with DDIM fits the hour.
        diffusion_extra=["--policy.down_dims=[128,256,512]", "--policy.horizon=16", "--policy.n_action_steps=8",
                         "--policy.noise_scheduler_type=DDIM", "--policy.num_inference_steps=10"],
    ),
    "gpu": Budget(
        # The paper's rates: world model 2e-5, refiner 1e-4 (also LeRobot diffusion's default), with
        # 500 warm-up steps of 100k.
        tasks=ALL_TASKS, recon_tasks=RECON_TASKS, multi_tasks=MULTI_TASKS, demos=20, test_demos=5,
        eval_seeds=100, world_model_steps=50_000, policy_steps=100_000, policy_lr=1e-4, world_model_lr=2e-5,
        warmup_fraction=0.005, batch_size=8, model_size="large", image_size=128, n_novel=4, grid=7, device="cuda",
    ),
}  # fmt: skip

#: Seeds of the scripted-expert demos: training demos use TRAIN_SEED0 .. TRAIN_SEED0 + demos - 1 (every
#: task), held-out reconstruction demos TEST_SEED0 .. TEST_SEED0 + test_demos - 1, and rollouts
#: EVAL_SEED0 .. EVAL_SEED0 + eval_seeds - 1, so that no rollout starts from a demo's placement
#: (``eval_seed_range`` checks it).
TRAIN_SEED0 = 0
TEST_SEED0 = 100_000
EVAL_SEED0 = 200_000


def eval_seed_range(b: Budget, n: int | None = None) -> range:
    """The ``n`` (default ``b.eval_seeds``) rollout seeds; raises if they meet a demo's seed."""
    seeds = range(EVAL_SEED0, EVAL_SEED0 + (b.eval_seeds if n is None else n))
    demo_seeds = set(range(TRAIN_SEED0, TRAIN_SEED0 + b.demos)) | set(range(TEST_SEED0, TEST_SEED0 + b.test_demos))
    if demo_seeds & set(seeds) or not seeds:
        raise ValueError(f"evaluation seeds {seeds} meet the demos' seeds or are empty")
    return seeds


# ── statistics ───────────────────────────────────────────────────────────


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval ``(lo, hi)`` (fractions in [0, 1]) of ``k`` successes in ``n`` trials.

    ``z`` = 1.96 gives the 95 % interval. ``n`` = 0 gives (0, 1).
    """
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value: ``b``, ``c`` discordant pairs (only A, only B succeeded).

    Under the null each discordant pair goes either way with probability 1/2, so the p-value is twice
    the binomial tail ``P(X <= min(b, c))`` for ``X ~ Bin(b + c, 1/2)``, capped at 1 (1 with no pair).
    """
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1)) / 2**n
    return min(1.0, 2 * tail)


def fisher_exact(k1: int, n1: int, k2: int, n2: int) -> float:
    """Two-sided Fisher exact p-value of ``k1``/``n1`` against ``k2``/``n2`` successes (unpaired).

    Sums the hypergeometric probabilities of every table with the same margins that is no more likely
    than the observed one (relative tolerance 1e-7, as scipy).
    """
    k, n = k1 + k2, n1 + n2
    lo, hi = max(0, k - n2), min(k, n1)
    probs = {x: math.comb(n1, x) * math.comb(n2, k - x) / math.comb(n, k) for x in range(lo, hi + 1)}
    p_obs = probs[k1]
    return min(1.0, sum(q for q in probs.values() if q <= p_obs * (1 + 1e-7)))


def paired_comparison(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Arm ``a`` against arm ``b`` (``evaluate`` results) on the seeds both ran.

    Returns the paired n, the discordant counts (``a_only``: a succeeded and b failed; ``b_only``), the
    McNemar exact p-value on them, and Fisher's exact p-value on the two arms' totals.
    """
    sa = dict(zip(a.get("seeds") or [], a.get("successes") or [], strict=False))
    sb = dict(zip(b.get("seeds") or [], b.get("successes") or [], strict=False))
    common = [s for s in sa if s in sb]
    a_only = sum(bool(sa[s]) and not sb[s] for s in common)
    b_only = sum(bool(sb[s]) and not sa[s] for s in common)
    ka, na = sum(map(bool, a.get("successes") or [])), len(a.get("successes") or [])
    kb, nb = sum(map(bool, b.get("successes") or [])), len(b.get("successes") or [])
    return {
        "n_paired": len(common),
        "a_only": a_only,
        "b_only": b_only,
        "p_mcnemar": mcnemar_exact(a_only, b_only) if common else None,
        "p_fisher": fisher_exact(ka, na, kb, nb) if na and nb else None,
    }


def format_rate(cell: dict[str, Any] | None) -> str:
    """``k/n (rate %, 95 % CI lo–hi)`` of an ``evaluate`` result (– when missing)."""
    if not cell or not cell.get("successes"):
        return "–"
    k, n = sum(map(bool, cell["successes"])), len(cell["successes"])
    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} ({100 * k / n:.0f} %, 95 % CI {100 * lo:.0f}–{100 * hi:.0f})"


def format_p(p: float | None) -> str:
    """A p-value with 3 significant digits (– when missing)."""
    return "–" if p is None else f"{p:.3g}"


def reference_rollouts(
    task: str, kind: str, seeds: range, episode_length: int | None, image_size: int
) -> dict[str, Any]:
    """Success of a reference controller on ``seeds`` of ``task`` through the ``gaf_pybullet`` env.

    ``kind`` is ``hold_still`` (the action is the current EE pose and gripper opening, read from
    ``agent_pos``) or ``random`` (uniform in ``action_space``, from ``numpy.random.default_rng(seed)``).
    The env is the one ``lerobot-eval`` builds (``make_env``: same step limit, seeding and success
    test); it renders only the wrist camera because neither controller looks. An episode succeeds
    when any step reports ``is_success``, as in ``lerobot-eval``. Returns ``evaluate``'s fields plus
    ``clipped_steps`` per episode.
    """
    import numpy as np
    from lerobot_env_gaf import make_env

    if kind not in ("hold_still", "random"):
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
) -> list[str]:
    """The ``lerobot-eval`` command of ``ckpt`` on ``seeds`` of ``task`` in the ``gaf_pybullet`` env
    (consecutive seeds: with ``--eval.batch_size=1`` episode i gets seed ``seeds.start + i``)."""
    return [
        str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", f"--policy.device={device}",
        "--env.type=gaf_pybullet", f"--env.task={task}", f"--env.observation_width={image_size}",
        f"--env.observation_height={image_size}", f"--env.n_novel={n_novel}", *(env_extra or []),
        *([f"--env.episode_length={episode_length}"] if episode_length else []),
        f"--env.clip_log={out / 'clipped.jsonl'}",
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


class StepFailed(RuntimeError):
    pass


class Runner:
    def __init__(self, budget_name: str, out: Path, fresh: bool, figdir: Path):
        self.budget_name = budget_name
        self.figdir = figdir  # pictures referenced by the report
        self.b = BUDGETS[budget_name]
        self.out = out
        if fresh and out.exists():
            shutil.rmtree(out)
        (out / "logs").mkdir(parents=True, exist_ok=True)
        self.results_path = out / "results.json"
        self.results: dict[str, Any] = (
            json.loads(self.results_path.read_text()) if self.results_path.is_file() else {}
        )
        # Every command of this budget's runs, kept across reruns so the report lists them all.
        self.commands: list[str] = list(self.results.get("_commands", []))
        self.env = {
            **os.environ,
            "SVT_LOG": "1",
            "HF_HUB_OFFLINE": "1",
            "WANDB_MODE": "disabled",
            "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "2"),
        }

    # ── plumbing ─────────────────────────────────────────────────────────
    def save(self) -> None:
        self.results_path.write_text(json.dumps(self.results, indent=1, default=str) + "\n")

    def sh(self, name: str, cmd: list[str]) -> None:
        log = self.out / "logs" / f"{name}.log"
        shown = " ".join([Path(cmd[0]).name, *cmd[1:]]) if cmd[0].startswith(str(BIN)) else " ".join(cmd)
        shown = shown.replace(sys.executable, "python")
        self.commands.append(shown)
        self.results["_commands"] = self.commands
        self.save()
        t0 = time.perf_counter()
        print(f"  $ {shown[:160]}{' ...' if len(shown) > 160 else ''}", flush=True)
        with log.open("w") as f:
            f.write("$ " + shown + "\n")
            f.flush()
            rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=self.env, check=False).returncode
        if rc != 0:
            tail = [ln for ln in log.read_text(errors="replace").splitlines() if ln.strip()][-3:]
            raise StepFailed(f"{name}: exit {rc}: {' | '.join(tail)[-300:]} (log {log})")
        print(f"    done in {time.perf_counter() - t0:.0f} s", flush=True)

    def cached(self, key: str, fn):
        if key in self.results:
            return self.results[key]
        value = fn()
        self.results[key] = value
        self.save()
        return value

    # ── data ─────────────────────────────────────────────────────────────
    def demos(self, task: str, split: str) -> Path:
        n, seed = (self.b.demos, TRAIN_SEED0) if split == "train" else (self.b.test_demos, TEST_SEED0)
        out = self.out / "demos" / split / task
        if not (out / "index.json").exists() and not any(out.glob("*/scene.json")):
            b = self.b
            self.sh(
                f"sim_{split}_{task}",
                [sys.executable, "-m", "gafdata.cli", "sim", "--task", task, "--episodes", str(n),
                 "--seed", str(seed), "--out", str(out), "--size", f"{b.image_size}x{b.image_size}",
                 "--novel", str(b.n_novel), "--workers", "2", "--overwrite"],
            )  # fmt: skip
        return out

    def dataset(self, name: str, demo_dirs: list[Path], extra: list[str] | None = None) -> Path:
        out = self.out / "data" / name
        if not (out / "meta" / "gaf.json").is_file():
            self.sh(
                f"convert_{name}",
                # --images: lossless, so training sees what a rollout sees (AV1 is 34-38 dB off the renders)
                [sys.executable, "-m", "gafdata.cli", "convert", *map(str, demo_dirs), "--out", str(out),
                 "--workers", "2", "--overwrite", "--images", *(extra or [])],
            )  # fmt: skip
        return out

    # ── training and evaluation ──────────────────────────────────────────
    def train(self, name: str, dataset: Path, policy: list[str], steps: int) -> Path:
        out = self.out / "train" / name
        ckpt = out / "checkpoints" / "last" / "pretrained_model"
        if ckpt.is_dir():
            return ckpt
        if out.exists():
            shutil.rmtree(out)
        self.sh(
            f"train_{name}",
            [str(BIN / "lerobot-train"), f"--dataset.repo_id=gaf/{dataset.name}", f"--dataset.root={dataset}",
             *policy, f"--policy.device={self.b.device}", "--policy.push_to_hub=false", f"--steps={steps}",
             f"--batch_size={self.b.batch_size}", "--num_workers=0", f"--log_freq={max(1, steps // 20)}",
             f"--save_freq={steps}", f"--output_dir={out}", "--wandb.enable=false", "--seed=0"],
        )  # fmt: skip
        if not ckpt.is_dir():
            raise StepFailed(f"train_{name}: no checkpoint at {ckpt}")
        return ckpt

    def gaf_policy_args(self, stage: str, extra: list[str] | None = None, steps: int | None = None) -> list[str]:
        """``--policy.*`` of a gaf run of ``stage``; the schedule of ``steps`` (default: the stage's budget)."""
        b = self.b
        steps = steps or (b.world_model_steps if stage == "world_model" else b.policy_steps)
        lr = b.world_model_lr if stage == "world_model" else b.policy_lr
        # From scratch (tiny, no MASt3R): the rig's geometry and the table plane (world z = 0 in our
        # scenes) as the start, the backbone at the heads' rate.
        scratch = ["--policy.prior_plane_height=0.0", "--policy.backbone_lr_scale=1.0"]
        if stage != "world_model" or self.budget_name == "gpu":
            scratch = []
        return [
            "--policy.type=gaf", f"--policy.stage={stage}", f"--policy.model_size={b.model_size}",
            *b.schedule_args(steps, lr), *scratch, *b.extra_train, *(extra or []),
        ]  # fmt: skip

    def diffusion_policy_args(self) -> list[str]:
        """LeRobot's diffusion policy from scratch (no ImageNet download), crops fitted to the image size.

        It trains ``policy_steps`` with the acting arms' schedule (``Budget.schedule_args``).
        """
        b = self.b
        crop = int(b.image_size * 0.875)
        return [
            "--policy.type=diffusion", "--policy.pretrained_backbone_weights=null", "--policy.use_group_norm=true",
            f"--policy.crop_shape=[{crop},{crop}]", *b.schedule_args(b.policy_steps, b.policy_lr),
            "--policy.scheduler_name=cosine", *b.diffusion_extra,
        ]  # fmt: skip

    def eval_command(self, ckpt: Path, task: str, seeds: range, env_extra: list[str], out: Path) -> list[str]:
        """The ``lerobot-eval`` command of ``ckpt`` on ``seeds`` (consecutive: episode i gets seed start + i)."""
        b = self.b
        return lerobot_eval_command(
            ckpt, task, seeds, out, b.image_size, b.n_novel, b.device, env_extra, b.eval_episode_length
        )

    def evaluate(self, name: str, ckpt: Path, task: str, seeds: range, env_extra: list[str]) -> dict:
        """Roll ``ckpt`` out on ``seeds``: success rate, per-episode successes, seeds and clipped steps."""
        out = self.out / "eval" / name
        info = out / "eval_info.json"
        if not info.is_file():
            if out.exists():
                shutil.rmtree(out)
            self.sh(f"eval_{name}", self.eval_command(ckpt, task, seeds, env_extra, out))
        try:
            return read_eval_successes(out, seeds)
        except ValueError as e:
            raise StepFailed(f"eval_{name}: {e}") from None

    # ── sections ─────────────────────────────────────────────────────────
    def per_task(self, task: str) -> dict[str, Any]:
        b = self.b
        data = self.dataset(task, [self.demos(task, "train")])
        data_dp = self.dataset(
            f"{task}_inputs", [self.demos(task, "train")],
            ["--pybullet-cameras", "front_left,front_right,wrist", "--pybullet-no-masks"],
        )  # fmt: skip
        wm = self.train(f"{task}_world_model", data, self.gaf_policy_args("world_model"), b.world_model_steps)
        full = self.train(
            f"{task}_gaf", data, self.gaf_policy_args("refiner", [f"--policy.world_model_path={wm}"]),
            b.policy_steps,
        )  # fmt: skip
        no_wm = self.train(
            f"{task}_no_world_model", data,
            self.gaf_policy_args("refiner", ["--policy.use_world_model=false"]), b.policy_steps,
        )  # fmt: skip
        dp = self.train(f"{task}_diffusion", data_dp, self.diffusion_policy_args(), b.policy_steps)
        seeds = eval_seed_range(b)
        res: dict[str, Any] = {}
        runs = {"gaf": full, "gaf_no_world_model": no_wm, "gaf_init_action": wm, "diffusion": dp}
        for method, ckpt in runs.items():
            env_extra = ["--env.cameras=inputs"] if method == "diffusion" else []
            res[method] = self.cached(
                f"success/{task}/{method}",
                lambda m=method, c=ckpt, e=env_extra: self.evaluate(f"{task}_{m}", c, task, seeds, e),
            )
        for kind, _label in REFERENCES:
            res[kind] = self.cached(
                f"success/{task}/{kind}",
                lambda k=kind: reference_rollouts(task, k, seeds, b.eval_episode_length, b.image_size),
            )
        res["tests"] = {
            m: paired_comparison(res["gaf"], res[m]) for m, _ in [*METHODS, *REFERENCES] if m != "gaf"
        }
        res["checkpoints"] = {k: str(v) for k, v in runs.items()}
        return res

    def reconstruction(self, task: str) -> dict[str, Any]:
        from gafmodel.evaluation import evaluate_checkpoint, save_prediction_renders

        wm = self.out / "train" / f"{task}_world_model" / "checkpoints" / "last" / "pretrained_model"
        if not wm.is_dir():
            data = self.dataset(task, [self.demos(task, "train")])
            wm = self.train(
                f"{task}_world_model", data, self.gaf_policy_args("world_model"), self.b.world_model_steps
            )
        test = self.dataset(f"{task}_test", [self.demos(task, "test")])
        metrics = evaluate_checkpoint(wm, test, max_pairs=64 if self.budget_name != "gpu" else None)
        save_prediction_renders(wm, test, self.figdir / f"renders_{task}")
        return metrics

    def multitask(self) -> dict[str, Any]:
        b = self.b
        dirs = [self.demos(t, "train") for t in b.multi_tasks]
        data = self.dataset("multitask", dirs)
        wm = self.train(
            "multitask_world_model", data, self.gaf_policy_args("world_model"), b.world_model_steps
        )
        steps = b.policy_steps * max(1, len(b.multi_tasks) // 2)
        full = self.train(
            "multitask_gaf", data,
            self.gaf_policy_args("refiner", [f"--policy.world_model_path={wm}"], steps=steps), steps,
        )  # fmt: skip
        seeds = eval_seed_range(b, b.multi_eval_seeds)
        return {
            t: self.cached(
                f"multitask/{t}", lambda t=t: self.evaluate(f"multitask_{t}", full, t, seeds, [])
            )
            for t in b.multi_tasks
        }

    def spatial(self) -> dict[str, Any]:
        import numpy as np

        from converters.pybullet.tasks import make_task

        b = self.b
        task = b.grid_task
        ckpts = {
            "gaf": self.out / "train" / f"{task}_gaf" / "checkpoints" / "last" / "pretrained_model",
            "diffusion": self.out
            / "train"
            / f"{task}_diffusion"
            / "checkpoints"
            / "last"
            / "pretrained_model",
        }
        t = make_task(task)
        r_lo, r_hi = t.DIST
        cells = []
        for i, r in enumerate(np.linspace(r_lo, r_hi, b.grid)):
            for j, a in enumerate(np.linspace(-t.BEARING, t.BEARING, b.grid)):
                cells.append((i, j, float(r * np.cos(a)), float(r * np.sin(a))))
        out: dict[str, Any] = {"task": task, "cells": [], "train_xy": self._train_positions(task)}
        for method, ckpt in ckpts.items():
            if not ckpt.is_dir():
                continue
            extra = ["--env.cameras=inputs"] if method == "diffusion" else []
            for i, j, x, y in cells:
                key = f"spatial/{task}/{method}/{i}_{j}"
                res = self.cached(
                    key,
                    lambda m=method, c=ckpt, x=x, y=y, i=i, j=j, e=extra: self.evaluate(
                        f"spatial_{task}_{m}_{i}_{j}", c, task, range(EVAL_SEED0 + 7, EVAL_SEED0 + 8),
                        [*e, f"--env.placement={x:.4f},{y:.4f},nan"],
                    ),
                )  # fmt: skip
                out["cells"].append({"method": method, "x": x, "y": y, "success": res["pc_success"] > 0})
        return out

    def _train_positions(self, task: str) -> list[list[float]]:
        pos = []
        for scene in sorted((self.out / "demos" / "train" / task).glob("*/scene.json")):
            m = json.loads(scene.read_text())
            params = m.get("params") or m.get("task_params") or {}
            if "x" in params and "y" in params:
                pos.append([float(params["x"]), float(params["y"])])
        return pos

    # ── driver ───────────────────────────────────────────────────────────
    def run(self, sections: list[str]) -> dict[str, Any]:
        started = time.perf_counter()
        report: dict[str, Any] = {"errors": {}}
        if "success" in sections:
            report["success"] = {}
            for task in self.b.tasks:
                print(f"[success] {task}", flush=True)
                try:
                    report["success"][task] = self.per_task(task)
                except StepFailed as e:
                    report["errors"][f"success/{task}"] = str(e)
        if "recon" in sections:
            report["recon"] = {}
            for task in self.b.recon_tasks:
                print(f"[reconstruction] {task}", flush=True)
                try:
                    report["recon"][task] = self.cached(
                        f"recon/{task}", lambda t=task: self.reconstruction(t)
                    )
                except StepFailed as e:
                    report["errors"][f"recon/{task}"] = str(e)
        if "multitask" in sections:
            print(f"[multi-task] {', '.join(self.b.multi_tasks)}", flush=True)
            try:
                report["multitask"] = self.multitask()
            except StepFailed as e:
                report["errors"]["multitask"] = str(e)
        if "spatial" in sections:
            print(f"[spatial] {self.b.grid_task} on a {self.b.grid}x{self.b.grid} grid", flush=True)
            try:
                report["spatial"] = self.spatial()
            except StepFailed as e:
                report["errors"]["spatial"] = str(e)
        report["seconds"] = time.perf_counter() - started
        return report


# ── the report ──────────────────────────────────────────────────────────


def _fmt(v: Any, nd: int = 1) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def plot_spatial(spatial: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = sorted({c["method"] for c in spatial["cells"]})
    fig, axes = plt.subplots(1, max(1, len(methods)), figsize=(4.2 * max(1, len(methods)), 4), squeeze=False)
    for ax, method in zip(axes[0], methods, strict=False):
        cells = [c for c in spatial["cells"] if c["method"] == method]
        ok = [c for c in cells if c["success"]]
        bad = [c for c in cells if not c["success"]]
        ax.scatter([c["x"] for c in ok], [c["y"] for c in ok], c="tab:red", s=90, label="success")
        ax.scatter([c["x"] for c in bad], [c["y"] for c in bad], c="tab:blue", s=90, label="failure")
        tr = spatial.get("train_xy") or []
        if tr:
            ax.scatter(
                [p[0] for p in tr], [p[1] for p in tr], marker="*", c="purple", s=140, label="training demo"
            )
        ax.set_title(f"{method}: {len(ok)}/{len(cells)}")
        ax.set_xlabel("x (m, world)")
        ax.set_ylabel("y (m, world)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(f"Spatial generalisation, {spatial['task']}")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_success(success: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tasks = list(success)
    rows = [*METHODS, *REFERENCES]
    fig, ax = plt.subplots(figsize=(max(5, 1.4 * len(tasks) + 2), 3.4))
    w = 0.8 / len(rows)
    for k, (m, label) in enumerate(rows):
        cells = [success[t].get(m) or {} for t in tasks]
        vals = np.array([c.get("pc_success", np.nan) for c in cells], dtype=float)
        ci = np.array([wilson_interval(sum(c["successes"]), len(c["successes"])) if c.get("successes")
                       else (np.nan, np.nan) for c in cells]).reshape(-1, 2) * 100  # fmt: skip
        x = np.arange(len(tasks)) + (k - (len(rows) - 1) / 2) * w
        ax.bar(x, vals, w, label=label)
        ax.vlines(x, ci[:, 0], ci[:, 1], colors="black", linewidth=1)  # Wilson 95 % interval
    ax.set_xticks(np.arange(len(tasks)), tasks, rotation=20, fontsize=8)
    ax.set_ylabel("success (%, bars: Wilson 95 % CI)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(report: dict[str, Any], runner: Runner, path: Path, cmdline: str) -> None:
    b = runner.b
    machine = f"{platform.node() or 'unknown'}, {platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    try:
        import torch

        if torch.cuda.is_available():
            machine += f", {torch.cuda.get_device_name(0)}"
    except ImportError:
        pass
    date = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    figdir = path.parent / "results"
    lines = [
        "# Reproduction report",
        "",
        f"Written by `{cmdline}` on {date}. Budget **{runner.budget_name}**; machine: {machine};",
        f"wall time of this invocation {report['seconds'] / 60:.1f} min. Every number below comes from this run.",
        "",
    ]
    if runner.budget_name == "smoke":
        lines += [
            "> **Smoke budget**: a few training steps and one episode per cell. It checks that the whole",
            "> protocol runs; its numbers are **not** results. Run `--budget cpu` or `--budget gpu`.",
            "",
        ]
    lines += [
        "Budget: " + ", ".join(f"{k}={v}" for k, v in asdict(b).items() if not k.endswith(("_train", "_extra"))) + ".",
        "",
        "Our suite is PyBullet (Franka Panda, procedural fixtures), **not RLBench**: the paper's figures are",
        "shown beside ours for orientation only; they are a different benchmark.",
        "",
    ]
    rec = report.get("recon") or {}
    if rec:
        lines += ["## Reconstruction (Table II layout): held-out episodes, novel views", ""]
        lines += [
            "| task | view | PSNR ↑ | SSIM ↑ | LPIPS ↓ | paper PSNR | paper SSIM | paper LPIPS |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for task, m in rec.items():
            for when, paper_key in (("current", "now"), ("future", "future")):
                p = PAPER_RECON.get(task, {}).get(paper_key, (None, None, None))
                lines.append(
                    f"| {task} | {when} | {_fmt(m.get(f'{when}_psnr'), 2)} | {_fmt(m.get(f'{when}_ssim'), 3)} | "
                    f"{_fmt(m.get(f'{when}_lpips'), 3)} | {_fmt(p[0], 2)} | {_fmt(p[1], 3)} | {_fmt(p[2], 3)} |"
                )
        n = next(iter(rec.values())).get("pairs")
        lines += [
            "",
            f"Pairs evaluated per task: {n}. LPIPS is – when the VGG weights are not in the local torch cache.",
            "",
        ]
        shown = [t for t in rec if (figdir / f"renders_{t}").is_dir()]
        for t in shown:
            pngs = sorted((figdir / f"renders_{t}").glob("*.png"))[:1]
            for png in pngs:
                lines.append(f"![{t} current and future renders]({png.relative_to(path.parent)})")
        lines.append("")
    suc = report.get("success") or {}
    if suc:
        lines += ["## Success rates (Table I layout) over unseen seeds", ""]
        lines += [
            "Each cell is `k/n (rate %, 95 % CI lo–hi)`: k successes in n episodes, Wilson score interval.",
            "Every arm ran the same n seeds of each task, none of them a training demo's seed.",
            "",
        ]
        head = "| method | " + " | ".join(suc) + " | all tasks |"
        lines += [head, "|" + "---|" * (len(suc) + 2)]
        for m, label in [*METHODS, *REFERENCES]:
            cells = [suc[t].get(m) for t in suc]
            pooled = [x for c in cells if c for x in c.get("successes") or []]
            row = [format_rate(c) for c in cells] + [format_rate({"successes": pooled})]
            lines.append(f"| {label} | " + " | ".join(row) + " |")
        lines += [
            "",
            "GAF (full) against each arm on the paired seeds: `a/b` = seeds only GAF / only the other arm",
            "solved; McNemar's exact test (two-sided binomial on those discordant pairs) and, unpaired,",
            "Fisher's exact test on the two totals.",
            "",
            "| task | GAF (full) vs | paired n | GAF only / other only | McNemar p | Fisher p |",
            "|---|---|---|---|---|---|",
        ]
        labels = dict([*METHODS, *REFERENCES])
        for t, cell in suc.items():
            for m, tst in (cell.get("tests") or {}).items():
                lines.append(
                    f"| {t} | {labels.get(m, m)} | {tst['n_paired']} | {tst['a_only']}/{tst['b_only']} | "
                    f"{format_p(tst['p_mcnemar'])} | {format_p(tst['p_fisher'])} |"
                )
        clip_rows = []
        for m, label in [*METHODS, *REFERENCES]:
            per = [c for t in suc for c in (suc[t].get(m) or {}).get("clipped_steps") or [] if c is not None]
            if per:
                clip_rows.append(f"| {label} | {sum(per)} | {sum(c > 0 for c in per)}/{len(per)} |")
        if clip_rows:
            lines += [
                "",
                "Actions clipped to the env's workspace box (`info['clipped_steps']`, all tasks):",
                "",
                "| method | clipped steps | episodes with a clipped step |",
                "|---|---|---|",
                *clip_rows,
            ]
        lines += ["", "Paper (RLBench, 20 demos, 100 test poses per task):", ""]
        lines += [head, "|" + "---|" * (len(suc) + 2)]
        for m, label in METHODS:
            if m in PAPER_SUCCESS:
                vals = [PAPER_SUCCESS[m].get(t) for t in suc]
                lines.append(f"| {label} | " + " | ".join(_fmt(v) for v in vals) + " | |")
        n_ep = next(iter(suc.values())).get("gaf", {}).get("n_episodes")
        lines += ["", f"Episodes per cell: n = {n_ep}; demos per task for training: {b.demos}.", ""]
        plot_success(suc, figdir / "success.png")
        lines += ["![success rates](results/success.png)", ""]
    mt = report.get("multitask") or {}
    if mt:
        lines += ["## Multi-task: one GAF policy trained on " + ", ".join(mt), ""]
        lines += ["| | " + " | ".join(mt) + " | all tasks |", "|" + "---|" * (len(mt) + 2)]
        pooled = [x for t in mt for x in mt[t].get("successes") or []]
        lines.append(
            "| GAF (ours, this run) | "
            + " | ".join(format_rate(mt[t]) for t in mt)
            + f" | {format_rate({'successes': pooled})} |"
        )
        if list(mt) == MULTI_TASKS:
            for m in ("diffusion", "gaf"):
                lines.append(
                    f"| paper {m} (RLBench) | " + " | ".join(str(v) for v in PAPER_MULTI[m]) + " | |"
                )
        lines.append("")
    sp = report.get("spatial")
    if sp and sp.get("cells"):
        plot_spatial(sp, figdir / "spatial.png")
        lines += [f"## Spatial generalisation: {sp['task']}", ""]
        for m in sorted({c["method"] for c in sp["cells"]}):
            cells = [c for c in sp["cells"] if c["method"] == m]
            lines.append(f"- {m}: {sum(c['success'] for c in cells)}/{len(cells)} grid positions succeeded")
        lines += ["", "![spatial generalisation](results/spatial.png)", ""]
    if report["errors"]:
        lines += ["## Steps that failed", ""]
        lines += [f"- `{k}`: {v}" for k, v in report["errors"].items()]
        lines.append("")
    lines += [
        "## Commands this run executed",
        "",
        "Including those of earlier invocations with the same budget and `--out`, whose finished steps were reused.",
        "",
        "```",
    ]
    lines += runner.commands or ["(all steps were cached from an earlier run of the same budget)"]
    lines += ["```", ""]
    path.write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--budget", choices=list(BUDGETS), required=True)
    ap.add_argument("--out", type=Path, default=None, help="working folder (default runs/reproduce-<budget>)")
    ap.add_argument("--results", type=Path, default=REPO / "docs" / "results.md", help="report to write")
    ap.add_argument("--sections", default="success,recon,multitask,spatial", help="comma-separated subset")
    ap.add_argument("--fresh", action="store_true", help="ignore results cached by an earlier run")
    args = ap.parse_args(argv)
    out = args.out or REPO / "runs" / f"reproduce-{args.budget}"
    runner = Runner(args.budget, out, args.fresh, figdir=args.results.parent / "results")
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    report = runner.run(sections)
    cmdline = "python scripts/reproduce.py " + " ".join(argv if argv is not None else sys.argv[1:])
    args.results.parent.mkdir(parents=True, exist_ok=True)
    write_report(report, runner, args.results, cmdline)
    (out / "report.json").write_text(json.dumps(report, indent=1, default=str) + "\n")
    print(
        f"wrote {args.results}" + (f" ({len(report['errors'])} step(s) failed)" if report["errors"] else "")
    )
    return 1 if report["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
