"""Issue 14's "Must show": recordings without TF converted with exact K and T, distortion through
``gafdata info --json`` and ``validate``, and a kept partial that a rerun does not discard silently.

Every recording is written with the real rosbags writers (``ros_recordings``). The expected extrinsics
are computed here from what the recording holds: the mapping's fixed matrix, or the inverse of the pose
topic's samples interpolated at each image stamp (linear translation, SLERP rotation).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from ros_recordings import Scene, capture_index, write_rosbag1, write_rosbag2

from converters.ros.conversion import plan_input
from converters.ros.poses import T_BODY_FROM_OPTICAL
from gaf.cli import main
from gafdata.geometry import invert_transform, matrix_to_pose, pose_to_matrix
from gafdata.reader import GafDataset
from gafdata.validate import validate_dataset

D_FRONT = [-0.2, 0.05, 0.001, -0.001, 0.0]


class MonoScene(Scene):
    """A :class:`Scene` whose recording holds one camera only (its image, CameraInfo and pose topics)."""

    camera = "front"

    def events(self) -> Iterator[tuple[int, str, str, dict[str, Any]]]:
        others = tuple(f"/{c}/" for c in ("front", "side", "wrist") if c != self.camera)
        return (e for e in super().events() if not e[1].startswith(others))


class WristMonoScene(MonoScene):
    camera = "wrist"


def _mapping(scene: Scene, camera: dict[str, Any]) -> dict[str, Any]:
    m = scene.mapping(reference_camera=scene.camera)
    m["cameras"] = {scene.camera: {**m["cameras"][scene.camera], "role": "static", **camera}}
    return m


def _write(tmp_path: Path, name: str, mapping: dict[str, Any]) -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(mapping, sort_keys=False))
    return path


def _convert(rec: Path, mapping: Path, out: Path, *extra: str) -> GafDataset:
    assert main(["convert", str(rec), "--mapping", str(mapping), "--out", str(out), "--images", *extra]) == 0
    return GafDataset(out)


def _slerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    q1 = q1 if np.dot(q0, q1) >= 0 else -q1
    theta = np.arccos(np.clip(np.dot(q0, q1), -1.0, 1.0))
    if theta < 1e-12:
        return q0
    return (np.sin((1 - a) * theta) * q0 + np.sin(a * theta) * q1) / np.sin(theta)


def _interpolated_pose(stamps: np.ndarray, samples: np.ndarray, t: int) -> np.ndarray:
    """``T_world_from_cam`` at ``t`` between the recorded pose samples (``stamps`` ns, ``samples (n, 4, 4)``)."""
    i = int(np.searchsorted(stamps, t, side="right")) - 1
    a = (t - stamps[i]) / (stamps[i + 1] - stamps[i])
    (p0, q0), (p1, q1) = matrix_to_pose(samples[i]), matrix_to_pose(samples[i + 1])
    return pose_to_matrix((1 - a) * p0 + a * p1, _slerp(q0, q1, a))


# ── (a) ROS 1 bag, one CompressedImage camera, CameraInfo, no TF, fixed T_world_from_cam ──
@pytest.fixture(scope="module")
def fixed_camera_dataset(tmp_path_factory) -> tuple[MonoScene, np.ndarray, Path]:
    """The converted dataset (``undistort: false``, so the CameraInfo's distortion is kept)."""
    tmp = tmp_path_factory.mktemp("fixed")
    scene = MonoScene(n_frames=10, tf=False, ee_pose="transform", distortion={"front": D_FRONT})
    rec = write_rosbag1(scene, tmp / "one_camera.bag")
    T_world_from_cam = invert_transform(scene.T_cam_from_world("front", 0))
    m = _mapping(scene, {"T_world_from_cam": T_world_from_cam.tolist(), "undistort": False})
    out = tmp / "ds"
    _convert(rec, _write(tmp, "m", m), out)
    return scene, T_world_from_cam, out


def test_ros1_one_compressed_camera_without_tf_fixed_pose_is_exact(fixed_camera_dataset):
    scene, T_world_from_cam, out = fixed_camera_dataset
    ds = GafDataset(out)
    assert ds.camera_names == ["front"] and ds.num_frames >= scene.n_frames - 2
    K, T = ds.camera_calibration(np.arange(ds.num_frames))
    np.testing.assert_allclose(K[:, 0], np.broadcast_to(scene.K["front"], (ds.num_frames, 3, 3)), atol=1e-6)
    want = np.broadcast_to(invert_transform(T_world_from_cam), (ds.num_frames, 4, 4))
    np.testing.assert_allclose(T[:, 0], want, atol=1e-6)
    assert ds.meta.ee_frame == "tool_tip" and validate_dataset(out) == []


# ── (b) a mono camera whose pose_topic is a PoseStamped rig pose ──
@pytest.mark.parametrize("optical", [True, False])
def test_mono_camera_from_a_pose_stamped_rig_pose_is_exact(tmp_path, optical):
    scene = WristMonoScene(n_frames=10, tf=False, ee_pose="transform", camera_pose={"wrist": "pose"})
    rec = write_rosbag2(scene, tmp_path / "mono")
    m = _mapping(scene, {"pose_topic": "/wrist/pose", "optical": optical})
    plan = plan_input(str(rec), str(_write(tmp_path, "m", m)), {})
    (ep,) = plan.episodes
    np.testing.assert_array_equal(plan.cameras[0].K, scene.K["wrist"])
    # The rig pose samples exactly as recorded: T_world_from_rig at tf_hz, stamped t.
    stamps = np.arange(scene.t_start, scene.t_end, int(1e9 / scene.tf_hz), dtype=np.int64)
    samples = invert_transform(scene.T_cam_from_world("wrist", stamps))
    rig_from_optical = np.eye(4) if optical else T_BODY_FROM_OPTICAL
    image_stamps = scene.stamps["wrist"][capture_index(scene, "wrist", ep.ordinals["wrist"])]
    want = np.stack([invert_transform(_interpolated_pose(stamps, samples, t) @ rig_from_optical) for t in image_stamps])
    assert len(want) >= scene.n_frames - 2
    np.testing.assert_allclose(ep.T_cam_from_world["wrist"], want, atol=1e-6, rtol=0)
    ds = _convert(rec, _write(tmp_path, "m", m), tmp_path / "ds")
    K, T = ds.camera_calibration(np.arange(ds.num_frames))
    np.testing.assert_allclose(T[:, 0], want, atol=1e-6, rtol=0)  # float32 in the dataset, still 1e-6
    np.testing.assert_allclose(K[:, 0], np.broadcast_to(scene.K["wrist"], (len(want), 3, 3)), atol=1e-6)


# ── distortion through gafdata info --json and validate ──
def test_distortion_round_trips_through_info_json(fixed_camera_dataset, capsys):
    _scene, _T, out = fixed_camera_dataset
    capsys.readouterr()
    assert main(["info", str(out), "--json"]) == 0
    (cam,) = json.loads(capsys.readouterr().out)["cameras"]
    assert cam["distortion"] == {"model": "plumb_bob", "coeffs": D_FRONT, "undistorted": False}
    assert (cam["distortion_model"], cam["distortion_coeffs"]) == ("plumb_bob", D_FRONT)  # the gaf.json keys stay


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        ({"undistorted": True}, "undistorted is true but distortion_coeffs are non-zero"),
        ({"distortion_coeffs": D_FRONT[:4]}, "takes 5 distortion_coeffs, got 4"),
        ({"distortion_model": "fisheye"}, "distortion_model 'fisheye' is unknown"),
    ],
)
def test_validate_rejects_inconsistent_distortion_of_a_converted_dataset(
    fixed_camera_dataset, tmp_path, capsys, edit, needle
):
    import shutil

    _scene, _T, out = fixed_camera_dataset
    copy = tmp_path / "ds"
    shutil.copytree(out, copy)
    path = copy / "meta" / "gaf.json"
    meta = json.loads(path.read_text())
    meta["cameras"][0].update(edit)
    path.write_text(json.dumps(meta))
    capsys.readouterr()
    assert main(["validate", str(copy)]) != 0
    out_err = capsys.readouterr()
    text = out_err.out + out_err.err
    assert needle in text and "camera 'front'" in text, text


# ── a kept partial conversion is never discarded silently ──
def test_rerun_refuses_a_kept_partial_without_resume_or_force(tmp_path, capsys):
    scene = MonoScene(n_frames=6, tf=False, ee_pose="transform")
    rec = write_rosbag2(scene, tmp_path / "rec")
    m = _write(tmp_path, "m", _mapping(scene, {"frame": "world"}))
    partial = tmp_path / ".ds.partial"
    (partial / "meta").mkdir(parents=True)
    (partial / "meta" / "info.json").write_text("{}")
    (partial / "meta" / "gaf_progress.json").write_text(json.dumps({"completed_sources": ["a"]}))
    argv = ["convert", str(rec), "--mapping", str(m), "--out", str(tmp_path / "ds"), "--images"]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err
    assert ".ds.partial: is a kept partial conversion: add --resume to continue it or --force to start over" in err
    assert (partial / "meta" / "gaf_progress.json").is_file()  # untouched
    ds = _convert(rec, m, tmp_path / "ds", "--force")
    assert ds.num_frames >= 4 and not partial.exists()
    np.testing.assert_allclose(ds.camera_calibration(0)[1][0, 0], np.eye(4), atol=1e-7)  # frame: world


# ── one gripper convention without a gripper: open ──
def test_without_a_gripper_both_paths_write_open(tmp_path):
    from converters.lerobot.options import LeRobotOptions
    from converters.lerobot.pose import gripper_from_options
    from gafdata.profile import NO_GRIPPER_OPENING

    scene = MonoScene(n_frames=6, tf=False, ee_pose="transform")
    rec = write_rosbag2(scene, tmp_path / "rec")
    m = _mapping(scene, {"frame": "world"})
    del m["gripper"]
    plan = plan_input(str(rec), str(_write(tmp_path, "m", m)), {})
    (ep,) = plan.episodes
    np.testing.assert_array_equal(ep.state[:, 7], 1.0)  # open, never 0 (closed)
    lerobot = gripper_from_options(LeRobotOptions(gripper="none"), None, 9, "observation.state")
    assert lerobot is not None
    np.testing.assert_array_equal(lerobot.opening(np.zeros((3, 9)), "src"), [NO_GRIPPER_OPENING] * 3)
    assert NO_GRIPPER_OPENING == 1.0
