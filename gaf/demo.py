"""The main job, ``gafdata demo``: the whole GAF pipeline on the embedded PyBullet default.

simulate push_button demos -> convert -> validate -> contact sheet -> train the world model
(``lerobot-train --policy.stage=world_model``) -> render current and future views -> fit its gripper
token on the frozen network, reading the wrist camera too (:mod:`gaf.token_fit`) -> train the refiner
(``--policy.stage=refiner``) on that world model -> roll out with ``lerobot-eval`` -> summary.

Every step runs the same command a user would type through the pipeline runner that
``scripts/reproduce.py`` uses too (:mod:`gaf.pipeline`; its log goes to ``<out>/logs/<step>.log``), so a
failing step names itself, shows the end of its log and says what to try. No downloads, no GPU.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from gaf.pipeline import PipelineRunner
from gaf.rollouts import read_eval_successes
from gaf.stats import format_rate
from gafdata.errors import GafDataError

#: What to try when a step fails (added to its error; the log's path is always named).
HINTS = {
    "simulate": "check that pybullet imports: .venv/bin/python -c 'import pybullet'",
    "convert": "rerun it by hand with GAF_DEBUG=1 to see the cause",
}


@dataclass
class DemoConfig:
    """Sizes of the demo run (defaults fit about 15 minutes on 2 idle CPU cores)."""

    # A dataclass field list: the same shape as gafmodel.config's on purpose.
    out: Path = Path("runs/demo")
    task: str = "push_button"
    episodes: int = 20
    seed: int = 0
    world_model_steps: int = 150
    token_steps: int = 1500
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


def _have(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


class Demo:
    def __init__(self, cfg: DemoConfig):
        self.cfg = cfg
        self.out = Path(cfg.out)
        self.state = DemoState()
        self.runner = PipelineRunner(self.out, echo=False, hints=HINTS)

    # ── steps ───────────────────────────────────────────────────────────
    def simulate(self) -> str:
        c = self.cfg
        demos = self.runner.simulate(
            "simulate", c.task, c.episodes, c.seed, self.out / "demos", c.image_size, c.n_novel
        )
        self.state.made["demos"] = demos
        return f"{self.cfg.episodes} episodes of {self.cfg.task}"

    def convert(self) -> str:
        # Lossless images: the policy is trained on what a rollout sees (see gaf.pipeline.convert_command).
        dataset = self.runner.convert("convert", [self.state.made["demos"]], self.out / "dataset")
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
        policy = ["--policy.type=gaf", f"--policy.stage={stage}", "--policy.model_size=tiny"]
        return self.runner.train(
            f"train_{stage}", self.out / f"train_{stage}", self.state.made["dataset"], "gaf/demo", policy, steps,
            self.cfg.batch_size, "cpu", max(1, steps // 10), self.cfg.seed, tail=extra,
        )  # fmt: skip

    @staticmethod
    def _schedule(steps: int, lr: float) -> list[str]:
        """A short run needs a short warm-up (the policy's default is 500 steps) and a larger lr."""
        return [f"--policy.optimizer_lr={lr}", f"--policy.scheduler_warmup_steps={max(1, steps // 10)}"]

    def train_world_model(self) -> str:
        steps = self.cfg.world_model_steps
        # From scratch (no MASt3R here): start at the rig's geometry with the table top (world z = 0 in our
        # PyBullet scenes) as the first surface, and train the backbone at the heads' rate.
        priors = ["--policy.prior_plane_height=0.0", "--policy.backbone_lr_scale=1.0"]
        # A gripper token (fitted on its own next): its motion head then has the gripper-weight channel.
        token = ["--policy.gripper_token=images+state"]
        ckpt = self._train("world_model", steps, [*self._schedule(steps, 1e-3), *priors, *token])
        self.state.made["world_model"] = ckpt
        return str(ckpt)

    def render_predictions(self) -> str:
        from gaf.evaluation import save_prediction_renders

        paths, metrics = save_prediction_renders(
            self.state.made["world_model"], self.state.made["dataset"], self.out / "renders"
        )
        self.state.made["renders"] = self.out / "renders"
        self.state.figures["world_model"] = metrics
        return ", ".join(f"{k} {v:.2f}" for k, v in metrics.items() if isinstance(v, float)) + f" ({paths[0]})"

    def fit_token(self) -> str:
        """The gripper token fitted on the world model's frozen decoder tokens and the wrist camera (an
        images-only token: with the end-effector state it learns the state's shortcut and never reads
        where the button is; ``docs/benchmarks.md``); the world model with it replaces the trained one."""
        c = self.cfg
        held_out = 2 if c.episodes >= 8 else 1
        wm, result = self.runner.fit_token(
            "fit_token", self.state.made["world_model"], self.state.made["dataset"], self.out / "token",
            c.token_steps, c.seed, held_out,
        )  # fmt: skip
        self.state.made["world_model"] = wm
        after = result["after"]
        self.state.figures["token"] = after
        ratio = after["held_out_mm"] / after["held_out_hold_mm"]
        return (f"held-out end-effector error at t+dt {after['held_out_mm']:.1f} mm against "
                f"{after['held_out_hold_mm']:.1f} mm holding still ({ratio:.2f}x; {result['n_held_out']} pairs of "
                f"{held_out} episode(s) the token was not fitted on)")  # fmt: skip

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
        c = self.cfg
        seeds = range(c.seed + 10_000, c.seed + 10_000 + c.eval_episodes)
        info = self.runner.roll_out(
            "evaluate", self.state.made["refiner"], c.task, seeds, self.out / "eval", c.image_size, c.n_novel,
            clip_log=False,
        )  # fmt: skip
        self.state.made["eval"] = info
        result = read_eval_successes(info.parent, seeds)
        self.state.figures["pc_success"] = result["pc_success"]
        self.state.figures["successes"] = result["successes"]
        return f"success {format_rate(result)} on unseen seeds {seeds.start}-{seeds.stop - 1}"

    # ── driver ──────────────────────────────────────────────────────────
    def steps(self) -> list[tuple[str, Callable[[], str], str | None]]:
        """(name, function, module it needs) in order."""
        return [
            ("simulate", self.simulate, "gafsim"),
            ("convert", self.convert, "converters.pybullet"),
            ("validate", self.validate, None),
            ("contact sheet", self.contact_sheet, None),
            ("train world model", self.train_world_model, "lerobot_policy_gaf"),
            ("render current and future", self.render_predictions, "gafmodel.evaluation"),
            ("fit gripper token", self.fit_token, "lerobot_policy_gaf"),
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
