"""Chunk errors and episode-clustered bootstrap intervals of the offline gate (scripts/eval_chunks.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gafmodel import geometry as geo
from gafmodel.chunk_metrics import (
    chunk_errors,
    cluster_bootstrap_mean,
    hold_still_chunk,
    paired_difference,
    summarise_arms,
)


def _chunk(offset_m: float = 0.0, angle_deg: float = 0.0, grip: float = 1.0, steps: int = 8) -> torch.Tensor:
    pos = torch.stack([torch.tensor([0.4 + 0.01 * s + offset_m, 0.0, 0.3]) for s in range(steps)])
    q = geo.matrix_to_quat(geo.rotvec_to_matrix(torch.tensor([0.0, 0.0, math.radians(angle_deg)])))
    return torch.cat([pos, q.expand(steps, 4), torch.full((steps, 1), grip)], dim=-1)


def test_chunk_errors_measure_translation_rotation_and_gripper() -> None:
    target = _chunk()
    e = chunk_errors(_chunk(offset_m=0.02, angle_deg=10.0, grip=0.0), target)
    assert e["mean_mm"] == pytest.approx(20.0, abs=1e-3) and e["last_mm"] == pytest.approx(20.0, abs=1e-3)
    assert e["rot_deg"] == pytest.approx(10.0, abs=1e-3)
    assert e["gripper_acc"] == 0.0
    assert chunk_errors(target, target) == {"mean_mm": 0.0, "last_mm": 0.0, "rot_deg": 0.0, "gripper_acc": 1.0}
    # hold still errs by the chunk's own motion: 0 at step 0, 70 mm at the last step
    still = chunk_errors(hold_still_chunk(target[0], 8), target)
    assert still["last_mm"] == pytest.approx(70.0, abs=1e-3) and still["mean_mm"] == pytest.approx(35.0, abs=1e-3)
    valid = torch.tensor([True] * 4 + [False] * 4)
    assert chunk_errors(hold_still_chunk(target[0], 8), target, valid)["last_mm"] == pytest.approx(30.0, abs=1e-3)
    with pytest.raises(ValueError, match="no valid step"):
        chunk_errors(target, target, torch.zeros(8, dtype=torch.bool))


def test_cluster_bootstrap_resamples_whole_episodes() -> None:
    # Two episodes: one all 0, one all 10. Pairs within an episode are identical, so a pair bootstrap
    # would be very narrow; the episode bootstrap spans the two episode means.
    values = [0.0] * 20 + [10.0] * 20
    clusters = [0] * 20 + [1] * 20
    mean, lo, hi = cluster_bootstrap_mean(values, clusters, n_boot=4000)
    assert mean == pytest.approx(5.0)
    assert lo == pytest.approx(0.0) and hi == pytest.approx(10.0)
    # Many independent episodes: the interval covers the mean and shrinks like 1/sqrt(n).
    rng = np.random.default_rng(0)
    v = rng.normal(3.0, 1.0, 400).tolist()
    m, lo, hi = cluster_bootstrap_mean(v, list(range(400)))
    assert lo < m < hi and hi - lo == pytest.approx(2 * 1.96 / 20, rel=0.15)


def test_summary_and_paired_difference() -> None:
    rows = {
        "a": [{"mean_mm": 10.0 + e, "last_mm": 20.0, "rot_deg": 1.0, "gripper_acc": 1.0} for e in range(6)],
        "b": [{"mean_mm": 15.0 + e, "last_mm": 30.0, "rot_deg": 2.0, "gripper_acc": 0.5} for e in range(6)],
    }
    episodes = [0, 0, 1, 1, 2, 2]
    s = summarise_arms(rows, episodes)
    assert set(s["a"]) == {"mean_mm", "last_mm", "rot_deg", "gripper_acc", "ci95_mean_mm", "n"}
    assert s["a"]["mean_mm"] == pytest.approx(12.5) and s["a"]["n"] == 6
    lo, hi = s["a"]["ci95_mean_mm"]
    assert lo <= 12.5 <= hi
    d = paired_difference(rows["a"], rows["b"], episodes)
    assert d["mean"] == pytest.approx(-5.0) and d["ci95"] == pytest.approx([-5.0, -5.0]) and d["below_zero"]
    with pytest.raises(ValueError, match="rows for"):
        summarise_arms({"a": rows["a"][:3]}, episodes)
