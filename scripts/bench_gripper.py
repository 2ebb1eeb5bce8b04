#!/usr/bin/env python
"""Speed of the refiner's gripper-mesh guidance: 8 candidate poses x 3 cameras at 128x128 on the CPU.

    .venv/bin/python scripts/bench_gripper.py [--poses 8] [--cameras 3] [--size 128] [--reps 10]

Times ``gafmodel.gripper.render_gripper`` (z-buffered Panda hand and fingers: rgb, mask, depth, part id
and EE-frame surface points) with 1 and 2 torch threads and prints the median and the minimum.
"""

from __future__ import annotations

import argparse
import time

import torch

from gafdata.geometry import intrinsics
from gafmodel.gripper import render_gripper


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--poses", type=int, default=8)
    ap.add_argument("--cameras", type=int, default=3)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--reps", type=int, default=10)
    args = ap.parse_args()
    B, C, S = args.poses, args.cameras, args.size
    torch.manual_seed(0)
    K = torch.tensor(intrinsics(0.86 * S, 0.86 * S, S / 2 - 0.5, S / 2 - 0.5), dtype=torch.float32)
    K = K.expand(B, C, 3, 3).contiguous()
    T_cam_from_ee = torch.eye(4).expand(B, C, 4, 4).clone()
    T_cam_from_ee[..., 2, 3] = 0.4 + 0.05 * torch.rand(B, C)  # the gripper 0.40-0.45 m in front
    opening = torch.full((B,), 0.8)
    print(f"render_gripper: {B} poses x {C} cameras at {S}x{S}")
    for threads in (1, 2):
        torch.set_num_threads(threads)
        render_gripper(T_cam_from_ee, K, S, S, opening=opening)  # warm-up
        times = []
        for _ in range(args.reps):
            t0 = time.perf_counter()
            out = render_gripper(T_cam_from_ee, K, S, S, opening=opening)
            times.append(time.perf_counter() - t0)
        times.sort()
        print(
            f"  {threads} thread(s): median {times[len(times) // 2] * 1e3:.1f} ms, min {times[0] * 1e3:.1f} ms "
            f"({int(out.mask.sum())} gripper pixels)"
        )


if __name__ == "__main__":
    main()
