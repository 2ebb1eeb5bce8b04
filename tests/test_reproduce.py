"""scripts/reproduce.py end to end at the smoke budget: every section runs and lands in the report.

The run is the smoke budget with two sizes cut (``SMOKE_CUTS``) that change no code path: a 1x1 spatial
grid (2 ``lerobot-eval`` runs instead of 8; ``test_reproduce_stats`` checks the full grid's commands
without running them) and the cpu budget's narrower diffusion UNet (LeRobot's default has 293M
parameters, a 1.1 GB checkpoint that each diffusion rollout loads).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: ``Budget`` fields replaced in the smoke budget of the run below.
SMOKE_CUTS = {
    "grid": 1,
    "diffusion_extra": ["--policy.down_dims=[128,256,512]", "--policy.horizon=16", "--policy.n_action_steps=8",
                        "--policy.noise_scheduler_type=DDIM", "--policy.num_inference_steps=2"],
}  # fmt: skip

# Runs the script's code (runpy), replaces the smoke budget's fields given as JSON in argv[2], runs main.
_RUN_WITH_CUTS = """
import dataclasses, json, runpy, sys
rp = runpy.run_path(sys.argv[1], run_name="reproduce")
rp["BUDGETS"]["smoke"] = dataclasses.replace(rp["BUDGETS"]["smoke"], **json.loads(sys.argv[2]))
sys.exit(rp["main"](sys.argv[3:]))
"""


@pytest.mark.slow
def test_reproduce_smoke(tmp_path):
    results = tmp_path / "results.md"
    cmd = [sys.executable, "-c", _RUN_WITH_CUTS, str(REPO / "scripts" / "reproduce.py"), json.dumps(SMOKE_CUTS),
           "--budget", "smoke", "--out", str(tmp_path / "w"), "--results", str(results)]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    text = results.read_text()
    for heading in ("## Reconstruction", "## Success rates", "## Multi-task", "## Spatial generalisation"):
        assert heading in text
    assert "Smoke budget" in text and "not RLBench" in text and "## Commands this run executed" in text
    report = json.loads((tmp_path / "w" / "report.json").read_text())
    assert not report["errors"]
    cells = report["success"]["push_button"]
    for method in ("diffusion", "gaf_no_world_model", "gaf_init_action", "gaf", "hold_still", "random"):
        assert 0.0 <= cells[method]["pc_success"] <= 100.0
        assert cells[method]["seeds"] == cells["gaf"]["seeds"], method  # paired: the same seeds
    assert set(cells["tests"]) == {"diffusion", "gaf_no_world_model", "gaf_init_action", "hold_still", "random"}
    assert "95 % CI" in text and "McNemar p" in text and "reference: hold still" in text
    assert "## Gripper token fit" in text and "| push_button | " in text  # the token fits ran and are shown
    assert set(report["multitask"]) == {"push_button", "close_laptop"}
    recon = report["recon"]["push_button"]
    assert recon["current_psnr"] > 0 and recon["current_psnr_gripper"] > 0
    assert recon["future_psnr_gripper"] > 0 and recon["hold_still_mm"] > 0
    assert "| task | future PSNR | static copy | gripper region at t | at t + dt |" in text
    assert recon["gripper_gain"]["n"] > 0 and len(recon["gripper_gain"]["ci95_pairs"]) == 2
    assert {c["method"] for c in report["spatial"]["cells"]} == {"gaf", "diffusion"}
    assert (results.parent / "results" / "spatial.png").is_file()
    assert "--policy.down_dims=[128,256,512]" in text  # the cuts reached the run
