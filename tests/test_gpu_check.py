"""scripts/gpu_check.py: its ``--dry-run`` (the same code on CPU at tiny sizes) writes every section with
numbers, and without CUDA a real run stops with one line."""

from __future__ import annotations

import json
import math
import runpy
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "gpu_check.py"

# Numeric fields every (not skipped) case of a section must carry.
CASE_FIELDS = {
    "gsplat_parity": ("side_px", "views", "gaussians", "batch", "coverage", "peak_mib"),
    "rasterizer_speed": ("side_px", "views", "gaussians", "first_call_ms", "fwd_ms", "bwd_ms", "total_ms", "peak_mib"),
    "training_throughput": ("batch", "side_px", "params_m", "steps", "it_per_s", "samples_per_s", "step_ms",
                            "last_loss", "peak_mib"),
    "chunk_latency": ("side_px", "params_m", "median_s", "min_s", "runs", "gaf_s", "init_action_s", "guidance_s",
                      "denoise_s", "peak_mib"),
}  # fmt: skip


def _number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _load_script(monkeypatch: pytest.MonkeyPatch) -> Any:
    """The script's functions, run by runpy (scripts are not a package)."""
    return SimpleNamespace(**runpy.run_path(str(SCRIPT), run_name="gpu_check"))


@pytest.mark.timeout(240)
def test_dry_run_writes_every_section_with_numbers(tmp_path: Path) -> None:
    out = tmp_path / "gpu_check.json"
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--dry-run", "--out", str(out)],
        capture_output=True, text=True, cwd=tmp_path, timeout=220,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = json.loads(out.read_text())
    sections = report["sections"]
    assert list(sections) == ["gsplat_parity", "rasterizer_speed", "training_throughput", "chunk_latency",
                              "gpu_memory"]  # fmt: skip
    for name, sec in sections.items():
        assert sec["status"] == "ok", (name, sec["status"])
        assert _number(sec["elapsed_s"]), name
        assert f"== {name}" in proc.stdout, name
        for case in sec.get("cases", []):
            assert "skipped" not in case, (name, case)
            for field in CASE_FIELDS[name]:
                assert _number(case.get(field)), (name, field, case.get(field))
    assert report["failed"] == [] and _number(report["total_s"])

    parity = sections["gsplat_parity"]
    assert parity["candidate"] == "dense" and parity["passed"] is True and parity["complete"] is True
    assert {(c["side_px"], c["views"]) for c in parity["cases"]} == {(16, 2), (16, 3), (32, 2), (32, 3)}
    for case in parity["cases"]:
        assert case["coverage"] > 0.1  # the scene covers pixels, so the comparison means something
        assert set(case["errors"]) == {"rgb", "alpha", "depth"} | {f"grad_{n}" for n in
                                       ("means", "quats", "scales", "opacities", "colors", "background")}  # fmt: skip
        for key, err in case["errors"].items():
            assert all(_number(err[m]) for m in ("max_abs", "max_rel", "rel_l2")), key
            assert err["rel_l2"] < 1e-4, (key, err)  # torch against dense in float32: rounding only

    speed = sections["rasterizer_speed"]
    assert [c["backend"] for c in speed["cases"]] == ["torch", "dense", "torch", "dense"]
    assert all(c["reps"] >= 1 and c["fwd_ms"] > 0 and c["bwd_ms"] > 0 for c in speed["cases"])

    training = sections["training_throughput"]
    assert [c["precision"] for c in training["cases"]] == ["float32", "bf16-backbone", "bf16-network"]
    checks = {c["precision"]: c["bf16_check"] for c in training["cases"]}
    assert checks["float32"] is None
    for precision in ("bf16-backbone", "bf16-network"):
        assert all(_number(checks[precision][k]) for k in ("loss_fp32", "loss", "loss_rel_err", "grad_cosine"))
    # bf16 over the backbone only must stay as exact as float32's training signal.
    assert checks["bf16-backbone"]["correct"] is True, checks["bf16-backbone"]

    latency = sections["chunk_latency"]["cases"]
    assert [c["preset"] for c in latency] == ["tiny"] and latency[0]["runs"] == 3
    assert latency[0]["n_action_steps"] == 8 and latency[0]["ddim_steps"] == 3

    memory = sections["gpu_memory"]
    assert set(memory["peak_mib"]) == {"gsplat_parity", "rasterizer_speed", "training_throughput", "chunk_latency"}
    assert all(_number(v) and v > 0 for v in memory["peak_mib"].values())


def test_without_cuda_a_real_run_stops_with_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    script = _load_script(monkeypatch)
    out = tmp_path / "gpu_check.json"
    assert script.main(["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "no CUDA device" in err and "--dry-run" in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_without_gsplat_its_rows_are_skipped_and_torch_still_timed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    script = _load_script(monkeypatch)
    reason = "gsplat does not import (ModuleNotFoundError: No module named 'gsplat')"
    run = script.Run(torch.device("cpu"), script.DRY, False, time.monotonic() + 60, "gsplat", reason)
    report: dict[str, Any] = {"sections": {}}
    out = tmp_path / "gpu_check.json"
    script.run_section("gsplat_parity", lambda: script.section_parity(run), run, report, out)
    script.run_section("rasterizer_speed", lambda: script.section_speed(run), run, report, out)
    run.deadline = time.monotonic() - 1.0  # the run's budget is spent: the next section is not started
    script.run_section("training_throughput", lambda: script.section_training(run), run, report, out)
    sections = json.loads(out.read_text())["sections"]
    assert sections["gsplat_parity"]["status"] == f"skipped: {reason}"
    assert sections["training_throughput"]["status"].startswith("skipped: over the run's time budget")
    speed = sections["rasterizer_speed"]["cases"]
    assert [c["backend"] for c in speed] == ["torch", "gsplat", "torch", "gsplat"]
    assert all(c["skipped"] == reason for c in speed if c["backend"] == "gsplat")
    assert all(_number(c["fwd_ms"]) and _number(c["peak_mib"]) for c in speed if c["backend"] == "torch")
    assert script.failed({"sections": sections}) == []  # a skip is reported, not a failure
