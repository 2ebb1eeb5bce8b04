#!/usr/bin/env python
"""Loading speed of a GAF training sample: LeRobotDataset (as lerobot-train builds it) vs FramePairs.

Builds a synthetic 7-camera 128x128 dataset (AV1 video) in a temporary folder, then times, in one run:

1. ``LeRobotDataset`` with the delta windows lerobot-train gives a GAF policy: every camera at t and
   t+Δt, the packed calibration and the state at t and t+Δt, and an 8-step action chunk;
2. the same through ``gafdata.FramePairs``;
3. (``--naive``) the per-camera-key layout: 14 calibration keys (K and T per camera), all windowed.

Samples are drawn at random, single process, one torch thread (the figure is per core).

    .venv/bin/python scripts/bench_loading.py [--episodes 2] [--frames 100] [--samples 60] [--naive]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("SVT_LOG", "1")

CAMS = ["front_left", "front_right", "wrist", "novel_0", "novel_1", "novel_2", "novel_3"]
ROLES = ["static", "static", "wrist", "novel", "novel", "novel", "novel"]
SIZE = 128
FPS = 10
DT = 8


def synthetic_image(cam: int, frame: int) -> np.ndarray:
    """A smooth moving pattern (video codecs behave as on real scenes, unlike on noise)."""
    y, x = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32)
    r = 127 + 100 * np.sin((x + 3 * frame + 17 * cam) / 11.0)
    g = 127 + 100 * np.cos((y - 2 * frame) / 13.0 + cam)
    b = 127 + 100 * np.sin((x + y + frame) / 17.0)
    cx, cy = 64 + 40 * np.sin(frame / 9 + cam), 64 + 30 * np.cos(frame / 7)
    disk = (x - cx) ** 2 + (y - cy) ** 2 < 15**2
    img = np.stack([r, g, b], -1)
    img[disk] = (250, 250, 40)
    return img.clip(0, 255).astype(np.uint8)


def frame_values(cam: int, frame: int):
    from gafdata.geometry import intrinsics, make_transform

    K = intrinsics(110.0, 110.0, 63.5, 63.5)
    T = make_transform(t=[0.1 * cam, 0.0, 1.0 + 0.001 * frame])
    return K, T


def build_gaf(root: Path, episodes: int, frames: int) -> float:
    from gafdata.writer import CameraSpec, FramePairWriter

    cams = [CameraSpec(n, r, SIZE, SIZE) for n, r in zip(CAMS, ROLES, strict=True)]
    t0 = time.perf_counter()
    with FramePairWriter.create(root, fps=FPS, cameras=cams, source={"kind": "synthetic"}) as w:
        for _ in range(episodes):
            for f in range(frames):
                imgs, Ks, Ts = {}, {}, {}
                for c, name in enumerate(CAMS):
                    imgs[name] = synthetic_image(c, f)
                    Ks[name], Ts[name] = frame_values(c, f)
                state = np.array([0.4 + 0.001 * f, 0, 0.3, 0, 0, 0, 1, 1.0])
                w.add_frame(images=imgs, K=Ks, T_cam_from_world=Ts, state=state, action=state, task="bench")
            w.save_episode()
    return time.perf_counter() - t0


def build_naive(root: Path, episodes: int, frames: int) -> None:
    """The per-camera-key layout: observation.K.<cam> (9) and observation.T.<cam> (16) per camera."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        f"observation.images.{n}": {"dtype": "video", "shape": (SIZE, SIZE, 3), "names": ["h", "w", "c"]}
        for n in CAMS
    }
    for n in CAMS:
        features[f"observation.K.{n}"] = {"dtype": "float32", "shape": (9,), "names": None}
        features[f"observation.T.{n}"] = {"dtype": "float32", "shape": (16,), "names": None}
    features["observation.state"] = {"dtype": "float32", "shape": (8,), "names": None}
    features["action"] = {"dtype": "float32", "shape": (8,), "names": None}
    ds = LeRobotDataset.create("bench/naive", fps=FPS, features=features, root=root)
    for _ in range(episodes):
        for f in range(frames):
            fr = {"task": "bench"}
            for c, n in enumerate(CAMS):
                fr[f"observation.images.{n}"] = synthetic_image(c, f)
                K, T = frame_values(c, f)
                fr[f"observation.K.{n}"] = K.reshape(9).astype(np.float32)
                fr[f"observation.T.{n}"] = T.reshape(16).astype(np.float32)
            fr["observation.state"] = np.array([0.4, 0, 0.3, 0, 0, 0, 1, 1.0], np.float32)
            fr["action"] = fr["observation.state"]
            ds.add_frame(fr)
        ds.save_episode()
    ds.finalize()


def time_samples(get, n: int, length: int, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, length, n)
    get(int(idx[0]))  # warm-up: opens decoders, loads columns
    t0 = time.perf_counter()
    for i in idx[1:]:
        get(int(i))
    return (n - 1) / (time.perf_counter() - t0)


def lerobot_windows(keys: list[str]) -> dict[str, list[float]]:
    windows = {k: [0.0, DT / FPS] for k in keys}
    windows["action"] = [i / FPS for i in range(DT)]
    return windows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--samples", type=int, default=60)
    ap.add_argument("--naive", action="store_true", help="also time the per-camera-key layout")
    ap.add_argument("--keep", type=Path, default=None, help="build into this folder and keep it")
    args = ap.parse_args()

    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from gafdata import FramePairs

    torch.set_num_threads(1)
    work = Path(tempfile.mkdtemp(prefix="gaf-bench-"))
    try:
        root = args.keep or work / "gaf"
        if not root.exists():
            build_s = build_gaf(root, args.episodes, args.frames)
            n_frames = args.episodes * args.frames
            print(
                f"built {root}: {n_frames} frames x 7 cameras in {build_s:.1f} s "
                f"({n_frames / build_s:.1f} frames/s)"
            )
        keys = [f"observation.images.{n}" for n in CAMS] + ["observation.calibration", "observation.state"]
        lr = LeRobotDataset("bench/gaf", root=root, delta_timestamps=lerobot_windows(keys))
        backend = lr._video_backend
        rate_lr = time_samples(lr.__getitem__, args.samples, len(lr))
        fp = FramePairs(root, action_chunk=DT)
        rate_fp = time_samples(fp.__getitem__, args.samples, len(fp))
        rows = [("LeRobotDataset, gaf layout (1 packed calibration key)", rate_lr)]
        if args.naive:
            naive = work / "naive"
            build_naive(naive, args.episodes, args.frames)
            nkeys = [f"observation.images.{n}" for n in CAMS] + ["observation.state"]
            nkeys += [f"observation.{m}.{n}" for n in CAMS for m in ("K", "T")]
            lrn = LeRobotDataset("bench/naive", root=naive, delta_timestamps=lerobot_windows(nkeys))
            rows.append(
                (
                    "LeRobotDataset, naive layout (14 calibration keys)",
                    time_samples(lrn.__getitem__, args.samples, len(lrn)),
                )
            )
        rows.append(("gafdata.FramePairs", rate_fp))
        print(
            f"\n7 cameras {SIZE}x{SIZE}, AV1, frames t and t+{DT}, 8-step action chunk; 1 torch thread; "
            f"LeRobot video backend: {backend}"
        )
        print(f"{'loader':<56} {'samples/s':>10}")
        for name, rate in rows:
            print(f"{name:<56} {rate:>10.1f}")
        print(
            f"\nFramePairs / LeRobotDataset (gaf layout): {rate_fp / rate_lr:.1f}x   "
            f"goal: LeRobotDataset >= 30/s, FramePairs >= 3x"
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
