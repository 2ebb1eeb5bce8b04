"""End to end: `gafdata sim` -> `gafdata convert` -> `lerobot-train` (both stages) -> `lerobot-eval`.

Smallest sizes (tiny model, 32x32 images, 2 training steps per stage, one 8-step rollout). The child
processes run with one OpenMP thread: on a shared 2-core machine that is several times faster than two.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

BIN = Path(sys.executable).parent
pytestmark = pytest.mark.slow


def _run(args: list[str], cwd: Path, online: bool = False) -> str:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    if not online:  # online: the local test Hub of tests/hub_server.py, never the internet
        env["HF_HUB_OFFLINE"] = "1"
    proc = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        raise AssertionError(
            f"{' '.join(args[:3])} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
        )
    return proc.stdout + proc.stderr


def _train(ds: Path, out: Path, stage: str, extra: list[str], online: bool = False) -> Path:
    _run(
        [
            str(BIN / "lerobot-train"),
            "--policy.type=gaf",
            f"--policy.stage={stage}",
            "--policy.model_size=tiny",
            "--policy.lpips_weight=0",
            "--policy.n_action_steps=8",
            "--policy.scheduler_warmup_steps=1",
            "--dataset.repo_id=local/push_button",
            f"--dataset.root={ds}",
            "--policy.device=cpu",
            "--steps=2",
            "--batch_size=2",
            f"--output_dir={out}",
            "--policy.push_to_hub=false",
            "--save_freq=2",
            "--log_freq=1",
            "--num_workers=0",
            "--wandb.enable=false",
            *extra,
        ],
        ds.parent,
        online,
    )
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    assert (ckpt / "model.safetensors").is_file() and (ckpt / "config.json").is_file()
    assert json.loads((ckpt / "config.json").read_text())["stage"] == stage
    return ckpt


def test_sim_convert_train_both_stages_and_eval(tmp_path):
    demos, ds = tmp_path / "demos", tmp_path / "ds"
    _run(
        [
            str(BIN / "gafdata"),
            "sim",
            "--task",
            "push_button",
            "--episodes",
            "2",
            "--out",
            str(demos),
            "--size",
            "32x32",
            "--novel",
            "1",
        ],
        tmp_path,
    )
    _run([str(BIN / "gafdata"), "convert", str(demos), "--out", str(ds)], tmp_path)
    wm = _train(ds, tmp_path / "wm", "world_model", [])
    # The refiner is pushed the LeRobot way to the local test Hub, then evaluated from its repo id.
    from gaf_testing import pybullet_eval_args
    from hub_server import hub_environment

    with hub_environment(tmp_path / "hub", token="hf_gafE2eToken0123456789") as hub:
        ref = _train(
            ds, tmp_path / "ref", "refiner",
            [f"--policy.world_model_path={wm}", "--policy.push_to_hub=true", "--policy.repo_id=tester/gaf-e2e"],
            online=True,
        )  # fmt: skip
        files = hub.files("model", "tester/gaf-e2e")
        assert "model.safetensors" in files and "config.json" in files
        card = files["README.md"].decode()
        assert "gaf" in card and "| policy type | `gaf` |" in card
        out = tmp_path / "eval"
        _run([str(BIN / "lerobot-eval"), *pybullet_eval_args("tester/gaf-e2e", out)], tmp_path, online=True)
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
    assert 0.0 <= info["overall"]["pc_success"] <= 100.0
    # The refiner's action bounds came from the dataset's own chunks (action_norm=dataset).
    cfg = json.loads((ref / "config.json").read_text())
    low, high = cfg["action_low"], cfg["action_high"]
    assert len(low) == 6 and all(h > lo for lo, h in zip(low, high, strict=True))
    # The offline gate on the last episode, with the checkpoints just trained.
    gate = tmp_path / "chunks.json"
    _run(
        [sys.executable, str(Path(__file__).parents[1] / "scripts" / "eval_chunks.py"), "--dataset", str(ds),
         "--world-model", str(wm), "--refiner", str(ref), "--held-out-episodes", "1", "--max-pairs", "3",
         "--bootstrap", "200", "--json", str(gate)],
        tmp_path,
    )  # fmt: skip
    res = json.loads(gate.read_text())
    arms = ("hold_still", "init_action", "refiner_from_noise", "gaf", "oracle_init")
    for arm in arms:
        assert set(res[arm]) >= {"mean_mm", "last_mm", "rot_deg", "gripper_acc", "ci95_mean_mm"}
        lo, hi = res[arm]["ci95_mean_mm"]
        assert lo - 1e-6 <= res[arm]["mean_mm"] <= hi + 1e-6 and lo >= 0.0
    assert {"gaf - hold_still", "gaf - refiner_from_noise"} <= set(res["paired"])
    assert res["setup"]["pairs"] == 3 and res["setup"]["held_out_episodes"] == [1]
