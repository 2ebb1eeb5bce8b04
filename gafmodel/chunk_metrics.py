"""Errors of predicted action chunks against recorded ones, and bootstrap intervals over episodes.

A chunk is ``(S, 8)`` absolute end-effector commands: position (m, world), quaternion x, y, z, w and the
gripper command in [0, 1] (open > 0.5). Used by ``scripts/eval_chunks.py``, the offline gate between
training and rollouts.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from gafmodel.geometry import quat_to_matrix, rotation_angle

CHUNK_KEYS = ("mean_mm", "last_mm", "rot_deg", "gripper_acc")


def chunk_errors(pred: Tensor, target: Tensor, valid: Tensor | None = None) -> dict[str, float]:
    """Errors of one chunk ``pred`` against ``target`` (both ``(S, 8)``), over the ``valid (S,)`` steps.

    Returns ``mean_mm`` (translation error averaged over the steps), ``last_mm`` (at the last valid
    step), ``rot_deg`` (rotation angle of ``R_pred R_target^T`` averaged over the steps) and
    ``gripper_acc`` (share of steps whose open/closed command, thresholded at 0.5, matches).
    """
    if pred.shape != target.shape or pred.dim() != 2 or pred.shape[-1] != 8:
        raise ValueError(f"pred and target must both be (S, 8), got {tuple(pred.shape)} and {tuple(target.shape)}")
    ok = torch.ones(pred.shape[0], dtype=torch.bool) if valid is None else valid.bool().cpu()
    if not bool(ok.any()):
        raise ValueError("chunk has no valid step")
    p, t = pred.double().cpu()[ok], target.double().cpu()[ok]
    d_mm = (p[:, :3] - t[:, :3]).norm(dim=-1) * 1e3
    R_p, R_t = quat_to_matrix(p[:, 3:7]), quat_to_matrix(t[:, 3:7])
    rot = torch.rad2deg(rotation_angle(R_p @ R_t.transpose(-1, -2)))
    grip = ((p[:, 7] > 0.5) == (t[:, 7] > 0.5)).double()
    return {
        "mean_mm": float(d_mm.mean()),
        "last_mm": float(d_mm[-1]),
        "rot_deg": float(rot.mean()),
        "gripper_acc": float(grip.mean()),
    }


def hold_still_chunk(state: Tensor, steps: int) -> Tensor:
    """The chunk ``(steps, 8)`` that keeps the current 8-d ``state`` (pose and gripper command)."""
    return state.reshape(1, 8).expand(steps, 8).clone()


def cluster_bootstrap_mean(
    values: Sequence[float], clusters: Sequence[Any], n_boot: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """Mean of ``values`` and its 95 % percentile bootstrap interval, resampling whole ``clusters``.

    Pairs of one episode are correlated, so episodes (not pairs) are the unit that is resampled;
    each resample is the mean over the pairs of the drawn episodes. Returns ``(mean, lo, hi)``.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        raise ValueError("no values to bootstrap")
    keys = sorted(set(clusters), key=str)
    idx = {k: np.flatnonzero(np.asarray([c == k for c in clusters])) for k in keys}
    sums = np.array([v[idx[k]].sum() for k in keys])
    counts = np.array([idx[k].size for k in keys])
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(keys), size=(n_boot, len(keys)))
    boot = sums[draws].sum(1) / counts[draws].sum(1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return float(v.mean()), float(lo), float(hi)


def summarise_arms(
    rows: dict[str, list[dict[str, float]]], clusters: Sequence[Any], n_boot: int = 2000, seed: int = 0
) -> dict[str, dict[str, Any]]:
    """Per arm the mean of every :data:`CHUNK_KEYS` entry over the pairs, with ``ci95_mean_mm`` and ``n``.

    ``rows[arm]`` holds one :func:`chunk_errors` dict per pair, in the same pair order for every arm
    (``clusters[i]`` is pair i's episode).
    """
    out: dict[str, dict[str, Any]] = {}
    for arm, r in rows.items():
        if len(r) != len(clusters):
            raise ValueError(f"arm {arm!r} has {len(r)} rows for {len(clusters)} pairs")
        entry: dict[str, Any] = {k: float(np.mean([x[k] for x in r])) for k in CHUNK_KEYS}
        _, lo, hi = cluster_bootstrap_mean([x["mean_mm"] for x in r], clusters, n_boot, seed)
        entry["ci95_mean_mm"] = [lo, hi]
        entry["n"] = len(r)
        out[arm] = entry
    return out


def paired_difference(
    a: list[dict[str, float]],
    b: list[dict[str, float]],
    clusters: Sequence[Any],
    key: str = "mean_mm",
    n_boot: int = 2000,
    seed: int = 0,
) -> dict[str, Any]:
    """``mean(a[key] - b[key])`` over the same pairs, with its 95 % cluster-bootstrap interval."""
    diffs = [x[key] - y[key] for x, y in zip(a, b, strict=True)]
    mean, lo, hi = cluster_bootstrap_mean(diffs, clusters, n_boot, seed)
    return {"mean": mean, "ci95": [lo, hi], "n": len(diffs), "below_zero": hi < 0}
