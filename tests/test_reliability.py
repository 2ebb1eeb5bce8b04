"""Data loss, crashes and hangs (issue 17, section 1): each test fails on the code before its fix.

1. ``--overwrite`` only ever replaces a gaf dataset, never an input, a folder above one, a file or a
   user's folder, and leaves no ``.NAME.old-PID`` behind.
2. Image headers are checked against the stream and a pixel limit before anything is decoded; a huge
   ``resize`` is refused; decoded memory in flight is bounded.
3. ``--resume`` after SIGKILL never reaches the network and gives the uninterrupted result.
4. Every Hub request times out; Ctrl-C ends a stalled push at once, with nothing committed.
5. Image stamps running backwards are refused (or sorted and reported when only a few are).
6. A failure while finalising aborts (no partial left) and blames the full disk.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from gaf_testing import REPO, tiny_frames
from hub_server import hub_environment
from ros_recordings import Scene, write_mapping, write_mcap_ros2, write_rosbag2

from converters.ros.conversion import CameraPlan, InputPlan, _ImageMaker, _inflight_limit, plan_input
from converters.ros.messages import FrameError, compressed_size
from gaf.cli import main
from gafdata.errors import ConversionError, GafDataError, RecordingError

TOKEN = "hf_gafTestToken0123456789abcdef"


def _last_error(capsys, argv: list[str]) -> tuple[int, str]:
    """Run the CLI; its exit code and its last stderr line (which must be gafdata's one-line error)."""
    rc = main(argv)
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return rc, err.strip().splitlines()[-1]


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


# ── 1. --overwrite ──────────────────────────────────────────────────────
def test_overwrite_never_replaces_an_input_or_a_folder_above_it(tmp_path, capsys):
    scene = Scene(n_frames=8)
    rec = write_rosbag2(scene, tmp_path / "rec")
    m = write_mapping(scene, tmp_path / "m.yaml")
    before = _tree(rec)
    for out, why in ((rec, "is the input"), (tmp_path, "holds the input"), (m, "is the input")):
        rc, line = _last_error(capsys, ["convert", str(rec), "--mapping", str(m), "--out", str(out), "--overwrite"])
        assert rc == 1 and line.startswith("gafdata convert: error:") and why in line, line
    assert _tree(rec) == before and m.is_file()


def test_overwrite_only_replaces_a_gaf_dataset(tmp_path, capsys):
    from gaf.hub import pull_dataset

    scene = Scene(n_frames=8)
    rec = write_mcap_ros2(scene, tmp_path / "r.mcap")
    m = write_mapping(scene, tmp_path / "m.yaml")
    thesis = tmp_path / "work"
    thesis.mkdir()
    (thesis / "thesis.txt").write_text("three years")
    notes = tmp_path / "notes.txt"
    notes.write_text("keep me")
    for out in (thesis, notes):
        rc, line = _last_error(capsys, ["convert", str(rec), "--mapping", str(m), "--out", str(out), "--overwrite"])
        assert rc == 1 and "not a gaf dataset" in line, line
        with pytest.raises(GafDataError, match="not a gaf dataset"):  # refused before any request
            pull_dataset("tester/any", out, overwrite=True)
    assert (thesis / "thesis.txt").read_text() == "three years" and notes.read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.yaml", "notes.txt", "r.mcap", "work"]
    # A gaf dataset is replaced, and nothing of the old one stays behind.
    ds = tmp_path / "ds"
    argv = ["convert", str(rec), "--mapping", str(m), "--out", str(ds), "--images"]
    assert main(argv) == 0
    assert main([*argv, "--overwrite"]) == 0
    assert (ds / "meta" / "gaf.json").is_file()
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]


# ── 2. image bombs ──────────────────────────────────────────────────────
def _claim_size(jpeg: np.ndarray, width: int, height: int) -> np.ndarray:
    """A copy of a baseline JPEG whose frame header (SOF0) claims ``width`` x ``height``."""
    b = bytearray(jpeg.tobytes())
    i = b.index(b"\xff\xc0")
    b[i + 5 : i + 9] = bytes([height >> 8, height & 255, width >> 8, width & 255])
    return np.frombuffer(bytes(b), np.uint8)


class BombScene(Scene):
    """The front camera's JPEG frames from ``first`` on claim ``claim`` (width, height) in their header."""

    claim: tuple[int, int] = (30000, 30000)
    first: int = 0

    def events(self):
        count = {"n": 0}
        for t, topic, typ, fields in super().events():
            if topic == "/front/image_raw/compressed":
                if count["n"] >= self.first:
                    fields = {**fields, "data": _claim_size(fields["data"], *self.claim)}
                count["n"] += 1
            yield t, topic, typ, fields


def test_jpeg_bomb_is_refused_before_decoding_in_bounded_memory(tmp_path):
    scene = BombScene(n_frames=25)
    rec = write_mcap_ros2(scene, tmp_path / "bomb.mcap")
    m = write_mapping(scene, tmp_path / "m.yaml")
    code = (
        "import sys\n"
        "from gaf.cli import main\n"
        f"rc = main(['convert', {str(rec)!r}, '--mapping', {str(m)!r}, '--out', {str(tmp_path / 'ds')!r}])\n"
        # VmHWM, not ru_maxrss: Linux carries the forking parent's peak into ru_maxrss across exec, so a
        # large pytest process would be measured instead of this one.
        "hwm = [ln for ln in open('/proc/self/status') if ln.startswith('VmHWM:')][0].split()[1]\n"
        "print('maxrss_kb', hwm, file=sys.stderr)\n"
        "sys.exit(rc)\n"
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env, cwd=REPO)
    lines = proc.stderr.strip().splitlines()
    rss_kb = int(lines[-1].split()[-1])
    assert rss_kb < 2 * 2**20, f"peak RSS {rss_kb / 2**20:.2f} GiB"
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[-2].startswith("gafdata convert: error:") and "30000x30000" in lines[-2], lines[-2]
    assert "GAF_MAX_IMAGE_PIXELS" in lines[-2] and "camera front" in lines[-2]
    assert not (tmp_path / "ds").exists() and not (tmp_path / ".ds.partial").exists()


def test_a_frame_whose_header_lies_is_never_decoded(tmp_path, monkeypatch):
    import cv2

    img = np.full((48, 64, 3), 90, np.uint8)
    jpg = cv2.imencode(".jpg", img)[1]
    assert compressed_size(jpg) == (64, 48)
    calls: list[int] = []
    real = cv2.imdecode
    monkeypatch.setattr(cv2, "imdecode", lambda data, flags: calls.append(1) or real(data, flags))

    class Rec:
        def decode(self, topic, raw):
            return raw

    cp = CameraPlan("front", "static", "/front", "compressed_image", np.eye(3), (64, 48), (64, 48))
    make = _ImageMaker(Rec(), cp, "rec.mcap")
    assert make({"format": "jpeg", "data": jpg}).shape == (48, 64, 3) and len(calls) == 1
    for claim in ((8000, 8000), (30000, 30000), (640, 480)):
        with pytest.raises(FrameError, match=f"claims {claim[0]}x{claim[1]}"):
            make({"format": "jpeg", "data": _claim_size(jpg, *claim)})
    assert len(calls) == 1  # none of the lying frames reached the decoder


def test_a_huge_resize_is_refused_in_pass_1(tmp_path):
    scene = Scene(n_frames=6)
    rec = write_mcap_ros2(scene, tmp_path / "r.mcap")
    d = scene.mapping()
    d["cameras"]["front"]["resize"] = [100000, 100000]
    m = tmp_path / "m.yaml"
    m.write_text(json.dumps(d))
    with pytest.raises(RecordingError, match=r"cameras\.front\.resize 100000x100000"):
        plan_input(str(rec), str(m), {})


def test_decoded_memory_in_flight_is_bounded():
    from converters.ros import conversion
    from converters.ros.mapping import mapping_from_dict

    def plan(size: tuple[int, int]) -> InputPlan:
        cams = [CameraPlan(c, "static", f"/{c}", "image", np.eye(3), size, size) for c in ("a", "b", "c")]
        return InputPlan("r.mcap", mapping_from_dict(Scene().mapping()), cams, [])

    assert _inflight_limit(plan((640, 480)), workers=4, streams=3) == 36  # small frames: 3 x workers sets
    big = _inflight_limit(plan((8192, 8192)), workers=4, streams=3)
    assert big == 3  # one frame set at a time
    per_image = 3 * 2 * 8192 * 8192
    assert _inflight_limit(plan((4096, 4096)), 4, 3) * per_image / 4 <= conversion.DECODE_BUDGET_BYTES


# ── 3. resume after SIGKILL ─────────────────────────────────────────────
class _Sentinel:
    """A localhost port that records every connection and hangs up: no request may ever come."""

    def __init__(self) -> None:
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.sock.settimeout(0.2)
        self.connections = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.sock.getsockname()[1]}"

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            self.connections += 1
            conn.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.sock.close()


KILL_AT_SECOND_EPISODE = """
import os, signal, sys
from gafdata.writer import FramePairWriter
calls = []
original = FramePairWriter.save_episode
def save_episode(self, *a, **k):
    calls.append(1)
    if len(calls) == 2:  # the first episode is saved; LeRobot has not written meta/episodes yet
        os.kill(os.getpid(), signal.SIGKILL)
    return original(self, *a, **k)
FramePairWriter.save_episode = save_episode
from gaf.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _data_table(root: Path) -> dict[str, list]:
    import pyarrow.parquet as pq

    tables = [pq.read_table(f).to_pydict() for f in sorted((root / "data").rglob("*.parquet"))]
    return {k: [v for t in tables for v in t[k]] for k in tables[0]}


def _two_recordings(tmp: Path) -> tuple[Path, Path, Path]:
    """A bag folder and an MCAP file of 8 frames each, and their mapping."""
    scene = Scene(n_frames=8)
    a = write_rosbag2(scene, tmp / "a")
    b = write_mcap_ros2(Scene(n_frames=8, seed=3), tmp / "b.mcap")
    return a, b, write_mapping(scene, tmp / "m.yaml")


@pytest.mark.slow
def test_resume_after_sigkill_never_touches_the_network(tmp_path):
    from gafdata.validate import validate_dataset

    a, b, m = _two_recordings(tmp_path)
    sentinel = _Sentinel()
    env = {k: v for k, v in os.environ.items() if k != "HF_HUB_OFFLINE"}
    env |= {"HF_ENDPOINT": sentinel.url, "HF_TOKEN": "hf_sentinelTokenThatMustNotLeave0", "OMP_NUM_THREADS": "1"}
    env["HF_LEROBOT_HOME"] = str(tmp_path / "lerobot_home")
    out = tmp_path / "ds"
    argv = ["convert", str(a), str(b), "--mapping", str(m), "--out", str(out), "--images", "--resume"]
    try:
        killed = subprocess.run([sys.executable, "-c", KILL_AT_SECOND_EPISODE, *argv], env=env, cwd=REPO,
                                capture_output=True, text=True, timeout=120)  # fmt: skip
        assert killed.returncode == -signal.SIGKILL, killed.stderr
        partial = tmp_path / ".ds.partial"
        info = json.loads((partial / "meta" / "info.json").read_text())
        assert info["total_episodes"] == 1 and not (partial / "meta" / "episodes").exists()
        resumed = subprocess.run([sys.executable, "-m", "gaf.cli", *argv], env=env, cwd=REPO,
                                 capture_output=True, text=True, timeout=120)  # fmt: skip
        assert resumed.returncode == 0, resumed.stderr
        assert sentinel.connections == 0
    finally:
        sentinel.close()
    ref = tmp_path / "ref"
    assert main(["convert", str(a), str(b), "--mapping", str(m), "--out", str(ref), "--images"]) == 0
    assert validate_dataset(out) == [] and not partial.exists()
    assert _data_table(out) == _data_table(ref)
    for name in ("meta/gaf.json", "meta/tasks.parquet"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name


def _assert_same_dataset(out: Path, ref: Path) -> None:
    """``out`` is a valid dataset with the frames, episodes and metadata of ``ref``."""
    import pyarrow.parquet as pq

    from gafdata.reader import GafDataset
    from gafdata.validate import validate_dataset

    assert validate_dataset(out) == [], validate_dataset(out)
    assert _data_table(out) == _data_table(ref)  # every row: images (PNG bytes), state, action, calibration
    for name in ("meta/gaf.json", "meta/tasks.parquet"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name
    info, ref_info = (json.loads((d / "meta" / "info.json").read_text()) for d in (out, ref))
    assert info == ref_info
    episodes = [
        [pq.read_table(f).to_pylist() for f in sorted((d / "meta" / "episodes").rglob("*.parquet"))] for d in (out, ref)
    ]
    assert episodes[0] == episodes[1]
    got, want = GafDataset(out), GafDataset(ref)
    assert got.num_frames == want.num_frames and got.camera_names == want.camera_names
    rows = np.arange(want.num_frames)  # decoded, as a training run reads them
    for cam in want.camera_names:
        np.testing.assert_array_equal(got.images(cam, rows), want.images(cam, rows), err_msg=cam)
    for a, b in zip(got.camera_calibration(rows), want.camera_calibration(rows), strict=True):
        np.testing.assert_array_equal(a, b)


#: What a killed run left in its partial folder: ``(episodes in meta/info.json, meta/episodes written)``.
AFTER_FINALIZE = (2, True)


def _resume_after_sigkill_equals_an_uninterrupted_run(tmp_path: Path, convert: list[str], kills: dict) -> None:
    """An uninterrupted ``convert`` (into ``ref``) and, per kill point, a run SIGKILLed there and then a
    ``--resume`` of it, all with the network disabled (``sigkill_runs``). ``kills`` maps a name to
    ``(kill_at(...), (episodes, meta/episodes written))``, what the killed run must leave in its partial:
    proof that the kill hit where it was meant to. Every resumed dataset must equal ``ref``."""
    from sigkill_runs import run_plan

    ref = tmp_path / "ref"
    steps = [([*convert, "--out", ref], None)]
    outs = {name: tmp_path / f"ds_{name}" for name in kills}
    for name, (kill, _left) in kills.items():
        steps += [([*convert, "--out", outs[name]], kill), ([*convert, "--out", outs[name], "--resume"], None)]
    results, tried, err = run_plan(tmp_path, steps)
    assert tried == [], f"the conversions tried to reach the network: {tried}"
    assert results[0] == {"rc": 0, "partial": None}, err[-3000:]
    for i, (name, (_kill, (episodes, meta_written))) in enumerate(kills.items()):
        killed, resumed = results[1 + 2 * i], results[2 + 2 * i]
        assert killed["rc"] == -signal.SIGKILL, (name, killed, err[-3000:])
        left = {"episodes_meta": meta_written, "total_episodes": episodes, "completed": episodes}
        assert killed["partial"] == left, (name, killed)
        assert resumed == {"rc": 0, "partial": None}, (name, resumed, err[-3000:])
    assert "Traceback" not in err, err[-3000:]
    for out in outs.values():
        _assert_same_dataset(out, ref)


@pytest.fixture(scope="module")
def two_demos(tmp_path_factory) -> tuple[Path, list[int]]:
    """Two small PyBullet demos (32x32, no novel views) and their frame counts."""
    demos = tmp_path_factory.mktemp("pb") / "demos"
    argv = ["sim", "--task", "push_button", "--episodes", "2", "--out", str(demos), "--size", "32x32", "--novel", "0"]
    assert main(argv) == 0
    index = json.loads((demos / "demos.json").read_text())
    return demos, [e["num_frames"] for e in index["episodes"]]


@pytest.mark.slow
def test_pybullet_resume_after_sigkill_equals_an_uninterrupted_run(tmp_path, two_demos):
    from sigkill_runs import kill_at

    demos, (n0, _n1) = two_demos
    convert = ["convert", str(demos), "--images", "--pybullet-cameras", "front_left,wrist", "--dt-frames", "4"]
    kills = {
        "after_first_episode": (kill_at("save_episode", 1, after=True), (1, False)),
        "mid_second_episode": (kill_at("add_frame", n0 + 5), (1, False)),
        "after_finalize": (kill_at("finalize", 1, after=True), AFTER_FINALIZE),
    }
    _resume_after_sigkill_equals_an_uninterrupted_run(tmp_path, convert, kills)


@pytest.mark.slow
def test_lerobot_resume_after_sigkill_equals_an_uninterrupted_run(tmp_path):
    from lerobot_source import build_joint_space_dataset, convert_argv, write_calibration_yaml
    from sigkill_runs import kill_at

    rec = build_joint_space_dataset(tmp_path / "src", lengths=(7, 6))
    cams = write_calibration_yaml(tmp_path / "cams.yaml", rec)
    convert = convert_argv(rec.root, tmp_path / "unused", cams)
    del convert[convert.index("--out") : convert.index("--out") + 2]  # each run names its own
    kills = {
        "mid_first_episode": (kill_at("add_frame", 4), (0, False)),
        "after_first_episode": (kill_at("save_episode", 1, after=True), (1, False)),
        "after_finalize": (kill_at("finalize", 1, after=True), AFTER_FINALIZE),
    }
    _resume_after_sigkill_equals_an_uninterrupted_run(tmp_path, convert, kills)


@pytest.mark.slow
def test_ros_resume_after_sigkill_at_several_points_equals_an_uninterrupted_run(tmp_path):
    from sigkill_runs import kill_at

    a, b, m = _two_recordings(tmp_path)
    kills = {
        "mid_first_episode": (kill_at("add_frame", 3), (0, False)),
        "mid_second_episode": (kill_at("add_frame", 11), (1, False)),
        "after_finalize": (kill_at("finalize", 1, after=True), AFTER_FINALIZE),
    }
    convert = ["convert", str(a), str(b), "--mapping", str(m), "--images"]
    _resume_after_sigkill_equals_an_uninterrupted_run(tmp_path, convert, kills)


# ── 4. Hub timeouts and Ctrl-C ──────────────────────────────────────────
@pytest.fixture()
def hub(tmp_path):
    with hub_environment(tmp_path / "cache", token=TOKEN) as server:
        yield server


@pytest.mark.parametrize("stalled", [r"^/api/repos/create$", r"^/api/datasets/tester/stalled/commit/"])
def test_a_stalled_hub_call_times_out(stalled, tiny_png_dataset, hub, monkeypatch):
    from gaf.hub import HubError, push_dataset

    hub.stall("POST", stalled, seconds=30)
    monkeypatch.setenv("GAF_HUB_TIMEOUT", "1")
    t0 = time.monotonic()
    with pytest.raises(HubError, match="GAF_HUB_TIMEOUT") as e:
        push_dataset(tiny_png_dataset, "tester/stalled", contact_sheet=False)
    assert time.monotonic() - t0 < 10
    assert "nothing was committed" in str(e.value) and "\n" not in str(e.value)
    repo = hub.repos.get(("dataset", "tester/stalled"))
    assert repo is None or len(repo.commits) == 1  # at most the repo's initial commit


@pytest.mark.parametrize("stalled", [r"^/api/datasets/tester/pulled/revision/", r"^/datasets/tester/pulled/resolve/"])
def test_a_stalled_pull_times_out(stalled, tiny_png_dataset, hub, tmp_path, monkeypatch):
    """The API call (``huggingface_hub`` sends it with ``timeout=None``) and the file downloads (their own,
    longer limit, retried on timeouts) both end within ``GAF_HUB_TIMEOUT``, naming the endpoint."""
    from gaf.hub import HubError, pull_dataset, push_dataset

    push_dataset(tiny_png_dataset, "tester/pulled", contact_sheet=False)
    hub.stall("GET", stalled, seconds=30)
    monkeypatch.setenv("GAF_HUB_TIMEOUT", "1")
    out = tmp_path / "pulled"
    t0 = time.monotonic()
    with pytest.raises(HubError, match="GAF_HUB_TIMEOUT") as e:
        pull_dataset("tester/pulled", out)
    assert time.monotonic() - t0 < 10
    msg = str(e.value)
    assert "timed out" in msg and hub.url in msg and "\n" not in msg and "not found" not in msg, msg
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".pulled")]


def test_ctrl_c_stops_a_stalled_push_at_once(tiny_png_dataset, hub):
    hub.stall("PUT", r"^/_lfs/", seconds=60)
    cmd = [sys.executable, "-m", "gaf.cli", "push", str(tiny_png_dataset), "--repo-id", "tester/cc",
           "--no-contact-sheet"]  # fmt: skip
    # As from a terminal: a runner started in the background of a non-interactive shell ignores SIGINT, and
    # a child would inherit that (Python then installs no KeyboardInterrupt handler).
    proc = subprocess.Popen(cmd, env=dict(os.environ), cwd=REPO, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not any(mth == "PUT" for mth, _p, _a in hub.requests):
            assert proc.poll() is None and time.monotonic() < deadline, "the push never reached its upload"
            time.sleep(0.05)
        time.sleep(0.3)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        # communicate() drains stderr while waiting: a child blocked on a full pipe could not exit.
        _, err = proc.communicate(timeout=10)
        rc = proc.returncode
        assert time.monotonic() - t0 < 5
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == "gafdata push: interrupted; nothing was committed"
    assert len(hub.repos[("dataset", "tester/cc")].commits) == 1  # only the repo's initial commit
    assert not any(mth == "POST" and "/commit/" in p for mth, p, _a in hub.requests)


# ── 5. stamps running backwards ─────────────────────────────────────────
def test_image_stamps_running_backwards_are_refused(tmp_path):
    scene = Scene(n_frames=12)
    scene.stamps["side"] = scene.stamps["side"][::-1].copy()  # the side camera's clock runs backwards
    rec = write_mcap_ros2(scene, tmp_path / "r.mcap")
    with pytest.raises(RecordingError, match=r"camera side: header\.stamp runs backwards on /side/image_raw"):
        plan_input(str(rec), str(write_mapping(scene, tmp_path / "m.yaml")), {})


def test_a_few_stamps_out_of_order_are_sorted_and_reported(tmp_path):
    scene = Scene(n_frames=12)
    st = scene.stamps["front"]
    st[[5, 6]] = st[[6, 5]]  # two images delivered in the wrong order
    rec = write_mcap_ros2(scene, tmp_path / "r.mcap")
    plan = plan_input(str(rec), str(write_mapping(scene, tmp_path / "m.yaml", max_bad_frames=0.2)), {})
    assert any("camera front: header.stamp runs backwards" in w and "sorted" in w for w in plan.warnings)
    ords = plan.episodes[0].ordinals["front"]
    assert np.all(np.diff(st[ords]) > 0)  # the frames follow the stamps


# ── 6. finalize failures ────────────────────────────────────────────────
def _writer(out: Path):
    from gafdata.writer import CameraSpec, FramePairWriter

    cams = [CameraSpec("left", "static", 32, 24), CameraSpec("wrist", "wrist", 32, 24)]
    return FramePairWriter.create(out, fps=10, cameras=cams, source={"kind": "test"}, video=False, masks=True)


def test_a_failing_finalize_aborts_and_names_the_full_disk(tmp_path, monkeypatch):
    out = tmp_path / "ds"
    w = _writer(out)
    for fr in tiny_frames(0, 6):
        w.add_frame(task="t", **fr)
    w.save_episode()

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(w._ds, "finalize", full)
    with pytest.raises(ConversionError, match="No space left on device") as e:
        w.close()
    assert "\n" not in str(e.value) and str(out) in str(e.value)
    assert not out.exists() and not (tmp_path / ".ds.partial").exists()


def test_an_image_lost_to_a_full_disk_is_blamed_on_the_disk(tmp_path, monkeypatch):
    import PIL.Image

    real = PIL.Image.Image.save

    def save(self, fp, *a, **k):
        if str(fp).endswith("frame-000003.png"):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, fp, *a, **k)

    monkeypatch.setattr(PIL.Image.Image, "save", save)
    out = tmp_path / "ds"
    with pytest.raises(ConversionError) as e, _writer(out) as w:
        for fr in tiny_frames(0, 6):
            w.add_frame(task="t", **fr)
        w.save_episode()
    msg = str(e.value)
    assert "No space left on device" in msg and "frame-000003.png" in msg and "FileNotFoundError" not in msg, msg
    assert not out.exists() and not (tmp_path / ".ds.partial").exists()
