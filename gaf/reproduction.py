"""The reproduction protocol of ``scripts/reproduce.py``: every arm trained and rolled out on one budget.

:class:`Reproduction` is a :class:`gaf.pipeline.PipelineRunner` that runs the report's sections: success
rates per task (every arm of :data:`METHODS` and the :data:`REFERENCES` on the same unseen seeds, with
paired tests), reconstruction on held-out demos, one multi-task policy, and spatial generalisation over a
grid of placements. Results are cached in ``<out>/results.json`` so that a rerun skips finished steps.
The budgets themselves (sizes of a run) are ``scripts/reproduce.py``'s ``BUDGETS``.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from gaf.pipeline import PipelineRunner, StepFailed
from gaf.rollouts import EVAL_SEED0, TEST_SEED0, TRAIN_SEED0, read_eval_successes, reference_rollouts
from gaf.stats import paired_comparison
from gafdata.errors import GafDataError

__all__ = ["METHODS", "REFERENCES", "Budget", "Reproduction", "StepFailed", "eval_seed_range"]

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
    #: Steps of the gripper-token fit after the world-model stage (``gaf.token_fit``: an images-only token
    #: reading ``token_cameras`` on the frozen network, as ``gafdata demo`` fits it); 0: no token, the
    #: world model as trained (the paper's dense motion head alone).
    token_steps: int = 0
    token_cameras: str = "wrist"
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


def eval_seed_range(b: Budget, n: int | None = None) -> range:
    """The ``n`` (default ``b.eval_seeds``) rollout seeds; raises if they meet a demo's seed."""
    seeds = range(EVAL_SEED0, EVAL_SEED0 + (b.eval_seeds if n is None else n))
    demo_seeds = set(range(TRAIN_SEED0, TRAIN_SEED0 + b.demos)) | set(range(TEST_SEED0, TEST_SEED0 + b.test_demos))
    if demo_seeds & set(seeds) or not seeds:
        raise ValueError(f"evaluation seeds {seeds} meet the demos' seeds or are empty")
    return seeds


class Reproduction(PipelineRunner):
    """The sections of a reproduction run at budget ``b`` (named ``budget_name``) under ``out``.

    ``fresh`` removes ``out`` first (else finished steps and cached results are reused, and ``out`` must
    have been made with the same budget: :class:`GafDataError` otherwise); ``figdir``: where the pictures
    the report shows go (renders of the reconstruction section).
    """

    def __init__(self, budget_name: str, b: Budget, out: Path, fresh: bool, figdir: Path) -> None:
        if fresh and out.exists():
            shutil.rmtree(out)
        super().__init__(out, env={"OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "2")})
        self.budget_name = budget_name
        self.figdir = figdir  # pictures referenced by the report
        self.b = b
        self.logs.mkdir(parents=True, exist_ok=True)
        self.results_path = out / "results.json"
        self.results: dict[str, Any] = json.loads(self.results_path.read_text()) if self.results_path.is_file() else {}
        # Finished steps are reused by path, so a folder made with other sizes would mix two budgets.
        budget = json.loads(json.dumps(asdict(b)))
        made = self.results.get("_budget")
        if self.results and made != budget:
            differs = sorted(k for k in budget if made is None or made.get(k) != budget[k])
            raise GafDataError(
                f"{out}: made with another budget (it differs in {', '.join(differs) or 'its fields'}); "
                "pass --fresh to redo it or another --out"
            )
        self.results["_budget"] = budget
        # Every command of this budget's runs, kept across reruns so the report lists them all.
        self.commands = list(self.results.get("_commands", []))

    # ── plumbing ─────────────────────────────────────────────────────────
    def save(self) -> None:
        """Write the cached results to ``results.json``."""
        self.results_path.write_text(json.dumps(self.results, indent=1, default=str) + "\n")

    def record(self, shown: str) -> None:
        """Keep ``shown`` in the command list of ``results.json`` before it runs."""
        super().record(shown)
        self.results["_commands"] = self.commands
        self.save()

    def cached(self, key: str, fn: Callable[[], Any]) -> Any:
        """``results[key]``, computed by ``fn`` and saved the first time."""
        if key in self.results:
            return self.results[key]
        value = fn()
        self.results[key] = value
        self.save()
        return value

    # ── data ─────────────────────────────────────────────────────────────
    def demos(self, task: str, split: str) -> Path:
        """The ``train`` or ``test`` demos of ``task`` (their own seeds, see :mod:`gaf.rollouts`)."""
        n, seed = (self.b.demos, TRAIN_SEED0) if split == "train" else (self.b.test_demos, TEST_SEED0)
        out = self.out / "demos" / split / task
        b = self.b
        return self.simulate(f"sim_{split}_{task}", task, n, seed, out, b.image_size, b.n_novel, overwrite=True)

    def dataset(self, name: str, demo_dirs: list[Path], extra: list[str] | None = None) -> Path:
        """The gaf dataset ``name`` of ``demo_dirs`` (lossless images; see :func:`gaf.pipeline.convert_command`)."""
        return self.convert(f"convert_{name}", demo_dirs, self.out / "data" / name, extra or [], overwrite=True)

    # ── training and evaluation ──────────────────────────────────────────
    def train_run(self, name: str, dataset: Path, policy: list[str], steps: int) -> Path:
        """The checkpoint of ``lerobot-train`` ``name`` of ``policy`` on ``dataset`` for ``steps`` steps."""
        b = self.b
        return self.train(
            f"train_{name}", self.out / "train" / name, dataset, f"gaf/{dataset.name}", policy, steps,
            b.batch_size, b.device, max(1, steps // 20), seed=0,
        )  # fmt: skip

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
        # A gripper token to fit next (gaf.token_fit): its motion head then has the gripper-weight channel.
        token = ["--policy.gripper_token=images+state"] if stage == "world_model" and b.token_steps else []
        return [
            "--policy.type=gaf", f"--policy.stage={stage}", f"--policy.model_size={b.model_size}",
            *b.schedule_args(steps, lr), *scratch, *token, *b.extra_train, *(extra or []),
        ]  # fmt: skip

    def world_model(self, task: str, data: Path) -> Path:
        """The world model of ``task`` trained on ``data``: with its gripper token fitted when the budget
        fits one (held out on the task's test demos), else as ``lerobot-train`` left it."""
        b = self.b
        wm = self.train_run(f"{task}_world_model", data, self.gaf_policy_args("world_model"), b.world_model_steps)
        if not b.token_steps:
            return wm
        test = self.dataset(f"{task}_test", [self.demos(task, "test")])
        return self.fitted(task, wm, data, test, b.test_demos)

    def fitted(self, name: str, wm: Path, data: Path, val: Path | None, val_episodes: int) -> Path:
        """``wm`` with its gripper token fitted on ``data`` (held out: the last ``val_episodes`` episodes of
        ``val``, or of ``data`` when ``val`` is None); the fit's figures go into ``results['token/<name>']``."""
        b = self.b
        fitted, result = self.fit_token(
            f"fit_token_{name}", wm, data, self.out / "token" / name, b.token_steps, 0, val_episodes, val,
            b.token_cameras,
        )  # fmt: skip
        self.results[f"token/{name}"] = result
        self.save()
        return fitted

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

    def evaluate(self, name: str, ckpt: Path, task: str, seeds: range, env_extra: list[str]) -> dict[str, Any]:
        """Roll ``ckpt`` out on ``seeds`` (consecutive: episode i gets seed start + i): a rollout result
        (:func:`gaf.rollouts.read_eval_successes`)."""
        b = self.b
        out = self.out / "eval" / name
        self.roll_out(
            f"eval_{name}", ckpt, task, seeds, out, b.image_size, b.n_novel, b.device, env_extra,
            b.eval_episode_length,
        )  # fmt: skip
        try:
            return read_eval_successes(out, seeds)
        except ValueError as e:
            raise StepFailed(f"eval_{name}: {e}") from None

    # ── sections ─────────────────────────────────────────────────────────
    def per_task(self, task: str) -> dict[str, Any]:
        """Success section of ``task``: every arm trained, all rolled out on the same seeds, paired tests."""
        b = self.b
        data = self.dataset(task, [self.demos(task, "train")])
        data_dp = self.dataset(
            f"{task}_inputs", [self.demos(task, "train")],
            ["--pybullet-cameras", "front_left,front_right,wrist", "--pybullet-no-masks"],
        )  # fmt: skip
        wm = self.world_model(task, data)
        full = self.train_run(
            f"{task}_gaf", data, self.gaf_policy_args("refiner", [f"--policy.world_model_path={wm}"]),
            b.policy_steps,
        )  # fmt: skip
        no_wm = self.train_run(
            f"{task}_no_world_model", data,
            self.gaf_policy_args("refiner", ["--policy.use_world_model=false"]), b.policy_steps,
        )  # fmt: skip
        dp = self.train_run(f"{task}_diffusion", data_dp, self.diffusion_policy_args(), b.policy_steps)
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
        res["tests"] = {m: paired_comparison(res["gaf"], res[m]) for m, _ in [*METHODS, *REFERENCES] if m != "gaf"}
        res["checkpoints"] = {k: str(v) for k, v in runs.items()}
        return res

    def reconstruction(self, task: str) -> dict[str, Any]:
        """Reconstruction section of ``task``: the world model's metrics on held-out demos, and renders."""
        from gaf.evaluation import evaluate_checkpoint, save_prediction_renders

        wm = self.world_model(task, self.dataset(task, [self.demos(task, "train")]))
        test = self.dataset(f"{task}_test", [self.demos(task, "test")])
        metrics = evaluate_checkpoint(wm, test, max_pairs=64 if self.budget_name != "gpu" else None)
        save_prediction_renders(wm, test, self.figdir / f"renders_{task}")
        return metrics

    def cached_reconstruction(self, task: str) -> dict[str, Any]:
        """:meth:`reconstruction` of ``task``, from ``results.json`` when an earlier run finished it."""
        return self.cached(f"recon/{task}", lambda: self.reconstruction(task))

    def multitask(self) -> dict[str, Any]:
        """Multi-task section: one GAF policy trained on every multi-task task, rolled out per task."""
        b = self.b
        dirs = [self.demos(t, "train") for t in b.multi_tasks]
        data = self.dataset("multitask", dirs)
        wm = self.train_run("multitask_world_model", data, self.gaf_policy_args("world_model"), b.world_model_steps)
        if b.token_steps:  # held out: the last task's last demo
            wm = self.fitted("multitask", wm, data, None, 1)
        steps = b.policy_steps * max(1, len(b.multi_tasks) // 2)
        full = self.train_run(
            "multitask_gaf", data,
            self.gaf_policy_args("refiner", [f"--policy.world_model_path={wm}"], steps=steps), steps,
        )  # fmt: skip
        seeds = eval_seed_range(b, b.multi_eval_seeds)
        return {
            t: self.cached(f"multitask/{t}", lambda t=t: self.evaluate(f"multitask_{t}", full, t, seeds, []))
            for t in b.multi_tasks
        }

    def spatial(self) -> dict[str, Any]:
        """Spatial section: the grid task's arms rolled out once at each placement of a ``grid`` x ``grid``
        grid over the task's placement range."""
        import numpy as np

        from gafsim.tasks import make_task

        b = self.b
        task = b.grid_task
        ckpts = {
            "gaf": self.out / "train" / f"{task}_gaf" / "checkpoints" / "last" / "pretrained_model",
            "diffusion": self.out / "train" / f"{task}_diffusion" / "checkpoints" / "last" / "pretrained_model",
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
        """Object positions ``[x, y]`` (m, world) of the training demos of ``task``."""
        pos = []
        for scene in sorted((self.out / "demos" / "train" / task).glob("*/scene.json")):
            m = json.loads(scene.read_text())
            params = m.get("params") or m.get("task_params") or {}
            if "x" in params and "y" in params:
                pos.append([float(params["x"]), float(params["y"])])
        return pos

    # ── driver ───────────────────────────────────────────────────────────
    def run(self, sections: list[str]) -> dict[str, Any]:
        """Run ``sections`` (success, recon, multitask, spatial); a failed step lands in ``errors``."""
        started = time.perf_counter()
        report: dict[str, Any] = {"errors": {}}

        def attempt(key: str, banner: str, fn: Callable[[], Any]) -> Any:
            print(banner, flush=True)
            try:
                return fn()
            except StepFailed as e:
                report["errors"][key] = str(e)
                return None

        b = self.b
        if "success" in sections:
            report["success"] = {}
            for task in b.tasks:
                cell = attempt(f"success/{task}", f"[success] {task}", lambda t=task: self.per_task(t))
                if cell is not None:
                    report["success"][task] = cell
        if "recon" in sections:
            report["recon"] = {}
            for task in b.recon_tasks:
                banner = f"[reconstruction] {task}"
                cell = attempt(f"recon/{task}", banner, lambda t=task: self.cached_reconstruction(t))
                if cell is not None:
                    report["recon"][task] = cell
        if "multitask" in sections:
            mt = attempt("multitask", f"[multi-task] {', '.join(b.multi_tasks)}", self.multitask)
            if mt is not None:
                report["multitask"] = mt
        if "spatial" in sections:
            sp = attempt("spatial", f"[spatial] {b.grid_task} on a {b.grid}x{b.grid} grid", self.spatial)
            if sp is not None:
                report["spatial"] = sp
        report["seconds"] = time.perf_counter() - started
        return report
