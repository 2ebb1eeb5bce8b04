"""``gafdata convert --engine ray``: shards merged by LeRobot equal the serial conversion, retried SIGKILLs,
one-line failures, and the gaf.json merge checks.

The end-to-end tests share one local 2-CPU Ray instance in this process (its workers import LeRobot
once for all of them); the SIGKILL test runs the command line in a child process, which starts its own.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from ros_recordings import Scene, write_mapping, write_mcap_ros2, write_rosbag2

from converters.options import CommonOptions
from converters.ros.options import RosOptions
from gaf.cli import main
from gaf.ray_engine import convert_shard, report, staging_path
from gafdata.errors import ConversionError
from gafdata.profile import CameraSpec, GafMeta
from gafdata.shards import (
    Shard,
    ShardDataset,
    check_shards,
    harmonise_static_calibration,
    merge_source,
    ranges_text,
    shard_groups,
)
from gafdata.writer import build_features, partial_path

REPO = Path(__file__).resolve().parents[1]
PYBULLET_ARGS = ["--images"]  # lossless: pixel values compare exactly


# ── fast: the merge checks and the one-line error paths ─────────────────
def _fake_shard(root: Path, label: str, cameras=None, video_info=None, static=None, **meta) -> ShardDataset:
    """A shard folder with only the two files the checks read (``meta/info.json``, ``meta/gaf.json``)."""
    cams = cameras or [CameraSpec("front", "static", 32, 24), CameraSpec("wrist", "wrist", 32, 24)]
    feats = build_features(cams, video=True, static_calibration=static)
    for key, info in (video_info or {}).items():
        feats[f"observation.images.{key}"]["info"].update(info)
    feats = json.loads(json.dumps(feats))  # tuples -> lists, as LeRobot writes them
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps({"fps": 10, "robot_type": "panda", "features": feats}))
    GafMeta(cameras=cams, source={"kind": "ros"}, **meta).write(root)
    return ShardDataset(label, root, [label])


def _error(shards) -> str:
    with pytest.raises(ConversionError) as e:
        check_shards(shards)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_check_shards_names_the_recording_that_differs(tmp_path):
    a = _fake_shard(tmp_path / "a", "rec/a.mcap")
    check_shards([a, _fake_shard(tmp_path / "same", "rec/same.mcap")])
    other = [CameraSpec("front", "static", 64, 48), CameraSpec("wrist", "wrist", 32, 24)]
    msg = _error([a, _fake_shard(tmp_path / "b", "rec/b.mcap", cameras=other)])
    assert msg.startswith("rec/b.mcap: its cameras") and "front (static 64x48)" in msg and "rec/a.mcap" in msg
    msg = _error([a, _fake_shard(tmp_path / "c", "rec/c.mcap", dt_frames=4)])
    assert msg.startswith("rec/c.mcap: its dt_frames 4 differs from rec/a.mcap's 8")
    three = [*other, CameraSpec("side", "static", 32, 24)]
    msg = _error([a, _fake_shard(tmp_path / "d", "rec/d.mcap", cameras=three)])
    assert msg.startswith("rec/d.mcap: its cameras")


def test_check_shards_refuses_videos_stored_two_ways(tmp_path):
    a = _fake_shard(tmp_path / "a", "a.mcap", video_info={"front": {"video.codec": "h264"}})
    copied = {"front": {"video.codec": "mjpeg", "gaf.video": "the recording's JPEG frames, copied"}}
    msg = _error([a, _fake_shard(tmp_path / "b", "b.mcap", video_info=copied)])
    assert msg.startswith("b.mcap: camera front is stored as recorded JPEG frames copied (mjpeg")
    assert "encoded video (h264" in msg and "--vcodec h264" in msg


def test_check_shards_refuses_another_calibration_layout(tmp_path):
    a = _fake_shard(tmp_path / "a", "a")
    b = _fake_shard(tmp_path / "b", "b")
    info = json.loads((b.root / "meta" / "info.json").read_text())
    info["features"]["observation.calibration"]["names"] = info["features"]["observation.calibration"]["names"][:-1]
    (b.root / "meta" / "info.json").write_text(json.dumps(info))
    assert _error([a, b]).startswith("b: its calibration layout (observation.calibration: 49 elements) differs")
    (b.root / "meta" / "gaf.json").write_text("{")
    assert _error([a, b]).startswith("b: its shard dataset has no readable gaf.json")


def test_static_calibration_is_kept_only_when_every_shard_agrees(tmp_path):
    K = np.array([[30.0, 0, 16], [0, 30, 12], [0, 0, 1]])
    T = np.eye(4)
    moved = T.copy()
    moved[0, 3] = 0.1
    same = [_fake_shard(tmp_path / n, n, static={"front": (K, T)}) for n in ("a", "b")]
    assert harmonise_static_calibration(same) == []
    assert "gaf.K" in same[1].info()["features"]["observation.images.front"]["info"]
    apart = [*same, _fake_shard(tmp_path / "c", "c", static={"front": (K, moved)})]
    assert harmonise_static_calibration(apart) == ["front"]
    for shard in apart:
        info = shard.info()["features"]["observation.images.front"]["info"]
        assert "gaf.K" not in info and "gaf.T_cam_from_world" not in info and info["gaf.role"] == "static"
    check_shards(apart)


def test_merge_source_counts_episodes_and_joins_tasks(tmp_path):
    demos = tmp_path / "demos"
    eps = [demos / f"episode_{i}" for i in range(3)]
    pb = [
        {"kind": "pybullet", "inputs": [e.name], "tasks": [t], "episodes": 1, "ee_link": "hand"}
        for e, t in zip(eps, ["push", "lift", "push"], strict=True)
    ]
    merged = merge_source(pb, [str(demos)])
    hand = {"ee_link": "hand"}
    assert merged == {"kind": "pybullet", "inputs": ["demos"], "tasks": ["lift", "push"], "episodes": 3, **hand}
    lr = [{"kind": "lerobot", "inputs": ["user/ds"], "episodes": e} for e in ([0, 1], [2])]
    assert merge_source(lr, ["user/ds"]) == {"kind": "lerobot", "inputs": ["user/ds"], "episodes": [0, 1, 2]}


def test_episode_groups_follow_one_another():
    assert shard_groups(list(range(10)), 3) == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]
    assert shard_groups([4, 7], 8) == [[4], [7]]
    assert [ranges_text(g) for g in shard_groups([0, 1, 2, 5, 6, 9], 2)] == ["0-2", "5-6,9"]


def test_lerobot_source_is_split_by_episode_ranges(tmp_path):
    import converters.lerobot as lr

    src = tmp_path / "src"
    (src / "meta").mkdir(parents=True)
    (src / "meta" / "info.json").write_text(json.dumps({"codebase_version": "v3.0", "total_episodes": 5}))
    shards = lr.shards([str(src)], lr.LeRobotOptions(), parts=2)
    assert [s.options for s in shards] == [{"lerobot_episodes": "0-2"}, {"lerobot_episodes": "3-4"}]
    assert shards[1].label == f"{src} episodes 3-4" and shards[1].inputs == [str(src)]
    some = lr.LeRobotOptions(lerobot_episodes="1,3-4")
    assert [s.options["lerobot_episodes"] for s in lr.shards([str(src)], some, parts=8)] == ["1", "3", "4"]
    with pytest.raises(ConversionError, match="episodes \\[7\\] do not exist"):
        lr.shards([str(src)], lr.LeRobotOptions(lerobot_episodes="7"), parts=2)


def test_a_task_returns_a_data_error_as_one_line(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(os.urandom(4096))
    out = tmp_path / "staging" / "000000"
    out.parent.mkdir()
    options = RosOptions(common=CommonOptions(video=False))
    res = convert_shard("ros", Shard(str(bad), [str(bad)]), options, str(out))
    assert not res["ok"] and res["attempts"] == 1 and res["label"] == str(bad)
    assert str(bad) in res["error"] and "\n" not in res["error"] and "Traceback" not in res["error"]
    assert not out.exists() and not partial_path(out).exists()
    # The next attempt at the same shard (after a killed worker) counts itself.
    assert convert_shard("ros", Shard(str(bad), [str(bad)]), RosOptions(), str(out))["attempts"] == 2


def test_report_lists_failures_and_strict_publishes_nothing(tmp_path, capsys):
    shards = [Shard(f"r{i}.mcap", [f"r{i}.mcap"]) for i in range(3)]
    ok = {"ok": True, "error": None, "root": str(tmp_path / "x")}
    results = [ok, {"ok": False, "error": "r1.mcap: corrupt at byte 9"}, {"ok": False, "error": "no camera"}]
    kept = report(shards, results, strict=False)
    assert [s.label for s in kept] == ["r0.mcap"]
    err = capsys.readouterr().err.splitlines()
    assert err == ["gafdata convert: error: r1.mcap: corrupt at byte 9", "gafdata convert: error: r2.mcap: no camera"]
    with pytest.raises(ConversionError, match=r"^2 of 3 recordings failed \(listed above\); --strict: nothing"):
        report(shards, results, strict=True)
    assert capsys.readouterr().err.splitlines() == err
    same = [{"ok": False, "error": "--mapping m.yaml: file not found"}] * 3
    with pytest.raises(ConversionError, match=r"^--mapping m.yaml: file not found; nothing was published$"):
        report(shards, same, strict=False)
    assert capsys.readouterr().err == ""  # said once, by the CLI


def test_ray_options_need_the_ray_engine(tmp_path, capsys):
    scene = Scene(n_frames=4)
    rec = write_rosbag2(scene, tmp_path / "r")
    for extra, needle in (
        (["--strict"], "--strict: works with --engine ray only"),
        (["--ray-address", "auto"], "--ray-address: works with --engine ray only"),
        (["--engine", "ray", "--resume"], "--resume: works with the serial engine only"),
        (["--engine", "ray", "--ray-address", "127.0.0.1:1"], "--ray-address 127.0.0.1:1: no Ray head answers"),
    ):
        assert main(["convert", str(rec), "--out", str(tmp_path / "ds"), *extra]) == 1
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and needle in err, err
    assert not (tmp_path / "ds").exists()


# ── end to end, on a local 2-CPU Ray instance ───────────────────────────
@pytest.fixture(scope="module")
def ray_2cpu():
    from gaf.ray_engine import start_ray, stop_ray

    started = start_ray(None, 2)
    yield
    if started:
        stop_ray()


@pytest.fixture(scope="module")
def demo_folders(tmp_path_factory) -> list[Path]:
    """Four push_button demo folders (one episode each), 4 cameras of 32x32."""
    out = tmp_path_factory.mktemp("ray_pb") / "demos"
    argv = ["sim", "--task", "push_button", "--episodes", "4", "--out", str(out), "--seed", "3"]
    assert main([*argv, "--size", "32x32", "--novel", "1"]) == 0
    return sorted(out.glob("episode_*"))


@pytest.fixture(scope="module")
def serial_pybullet(demo_folders, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ray_serial") / "ds"
    assert main(["convert", *map(str, demo_folders), "--out", str(out), *PYBULLET_ARGS]) == 0
    return out


def _assert_same_dataset(serial: Path, ray: Path) -> None:
    """Frame counts, calibration, state, action and the pixels of sampled frames of every camera."""
    from gafdata.reader import GafDataset
    from gafdata.validate import validate_dataset

    assert validate_dataset(ray) == []
    a, b = GafDataset(serial), GafDataset(ray)
    assert [e.length for e in a.episodes] == [e.length for e in b.episodes] and a.num_frames == b.num_frames
    np.testing.assert_array_equal(a.calibration, b.calibration)
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_array_equal(a.action, b.action)
    rows = sorted({a.num_frames // 2, *(e.start for e in a.episodes), *(e.stop - 1 for e in a.episodes)})
    for cam in a.camera_names:
        np.testing.assert_array_equal(a.images(cam, rows), b.images(cam, rows), err_msg=cam)
        if a.meta.has_masks:
            np.testing.assert_array_equal(a.masks(cam, rows), b.masks(cam, rows), err_msg=cam)
    assert json.loads((serial / "meta/gaf.json").read_text()) == json.loads((ray / "meta/gaf.json").read_text())


@pytest.mark.slow
def test_ray_pybullet_equals_serial(ray_2cpu, demo_folders, serial_pybullet, tmp_path, capsys, monkeypatch):
    import gaf.ray_engine

    monkeypatch.setattr(gaf.ray_engine, "TREE_MERGE_FROM", 2)  # the two-level merge: 2 groups of 2 shards
    joined: list[list[str]] = []
    real = gaf.ray_engine.merge_groups

    def spy(*a):
        roots = real(*a)
        joined.append([r.name for r in roots])
        return roots

    monkeypatch.setattr(gaf.ray_engine, "merge_groups", spy)
    out = tmp_path / "ds"
    assert main(["convert", *map(str, demo_folders), "--out", str(out), "--engine", "ray", *PYBULLET_ARGS]) == 0
    err = capsys.readouterr().err
    assert "ray: 4 of 4 shards merged (pybullet, 2 CPUs" in err and "Traceback" not in err, err
    assert joined == [["group_000000", "group_000001"]]
    _assert_same_dataset(serial_pybullet, out)
    assert not staging_path(out).exists() and not partial_path(out).exists()


@pytest.mark.slow
def test_ray_ros_equals_serial_and_reports_a_bad_recording(ray_2cpu, tmp_path, capsys):
    scene = Scene(n_frames=12)
    a = write_rosbag2(scene, tmp_path / "a")
    b = write_mcap_ros2(Scene(n_frames=12, seed=5), tmp_path / "b.mcap")
    # Fails half-way through its own conversion: too many corrupt images.
    bad = write_mcap_ros2(Scene(n_frames=12, seed=7, corrupt={"front": [2, 3, 4, 5]}), tmp_path / "bad.mcap")
    m = ["--mapping", str(write_mapping(scene, tmp_path / "m.yaml", max_bad_frames=0.1))]
    serial = tmp_path / "serial"
    assert main(["convert", str(a), str(b), *m, "--out", str(serial)]) == 0  # --vcodec copy: MJPEG + H.264
    capsys.readouterr()
    out = tmp_path / "ray"
    assert main(["convert", str(a), str(bad), str(b), *m, "--out", str(out), "--engine", "ray"]) == 1
    err = capsys.readouterr().err
    failed = [line for line in err.splitlines() if " error: " in line]
    assert len(failed) == 1 and failed[0].startswith(f"gafdata convert: error: {bad}: "), err
    assert "corrupt image" in failed[0]
    assert "Traceback" not in err and "2 of 3 shards merged (ros, 2 CPUs" in err, err
    _assert_same_dataset(serial, out)
    strict = tmp_path / "strict"
    assert main(["convert", str(a), str(bad), str(b), *m, "--out", str(strict), "--engine", "ray", "--strict"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "gafdata convert: error: 1 of 3 recordings failed (listed above); --strict: nothing was published"
    assert not strict.exists() and not staging_path(strict).exists() and not partial_path(strict).exists()


@pytest.mark.slow
def test_ray_lerobot_episode_groups_equal_serial(ray_2cpu, tmp_path_factory, tmp_path, capsys):
    from lerobot_source import convert_argv, shared_conversion

    rec, cams, serial = shared_conversion(tmp_path_factory)
    out = tmp_path / "ds"
    assert main([*convert_argv(rec.root, out, cams), "--engine", "ray"]) == 0
    err = capsys.readouterr().err
    assert "ray: 2 of 2 shards merged (lerobot, 2 CPUs" in err, err  # episodes 0 and 1, one task each
    _assert_same_dataset(serial, out)


def _ray_task_pids(root_pid: int) -> list[int]:
    """Processes under ``root_pid`` that run a conversion task (Ray titles them ``ray::convert_shard``)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    found, todo = [], [root_pid]
    while todo:
        pid = todo.pop()
        for child in children.get(pid, []):
            todo.append(child)
            try:
                if (Path("/proc") / str(child) / "cmdline").read_bytes().startswith(b"ray::convert_shard"):
                    found.append(child)
            except OSError:
                pass
    return found


@pytest.mark.slow
def test_a_task_killed_mid_run_is_retried(demo_folders, serial_pybullet, tmp_path):
    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "gaf.cli", "convert", *map(str, demo_folders), "--out", str(out)]
    proc = subprocess.Popen(
        [*cmd, "--engine", "ray", "--workers", "2", *PYBULLET_ARGS],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    killed = None
    deadline = time.monotonic() + 240
    try:
        while killed is None and proc.poll() is None and time.monotonic() < deadline:
            # Mid-run: a shard's writer has started (its partial folder exists), then its worker is killed.
            if list(staging_path(out).glob(".*.partial")):
                for pid in _ray_task_pids(proc.pid):
                    os.kill(pid, signal.SIGKILL)
                    killed = pid
                    break
            time.sleep(0.02)
        _stdout, err = proc.communicate(timeout=max(10.0, deadline - time.monotonic()))
    finally:
        if proc.poll() is None:
            proc.kill()
    assert killed is not None, err
    assert proc.returncode == 0, err
    assert "4 of 4 shards merged (pybullet, 2 CPUs" in err and "1 task retried after its worker died" in err, err
    _assert_same_dataset(serial_pybullet, out)
    assert not staging_path(out).exists()
