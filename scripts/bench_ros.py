"""Benchmark of the ROS/MCAP converter on a generated 3-camera 640x480 JPEG recording.

Prints one table: frames/s (one frame = one synchronised 3-camera set) and peak memory (max RSS of a
separate process per row) of

- ``limit``: just reading the camera topics and decoding the same images with the same libraries
  (rosbags CDR deserialiser + OpenCV, same thread count): the physical limit of any converter;
- ``pipeline``: our two passes (stamps, TF, sync, calibration; then decoding the selected images),
  without the dataset writer;
- ``convert``: the whole ``gafdata convert`` (LeRobot writer; ``video`` = AV1, ``images`` = PNG),
  optionally resized;
- ``writer only``: the dataset writer fed the same number of ready frames (what the writer costs);
- each for the 1x recording and for one ``--scale`` times longer (peak memory should stay flat).

Times exclude interpreter start and imports (a fixed cost of a few seconds, not throughput).

Usage: ``.venv/bin/python scripts/bench_ros.py [--frames 600] [--scale 5] [--workers 2]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
W, H, CAMS = 640, 480, ("front", "side", "wrist")


def generate(path: Path, frames: int, fps: int = 30) -> None:
    """A ROS 2 bag folder (mcap storage): 3 JPEG cameras at ``fps``, CameraInfo, TF at 100 Hz, joints."""
    import cv2
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    sys.path.insert(0, str(ROOT / "tests"))
    from ros_recordings import _tfs, build

    from gafdata.geometry import make_transform, rotvec_to_matrix

    ts = get_typestore(Stores.ROS2_HUMBLE)
    t0 = 1_700_000_000_000_000_000
    period = int(1e9 / fps)
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:H, 0:W]
    base = np.stack([(xx * 255 // W), (yy * 255 // H), ((xx + yy) * 127 // (W + H))], axis=-1).astype(
        np.uint8
    )
    noise = rng.integers(0, 40, (H, W, 3), dtype=np.uint8)
    K = [500.0, 0, 319.5, 0, 500.0, 239.5, 0, 0, 1]
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conn = {}

        def put(topic: str, typ: str, t: int, fields: dict) -> None:
            if topic not in conn:
                conn[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conn[topic], t, ts.serialize_cdr(build(ts, typ, fields), typ))

        statics = [
            _tfs("world", "base_link", make_transform(np.eye(3), [0, 0, 0]), 0),
            _tfs("world", "front_cam", make_transform(rotvec_to_matrix([2.0, 0, 0]), [1, 0, 1]), 0),
            _tfs("world", "side_cam", make_transform(rotvec_to_matrix([0, 2.0, 0]), [0, 1, 1]), 0),
            _tfs("ee_link", "wrist_cam", make_transform(np.eye(3), [0, 0, 0.05]), 0),
        ]
        put("/tf_static", "tf2_msgs/msg/TFMessage", t0 - 10**8, {"transforms": statics})
        n_tf = int(frames / fps * 100) + 40
        events = []
        for i in range(n_tf):
            t = t0 - 2 * 10**8 + i * 10**7
            T = make_transform(rotvec_to_matrix([np.pi, 0, 0.1 * i / 100]), [0.4 + 0.001 * i / 100, 0, 0.3])
            events.append((t, "tf", T))
        for k in range(frames):
            events.append((t0 + k * period, "img", k))
        events.sort(key=lambda e: e[0])
        for t, kind, payload in events:
            if kind == "tf":
                put(
                    "/tf",
                    "tf2_msgs/msg/TFMessage",
                    t,
                    {"transforms": [_tfs("base_link", "ee_link", payload, t)]},
                )
                put(
                    "/joint_states",
                    "sensor_msgs/msg/JointState",
                    t + 1,
                    {
                        "header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}},
                        "name": ["j1", "finger_joint"],
                        "position": [0.0, 0.02],
                    },
                )
                continue
            k = payload
            for c, cam in enumerate(CAMS):
                img = np.roll(base, 4 * k + 50 * c, axis=1) + noise
                _ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
                st = t + int(rng.integers(-2_000_000, 2_000_000))
                hdr = {"stamp": {"sec": st // 10**9, "nanosec": st % 10**9}, "frame_id": f"{cam}_cam"}
                put(f"/{cam}/image_raw/compressed", "sensor_msgs/msg/CompressedImage", st + 5_000_000,
                    {"header": hdr, "format": "jpeg", "data": jpg.reshape(-1)})  # fmt: skip
                if k % 30 == 0:
                    put(f"/{cam}/camera_info", "sensor_msgs/msg/CameraInfo", st + 5_000_001,
                        {"header": hdr, "width": W, "height": H, "k": K, "d": [0.0] * 5,
                         "distortion_model": "plumb_bob"})  # fmt: skip


def mapping_yaml(path: Path, fps: int, resize: tuple[int, int] | None) -> Path:
    import yaml

    cams = {}
    for cam in CAMS:
        d = {"topic": f"/{cam}/image_raw/compressed", "info": f"/{cam}/camera_info"}
        d["role"] = "wrist" if cam == "wrist" else "static"
        if resize:
            d["resize"] = list(resize)
        cams[cam] = d
    m = {
        "fps": fps, "world_frame": "world", "ee_frame": "ee_link", "joints": "/joint_states",
        "gripper": {"joint": "finger_joint", "min": 0.0, "max": 0.04}, "reference_camera": "front",
        "cameras": cams,
    }  # fmt: skip
    path.write_text(yaml.safe_dump(m))
    return path


# ── the measured modes (each runs in its own process) ──────────────────
def mode_limit(bag: str, workers: int) -> int:
    """Read every camera message and decode it (same deserialiser + OpenCV), in ``workers`` threads."""
    from concurrent.futures import ThreadPoolExecutor

    import cv2

    from converters.ros.sources import open_recording

    topics = [f"/{c}/image_raw/compressed" for c in CAMS]
    n = 0
    with open_recording(bag) as rec, ThreadPoolExecutor(workers) as pool:

        def dec(topic: str, raw: bytes) -> int:
            msg = rec.decode(topic, raw)
            img = cv2.cvtColor(cv2.imdecode(msg.data, cv2.IMREAD_UNCHANGED), cv2.COLOR_BGR2RGB)
            return img.shape[0]

        futs = []
        for topic, _t, raw in rec.messages(topics):
            futs.append(pool.submit(dec, topic, bytes(raw)))
            if len(futs) > 8 * workers:
                n += sum(f.result() > 0 for f in futs)
                futs = []
        n += sum(f.result() > 0 for f in futs)
    return n // len(CAMS)


def mode_pipeline(bag: str, mapping: str, workers: int) -> int:
    from converters.ros.conversion import iter_frames, plan_input

    plan = plan_input(bag, mapping, {})
    return sum(1 for _e, _f, imgs in iter_frames(plan, workers) if imgs is not None)


def mode_convert(bag: str, mapping: str, workers: int, video: bool, out: str) -> int:
    from gafdata.cli import main

    args = ["convert", bag, "--mapping", mapping, "--out", out, "--workers", str(workers)]
    if not video:
        args.append("--images")
    rc = main(args)
    if rc:
        raise SystemExit(rc)
    info = json.loads((Path(out) / "meta" / "info.json").read_text())
    return int(info["total_frames"])


def mode_writer(bag: str, frames: int, video: bool, out: str, size: tuple[int, int]) -> int:
    """The dataset writer alone, fed ``frames`` ready frames: the recording's first 30 frame sets,
    decoded (and resized) before the clock starts and then cycled, so the content is the same."""
    import cv2

    from converters.ros.sources import open_recording
    from gafdata.writer import CameraSpec, FramePairWriter

    w, h = size
    sets: list[dict[str, np.ndarray]] = []
    cur: dict[str, np.ndarray] = {}
    with open_recording(bag) as rec:
        for topic, _t, raw in rec.messages([f"/{c}/image_raw/compressed" for c in CAMS]):
            cam = topic.split("/")[1]
            img = cv2.cvtColor(
                cv2.imdecode(rec.decode(topic, raw).data, cv2.IMREAD_UNCHANGED), cv2.COLOR_BGR2RGB
            )
            cur[cam] = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA) if (w, h) != (W, H) else img
            if len(cur) == len(CAMS):
                sets.append(cur)
                cur = {}
            if len(sets) == 30:
                break
    cams = [CameraSpec(c, "wrist" if c == "wrist" else "static", w, h) for c in CAMS]
    K = np.array([[500.0, 0, w / 2 - 0.5], [0, 500.0, h / 2 - 0.5], [0, 0, 1]])
    state = np.array([0, 0, 0, 0, 0, 0, 1, 0], np.float32)
    global _T_START
    _T_START = time.perf_counter()
    with FramePairWriter.create(out, fps=30, cameras=cams, video=video) as wr:
        for k in range(frames):
            wr.add_frame(
                sets[k % len(sets)], {c: K for c in CAMS}, {c: np.eye(4) for c in CAMS}, state, state, "b"
            )
        wr.save_episode()
    return frames


_T_START: float | None = None


def run_mode(argv: list[str]) -> tuple[float, int, float]:
    """``(seconds, frames, peak RSS MiB)`` of one mode in a fresh process."""
    cmd = [sys.executable, __file__, "--_mode", json.dumps(argv)]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}
    )
    out, _ = proc.communicate()
    if proc.returncode:
        raise SystemExit(f"mode {argv} failed with exit code {proc.returncode}")
    res = json.loads(out.decode().strip().splitlines()[-1])
    return res["seconds"], res["frames"], res["peak_mib"]


def _child(argv: list[str]) -> None:
    import resource

    kind, *rest = argv
    # Interpreter start and imports are a fixed cost, not throughput: import before the clock starts.
    import cv2  # noqa: F401

    import converters.ros.conversion
    import converters.ros.sources  # noqa: F401

    if kind in ("convert", "writer"):
        import lerobot.datasets.lerobot_dataset  # noqa: F401

        import gafdata.cli  # noqa: F401
    t = time.perf_counter()
    if kind == "limit":
        n = mode_limit(rest[0], int(rest[1]))
    elif kind == "pipeline":
        n = mode_pipeline(rest[0], rest[1], int(rest[2]))
    elif kind == "writer":
        n = mode_writer(rest[0], int(rest[1]), rest[2] == "video", rest[3], (int(rest[4]), int(rest[5])))
        t = _T_START or t
    else:
        n = mode_convert(rest[0], rest[1], int(rest[2]), rest[3] == "video", rest[4])
    dt = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"seconds": dt, "frames": n, "peak_mib": peak}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=600, help="frames per camera of the 1x recording")
    ap.add_argument("--scale", type=int, default=5, help="length factor of the long recording")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3, help="runs of limit and pipeline (best time kept)")
    ap.add_argument("--fps", type=int, default=30, help="camera and output rate")
    ap.add_argument("--convert", default="video,video@320x240,images", help="writer rows to run (comma list)")
    ap.add_argument(
        "--convert-long", action="store_true", help="also run the writer rows on the long recording"
    )
    ap.add_argument("--writer", default="video", help="writer-only rows (same frames, nothing decoded)")
    ap.add_argument("--tmp", default=None, help="work folder (default: a temporary one)")
    ap.add_argument("--_mode", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._mode:
        _child(json.loads(args._mode))
        return
    tmp = Path(args.tmp or tempfile.mkdtemp(prefix="bench_ros_"))
    tmp.mkdir(parents=True, exist_ok=True)
    rows = []
    for scale in dict.fromkeys((1, args.scale)):
        n = args.frames * scale
        bag = tmp / f"rec_{n}"
        if not bag.exists():
            t = time.perf_counter()
            generate(bag, n, args.fps)
            size = sum(f.stat().st_size for f in bag.iterdir()) / 2**20
            print(
                f"generated {bag} ({n} frames x 3 cameras, {size:.0f} MiB) in {time.perf_counter() - t:.0f} s"
            )
        m_native = mapping_yaml(tmp / "map_native.yaml", args.fps, None)
        todo = [("limit: read + decode", ["limit", str(bag), str(args.workers)])]
        todo.append(("pipeline (no writer)", ["pipeline", str(bag), str(m_native), str(args.workers)]))
        if scale == 1 or args.convert_long:
            for spec in [s for s in args.convert.split(",") if s]:
                kind, _, size_s = spec.partition("@")
                resize = tuple(int(v) for v in size_s.split("x")) if size_s else None
                m = mapping_yaml(tmp / f"map_{size_s or 'native'}.yaml", args.fps, resize)  # type: ignore[arg-type]
                out = tmp / f"out_{n}_{kind}_{size_s or 'native'}"
                if out.exists():
                    import shutil

                    shutil.rmtree(out)
                label = f"convert {kind} {size_s or f'{W}x{H}'}"
                todo.append((label, ["convert", str(bag), str(m), str(args.workers), kind, str(out)]))
            for spec in [s for s in args.writer.split(",") if s]:
                kind, _, size_s = spec.partition("@")
                ww, hh = (int(v) for v in size_s.split("x")) if size_s else (W, H)
                out = tmp / f"writer_{n}_{kind}_{ww}"
                if out.exists():
                    import shutil

                    shutil.rmtree(out)
                label = f"writer only {kind} {ww}x{hh}"
                todo.append((label, ["writer", str(bag), str(n), kind, str(out), str(ww), str(hh)]))
        # The machine is shared: limit and pipeline run alternately --repeat times, best time kept.
        best: dict[str, tuple[float, int, float]] = {}
        for r in range(args.repeat):
            for label, argv in todo[:2]:
                sec, frames, peak = run_mode(argv)
                print(
                    f"  {scale}x {label} (run {r + 1}): {frames} frames in {sec:.1f} s, peak {peak:.0f} MiB"
                )
                old = best.get(label)
                best[label] = (min(sec, old[0]) if old else sec, frames, max(peak, old[2]) if old else peak)
        for label, _argv in todo[:2]:
            sec, frames, peak = best[label]
            rows.append((f"{scale}x", label, frames, sec, frames / sec, peak))
        for label, argv in todo[2:]:
            sec, frames, peak = run_mode(argv)
            rows.append((f"{scale}x", label, frames, sec, frames / sec, peak))
            print(f"  {scale}x {label}: {frames} frames in {sec:.1f} s, peak {peak:.0f} MiB", flush=True)
    limit = {r[0]: r[4] for r in rows if r[1].startswith("limit")}
    print()
    print(f"{'rec':<4} {'mode':<28} {'frames':>7} {'s':>8} {'frames/s':>9} {'% limit':>8} {'peak MiB':>9}")
    for rec, label, frames, sec, fps, peak in rows:
        pct = 100 * fps / limit[rec]
        print(f"{rec:<4} {label:<28} {frames:>7} {sec:>8.1f} {fps:>9.1f} {pct:>7.0f}% {peak:>9.0f}")
    for label in sorted({r[1] for r in rows}):
        peaks = {r[0]: r[5] for r in rows if r[1] == label}
        if len(peaks) == 2:
            a, b = peaks["1x"], peaks[f"{args.scale}x"]
            print(f"peak memory {args.scale}x / 1x, {label}: {b / a:.2f}")
    print(f"(one frame = one 3-camera set; {args.workers} workers; machine: {os.cpu_count()} CPUs)")


if __name__ == "__main__":
    main()
