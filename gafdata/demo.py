"""The main job, ``gafdata demo``: the whole GAF pipeline on the embedded PyBullet default.

simulate push_button demos -> convert -> validate -> contact sheet -> train the world model
(``lerobot-train --policy.stage=world_model``) -> render current and future views -> train the refiner
(``--policy.stage=refiner``) -> roll out with ``lerobot-eval`` -> summary.

Every step runs the same command a user would type (its log goes to ``<out>/logs/<step>.log``), so a
failing step names itself, shows the end of its log and says what to try. No downloads, no GPU.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from gafdata.errors import GafDataError

BIN = Path(sys.executable).parent


@dataclass
class DemoConfig:
    """Sizes of the demo run (defaults fit about 10 minutes on 2 CPU cores)."""

    out: Path = Path("runs/demo")
    task: str = "push_button"
    episodes: int = 8
    seed: int = 0
    world_model_steps: int = 150
    refiner_steps: int = 300
    batch_size: int = 2
    eval_episodes: int = 8
    image_size: int = 128
    n_novel: int = 4
    overwrite: bool = False


@dataclass
class DemoState:
    """Paths of what the demo made, filled in as the steps run."""

    made: dict[str, Path] = field(default_factory=dict)
    figures: dict[str, object] = field(default_factory=dict)


def _cmd_name(cmd: list[str]) -> str:
    return " ".join(Path(c).name if i == 0 else c for i, c in enumerate(cmd))


def run_logged(cmd: list[str], log: Path, hint: str, env: dict[str, str] | None = None) -> None:
    """Run ``cmd`` with its output in ``log``; on failure raise one clear error with the log's tail."""
    log.parent.mkdir(parents=True, exist_ok=True)
    full_env = {**os.environ, "SVT_LOG": "1", "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", **(env or {})}
    with log.open("w") as f:
        f.write("$ " + " ".join(cmd) + "\n")
        f.flush()
        proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=full_env, check=False)
    if proc.returncode != 0:
        lines = [ln for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
        tail = " | ".join(lines[-3:])[-400:]
        raise GafDataError(
            f"`{_cmd_name(cmd)}` exited with {proc.returncode}: {tail} (full log: {log}; {hint})"
        )


def _gafdata(*args: str) -> list[str]:
    return [sys.executable, "-m", "gafdata.cli", *args]


def _have(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


class Demo:
    def __init__(self, cfg: DemoConfig):
        self.cfg = cfg
        self.out = Path(cfg.out)
        self.logs = self.out / "logs"
        self.state = DemoState()

    # ── steps ───────────────────────────────────────────────────────────
    def simulate(self) -> str:
        demos = self.out / "demos"
        run_logged(
            _gafdata(
                "sim", "--task", self.cfg.task, "--episodes", str(self.cfg.episodes),
                "--seed", str(self.cfg.seed), "--out", str(demos), "--workers", "2",
                "--size", f"{self.cfg.image_size}x{self.cfg.image_size}", "--novel", str(self.cfg.n_novel),
            ),
            self.logs / "simulate.log",
            "check that pybullet imports: .venv/bin/python -c 'import pybullet'",
        )  # fmt: skip
        self.state.made["demos"] = demos
        return f"{self.cfg.episodes} episodes of {self.cfg.task}"

    def convert(self) -> str:
        dataset = self.out / "dataset"
        # Lossless images: the policy is trained on what a rollout sees (AV1 at its default quality is
        # 34-38 dB from the raw renders, with pixels off by up to 130/255).
        run_logged(
            _gafdata("convert", str(self.state.made["demos"]), "--out", str(dataset), "--workers", "2", "--images"),
            self.logs / "convert.log",
            "rerun it by hand with GAF_DEBUG=1 to see the cause",
        )
        self.state.made["dataset"] = dataset
        from gafdata.summary import dataset_summary

        s = dataset_summary(dataset)
        self.state.figures["dataset"] = {k: s[k] for k in ("episodes", "frames", "pairs", "fps", "dt_frames")}
        return (
            f"{s['episodes']} episodes, {s['frames']} frames, {s['pairs']} pairs, {len(s['cameras'])} cameras"
        )

    def validate(self) -> str:
        from gafdata.validate import validate_dataset

        problems = validate_dataset(self.state.made["dataset"])
        if problems:
            raise GafDataError(
                f"the converted dataset breaks the profile: {problems[0]} (+{len(problems) - 1} more)"
            )
        return "follows the gaf profile"

    def contact_sheet(self) -> str:
        from gafdata.view import contact_sheet

        sheet = contact_sheet(self.state.made["dataset"], self.out / "sheet.png", episode=0, frame=0)
        self.state.made["sheet"] = sheet
        return str(sheet)

    def _train(self, stage: str, steps: int, extra: list[str]) -> Path:
        out_dir = self.out / f"train_{stage}"
        if out_dir.exists():
            shutil.rmtree(out_dir)
        cmd = [
            str(BIN / "lerobot-train"),
            "--dataset.repo_id=gaf/demo",
            f"--dataset.root={self.state.made['dataset']}",
            "--policy.type=gaf",
            f"--policy.stage={stage}",
            "--policy.model_size=tiny",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            f"--steps={steps}",
            f"--batch_size={self.cfg.batch_size}",
            "--num_workers=0",
            f"--log_freq={max(1, steps // 10)}",
            f"--save_freq={steps}",
            f"--output_dir={out_dir}",
            "--wandb.enable=false",
            f"--seed={self.cfg.seed}",
            *extra,
        ]
        run_logged(cmd, self.logs / f"train_{stage}.log", f"see {self.logs / f'train_{stage}.log'}")
        ckpt = out_dir / "checkpoints" / "last" / "pretrained_model"
        if not ckpt.is_dir():
            raise GafDataError(f"lerobot-train finished but wrote no checkpoint at {ckpt}")
        return ckpt

    @staticmethod
    def _schedule(steps: int, lr: float) -> list[str]:
        """A short run needs a short warm-up (the policy's default is 500 steps) and a larger lr."""
        return [f"--policy.optimizer_lr={lr}", f"--policy.scheduler_warmup_steps={max(1, steps // 10)}"]

    def train_world_model(self) -> str:
        steps = self.cfg.world_model_steps
        # From scratch (no MASt3R here): start at the rig's geometry with the table top (world z = 0 in our
        # PyBullet scenes) as the first surface, and train the backbone at the heads' rate.
        priors = ["--policy.prior_plane_height=0.0", "--policy.backbone_lr_scale=1.0"]
        ckpt = self._train("world_model", steps, [*self._schedule(steps, 1e-3), *priors])
        self.state.made["world_model"] = ckpt
        return str(ckpt)

    def render_predictions(self) -> str:
        from gafmodel.evaluation import save_prediction_renders

        paths, metrics = save_prediction_renders(
            self.state.made["world_model"], self.state.made["dataset"], self.out / "renders"
        )
        self.state.made["renders"] = self.out / "renders"
        self.state.figures["world_model"] = metrics
        return ", ".join(f"{k} {v:.2f}" for k, v in metrics.items() if isinstance(v, float)) + f" ({paths[0]})"

    def train_refiner(self) -> str:
        steps = self.cfg.refiner_steps
        ckpt = self._train(
            "refiner",
            steps,
            [f"--policy.world_model_path={self.state.made['world_model']}", *self._schedule(steps, 3e-4)],
        )
        self.state.made["refiner"] = ckpt
        return str(ckpt)

    def evaluate(self) -> str:
        out_dir = self.out / "eval"
        if out_dir.exists():
            shutil.rmtree(out_dir)
        cmd = [
            str(BIN / "lerobot-eval"),
            f"--policy.path={self.state.made['refiner']}",
            "--policy.device=cpu",
            "--env.type=gaf_pybullet",
            f"--env.task={self.cfg.task}",
            f"--env.observation_width={self.cfg.image_size}",
            f"--env.observation_height={self.cfg.image_size}",
            f"--env.n_novel={self.cfg.n_novel}",
            f"--eval.n_episodes={self.cfg.eval_episodes}",
            "--eval.batch_size=1",
            f"--output_dir={out_dir}",
            f"--seed={self.cfg.seed + 10_000}",
        ]
        run_logged(cmd, self.logs / "evaluate.log", f"see {self.logs / 'evaluate.log'}")
        info = out_dir / "eval_info.json"
        if not info.is_file():
            raise GafDataError(f"lerobot-eval finished but wrote no {info}")
        self.state.made["eval"] = info
        agg = json.loads(info.read_text()).get("overall", {})
        pc = agg.get("pc_success")
        self.state.figures["pc_success"] = pc
        return f"success {pc}% over {self.cfg.eval_episodes} unseen seeds"

    # ── driver ──────────────────────────────────────────────────────────
    def steps(self) -> list[tuple[str, Callable[[], str], str | None]]:
        """(name, function, module it needs) in order."""
        return [
            ("simulate", self.simulate, "converters.pybullet"),
            ("convert", self.convert, "converters.pybullet"),
            ("validate", self.validate, None),
            ("contact sheet", self.contact_sheet, None),
            ("train world model", self.train_world_model, "lerobot_policy_gaf"),
            ("render current and future", self.render_predictions, "gafmodel.evaluation"),
            ("train refiner", self.train_refiner, "lerobot_policy_gaf"),
            ("evaluate", self.evaluate, "lerobot_env_gaf"),
        ]

    def run(self) -> int:
        if self.out.exists() and any(self.out.iterdir()):
            if not self.cfg.overwrite:
                raise GafDataError(f"{self.out}: exists and is not empty; pass --overwrite or another --out")
            shutil.rmtree(self.out)
        self.out.mkdir(parents=True, exist_ok=True)
        steps = self.steps()
        t_start = time.perf_counter()
        for i, (name, fn, needs) in enumerate(steps, 1):
            prefix = f"[{i}/{len(steps)}] {name}"
            if needs and not _have(needs):
                print(f"{prefix}: not available yet ({needs} is not installed); stopping here", flush=True)
                break
            print(f"{prefix} ...", flush=True)
            t0 = time.perf_counter()
            try:
                result = fn()
            except GafDataError as e:
                raise GafDataError(f"step '{name}' failed: {e}") from e
            print(f"{prefix}: {result} ({time.perf_counter() - t0:.0f} s)", flush=True)
        total = time.perf_counter() - t_start
        summary = {"seconds": round(total, 1), "made": {k: str(v) for k, v in self.state.made.items()}}
        summary["figures"] = self.state.figures
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
        print(f"\ndemo finished in {total / 60:.1f} min; what it made:")
        for k, v in self.state.made.items():
            print(f"  {k:<12} {v}")
        print(f"  {'summary':<12} {self.out / 'summary.json'}")
        return 0
