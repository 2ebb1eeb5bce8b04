"""Where a world model's robot chamfer at t + dt comes from: placement at t, or missing motion.

    .venv/bin/python scripts/bench_robot_motion.py --checkpoint FIT/world_model --dataset TEST --val-episodes 2

On held-out pairs of a PyBullet dataset with robot masks and depth maps, for the Gaussians whose input
pixel shows the robot at t (:mod:`gafmodel.robot_motion`; chamfer distances in mm, each point's
nearest-neighbour distance capped at 100 mm as in the loss), prints the means over pairs with 95 %
bootstrap intervals (resampling pairs) of:

- ``placement``: the Gaussians at t against the robot's surface at t (the input cameras' robot pixels
  back-projected through their depth at t): how far they sit from the robot before any motion;
- ``static`` and ``moved``: the Gaussians at t, and moved by the model's ``delta_mu``, against the
  surface at t + dt (the robot motion term's value, without and with the motion);
- ``surface_static``: the surface at t against the surface at t + dt: what holding still costs with
  perfect geometry, the size of the robot's motion in this measure;
- ``surface_moved``: the surface at t moved by its pixels' ``delta_mu`` against the surface at t + dt:
  the motion alone, whatever the Gaussians' placement (``anchor="surface"``; 0 for the true flow);
- ``far_share``: the share of the moved Gaussians farther than 100 mm from the surface at t + dt (they
  get no gradient from the term);
- ``arm_delta``: the mean ``|delta_mu|`` (mm) on the arm's Gaussians (robot without the gripper's mask),
  against ``ee_motion``, the end effector's recorded motion over dt (mm).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from gafmodel.chunk_metrics import cluster_bootstrap_mean
from gafmodel.evaluation import as_float
from gafmodel.robot_motion import RobotMotionTargets, chamfer_distance, even_subset
from gafmodel.training import cache_pairs, split_by_episode
from gafmodel.world_model import DEFAULT_INPUT_CAMERAS, split_pair

CAP = 0.1  # m, as robot_motion_loss
POINTS = 4096


def _robot_points(t: RobotMotionTargets) -> torch.Tensor:
    """The robot's surface points of ``t`` (one sample), at most :data:`POINTS`, in cam0 (m)."""
    points, valid = t.surface()
    p = points[0][valid[0]]
    return p[even_subset(p.shape[0], POINTS, p.device)]


def _chamfer_mm(a: torch.Tensor, b: torch.Tensor) -> float:
    a = a[even_subset(a.shape[0], POINTS, a.device)]
    return float(chamfer_distance(a, b, CAP)) * 1e3


def pair_figures(model: Any, sample: dict[str, torch.Tensor], names: Sequence[str]) -> dict[str, float] | None:
    """The figures of the module docstring for one pair sample, or None without robot pixels or surface."""
    batch = split_pair(as_float(sample), names, DEFAULT_INPUT_CAMERAS, token_cameras=model.config.token_cameras)
    future = batch.robot_motion
    if future is None:
        raise SystemExit("the dataset lacks robot masks or depth maps: convert the PyBullet demos with this gafdata")
    ii = [list(names).index(c) for c in DEFAULT_INPUT_CAMERAS]
    src = future.source.reshape(-1)
    p_now, v_now = future.surface_now()
    v_now = v_now[0]
    if int(src.sum()) == 0 or int(future.surface()[1].sum()) == 0 or int(v_now.sum()) == 0:
        return None
    with torch.no_grad():
        g = model.predict(batch)
    mu, delta = g.means[0][src], g.delta_means[0][src]
    s_now, s_future = p_now[0][v_now], _robot_points(future)
    s_moved = s_now + g.delta_means[0][v_now]
    s_now = s_now[even_subset(s_now.shape[0], POINTS, s_now.device)]
    moved = mu + delta
    far = torch.cdist(moved[even_subset(moved.shape[0], POINTS, moved.device)], s_future).min(1).values > CAP
    arm = src & ~sample["masks"][0, ii].bool().reshape(-1) if "masks" in sample else src
    arm_delta = g.delta_means[0][arm].norm(dim=-1).mean() if int(arm.sum()) else torch.tensor(float("nan"))
    ee = sample["state"].float()
    return {
        "placement": _chamfer_mm(mu, s_now), "static": _chamfer_mm(mu, s_future), "moved": _chamfer_mm(moved, s_future),
        "surface_static": _chamfer_mm(s_now, s_future), "surface_moved": _chamfer_mm(s_moved, s_future),
        "far_share": float(far.float().mean()),
        "arm_delta": float(arm_delta) * 1e3, "ee_motion": float((ee[1, :3] - ee[0, :3]).norm()) * 1e3,
    }  # fmt: skip


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True, help="a model.pt of eval_world_model.py or a GAF policy folder")
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--val-episodes", type=int, default=1, help="last episodes scored (default 1)")
    ap.add_argument("--max-pairs", type=int, default=None, help="score at most this many pairs (evenly spread)")
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    from gaf.token_fit import load_saved_model
    from gafdata.pairs import FramePairs

    pairs = FramePairs(args.dataset)
    _, idx = split_by_episode(pairs, args.val_episodes, held_out_only=True)
    if args.max_pairs is not None and len(idx) > args.max_pairs:
        idx = [idx[int(i)] for i in np.linspace(0, len(idx) - 1, args.max_pairs).round()]
    model = load_saved_model(args.checkpoint).eval()
    rows = [r for s in cache_pairs(pairs, idx) if (r := pair_figures(model, s, pairs.cameras)) is not None]
    if not rows:
        raise SystemExit(f"{args.dataset}: no held-out pair shows the robot in the input views at t and t + dt")
    out: dict[str, Any] = {"pairs": len(rows)}
    print(f"{args.checkpoint} on {args.dataset}: {len(rows)} held-out pairs (mean, 95 % bootstrap CI over pairs)")
    keys = ("placement", "static", "moved", "surface_static", "surface_moved", "far_share", "arm_delta", "ee_motion")
    for key in keys:
        unit = "" if key == "far_share" else "mm"
        vals = [r[key] for r in rows if np.isfinite(r[key])]
        mean, lo, hi = cluster_bootstrap_mean(vals, list(range(len(vals))), 10_000, 0)
        out[key] = {"mean": mean, "ci95": [lo, hi], "n": len(vals)}
        print(f"  {key:>15}: {mean:8.3f} {unit} ({lo:.3f} to {hi:.3f})")
    return out


if __name__ == "__main__":
    main()
