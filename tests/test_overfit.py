"""Slow: a tiny GAF model overfits ONE PyBullet frame pair on CPU (issue 6's bar, about 5 minutes on 2 cores).

Records one short push_button episode with ``gafdata sim`` + ``gafdata convert`` (into tmp), then runs
``gafmodel.training.overfit`` (the loop of ``scripts/overfit_world_model.py``) with its defaults on one
pair: inputs front_left/front_right at t, targets every other camera (wrist, novel_*) at t (current
Gaussians) and t + dt (future Gaussians).

Asserted: novel-view PSNR above 25 dB now and 22 dB future (issue 6), a curve that starts low (the
untrained model on the table plane, about 14 dB) and the picture. 500 steps with the defaults take
about 5 minutes on 2 free cores, about 11 on one thread (one worker of ``pytest -n 2``). Pairs differ:
at 400 steps one reached 25.8 dB and another 24.5, at 500 the latter reached 26.0.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from gafmodel.evaluation import save_picture
from gafmodel.training import load_pair, overfit

# Fixed steps (not a time budget) so the result does not depend on the machine's load.
OVERFIT_STEPS = 500


@pytest.mark.slow
@pytest.mark.timeout(1800)  # a guard against a hang; one thread under pytest -n 2 takes longer
def test_tiny_model_overfits_one_pybullet_pair(tmp_path) -> None:
    gafdata = [sys.executable, "-m", "gaf.cli"]
    demos, dataset = tmp_path / "demos", tmp_path / "ds"
    subprocess.run(
        [*gafdata, "sim", "--task", "push_button", "--episodes", "1", "--out", str(demos)],
        check=True,
        capture_output=True,
    )
    subprocess.run([*gafdata, "convert", str(demos), "--out", str(dataset)], check=True, capture_output=True)
    sample, names = load_pair(dataset, 10)
    res = overfit(sample, names, steps=OVERFIT_STEPS, eval_every=100)
    png = save_picture(tmp_path / "overfit.png", res["batch"], res["rendered"])
    assert png.is_file() and png.stat().st_size > 1000
    start, final = res["history"][0], res["final"]
    assert start["step"] == 0 and start["psnr_now"] < 18.0, start["psnr_now"]
    assert res["batch"].target_names == ["wrist", "novel_0", "novel_1", "novel_2", "novel_3"]
    assert final["psnr_now"] > 25.0, f"current novel-view PSNR {final['psnr_now']:.2f} dB (bar 25)"
    assert final["psnr_future"] > 22.0, f"future novel-view PSNR {final['psnr_future']:.2f} dB (bar 22)"
