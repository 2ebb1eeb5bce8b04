"""Benchmark of the ROS/MCAP converter on a generated 3-camera 640x480 JPEG recording.

Prints one table: frames/s (one frame = one synchronised 3-camera set), the share of the limit, CPU
seconds and peak memory (max RSS of a separate process per row) of

- ``limit``: just reading the camera topics and decoding the same images with the same libraries and
  the converter's own decoder (rosbags CDR deserialiser + OpenCV, same thread count): the limit of any
  converter that decodes the images;
- ``pipeline``: our two passes (stamps, TF, sync, calibration; then decoding the selected images),
  without the dataset writer;
- ``convert``: the whole ``gafdata convert`` (``video`` = H.264, the default; ``video:copy`` = the
  recorded JPEG frames copied, nothing decoded but every 6th frame for the stats;
  ``video:libsvtav1`` = LeRobot's AV1; ``images`` = PNG), optionally resized (``video@320x240``);
- ``writer only``: the dataset writer fed the same number of ready frames (what the writer costs);
- the ``--long`` conversions again on a ``--scale`` times longer recording: peak memory should stay flat.

Every mode runs once per round for ``--repeat`` rounds, alternating, and keeps its best time, so a
shared machine's load falls on all of them alike. Times exclude interpreter start and imports (a fixed
cost of a few seconds, not throughput).

Usage: ``.venv/bin/python scripts/bench_ros.py [--frames 600] [--scale 5] [--workers 2] [--repeat 2]``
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
    base = np.stack([(xx * 255 // W), (yy * 255 // H), ((xx + yy) * 127 // (W + H))], axis=-1).astype(np.uint8)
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
    """Read every camera message and decode it with the converter's own decoder (rosbags' CDR
    deserialiser + OpenCV), in ``workers`` threads with a sliding window of work in flight."""
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    from converters.ros.messages import decode_image
    from converters.ros.sources import open_recording

    topics = [f"/{c}/image_raw/compressed" for c in CAMS]
    n = 0
    with open_recording(bag) as rec, ThreadPoolExecutor(workers) as pool:

        def dec(topic: str, raw: bytes) -> int:
            return decode_image(rec.decode(topic, raw), "compressed_image").shape[0]

        window: deque = deque()
        for topic, _t, raw in rec.messages(topics):
            window.append(pool.submit(dec, topic, bytes(raw)))
            if len(window) > 8 * workers:
                n += window.popleft().result() > 0
        n += sum(f.result() > 0 for f in window)
    return n // len(CAMS)


def mode_costs(bag: str, n: int = 60) -> None:
    """CPU ms per 640x480 image of each step, one thread, on ``n`` frames of the front camera (process
    CPU time, so a loaded machine does not inflate it)."""
    import resource
    from fractions import Fraction

    import av
    import cv2
    from lerobot.datasets.compute_stats import RunningQuantileStats, auto_downsample_height_width
    from PIL import Image

    from converters.ros.messages import decode_image
    from converters.ros.sources import open_recording
    from gafdata.video import encoder_config, jpeg_layout

    cv2.setNumThreads(1)
    av.logging.set_level(av.logging.ERROR)

    def cpu() -> float:
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime

    rows: list[tuple[str, float]] = []

    def timed(label: str, fn, items: list) -> list:
        out = [fn(x) for x in items]  # the outputs feed the next step; the timed pass is the second
        c = cpu()
        for x in items:
            fn(x)
        rows.append((label, (cpu() - c) / len(items) * 1e3))
        return out

    with open_recording(bag) as rec:
        raws = []
        for _topic, _t, raw in rec.messages(["/front/image_raw/compressed"]):
            raws.append(bytes(raw))
            if len(raws) == n:
                break
        topic = "/front/image_raw/compressed"
        msgs = timed("deserialise the message (rosbags CDR)", lambda r: rec.decode(topic, r), raws)
    timed("check the JPEG header (--vcodec copy)", lambda m: jpeg_layout(m.data), msgs)
    imgs = timed("JPEG decode to RGB (OpenCV, the limit's decode)", lambda m: decode_image(m, "compressed_image"), msgs)
    yuv = timed("RGB -> I420 (OpenCV, gaf's encoder)", lambda im: cv2.cvtColor(im, cv2.COLOR_RGB2YUV_I420), imgs)
    timed(
        "RGB -> PIL -> VideoFrame (LeRobot's encoder)",
        lambda im: av.VideoFrame.from_image(Image.fromarray(im)).reformat(format="yuv420p"),
        imgs,
    )
    chw = [im.transpose(2, 0, 1) for im in imgs]
    small = timed("stats subsample (every 4th pixel)", auto_downsample_height_width, chw)
    timed("stats: 256-bin counts (gaf's encoder)", lambda x: [np.bincount(c.ravel(), minlength=256) for c in x], small)
    stats = RunningQuantileStats()
    for x in small:  # the histogram's range settles on the first frames
        stats.update(x.transpose(1, 2, 0).reshape(-1, 3))
    timed(
        "stats: 5000-bin running histogram (LeRobot's encoder)",
        lambda x: stats.update(x.transpose(1, 2, 0).reshape(-1, 3)),
        small,
    )
    for codec in ("h264", "libsvtav1"):
        cfg = encoder_config(codec)
        with tempfile.TemporaryDirectory() as d:
            container = av.open(f"{d}/v.mp4", "w")
            stream = container.add_stream(cfg.vcodec, 30, options=cfg.get_codec_options(1, as_strings=True))
            stream.pix_fmt, stream.width, stream.height = "yuv420p", W, H
            stream.time_base = Fraction(1, 30)
            c = cpu()
            for k, planes in enumerate(yuv):
                frame = av.VideoFrame.from_ndarray(planes, format="yuv420p")
                frame.pts = k
                for packet in stream.encode(frame):
                    container.mux(packet)
            for packet in stream.encode():
                container.mux(packet)
            container.close()
            what = f"{cfg.vcodec} preset {cfg.preset} crf {cfg.crf} g {cfg.g}, 1 thread"
            rows.append((f"encode I420 ({what})", (cpu() - c) / len(yuv) * 1e3))
    print(f"CPU ms per {W}x{H} image, one thread, {n} frames:")
    for label, ms in rows:
        print(f"  {label:<62} {ms:7.2f}")


def mode_pipeline(bag: str, mapping: str, workers: int) -> int:
    from converters.ros.conversion import iter_frames, plan_input

    plan = plan_input(bag, mapping, {})
    return sum(1 for _e, _f, imgs in iter_frames(plan, workers) if imgs is not None)


def mode_convert(bag: str, mapping: str, workers: int, storage: str, out: str) -> int:
    """``gafdata convert``; ``storage`` is ``images`` or a video codec."""
    from gaf.cli import main

    args = ["convert", bag, "--mapping", mapping, "--out", out, "--workers", str(workers)]
    args += ["--images"] if storage == "images" else ["--vcodec", storage]
    rc = main(args)
    if rc:
        raise SystemExit(rc)
    info = json.loads((Path(out) / "meta" / "info.json").read_text())
    return int(info["total_frames"])


def mode_writer(bag: str, frames: int, storage: str, out: str, size: tuple[int, int]) -> int:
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
            img = cv2.cvtColor(cv2.imdecode(rec.decode(topic, raw).data, cv2.IMREAD_UNCHANGED), cv2.COLOR_BGR2RGB)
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
    video = storage != "images"
    with FramePairWriter.create(out, fps=30, cameras=cams, video=video, vcodec=storage if video else "h264") as wr:
        for k in range(frames):
            wr.add_frame(sets[k % len(sets)], {c: K for c in CAMS}, {c: np.eye(4) for c in CAMS}, state, state, "b")
        wr.save_episode()
    return frames


_T_START: float | None = None


def run_mode(argv: list[str]) -> dict[str, float]:
    """``seconds``, ``frames``, ``cpu_s`` (user + system), ``peak_mib`` (max RSS) and ``base_mib``
    (RSS after the imports, before the clock starts) of one mode in a fresh process."""
    cmd = [sys.executable, __file__, "--_mode", json.dumps(argv)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    out, _ = proc.communicate()
    if proc.returncode:
        raise SystemExit(f"mode {argv} failed with exit code {proc.returncode}")
    return json.loads(out.decode().strip().splitlines()[-1])


def _rss_mib() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def _child(argv: list[str]) -> None:
    import resource

    kind, *rest = argv
    if kind == "costs":
        mode_costs(rest[0])
        return
    # Interpreter start and imports are a fixed cost, not throughput: import before the clock starts.
    import cv2  # noqa: F401

    import converters.ros.conversion
    import converters.ros.sources  # noqa: F401

    if kind in ("convert", "writer"):
        import av  # noqa: F401
        import lerobot.datasets.lerobot_dataset  # noqa: F401

        import gaf.cli  # noqa: F401
        import gafdata.video  # noqa: F401
    base = _rss_mib()
    t = time.perf_counter()
    c0 = resource.getrusage(resource.RUSAGE_SELF)
    if kind == "limit":
        n = mode_limit(rest[0], int(rest[1]))
    elif kind == "pipeline":
        n = mode_pipeline(rest[0], rest[1], int(rest[2]))
    elif kind == "writer":
        n = mode_writer(rest[0], int(rest[1]), rest[2], rest[3], (int(rest[4]), int(rest[5])))
        t = _T_START or t
    else:
        n = mode_convert(rest[0], rest[1], int(rest[2]), rest[3], rest[4])
    dt = time.perf_counter() - t
    c1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
    peak = c1.ru_maxrss / 1024
    print(json.dumps({"seconds": dt, "frames": n, "cpu_s": cpu, "peak_mib": peak, "base_mib": base}))


def _spec(spec: str) -> tuple[str, tuple[int, int] | None, str]:
    """``video``, ``video:libsvtav1``, ``video@320x240``, ``images`` -> (storage, resize, label)."""
    head, _, size_s = spec.partition("@")
    kind, _, codec = head.partition(":")
    if kind not in ("video", "images"):
        raise SystemExit(f"--convert/--writer: {spec!r}: write video[:CODEC][@WxH] or images[@WxH]")
    storage = "images" if kind == "images" else (codec or "h264")
    resize: tuple[int, int] | None = None
    if size_s:
        w, h = (int(v) for v in size_s.split("x"))
        resize = (w, h)
    size = f"{resize[0]}x{resize[1]}" if resize else f"{W}x{H}"
    what = {"images": "PNG images", "copy": "JPEG copied"}.get(storage, f"{storage} video")
    return storage, resize, f"{what} {size}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=600, help="frames per camera of the 1x recording")
    ap.add_argument("--scale", type=int, default=5, help="length factor of the long recording")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=2, help="rounds over every mode (best time kept)")
    ap.add_argument("--fps", type=int, default=30, help="camera and output rate")
    ap.add_argument(
        "--convert",
        default="video,video:copy,video:libsvtav1",
        help="conversions to run: video[:CODEC][@WxH] or images[@WxH], comma-separated (CODEC: h264 = the "
        "default, copy, hevc, libsvtav1)",
    )
    ap.add_argument("--long", default="video,video:copy", help="conversions also run on the --scale x recording")
    ap.add_argument("--writer", default="", help="writer-only rows (same frames, nothing decoded), same syntax")
    ap.add_argument("--tmp", default=None, help="work folder (default: a temporary one)")
    ap.add_argument("--costs", action="store_true", help="also print the CPU cost of each step per image (one thread)")
    ap.add_argument("--_mode", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._mode:
        _child(json.loads(args._mode))
        return
    import shutil

    load = os.getloadavg()[0]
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
            print(f"generated {bag} ({n} frames x 3 cameras, {size:.0f} MiB) in {time.perf_counter() - t:.0f} s")
        m_native = mapping_yaml(tmp / "map_native.yaml", args.fps, None)
        todo = [("limit: read + decode", ["limit", str(bag), str(args.workers)])]
        todo.append(("pipeline, no writer", ["pipeline", str(bag), str(m_native), str(args.workers)]))
        specs = [s for s in args.convert.split(",") if s] if scale == 1 else [s for s in args.long.split(",") if s]
        for spec in specs:
            storage, resize, label = _spec(spec)
            tag = f"{storage}_{resize[0]}x{resize[1]}" if resize else storage
            m = mapping_yaml(tmp / f"map_{tag}.yaml", args.fps, resize)
            out = tmp / f"out_{n}_{tag}"
            todo.append((f"convert, {label}", ["convert", str(bag), str(m), str(args.workers), storage, str(out)]))
        for spec in [s for s in args.writer.split(",") if s and scale == 1]:
            storage, resize, label = _spec(spec)
            if storage == "copy":
                raise SystemExit("--writer: the writer alone has no recorded JPEG to copy")
            ww, hh = resize or (W, H)
            out = tmp / f"writer_{n}_{storage}_{ww}x{hh}"
            todo.append((f"writer only, {label}", ["writer", str(bag), str(n), storage, str(out), str(ww), str(hh)]))
        # The machine is shared: every mode runs once per round, --repeat rounds, best time kept.
        best: dict[str, dict[str, float]] = {}
        for r in range(args.repeat):
            for label, argv in todo:
                if argv[0] in ("convert", "writer"):
                    shutil.rmtree(argv[5] if argv[0] == "convert" else argv[4], ignore_errors=True)
                res = run_mode(argv)
                print(
                    f"  {scale}x {label} (round {r + 1}): {res['frames']} frames in {res['seconds']:.1f} s "
                    f"({res['cpu_s']:.1f} CPU s), peak {res['peak_mib']:.0f} MiB",
                    flush=True,
                )
                old = best.get(label)
                if old is None or res["seconds"] < old["seconds"]:
                    best[label] = {**res, "peak_mib": max(res["peak_mib"], old["peak_mib"] if old else 0.0)}
                else:
                    old["peak_mib"] = max(old["peak_mib"], res["peak_mib"])
        for label, _argv in todo:
            rows.append((f"{scale}x", label, best[label]))
    limit = {r[0]: r[2] for r in rows if r[1].startswith("limit")}
    print()
    print(f"{'rec':<4} {'mode':<32} {'frames':>6} {'s':>6} {'frames/s':>8} {'% limit':>7} {'CPU s':>6} {'peak MiB':>8}")
    for rec, label, res in rows:
        fps = res["frames"] / res["seconds"]
        pct = 100 * fps / (limit[rec]["frames"] / limit[rec]["seconds"])
        print(
            f"{rec:<4} {label:<32} {res['frames']:>6.0f} {res['seconds']:>6.1f} {fps:>8.1f} {pct:>6.0f}% "
            f"{res['cpu_s']:>6.1f} {res['peak_mib']:>8.0f}"
        )
    for label in dict.fromkeys(r[1] for r in rows):
        got = {r[0]: r[2] for r in rows if r[1] == label}
        if len(got) == 2:
            a, b = got["1x"], got[f"{args.scale}x"]
            print(
                f"peak memory {args.scale}x / 1x, {label}: {b['peak_mib'] / a['peak_mib']:.2f} "
                f"({b['peak_mib']:.0f} / {a['peak_mib']:.0f} MiB; above the imports: "
                f"{b['peak_mib'] - b['base_mib']:.0f} / {a['peak_mib'] - a['base_mib']:.0f} MiB)"
            )
    if args.costs:
        print()
        subprocess.run(
            [sys.executable, __file__, "--_mode", json.dumps(["costs", str(tmp / f"rec_{args.frames}")])],
            cwd=ROOT,
            env={**os.environ, "PYTHONPATH": str(ROOT), "SVT_LOG": "1"},
            check=True,
        )
    print(
        f"(one frame = one 3-camera set; {args.workers} workers; {os.cpu_count()} CPUs; "
        f"load average {load:.1f} at the start, {os.getloadavg()[0]:.1f} at the end)"
    )


if __name__ == "__main__":
    main()
