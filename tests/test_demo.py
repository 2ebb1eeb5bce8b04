"""The main job end to end at the smallest sizes: `gafdata demo` runs every step and reports them."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_demo_end_to_end(tmp_path):
    out = tmp_path / "demo"
    cmd = [
        sys.executable, "-m", "gaf.cli", "demo", "--out", str(out), "--episodes", "2", "--size", "32",
        "--novel", "1", "--world-model-steps", "2", "--token-steps", "2", "--refiner-steps", "2",
        "--eval-episodes", "1",
    ]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    for i, step in enumerate(["simulate", "convert", "validate", "contact sheet", "train world model",
                              "render current and future", "fit gripper token", "train refiner", "evaluate"],
                             1):  # fmt: skip
        assert f"[{i}/9] {step}:" in r.stdout
    summary = json.loads((out / "summary.json").read_text())
    made = summary["made"]
    for key in ("dataset", "sheet", "world_model", "renders", "refiner", "eval"):
        assert key in made
    assert made["world_model"].endswith("token/world_model")  # the refiner's world model has the fitted token
    assert "held-out end-effector error at t+dt" in r.stdout
    # The fit ran as its own command (python -m gaf.token_fit), its figures from the fit.json it wrote.
    assert (out / "logs" / "fit_token.log").read_text().startswith("$ python -m gaf.token_fit --checkpoint ")
    fit = json.loads((out / "token" / "fit.json").read_text())
    assert summary["figures"]["token"] == fit["after"] and fit["after"]["held_out_hold_mm"] > 0
    assert (out / "sheet.png").is_file() and any((out / "renders").glob("*.png"))
    info = json.loads((out / "eval" / "eval_info.json").read_text())
    assert 0.0 <= info["overall"]["pc_success"] <= 100.0
    # One line with k/n and its Wilson interval, and the seeds it was measured on.
    k = sum(summary["figures"]["successes"])
    assert summary["figures"]["successes"] in ([True], [False])
    assert f"[9/9] evaluate: success {k}/1 ({100 * k} %, 95 % CI " in r.stdout, r.stdout[-600:]
    assert "on unseen seeds 10000-10000" in r.stdout
    assert summary["figures"]["dataset"]["episodes"] == 2


def test_demo_refuses_a_used_folder(tmp_path, capsys):
    from gaf.cli import main

    (tmp_path / "x").write_text("keep me")
    code = main(["demo", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 1 and "--overwrite" in err and (tmp_path / "x").read_text() == "keep me"
