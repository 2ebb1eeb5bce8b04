"""Latency of one GAF action chunk: GAF forward, init action, guidance rendering, denoising.

One chunk = ``n_action_steps`` (8) EE commands from one observation with ``num_inference_steps`` (3) DDIM
steps, through the real policy (``GafPolicy.predict_action_chunk``, refiner stage, untrained weights:
latency does not depend on the weights) on a real observation of the PyBullet ``push_button`` env
(front_left, front_right, wrist at ``--size``). Also times the gripper rasterizer alone (8 poses x 3
cameras). Prints one table row per model size; seconds are medians over ``--runs`` after one warm-up.

    .venv/bin/python scripts/bench_latency.py --sizes tiny,base --runs 3
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch

from gaf.latency import PARTS, make_policy, observation


def bench_gripper(runs: int) -> float:
    """Median seconds of ``render_gripper`` for 8 poses x 3 cameras at 128x128."""
    from gafmodel.geometry import make_transform, rotvec_to_matrix
    from gafmodel.gripper import render_gripper

    g = torch.Generator().manual_seed(0)
    T = make_transform(rotvec_to_matrix(torch.randn(8, 3, 3, generator=g) * 0.5), torch.tensor([0.0, 0.0, 0.5]))
    K = torch.tensor([[110.0, 0.0, 63.5], [0.0, 110.0, 63.5], [0.0, 0.0, 1.0]])
    render_gripper(T, K, 128, 128, torch.rand(8, generator=g))
    times = []
    for _ in range(runs * 5):
        t0 = time.perf_counter()
        render_gripper(T, K, 128, 128, torch.rand(8, generator=g))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="tiny,base", help="comma-separated model sizes (tiny, base, large)")
    ap.add_argument("--size", type=int, default=128, help="camera image side (px)")
    ap.add_argument("--runs", type=int, default=3, help="timed runs per size (after one warm-up)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    batch, cams = observation(args.size)
    print(f"device cpu, torch threads {torch.get_num_threads()}, cameras {cams} at {args.size}x{args.size}")
    print(f"render_gripper 8 poses x 3 cameras at 128x128: {bench_gripper(args.runs) * 1e3:.1f} ms (median)")
    header = f"{'size':<6} {'params':>8} " + " ".join(f"{p + ' s':>13}" for p in PARTS) + f" {'total s':>9}"
    print(header)
    with tempfile.TemporaryDirectory() as tmp:
        for model_size in args.sizes.split(","):
            torch.manual_seed(0)
            policy = make_policy(model_size, args.size, cams, Path(tmp))
            n_params = sum(p.numel() for p in policy.parameters())
            policy.predict_action_chunk(batch)  # warm-up
            rows: dict[str, list[float]] = {p: [] for p in (*PARTS, "total")}
            for _ in range(args.runs):
                tm: dict[str, float] = {}
                t0 = time.perf_counter()
                chunk = policy.predict_action_chunk(batch, timings=tm)
                rows["total"].append(time.perf_counter() - t0)
                for p in PARTS:
                    rows[p].append(tm.get(p, 0.0))
            assert chunk.shape == (1, policy.config.n_action_steps, 8)
            med = {k: statistics.median(v) for k, v in rows.items()}
            print(
                f"{model_size:<6} {n_params / 1e6:>7.1f}M "
                + " ".join(f"{med[p]:>13.3f}" for p in PARTS)
                + f" {med['total']:>9.3f}"
            )
            del policy


if __name__ == "__main__":
    main()
