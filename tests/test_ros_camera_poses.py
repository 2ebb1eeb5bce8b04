"""Camera poses without TF, one /tf of two TF types, header-stamp rates, and the no-overlap hint.

Recordings are written with the real writers (``ros_recordings``) and carry known ground truth; one
test repairs the image payloads of a real third-party recording (``rosbags_rs``) and takes its camera
pose from the recording's own ``nav_msgs/Odometry`` topic.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from ros_recordings import (
    CAMERAS,
    Scene,
    _ros1_dict,
    _ros1_typestore,
    build,
    capture_index,
    check_plan,
    write_mapping,
    write_rosbag2,
)

from converters.ros.conversion import plan_input
from converters.ros.mapping import mapping_from_dict
from converters.ros.messages import parse_pose
from gaf.cli import main
from gafdata.errors import GafDataError
from gafdata.geometry import invert_transform

SHARED = Path(__file__).parents[2] / "shared" / "fixtures" / "recordings"


def _no_tf_scene(**kw) -> Scene:
    """Nothing on /tf or /tf_static; the end effector (tool tip) on /ee_transform in ``world``."""
    return Scene(tf=False, ee_pose="transform", **kw)


def _T_cam_from_tip(scene: Scene) -> np.ndarray:
    """The wrist camera relative to the tool tip that /ee_transform publishes."""
    return invert_transform(invert_transform(scene.T_ee_from_tip) @ scene.T_ee_from_wrist)


def _check_cameras(scene: Scene, plan, truth: dict[str, np.ndarray | None]) -> None:
    """Every camera's T_cam_from_world at its own image stamps: the scene's, or ``truth[cam]``."""
    for ep in plan.episodes:
        for cam in CAMERAS:
            k = capture_index(scene, cam, ep.ordinals[cam])
            want = truth.get(cam)
            want = scene.T_cam_from_world(cam, scene.stamps[cam][k]) if want is None else want
            np.testing.assert_allclose(ep.T_cam_from_world[cam], np.broadcast_to(want, (len(k), 4, 4)), atol=1e-5)


# ── item 1: camera poses without TF ──
@pytest.mark.parametrize("kind", ["pose", "transform", "odometry"])
def test_cameras_without_tf(tmp_path, kind):
    scene = _no_tf_scene(camera_pose={"wrist": kind})
    rec = write_rosbag2(scene, tmp_path / "bag")
    cams = scene.mapping()["cameras"]
    cams["front"]["frame"] = "world"  # the world origin: identity, no TF needed
    cams["side"]["T_cam_from_world"] = scene.T_cam_from_world("side", 0).tolist()
    cams["wrist"]["pose_topic"] = "/wrist/pose"  # moving: interpolated at each image stamp
    plan = plan_input(str(rec), str(write_mapping(scene, tmp_path / "m.yaml", cameras=cams)), {})
    assert len(plan.episodes[0]) >= scene.n_frames - 3
    _check_cameras(scene, plan, {"front": np.eye(4)})
    pos = plan.episodes[0].state[:, :3]
    np.testing.assert_allclose(pos, scene.T_world_from_tip(plan.episodes[0].times)[:, :3, 3], atol=1e-5)
    assert plan.ee_frame == "tool_tip"  # the TransformStamped's child frame, not the topic name


def test_wrist_camera_from_T_cam_from_ee_without_tf(tmp_path):
    scene = _no_tf_scene()
    rec = write_rosbag2(scene, tmp_path / "bag")
    cams = scene.mapping()["cameras"]
    for cam in ("front", "side"):
        cams[cam]["T_world_from_cam"] = invert_transform(scene.T_cam_from_world(cam, 0)).tolist()
    cams["wrist"] = {k: v for k, v in cams["wrist"].items() if k != "role"}  # role wrist by default
    cams["wrist"]["T_cam_from_ee"] = _T_cam_from_tip(scene).tolist()
    plan = plan_input(str(rec), str(write_mapping(scene, tmp_path / "m.yaml", cameras=cams)), {})
    _check_cameras(scene, plan, {})
    assert next(c for c in plan.cameras if c.name == "wrist").role == "wrist"


def test_camera_without_a_pose_names_the_options(tmp_path):
    scene = _no_tf_scene(n_frames=6)
    rec = write_rosbag2(scene, tmp_path / "bag")
    with pytest.raises(GafDataError) as e:
        plan_input(str(rec), str(write_mapping(scene, tmp_path / "m.yaml")), {})
    msg = str(e.value)
    assert "camera front" in msg and "no TF" in msg and "T_world_from_cam" in msg and "docs/recordings.md" in msg


def test_mapping_rejects_bad_camera_poses():
    base = {"cameras": {"front": {"topic": "/f"}}}
    with pytest.raises(GafDataError, match="one camera pose source"):
        mapping_from_dict(
            {"cameras": {"front": {"topic": "/f", "pose_topic": "/p", "T_cam_from_ee": np.eye(4).tolist()}}}
        )
    with pytest.raises(GafDataError, match=r"cameras\.front\.T_world_from_cam: not a rigid transform"):
        mapping_from_dict({"cameras": {"front": {"topic": "/f", "T_world_from_cam": (2 * np.eye(4)).tolist()}}})
    with pytest.raises(GafDataError, match=r"cameras\.front\.T_cam_from_world: give a 4x4 matrix"):
        mapping_from_dict({"cameras": {"front": {"topic": "/f", "T_cam_from_world": [1, 2, 3]}}})
    m = mapping_from_dict(base)
    assert m.cameras[0].pose_source == "tf"
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 0.3]
    m = mapping_from_dict({"cameras": {"front": {"topic": "/f", "T_cam_from_world": T.tolist()}}})
    np.testing.assert_allclose(m.cameras[0].T_world_from_cam, invert_transform(T))
    assert mapping_from_dict(m.to_dict()).cameras[0].pose_source == "fixed"  # round trip through YAML form


def test_pose_topic_of_the_wrong_type_is_named(tmp_path):
    scene = _no_tf_scene(n_frames=6)
    rec = write_rosbag2(scene, tmp_path / "bag")
    cams = scene.mapping()["cameras"]
    cams["front"]["pose_topic"] = "/joint_states"
    with pytest.raises(GafDataError, match="camera front pose topic /joint_states has type sensor_msgs/msg/JointState"):
        plan_input(str(rec), str(write_mapping(scene, tmp_path / "m.yaml", cameras=cams)), {})


def test_parse_pose_reads_odometry_and_covariance_poses():
    pose = {"position": {"x": 1.0, "y": 2.0, "z": 3.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
    header = {"stamp": {"sec": 5, "nanosec": 7}, "frame_id": "/odom"}
    odom = parse_pose({"header": header, "child_frame_id": "base", "pose": {"pose": pose}}, "nav_msgs/msg/Odometry")
    assert (odom.stamp_ns, odom.parent, odom.child) == (5_000_000_007, "odom", "base")
    np.testing.assert_allclose(odom.t, [1, 2, 3])
    cov = parse_pose({"header": header, "pose": {"pose": pose}}, "geometry_msgs/msg/PoseWithCovarianceStamped")
    np.testing.assert_allclose(cov.q, [0, 0, 0, 1])


def test_inspect_suggests_camera_poses_without_tf(tmp_path, capsys):
    scene = _no_tf_scene(n_frames=6, camera_pose={"wrist": "pose"})
    rec = write_rosbag2(scene, tmp_path / "bag")
    assert main(["inspect", str(rec), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    notes = " ".join(r["suggestion_notes"])
    assert "no TF in the recording" in notes and "T_world_from_cam" in notes and "pose_topic" in notes
    m = r["suggested_mapping"]
    assert m["world_frame"] == "world" and m["ee_pose_topic"] == "/ee_transform"
    assert m["cameras"]["wrist"]["pose_topic"] == "/wrist/pose"
    assert m["cameras"]["front"]["frame"] == "world"  # one camera placed at the origin
    assert "side" in notes and "T_world_from_cam" in notes


def _repaired_rosbags_rs(dst: Path) -> Path:
    """The rosbags_rs fixture as a ROS 2 bag, every byte kept but the deliberately invalid JPEG
    payloads, replaced by a valid 640x480 JPEG (the size its CameraInfo describes)."""
    import cv2
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from converters.ros.sources import open_recording

    ts = get_typestore(Stores.ROS2_HUMBLE)
    topics = [
        "/test/sensor_msgs/compressed_image",
        "/test/sensor_msgs/camera_info",
        "/test/nav_msgs/odometry",
        "/test/geometry_msgs/pose_stamped",
    ]
    ok, jpg = cv2.imencode(".jpg", np.full((480, 640, 3), 120, np.uint8))
    assert ok
    with (
        open_recording(SHARED / "rosbags_rs/test_bag_mcap") as rec,
        Writer(dst, version=8, storage_plugin=StoragePlugin.MCAP) as w,
    ):
        conns = {t: w.add_connection(t, rec.topics[t].msgtype, typestore=ts) for t in topics}
        for topic, t, raw in rec.messages(topics):
            if topic == topics[0]:
                msg = rec.decode(topic, raw)
                msg.data = jpg.reshape(-1)
                raw = ts.serialize_cdr(msg, rec.topics[topic].msgtype)
            w.write(conns[topic], t, bytes(raw))
    return dst


@pytest.mark.skipif(not SHARED.is_dir(), reason="shared/fixtures/recordings is not checked out")
def test_real_recording_camera_pose_from_its_odometry(tmp_path):
    rec = _repaired_rosbags_rs(tmp_path / "rr")
    mapping = {
        "fps": 15,
        "world_frame": "test_frame",
        "ee_pose_topic": "/test/geometry_msgs/pose_stamped",
        "cameras": {
            "cam": {
                "topic": "/test/sensor_msgs/compressed_image",
                "info": "/test/sensor_msgs/camera_info",
                "pose_topic": "/test/nav_msgs/odometry",  # base_link in test_frame: no TF edge for it
                "optical": False,
            }
        },
    }
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(mapping))
    plan = plan_input(str(rec), str(tmp_path / "m.yaml"), {})
    assert len(plan.episodes) == 1 and len(plan.episodes[0]) == 1
    np.testing.assert_allclose(plan.cameras[0].K[0], [525.0, 0.0, 320.0])
    # Odometry: base_link at (1, 2, 0) in test_frame, x forward: the optical frame looks along +x.
    from converters.ros.poses import T_BODY_FROM_OPTICAL

    T_world_from_body = np.eye(4)
    T_world_from_body[:3, 3] = [1.0, 2.0, 0.0]
    want = invert_transform(T_world_from_body @ T_BODY_FROM_OPTICAL)
    np.testing.assert_allclose(plan.episodes[0].T_cam_from_world["cam"][0], want, atol=1e-9)
    assert plan.ee_frame == "ee"  # a PoseStamped names no child frame; never the topic name


# ── item 2: /tf with tf2_msgs/TFMessage and the legacy tf/tfMessage ──
def test_tf_topic_with_both_tf_types_is_one_stream(tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    scene = Scene()
    ts = _ros1_typestore(get_typestore(Stores.ROS1_NOETIC))
    path = tmp_path / "mixed.bag"
    conns: dict[str, object] = {}
    n_tf = 0
    with Writer(path) as w:
        for t, topic, typ, fields in scene.events():
            key = topic
            if topic == "/tf":
                n_tf += 1
                key = "/tf legacy" if n_tf % 2 else "/tf"
            if key not in conns:
                if key == "/tf legacy":
                    msgdef, md5 = ts.generate_msgdef(typ)
                    conns[key] = w.add_connection("/tf", "tf/msg/tfMessage", msgdef=msgdef, md5sum=md5)
                else:
                    conns[key] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[key], t, ts.serialize_ros1(build(ts, typ, _ros1_dict(fields)), typ))
    plan = plan_input(str(path), str(write_mapping(scene, tmp_path / "m.yaml")), {})
    assert not any("/tf skipped" in w for w in plan.warnings), plan.warnings
    assert all(len(set(s)) == 1 for s in check_plan(scene, plan))


# ── item 3: rates from header stamps ──
def test_inspect_rates_use_header_stamps(tmp_path, capsys):
    scene = Scene(n_frames=20)
    for cam in CAMERAS:  # bursty receive times: 5 messages within 5 µs, every 0.5 s
        k = np.arange(scene.n_frames)
        scene.receive[cam] = scene.stamps[cam][0] + 50_000_000 + (k // 5) * 500_000_000 + (k % 5) * 1000
    rec = write_rosbag2(scene, tmp_path / "bag")
    assert main(["inspect", str(rec), "--json"]) == 0
    t = {e["topic"]: e for e in json.loads(capsys.readouterr().out)["topics"]}
    for topic in ("/front/camera_info", "/front/image_raw/compressed", "/side/image_raw"):
        assert t[topic]["rate_from"] == "header"
        assert 8.0 < t[topic]["rate_hz"] < 12.5, (topic, t[topic]["rate_hz"])
    assert t["/tf"]["rate_from"] == "receive"  # a TFMessage has no header of its own


# ── item 4: cameras that do not overlap in time ──
def test_no_overlap_names_the_offset_and_the_time_offset(tmp_path):
    scene = Scene(n_frames=10, skew_ns={"side": 30_000_000_000}, drop={}, jitter_ns=0)
    rec = write_rosbag2(scene, tmp_path / "bag")
    with pytest.raises(GafDataError) as e:
        plan_input(str(rec), str(write_mapping(scene, tmp_path / "m.yaml")), {})
    msg = str(e.value)
    assert "cameras do not overlap in time" in msg and "camera side starts +30.000 s from front" in msg, msg
    assert "cameras.side.time_offset: -30.000" in msg
    cams = scene.mapping()["cameras"]
    cams["side"]["time_offset"] = -30.0
    plan = plan_input(str(rec), str(write_mapping(scene, tmp_path / "m2.yaml", cameras=cams)), {})
    assert len(plan.episodes[0]) >= 8


def test_docs_example_mapping_parses():
    text = (Path(__file__).parents[1] / "docs" / "recordings.md").read_text()
    m = mapping_from_dict(yaml.safe_load(text.split("```yaml")[1].split("```")[0]), where="docs/recordings.md")
    assert [c.pose_source for c in m.cameras] == ["tf", "fixed", "ee", "topic"]
    assert [c.role for c in m.cameras] == ["static", "static", "wrist", "static"]
