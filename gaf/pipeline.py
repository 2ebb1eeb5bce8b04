"""The pipeline runner shared by ``gafdata demo`` and ``scripts/reproduce.py``: simulate, convert, train,
roll out, each step the command a user would type.

Every step runs ``gafdata sim`` / ``gafdata convert`` / ``lerobot-train`` / ``python -m gaf.token_fit`` /
``lerobot-eval`` in a child process with its output in ``<out>/logs/<name>.log``; a failing step raises
:class:`StepFailed` naming the step, its exit status, the end of its log and the log's path. A step whose
result is already on disk (the demos' ``scene.json``, the dataset's ``meta/gaf.json``, the checkpoint, the
token fit's ``fit.json``, ``eval_info.json``) is skipped, so an interrupted run continues where it stopped.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gaf.rollouts import BIN, lerobot_eval_command
from gafdata.errors import GafDataError


class StepFailed(GafDataError):
    """A pipeline step exited with an error or left no result; the message says which and where its log is."""


def gafdata_command(*args: str) -> list[str]:
    """``gafdata ARGS`` run by this environment's Python (``python -m gaf.cli``)."""
    return [sys.executable, "-m", "gaf.cli", *args]


def sim_command(
    task: str, episodes: int, seed: int, out: Path, image_size: int, n_novel: int, overwrite: bool = False
) -> list[str]:
    """``gafdata sim``: ``episodes`` scripted demos of ``task`` from seed ``seed`` at ``image_size`` px square,
    with ``n_novel`` novel cameras, on 2 workers."""
    return gafdata_command(
        "sim", "--task", task, "--episodes", str(episodes), "--seed", str(seed), "--out", str(out),
        "--size", f"{image_size}x{image_size}", "--novel", str(n_novel), "--workers", "2",
        *(["--overwrite"] if overwrite else []),
    )  # fmt: skip


def convert_command(
    demo_dirs: Sequence[Path], out: Path, overwrite: bool = False, extra: Sequence[str] = ()
) -> list[str]:
    """``gafdata convert`` of ``demo_dirs`` to ``out`` on 2 workers, as lossless images: the policy is
    trained on what a rollout sees (AV1 at its default quality is 34-38 dB from the raw renders)."""
    return gafdata_command(
        "convert", *map(str, demo_dirs), "--out", str(out), "--workers", "2",
        *(["--overwrite"] if overwrite else []), "--images", *extra,
    )  # fmt: skip


def train_command(
    dataset: Path, repo_id: str, policy: Sequence[str], device: str, steps: int, batch_size: int,
    log_freq: int, out: Path, seed: int, tail: Sequence[str] = (),
) -> list[str]:  # fmt: skip
    """``lerobot-train`` of the ``--policy.*`` options ``policy`` (then ``tail``) on the dataset at
    ``dataset``, saving one checkpoint at the end into ``out``; offline, no Hub push, no wandb."""
    return [
        str(BIN / "lerobot-train"), f"--dataset.repo_id={repo_id}", f"--dataset.root={dataset}", *policy,
        f"--policy.device={device}", "--policy.push_to_hub=false", f"--steps={steps}", f"--batch_size={batch_size}",
        "--num_workers=0", f"--log_freq={log_freq}", f"--save_freq={steps}", f"--output_dir={out}",
        "--wandb.enable=false", f"--seed={seed}", *tail,
    ]  # fmt: skip


def token_fit_command(
    checkpoint: Path, dataset: Path, out: Path, steps: int, seed: int, val_episodes: int,
    val_dataset: Path | None = None, token_cameras: str = "wrist", kind: str = "images",
) -> list[str]:  # fmt: skip
    """``python -m gaf.token_fit``: the gripper token of the world-model checkpoint folder ``checkpoint``
    fitted for ``steps`` steps on ``dataset`` (held out: the last ``val_episodes`` episodes of
    ``val_dataset``, default ``dataset``), reading ``token_cameras``; writes ``out/model.pt``, the policy
    ``out/world_model`` and, last, ``out/fit.json``."""
    val = ["--val-dataset", str(val_dataset)] if val_dataset is not None else []
    return [
        sys.executable, "-m", "gaf.token_fit", "--checkpoint", str(checkpoint), "--dataset", str(dataset),
        "--val-episodes", str(val_episodes), *val, "--steps", str(steps), "--token-cameras", token_cameras,
        "--gripper-token", kind, "--seed", str(seed), "--out", str(out / "model.pt"),
        "--into-policy", str(checkpoint), str(out / "world_model"), "--json", str(out / "fit.json"),
    ]  # fmt: skip


def shown_command(cmd: Sequence[str]) -> str:
    """``cmd`` as a user would type it: console scripts by name, this Python as ``python``."""
    shown = " ".join([Path(cmd[0]).name, *cmd[1:]]) if cmd[0].startswith(str(BIN)) else " ".join(cmd)
    return shown.replace(sys.executable, "python")


class PipelineRunner:
    """Runs the pipeline's steps under ``out`` (logs in ``out/logs``), skipping those already done.

    ``env``: variables added to this process's environment for every step (besides offline Hub, no wandb
    and SVT's log level); ``echo``: print each command and its time; ``hints``: what to try when the step
    of that name fails (added to its error).
    """

    def __init__(
        self, out: Path, env: dict[str, str] | None = None, echo: bool = True, hints: dict[str, str] | None = None
    ) -> None:
        self.out = Path(out)
        self.logs = self.out / "logs"
        self.echo = echo
        self.hints = dict(hints or {})
        self.commands: list[str] = []
        self.env = {**os.environ, "SVT_LOG": "1", "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", **(env or {})}

    def record(self, shown: str) -> None:
        """Called with each command before it runs (the reproduction keeps them for its report)."""
        self.commands.append(shown)

    def sh(self, name: str, cmd: list[str]) -> None:
        """Run ``cmd`` with its output in ``logs/<name>.log``; :class:`StepFailed` when it exits non-zero."""
        log = self.logs / f"{name}.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        shown = shown_command(cmd)
        self.record(shown)
        t0 = time.perf_counter()
        if self.echo:
            print(f"  $ {shown[:160]}{' ...' if len(shown) > 160 else ''}", flush=True)
        with log.open("w") as f:
            f.write("$ " + shown + "\n")
            f.flush()
            rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=self.env, check=False).returncode
        if rc != 0:
            tail = [ln for ln in log.read_text(errors="replace").splitlines() if ln.strip()][-3:]
            also = f"; {self.hints[name]}" if name in self.hints else ""
            raise StepFailed(f"{name}: `{Path(cmd[0]).name}` exited with {rc}: {' | '.join(tail)[-400:]} "
                             f"(full log: {log}{also})")  # fmt: skip
        if self.echo:
            print(f"    done in {time.perf_counter() - t0:.0f} s", flush=True)

    def simulate(
        self, name: str, task: str, episodes: int, seed: int, out: Path, image_size: int, n_novel: int,
        overwrite: bool = False,
    ) -> Path:  # fmt: skip
        """Scripted demos of ``task`` into ``out`` (:func:`sim_command`) unless ``out`` has them already."""
        if not (out / "index.json").exists() and not any(out.glob("*/scene.json")):
            self.sh(name, sim_command(task, episodes, seed, out, image_size, n_novel, overwrite))
        return out

    def convert(
        self, name: str, demo_dirs: Sequence[Path], out: Path, extra: Sequence[str] = (), overwrite: bool = False
    ) -> Path:  # fmt: skip
        """A gaf dataset of ``demo_dirs`` at ``out`` (:func:`convert_command`) unless it is there already."""
        if not (out / "meta" / "gaf.json").is_file():
            self.sh(name, convert_command(demo_dirs, out, overwrite, extra))
        return out

    def train(
        self, name: str, out: Path, dataset: Path, repo_id: str, policy: Sequence[str], steps: int,
        batch_size: int, device: str, log_freq: int, seed: int, tail: Sequence[str] = (),
    ) -> Path:  # fmt: skip
        """The last checkpoint (``pretrained_model`` folder) of a ``lerobot-train`` run into ``out``
        (:func:`train_command`); an unfinished run's folder is removed and trained again."""
        ckpt = out / "checkpoints" / "last" / "pretrained_model"
        if ckpt.is_dir():
            return ckpt
        if out.exists():
            shutil.rmtree(out)
        cmd = train_command(dataset, repo_id, policy, device, steps, batch_size, log_freq, out, seed, tail)
        self.sh(name, cmd)
        if not ckpt.is_dir():
            raise StepFailed(f"{name}: lerobot-train finished but wrote no checkpoint at {ckpt}")
        return ckpt

    def fit_token(
        self, name: str, checkpoint: Path, dataset: Path, out: Path, steps: int, seed: int, val_episodes: int,
        val_dataset: Path | None = None, token_cameras: str = "wrist", kind: str = "images",
    ) -> tuple[Path, dict[str, Any]]:  # fmt: skip
        """The world model ``checkpoint`` with its gripper token fitted (:func:`token_fit_command`) and the
        fit's figures (``gaf.token_fit``'s result), unless ``out/fit.json`` says it is done already."""
        done = out / "fit.json"
        if not done.is_file():
            if out.exists():
                shutil.rmtree(out)
            out.mkdir(parents=True)
            cmd = token_fit_command(
                checkpoint, dataset, out, steps, seed, val_episodes, val_dataset, token_cameras, kind
            )
            self.sh(name, cmd)
        if not done.is_file():
            raise StepFailed(f"{name}: gaf.token_fit finished but wrote no {done}")
        return out / "world_model", json.loads(done.read_text())

    def roll_out(
        self, name: str, ckpt: Path, task: str, seeds: range, out: Path, image_size: int, n_novel: int,
        device: str = "cpu", env_extra: Sequence[str] = (), episode_length: int | None = None,
        clip_log: bool = True,
    ) -> Path:  # fmt: skip
        """``eval_info.json`` of ``lerobot-eval`` of ``ckpt`` on ``seeds`` into ``out``
        (:func:`gaf.rollouts.lerobot_eval_command`), unless it is there already."""
        info = out / "eval_info.json"
        if not info.is_file():
            if out.exists():
                shutil.rmtree(out)
            cmd = lerobot_eval_command(
                ckpt, task, seeds, out, image_size, n_novel, device, list(env_extra), episode_length, clip_log
            )
            self.sh(name, cmd)
        if not info.is_file():
            raise StepFailed(f"{name}: lerobot-eval finished but wrote no {info}")
        return info
