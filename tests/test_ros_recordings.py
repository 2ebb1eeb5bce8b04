"""The ROS converter on recordings the tests write themselves, with known ground truth.

Every container (ROS 2 bag sqlite3 / mcap, ROS 1 bag plain / lz4 / bz2 with legacy tf, standalone
ROS 2 MCAP, Foxglove protobuf MCAP) must give the same K and T_cam_from_world as the scene (1e-5),
pair the right images under jitter, clock skew, receive latency and dropped frames, and fail on bad
input with one line naming what and where, leaving no dataset behind.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from ros_recordings import (
    CAMERAS,
    CONTAINER_WRITERS,
    Scene,
    capture_index,
    check_plan,
    write_mapping,
    write_mcap_foxglove,
    write_mcap_ros2,
    write_rosbag1,
    write_rosbag2,
)

from converters.ros.conversion import iter_frames, plan_input
from converters.ros.mapping import mapping_from_dict
from gaf.cli import main
from gafdata.errors import GafDataError


@pytest.mark.parametrize("container", list(CONTAINER_WRITERS))
def test_every_container_gives_the_ground_truth(container, tmp_path):
    scene = Scene()
    rec = CONTAINER_WRITERS[container](scene, tmp_path)
    plan = plan_input(str(rec), str(write_mapping(scene, tmp_path / "m.yaml")), {})
    sets = check_plan(scene, plan)
    # Pairing: all three cameras show the same capture; side dropped frame 7, so no set 7.
    assert all(len(set(s)) == 1 for s in sets), sets
    captured = [s[0] for s in sets]
    assert 7 not in captured and len(captured) >= scene.n_frames - 3
    assert sorted(captured) == captured and len(set(captured)) == len(captured)
    assert plan.dropped.get("no side frame within the slop") == 1


def test_sync_under_latency_zero_stamps_and_skew(tmp_path):
    # Receive latency up to 70 ms (> half the 100 ms period): header stamps must drive pairing.
    scene = Scene(latency_ns=(5_000_000, 90_000_000), zero_stamps={}, seed=3)
    plan = plan_input(str(write_rosbag2(scene, tmp_path / "lat")), str(write_mapping(scene, tmp_path / "m.yaml")), {})
    assert all(len(set(s)) == 1 for s in check_plan(scene, plan))
    # Zero stamps fall back to the receive time, and are counted.
    scene = Scene(latency_ns=(1_000_000, 4_000_000), zero_stamps={"front": [3, 4]}, seed=4)
    plan = plan_input(str(write_rosbag2(scene, tmp_path / "zero")), str(write_mapping(scene, tmp_path / "m.yaml")), {})
    assert next(c for c in plan.cameras if c.name == "front").zero_stamps == 2
    assert any("zero header.stamp" in w for w in plan.warnings)
    # A clock skew of 65 ms (beyond the 50 ms slop) pairs side with the wrong frame ...
    scene = Scene(skew_ns={"side": 65_000_000}, drop={}, jitter_ns=1_000_000)
    rec = write_rosbag2(scene, tmp_path / "skew")
    plan = plan_input(str(rec), str(write_mapping(scene, tmp_path / "m.yaml")), {})
    bad = list(iter_frames(plan))
    assert any(abs(int(im["side"][0, 0, 0]) - int(im["front"][0, 0, 0])) > 5 for _e, _f, im in bad)
    # ... unless the mapping's time_offset corrects it.
    m = scene.mapping()
    m["cameras"]["side"]["time_offset"] = -0.065
    m_path = tmp_path / "m2.yaml"
    m_path.write_text(__import__("yaml").safe_dump(m))
    plan = plan_input(str(rec), str(m_path), {})
    for _e, _f, im in iter_frames(plan):
        assert abs(int(im["side"][0, 0, 0]) - int(im["front"][0, 0, 0])) <= 3


def test_resampling_and_episode_markers(tmp_path):
    scene = Scene(n_frames=24, markers=[0, 12], drop={})
    rec = write_rosbag2(scene, tmp_path / "markers")
    m = write_mapping(scene, tmp_path / "m.yaml", episode_marker="/episode_start", fps=5)
    plan = plan_input(str(rec), str(m), {})
    assert len(plan.episodes) == 2
    first = capture_index(scene, "front", plan.episodes[0].ordinals["front"])
    second = capture_index(scene, "front", plan.episodes[1].ordinals["front"])
    assert first.max() < 12 <= second.min()
    assert np.all(np.diff(first) == 2)  # 10 Hz cameras resampled to 5 fps: every other image, none twice
    assert plan.episodes[0].source_id.endswith("#0") and plan.episodes[1].source_id.endswith("#1")


def test_depth_is_carried_losslessly(tmp_path):
    scene = Scene(depth={"front": "raw", "wrist": "compressedDepth"})
    rec = write_rosbag2(scene, tmp_path / "depth", storage="mcap")
    plan = plan_input(str(rec), str(write_mapping(scene, tmp_path / "m.yaml")), {})
    ep = plan.episodes[0]
    n = 0
    for _e, f, images in iter_frames(plan):
        for cam in ("front", "wrist"):
            k = capture_index(scene, cam, ep.ordinals[cam][f : f + 1])[0]
            got = images[f"depth.{cam}"]
            assert got.dtype == np.uint16 and got.shape == (scene.height, scene.width, 1)
            np.testing.assert_array_equal(got[..., 0], scene.depth_image(cam, k))
        assert "depth.side" not in images
        n += 1
    assert n == len(ep)


def test_inspect_suggests_a_working_mapping(tmp_path):
    from converters.ros.inspect import inspect_recording

    scene = Scene()
    rec = write_mcap_foxglove(scene, tmp_path / "fox.mcap")
    report = inspect_recording(rec)
    sug = mapping_from_dict(report["suggested_mapping"])
    assert {c.name: c.role for c in sug.cameras} == {"front": "static", "side": "static", "wrist": "wrist"}
    assert (sug.world_frame, sug.ee_frame, sug.joints) == ("world", "ee_link", "/joint_states")
    assert sug.gripper is not None and sug.gripper.joint == "finger_joint" and sug.fps == 10
    tf = {f["frame"]: f for f in report["tf"]}
    assert tf["ee_link"]["parent"] == "base_link" and tf["ee_link"]["static"] is False
    assert tf["front_cam"]["static"] is True and report["tf_roots"] == ["world"]
    counts = {t["topic"]: (t["count"], t["count_in_summary"]) for t in report["topics"]}
    assert counts["/side/image_raw"] == (scene.n_frames - 1, scene.n_frames - 1)
    plan = plan_input(str(rec), None, {})  # no --mapping: the suggestion is used
    assert all(len(set(s)) == 1 for s in check_plan(scene, plan))


def _read_table(out: Path):
    import pyarrow.parquet as pq

    return pq.read_table(sorted((out / "data").rglob("*.parquet"))).to_pydict()


@pytest.mark.slow
def test_cli_end_to_end_calibration_in_dataset(tmp_path, capsys):
    scene = Scene(depth={"wrist": "raw"})
    rec = write_rosbag1(scene, tmp_path / "r.bag", "lz4", legacy_tf=True)
    m = write_mapping(scene, tmp_path / "m.yaml")
    out = tmp_path / "ds"
    assert main(["convert", str(rec), "--mapping", str(m), "--out", str(out), "--images"]) == 0
    err = capsys.readouterr().err
    assert "sync error ms" in err and "dropped" in err
    import json

    gaf = json.loads((out / "meta" / "gaf.json").read_text())
    assert [c["role"] for c in gaf["cameras"]] == ["static", "static", "wrist"]
    assert gaf["world_frame"] == "world" and gaf["ee_frame"] == "ee_link" and gaf["dt_frames"] == 4
    rows = _read_table(out)
    calib = np.array(rows["observation.calibration"]).reshape(-1, 3, 25)
    plan = plan_input(str(rec), str(m), {})
    ep = plan.episodes[0]
    assert calib.shape[0] == len(ep)
    for i, cam in enumerate(CAMERAS):
        np.testing.assert_allclose(
            calib[:, i, :9].reshape(-1, 3, 3), np.broadcast_to(scene.K[cam], (len(ep), 3, 3)), atol=1e-5
        )
        k = capture_index(scene, cam, ep.ordinals[cam])
        truth = scene.T_cam_from_world(cam, scene.stamps[cam][k])
        np.testing.assert_allclose(calib[:, i, 9:].reshape(-1, 4, 4), truth, atol=1e-5)
    import cv2

    for f, cell in enumerate(rows["depth.wrist"]):
        k = capture_index(scene, "wrist", ep.ordinals["wrist"][f : f + 1])[0]
        depth = cv2.imdecode(np.frombuffer(cell["bytes"], np.uint8), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(depth.reshape(scene.height, scene.width), scene.depth_image("wrist", k))
    sync = np.array(rows["sync"])
    assert sync[0, 0] == 0 and np.all(np.diff(sync[:, 0]) > 0) and sync[:, 1].max() < 0.05


def _one_line_error(capsys, argv, *needles) -> str:
    rc = main(argv)
    full = capsys.readouterr().err
    # The last line is the error; earlier lines may only be progress bars of the `datasets` library.
    lines = full.strip().splitlines()
    err = lines[-1]
    assert rc != 0, full
    assert "Traceback" not in full and all(line.startswith("Map:") for line in lines[:-1]), full
    assert err.startswith("gafdata") and " error: " in err, err
    for n in needles:
        assert n in err, err
    return err


@pytest.mark.slow
def test_bad_inputs_fail_with_one_line_and_leave_nothing(tmp_path, capsys):
    scene = Scene(n_frames=12)
    good = write_rosbag2(scene, tmp_path / "good", storage="mcap")
    m = scene.mapping()
    out = tmp_path / "out"

    def run(mapping: dict, rec: Path, *needles: str, extra: tuple[str, ...] = ()) -> None:
        mp = tmp_path / "bad.yaml"
        mp.write_text(__import__("yaml").safe_dump(mapping))
        _one_line_error(
            capsys,
            ["convert", str(rec), "--mapping", str(mp), "--out", str(out), "--images", *extra],
            *needles,
        )
        assert not out.exists() and not (tmp_path / ".out.partial").exists()

    bad_topic = {**m, "cameras": {**m["cameras"], "front": {**m["cameras"]["front"], "topic": "/nope/image"}}}
    run(bad_topic, good, "/nope/image", "not in the recording")
    no_info = {**m, "cameras": {**m["cameras"], "front": {**m["cameras"]["front"], "info": None}}}
    run(no_info, good, "camera front", "CameraInfo")
    run({**m, "world_frame": "map"}, good, "'map'", "TF")
    run({**m, "ee_frame": "tool_not_there"}, good, "tool_not_there")
    run({**m, "gripper": {"joint": "thumb"}}, good, "thumb", "finger_joint")
    zero = write_rosbag2(Scene(n_frames=12, info_zero_K=True), tmp_path / "zero")
    run(m, zero, "all zeros", "/front/camera_info")
    # A corrupt image past the threshold is an error; below it the frame is dropped and counted.
    corrupt = write_rosbag2(Scene(n_frames=12, corrupt={"front": [4]}), tmp_path / "corrupt")
    run({**m, "max_bad_frames": 0.0}, corrupt, "corrupt image", "max_bad_frames")
    plan = plan_input(str(corrupt), str(write_mapping(scene, tmp_path / "ok.yaml")), {})
    got = [im is None for _e, _f, im in iter_frames(plan)]
    assert sum(got) == 1 and plan.dropped["corrupt image (front)"] == 1
    # Truncated files: MCAP (bag folder and standalone) and ROS 1.
    trunc = tmp_path / "trunc"
    shutil.copytree(good, trunc)
    f = next(trunc.glob("*.mcap"))
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    run(m, trunc, str(trunc))
    bag = write_rosbag1(scene, tmp_path / "t.bag")
    bag.write_bytes(bag.read_bytes()[: bag.stat().st_size // 2])
    run(m, bag, "t.bag")
    mc = write_mcap_ros2(scene, tmp_path / "t.mcap")
    mc.write_bytes(mc.read_bytes()[: mc.stat().st_size // 2])
    run(m, mc, "t.mcap", "summary")
    # Not a recording, a missing path, a broken mapping file.
    (tmp_path / "notes.txt").write_text("hello")
    _one_line_error(
        capsys, ["convert", str(tmp_path / "notes.txt"), "--out", str(out)], "notes.txt", "not a recognised"
    )
    _one_line_error(capsys, ["inspect", str(tmp_path / "missing.mcap")], "missing.mcap")
    (tmp_path / "broken.yaml").write_text("cameras: [unclosed")
    _one_line_error(
        capsys,
        ["convert", str(good), "--mapping", str(tmp_path / "broken.yaml"), "--out", str(out)],
        "broken.yaml",
        "YAML",
    )
    assert not out.exists()


@pytest.mark.slow
def test_several_inputs_workers_and_resume(tmp_path, capsys):
    scene = Scene(n_frames=12)
    a = write_rosbag2(scene, tmp_path / "a")
    # b fails half-way through pass 2 (too many corrupt images), after a's episode was written.
    b = write_mcap_ros2(Scene(n_frames=12, seed=5, corrupt={"front": [2, 3, 4, 5]}), tmp_path / "b.mcap")
    m = write_mapping(scene, tmp_path / "m.yaml", max_bad_frames=0.1)
    out = tmp_path / "ds"
    base = ["convert", str(a), str(b), "--mapping", str(m), "--out", str(out), "--images"]
    _one_line_error(capsys, [*base, "--workers", "2"], "b.mcap", "corrupt image")
    assert not out.exists() and (tmp_path / ".ds.partial").is_dir()
    write_mcap_ros2(Scene(n_frames=12, seed=5), b)  # the user re-exports b
    assert main([*base, "--resume"]) == 0
    err = capsys.readouterr().err
    assert "1 episodes already converted" in err, err
    rows = _read_table(out)
    assert sorted(set(rows["episode_index"])) == [0, 1]
    assert not (tmp_path / ".ds.partial").exists()


def test_plan_errors_are_gafdata_errors(tmp_path):
    scene = Scene(n_frames=8)
    rec = write_rosbag2(scene, tmp_path / "r")
    with pytest.raises(GafDataError, match="no ee_frame and no ee_pose_topic"):
        plan_input(str(rec), str(write_mapping(scene, tmp_path / "m.yaml", ee_frame=None)), {})
    changing = write_rosbag2(Scene(n_frames=8, info_change_at=4), tmp_path / "changing")
    with pytest.raises(GafDataError, match="CameraInfo on /front/camera_info changes during the recording"):
        plan_input(str(changing), str(write_mapping(scene, tmp_path / "m.yaml")), {})


def test_resize_undistort_and_body_frame_camera(tmp_path):
    scene = Scene(n_frames=8, distortion={"front": [-0.2, 0.05, 0.001, -0.001, 0.0]})
    rec = write_rosbag2(scene, tmp_path / "r")
    m = scene.mapping()
    m["cameras"]["side"]["resize"] = [32, 24]
    m["cameras"]["wrist"]["optical"] = False
    path = tmp_path / "m.yaml"
    path.write_text(__import__("yaml").safe_dump(m))
    plan = plan_input(str(rec), str(path), {})
    cams = {c.name: c for c in plan.cameras}
    # Resizing by 1/2 keeps pixel centres consistent: c' = (c + 0.5) / 2 - 0.5, f' = f / 2.
    K = scene.K["side"]
    np.testing.assert_allclose(
        cams["side"].K,
        [[K[0, 0] / 2, 0, (K[0, 2] + 0.5) / 2 - 0.5], [0, K[1, 1] / 2, (K[1, 2] + 0.5) / 2 - 0.5], [0, 0, 1]],
    )
    assert cams["side"].size == (32, 24) and cams["front"].undistort is not None and cams["wrist"].undistort is None
    np.testing.assert_allclose(cams["front"].K, scene.K["front"])  # undistorted images keep the recorded K
    # A camera frame in ROS body axes (x forward, z up) is turned into the optical convention.
    from converters.ros.conversion import T_BODY_FROM_OPTICAL
    from gafdata.geometry import invert_transform

    ep = plan.episodes[0]
    k = capture_index(scene, "wrist", ep.ordinals["wrist"])
    body = scene.T_cam_from_world("wrist", scene.stamps["wrist"][k])
    np.testing.assert_allclose(ep.T_cam_from_world["wrist"], invert_transform(T_BODY_FROM_OPTICAL) @ body, atol=1e-9)
    for _e, _f, im in iter_frames(plan):
        assert im["side"].shape == (24, 32, 3) and im["front"].shape == (48, 64, 3)
