"""scripts/reproduce.py end to end at the smoke budget: every section runs and lands in the report."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_reproduce_smoke(tmp_path):
    results = tmp_path / "results.md"
    cmd = [sys.executable, str(REPO / "scripts" / "reproduce.py"), "--budget", "smoke", "--out", str(tmp_path / "w"),
           "--results", str(results)]  # fmt: skip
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
    assert set(report["multitask"]) == {"push_button", "close_laptop"}
    assert report["recon"]["push_button"]["current_psnr"] > 0
    assert (results.parent / "results" / "spatial.png").is_file()
