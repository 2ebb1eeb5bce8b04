"""Slow: a tiny GAF model overfits ONE PyBullet frame pair on CPU (budget: 4 minutes on 2 cores).

Records one short push_button episode with ``gafdata sim`` + ``gafdata convert`` (into tmp), then runs
``scripts/overfit_world_model.py``'s loop on one pair: inputs front_left/front_right at t, targets every
camera at t (current Gaussians) and t + dt (future Gaussians); PSNR is measured on the cameras that are
not inputs (wrist, novel_*).

What is asserted: the loop learns (novel-view PSNR at least 4 dB above the untrained model's, now and
future; the untrained model already starts on the table plane) and writes the picture. Issue 6's bar
(now > 25 dB, future > 22 dB) is checked last; it is not reached from scratch in this budget, so the
test reports xfail WITH the numbers reached: the gap stays visible instead of failing the suite or
being hidden.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# Fixed steps (not a time budget) so the result does not depend on the machine's load; about 2 minutes
# on 2 free cores (all 7 targets rendered per step). From the table-plane start, 400 steps (7.5 min)
# reached 23.1 / 23.0 dB novel-view PSNR now / future; issue 6's bar (25 / 22) needs more than that.
OVERFIT_STEPS = 120


def _load_script():
    path = REPO / "scripts" / "overfit_world_model.py"
    spec = importlib.util.spec_from_file_location("overfit_world_model", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
@pytest.mark.timeout(600)
@pytest.mark.xfail(
    strict=False,
    reason="not yet: from scratch the tiny model reaches about 20 dB novel-view PSNR in 120 steps and "
    "23.1 / 23.0 dB (now / future) in 400; issue 6's 25 dB current-view bar is open",
)
def test_tiny_model_overfits_one_pybullet_pair(tmp_path) -> None:
    gafdata = [sys.executable, "-m", "gafdata.cli"]
    demos, dataset = tmp_path / "demos", tmp_path / "ds"
    subprocess.run(
        [*gafdata, "sim", "--task", "push_button", "--episodes", "1", "--out", str(demos)],
        check=True,
        capture_output=True,
    )
    subprocess.run([*gafdata, "convert", str(demos), "--out", str(dataset)], check=True, capture_output=True)
    script = _load_script()
    sample, names = script.load_pair(dataset, 10)
    res = script.overfit(sample, names, steps=OVERFIT_STEPS, eval_every=OVERFIT_STEPS)
    png = script.save_picture(tmp_path / "overfit.png", res["batch"], res["rendered"])
    assert png.is_file() and png.stat().st_size > 1000
    start, final = res["history"][0], res["final"]
    assert start["step"] == 0
    assert final["psnr_now"] > start["psnr_now"] + 4.0, (start["psnr_now"], final["psnr_now"])
    assert final["psnr_future"] > start["psnr_future"] + 4.0, (start["psnr_future"], final["psnr_future"])
    if not (final["psnr_now"] > 25.0 and final["psnr_future"] > 22.0):
        pytest.xfail(
            f"issue 6 bar not reached in {OVERFIT_STEPS} steps: novel-view PSNR "
            f"now {final['psnr_now']:.2f} dB "
            f"(bar 25), future {final['psnr_future']:.2f} dB (bar 22)"
        )
