"""Throughput of the PyBullet pipeline: demo generation, replay + rendering, and full conversion.

Prints one table row per stage: wall time, frames/s, camera images/s and peak resident memory
(this process; worker processes separately). Example::

    .venv/bin/python scripts/bench_sim.py --task push_button --episodes 4 --workers 2
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path


def _peak_mib(who: int) -> float:
    return resource.getrusage(who).ru_maxrss / 1024.0  # Linux reports KiB


def _cpu_s() -> float:
    """CPU seconds (user + system) of this process and its finished children."""
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="push_button")
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2, help="worker processes of the second conversion")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--images", action="store_true", help="store PNG images instead of AV1 video")
    args = ap.parse_args(argv)

    from converters.pybullet.replay import convert_demos, find_manifests, replay_episode
    from gafsim.record import record_demos

    rows: list[tuple[str, float, float, int, int, float, float]] = []
    with tempfile.TemporaryDirectory(prefix="gaf_bench_") as tmp:
        demos = Path(tmp) / "demos"
        t0, c0 = time.perf_counter(), _cpu_s()
        index = record_demos(args.task, args.episodes, demos, seed=args.seed, progress=False)
        dt, dc = time.perf_counter() - t0, _cpu_s() - c0
        frames = sum(r["num_frames"] for r in index)
        rows.append(("sim (expert + state log)", dt, dc, frames, 0, _peak_mib(resource.RUSAGE_SELF), 0.0))

        manifests = find_manifests([str(demos)])
        t0, c0 = time.perf_counter(), _cpu_s()
        n_img = 0
        n_fr = 0
        for mp in manifests:
            ep = replay_episode(mp)
            n_fr += len(ep["state"])
            n_img += ep["images"].shape[0] * ep["images"].shape[1]
        dt, dc = time.perf_counter() - t0, _cpu_s() - c0
        rows.append(("replay + render only", dt, dc, n_fr, n_img, _peak_mib(resource.RUSAGE_SELF), 0.0))

        for workers in sorted({1, args.workers}):
            out = Path(tmp) / f"ds_w{workers}"
            t0, c0 = time.perf_counter(), _cpu_s()
            convert_demos([str(demos)], out, video=not args.images, workers=workers, progress=False)
            dt, dc = time.perf_counter() - t0, _cpu_s() - c0
            rows.append(
                (
                    f"convert --workers {workers}",
                    dt,
                    dc,
                    n_fr,
                    n_img,
                    _peak_mib(resource.RUSAGE_SELF),
                    _peak_mib(resource.RUSAGE_CHILDREN),
                )
            )

    cams = n_img // max(n_fr, 1)
    print(
        f"\ntask {args.task}, {args.episodes} episodes, {cams} cameras, storage "
        f"{'PNG' if args.images else 'AV1 video'}"
    )
    print("frames/s and images/s per wall second; CPU s counts this process and its workers")
    print(
        f"{'stage':<28}{'wall s':>9}{'CPU s':>8}{'frames':>8}{'frames/s':>10}{'images/s':>10}"
        f"{'peak MiB':>10}{'workers MiB':>13}"
    )
    for name, dt, dc, fr, im, peak, child in rows:
        ims = f"{im / dt:10.1f}" if im else f"{'-':>10}"
        ch = f"{child:13.0f}" if child else f"{'-':>13}"
        print(f"{name:<28}{dt:9.2f}{dc:8.1f}{fr:8d}{fr / dt:10.1f}{ims}{peak:10.0f}{ch}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
