"""Serial against ``--engine ray`` conversion of N recordings, the costs behind it, and a 1,000-recording estimate.

Records N PyBullet demos (one episode each), then times, each in a fresh process as a user runs it:

- ``gafdata convert EP1..EPN --images`` (serial) and the same with 1 recording: their difference gives
  the serial cost per recording ``c`` and the fixed cost ``F`` (imports, dataset set-up);
- the serial engine with ``--workers W`` (PyBullet replays in W local processes, one writer);
- the same conversion with ``--engine ray --workers W`` (a local instance), with the engine's own step
  timings: Ray start ``S``, each task's wall time (the first task of each worker also imports LeRobot:
  its extra time is the warm-up ``U``; the others give the per-recording task time ``t``), the merge;
- Ray's per-task overhead ``o``: the round trip of an empty task on the same instance;
- LeRobot's merge (``aggregate_datasets``) of N and of 4N one-recording shards, fitted as
  ``M(n) = a n + b n^2``: ``b`` near 0 says the merge costs the same per shard at any count.

Then prints ``T_ray(R, C) = S + U + ceil(R / C) (t + o) + M(ceil(R / G)) + M(G)`` (the two-level merge of
:mod:`gaf.ray_engine`: G = min(C, ceil(sqrt(R))) groups joined at once, then the groups; one level,
``M(R)``, below 16 shards) and ``T_serial(R) = F + R c`` for R = 1,000 recordings on C = 64 cores, with
the measured numbers. Usage::

    .venv/bin/python scripts/bench_ray_convert.py [--recordings 8] [--workers 2] [--size 64] [--novel 1]
"""

from __future__ import annotations

import time

PROCESS_START = time.time()  # before the heavy imports: a child's wall time counts them, as the CLI's does

import argparse  # noqa: E402
import contextlib  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import os  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _env() -> dict[str, str]:
    """The children's environment: compiled bytecode reused (a user's installed environment has it)."""
    env = dict(os.environ)
    if env.pop("PYTHONDONTWRITEBYTECODE", None) and not env.get("PYTHONPYCACHEPREFIX"):
        env["PYTHONPYCACHEPREFIX"] = str(Path.home() / ".cache" / "gaf" / "pycache")
    return env


def _timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, env=_env(), capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"bench: {' '.join(cmd[:4])} ... failed:\n{proc.stderr[-3000:]}")
    return time.perf_counter() - t0


def child_ray(result: Path, workers: int, storage: list[str], inputs: list[str]) -> int:
    """``--engine ray`` in this process: the engine's step timings, then the empty-task round trip."""
    import ray

    import converters.pybullet as pybullet
    from converters.pybullet.cli import options_from_args
    from gaf.cli import build_parser
    from gaf.ray_engine import convert_with_ray, start_ray, stop_ray

    out = Path(result).with_suffix(".ds")
    argv = ["convert", *inputs, "--out", str(out), "--engine", "ray", "--workers", str(workers), *storage]
    args = build_parser().parse_args(argv)
    t: dict[str, Any] = {}
    t0 = time.perf_counter()
    start_ray(None, workers)
    t["ray_init_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    import lerobot.datasets.aggregate  # noqa: F401  (the merge's import, timed apart from the merge)

    t["driver_import_s"] = time.perf_counter() - t0
    convert_with_ray(pybullet, inputs, args.out, options_from_args(args), workers=args.workers, timings=t)
    t["wall_to_merged_s"] = time.time() - PROCESS_START

    @ray.remote(num_cpus=1)
    def empty() -> None:
        return None

    ray.get([empty.remote() for _ in range(4 * workers)])  # workers up
    t0 = time.perf_counter()
    for _ in range(50):
        ray.get(empty.remote())
    t["task_round_trip_s"] = (time.perf_counter() - t0) / 50
    t0 = time.perf_counter()
    ray.get([empty.remote() for _ in range(500)])
    t["task_throughput_s"] = (time.perf_counter() - t0) / 500
    t0 = time.perf_counter()
    stop_ray()
    t["ray_stop_s"] = time.perf_counter() - t0
    Path(result).write_text(json.dumps(t))
    return 0


def merge_times(shard_root: Path, counts: list[int], tmp: Path) -> dict[int, float]:
    """Seconds LeRobot's merge takes for ``n`` copies of one shard dataset, for each ``n`` in ``counts``."""
    from gafdata.shards import ShardDataset, merge_shards

    with contextlib.redirect_stderr(io.StringIO()):  # LeRobot's progress bars
        merge_shards([ShardDataset("warm-up", shard_root)], tmp / "merged_warmup", [str(shard_root)], False)
    out: dict[int, float] = {}
    for n in counts:
        t0 = time.perf_counter()
        copies = [ShardDataset(f"copy {i}", shard_root) for i in range(n)]
        with contextlib.redirect_stderr(io.StringIO()):
            merge_shards(copies, tmp / f"merged_{n}", [str(shard_root)], False)
        out[n] = time.perf_counter() - t0
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recordings", type=int, default=8, help="N: demo recordings to convert (default 8)")
    ap.add_argument("--workers", type=int, default=2, help="W: CPUs of the local Ray instance (default 2)")
    ap.add_argument("--size", type=int, default=64, help="camera width and height in pixels (default 64)")
    ap.add_argument("--novel", type=int, default=1, help="novel-view cameras besides the 3 of the rig (default 1)")
    ap.add_argument("--video", action="store_true", help="store AV1 video (the default storage) instead of PNG")
    ap.add_argument(
        "--target", type=int, nargs=2, default=[1000, 64], metavar=("R", "C"), help="estimate for R recordings, C cores"
    )
    ap.add_argument("--child-ray", type=Path, default=None, help=argparse.SUPPRESS)
    ap.add_argument("inputs", nargs="*", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    storage = [] if args.video else ["--images"]
    if args.child_ray:
        return child_ray(args.child_ray, args.workers, storage, args.inputs)
    if args.recordings < 2:
        raise SystemExit("bench: --recordings must be at least 2 (the serial cost per recording is a difference)")

    from gafsim.record import record_demos

    n, w = args.recordings, args.workers
    with tempfile.TemporaryDirectory(prefix="gaf_bench_ray_") as tmp_name:
        tmp = Path(tmp_name)
        size = {"width": args.size, "height": args.size, "n_novel": args.novel}
        record_demos("push_button", n, tmp / "demos", seed=0, progress=False, **size)
        eps = [str(p) for p in sorted((tmp / "demos").glob("episode_*"))]
        frames = sum(json.loads((Path(e) / "scene.json").read_text())["num_frames"] for e in eps)
        cli = [sys.executable, "-m", "gaf.cli", "convert"]
        m: dict[str, Any] = {"frames": frames}
        m["serial_s"] = _timed([*cli, *eps, "--out", str(tmp / "serial"), *storage])
        m["one_s"] = _timed([*cli, eps[0], "--out", str(tmp / "one"), *storage])
        m["pool_s"] = _timed([*cli, *eps, "--out", str(tmp / "pool"), *storage, "--workers", str(w)])
        child = [sys.executable, str(Path(__file__).resolve()), "--child-ray", str(tmp / "ray.json")]
        child += ["--workers", str(w)]
        _timed([*child, *([] if storage else ["--video"]), "--", *eps])
        m["ray"] = json.loads((tmp / "ray.json").read_text())
        m["merges"] = merge_times(tmp / "one", [n, 4 * n], tmp)
    _print(args, m)
    return 0


def _model(args: argparse.Namespace, m: dict[str, Any]) -> dict[str, Any]:
    """The costs behind the measured times and the estimate for ``--target`` (module docstring)."""
    from gaf.ray_engine import TREE_MERGE_FROM

    n, w, r = args.recordings, args.workers, m["ray"]
    k: dict[str, Any] = {"ray_wall": r["wall_to_merged_s"] + r["ray_stop_s"]}
    k["fixed"] = r["ray_init_s"] + r["driver_import_s"]
    cold, warm = r["task_s"][:w], r["task_s"][w:] or r["task_s"]
    k["t"] = statistics.median(warm)
    k["U"] = max(0.0, statistics.mean(cold) - k["t"])
    k["c"] = (m["serial_s"] - m["one_s"]) / (n - 1)
    k["F"] = m["one_s"] - k["c"]
    k["o"] = r["task_round_trip_s"]
    (n1, m1), (n2, m2) = sorted(m["merges"].items())
    k["b"] = max(0.0, (m2 / n2 - m1 / n1) / (n2 - n1))  # M(n) = a n + b n^2 through both points
    k["a"] = m1 / n1 - k["b"] * n1
    k["merges"] = f"M({n1}) = {m1:.1f} s, M({n2}) = {m2:.1f} s"
    big_r, big_c = args.target
    k["rounds"] = math.ceil(big_r / big_c)
    k["G"] = min(big_c, math.ceil(math.sqrt(big_r))) if big_r >= TREE_MERGE_FROM else 1
    k["M_one_level"] = k["a"] * big_r + k["b"] * big_r**2
    k["M"] = sum(k["a"] * x + k["b"] * x**2 for x in (math.ceil(big_r / k["G"]), k["G"] if k["G"] > 1 else 0))
    k["T_ray"] = k["fixed"] + k["U"] + k["rounds"] * (k["t"] + k["o"]) + k["M"]
    k["T_serial"] = k["F"] + big_r * k["c"]
    return k


def _speed_up(serial: float, other: float) -> str:
    return f"speed-up x{serial / other:.2f}"


def _print(args: argparse.Namespace, m: dict[str, Any]) -> None:
    """The table, the measured costs and the estimate."""
    k, r, n, w = _model(args, m), m["ray"], args.recordings, args.workers
    print(f"\n{n} PyBullet recordings (push_button, {m['frames']} frames, {3 + args.novel} cameras of "
          f"{args.size}x{args.size}, {'AV1 video' if args.video else 'PNG'}); {os.cpu_count()} CPUs, load average "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}")  # fmt: skip
    rows = [
        ("serial, N recordings", m["serial_s"], ""),
        ("serial, 1 recording", m["one_s"], ""),
        (f"serial engine, --workers {w} (local processes)", m["pool_s"], _speed_up(m["serial_s"], m["pool_s"])),
        (f"ray, N recordings, {w} CPUs", k["ray_wall"], _speed_up(m["serial_s"], k["ray_wall"])),
        ("  of which Ray start + merge import (S)", k["fixed"], ""),
        ("  tasks (all N)", r["tasks_s"], ""),
        ("  merge (aggregate + gaf.json + publish)", r["merge_s"], ""),
    ]
    print(f"{'':<46}{'wall s':>8}")
    for name, secs, note in rows:
        print(f"{name:<46}{secs:8.1f}   {note}".rstrip())
    print(f"per task: {', '.join(f'{x:.1f}' for x in r['task_s'])} s (first {w}: cold workers)")
    print(f"serial cost per recording c = ({m['serial_s']:.1f} - {m['one_s']:.1f}) / {n - 1} = {k['c']:.2f} s; "
          f"fixed F = {k['F']:.1f} s")  # fmt: skip
    print(f"ray task per recording t = {k['t']:.2f} s (median of warm tasks); worker warm-up U = {k['U']:.1f} s")
    print(f"Ray per-task overhead o = {k['o'] * 1e3:.1f} ms round trip ({r['task_throughput_s'] * 1e3:.2f} ms/task "
          f"when {w} CPUs are kept busy)")  # fmt: skip
    print(f"merge M(n) = a n + b n^2: {k['merges']} -> a = {k['a']:.3f} s, b = {k['b']:.2e} s")
    big_r, big_c = args.target
    print(f"\nestimate for R = {big_r} recordings on C = {big_c} cores (this machine's per-core speed):")
    print(f"  T_ray = S + U + ceil(R / C) (t + o) + M(ceil(R / G)) + M(G), G = min(C, ceil(sqrt(R))) = {k['G']}")
    print(f"        = {k['fixed']:.1f} + {k['U']:.1f} + {k['rounds']} x ({k['t']:.2f} + {k['o']:.3f}) + {k['M']:.0f} "
          f"= {k['T_ray']:.0f} s ({k['T_ray'] / 60:.1f} min)")  # fmt: skip
    print(f"        (a one-level merge would take M(R) = {k['M_one_level']:.0f} s)")
    print(f"  T_serial = F + R c = {k['F']:.1f} + {big_r} x {k['c']:.2f} = {k['T_serial']:.0f} s "
          f"({k['T_serial'] / 60:.1f} min); speed-up x{k['T_serial'] / k['T_ray']:.1f}")  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
