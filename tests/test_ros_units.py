"""Unit tests of the ROS converter's pieces: message decoding, the TF buffer, sync, the mapping."""

from __future__ import annotations

import base64

import cv2
import numpy as np
import pytest

from converters.ros.mapping import camera_name, mapping_from_dict
from converters.ros.messages import (
    FrameError,
    decode_depth,
    decode_image,
    parse_camera_info,
    parse_joint_state,
    parse_transforms,
    peek_stamp,
    stamp_ns,
)
from converters.ros.sources import normalize_type
from converters.ros.sync import (
    effective_stamps,
    error_summary,
    hold,
    interpolate,
    interpolate_poses,
    synchronise,
)
from converters.ros.tf import ExtrapolationError, TFBuffer, TFError
from gafdata.errors import ConversionError
from gafdata.geometry import (
    invert_transform,
    make_transform,
    matrix_to_pose,
    pose_to_matrix,
    rotvec_to_matrix,
)

RNG = np.random.default_rng(0)


def _rgb(h=6, w=5):
    return RNG.integers(0, 256, (h, w, 3), dtype=np.uint8)


# ── images ──────────────────────────────────────────────────────────────
@pytest.mark.parametrize("enc", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8", "rgb16", "mono16"])
def test_raw_encodings_with_step_padding(enc):
    rgb = _rgb()
    h, w = rgb.shape[:2]
    if enc == "rgb8":
        px = rgb
    elif enc == "bgr8":
        px = rgb[..., ::-1]
    elif enc == "rgba8":
        px = np.concatenate([rgb, np.full((h, w, 1), 7, np.uint8)], axis=2)
    elif enc == "bgra8":
        px = np.concatenate([rgb[..., ::-1], np.full((h, w, 1), 7, np.uint8)], axis=2)
    elif enc == "mono8":
        rgb = np.repeat(rgb[..., :1], 3, axis=2)
        px = rgb[..., :1]
    elif enc == "rgb16":
        px = rgb.astype(np.uint16) << 8
    else:
        rgb = np.repeat(rgb[..., :1], 3, axis=2)
        px = rgb[..., :1].astype(np.uint16) << 8
    row = px.reshape(h, -1).view(np.uint8) if px.dtype == np.uint16 else px.reshape(h, -1)
    pad = 6
    data = np.zeros((h, row.shape[1] + pad), np.uint8)
    data[:, : row.shape[1]] = row
    msg = {
        "height": h,
        "width": w,
        "encoding": enc,
        "step": row.shape[1] + pad,
        "is_bigendian": 0,
        "data": data.tobytes(),
    }
    np.testing.assert_array_equal(decode_image(msg, "image"), rgb)


def test_big_endian_16bit_and_short_data():
    rgb = _rgb()
    px = (rgb.astype(np.uint16) << 8).astype(">u2").reshape(rgb.shape[0], -1)
    msg = {"height": 6, "width": 5, "encoding": "rgb16", "step": 30, "is_bigendian": 1, "data": px.tobytes()}
    np.testing.assert_array_equal(decode_image(msg, "image"), rgb)
    with pytest.raises(FrameError, match="needs 90 bytes"):
        decode_image({**msg, "encoding": "rgb8", "step": 15, "data": b"x" * 30}, "image", what="cam")


def test_compressed_jpeg_png_bgr_to_rgb_and_corrupt():
    rgb = np.zeros((8, 8, 3), np.uint8)
    rgb[..., 0] = 200  # red
    _ok, png = cv2.imencode(".png", rgb[..., ::-1])
    out = decode_image({"format": "png", "data": png.tobytes()}, "compressed_image")
    np.testing.assert_array_equal(out, rgb)
    _ok, jpg = cv2.imencode(".jpg", rgb[..., ::-1])
    out = decode_image(
        {"format": "rgb8; jpeg compressed bgr8", "data": base64.b64encode(jpg.tobytes()).decode()},
        "compressed_image",
    )
    assert abs(int(out[0, 0, 0]) - 200) < 4 and out[0, 0, 2] < 4
    with pytest.raises(FrameError, match="corrupt"):
        decode_image({"format": "jpeg", "data": jpg.tobytes()[:10]}, "compressed_image")


def test_depth_16uc1_32fc1_png16_and_compressed_depth():
    depth = RNG.integers(0, 5000, (4, 6), dtype=np.uint16)
    msg = {"height": 4, "width": 6, "encoding": "16UC1", "step": 12, "data": depth.tobytes()}
    np.testing.assert_array_equal(decode_depth(msg, "image"), depth)
    f = depth.astype(np.float32) / 1000
    msg = {"height": 4, "width": 6, "encoding": "32FC1", "step": 24, "data": f.tobytes()}
    np.testing.assert_array_equal(decode_depth(msg, "image"), f)
    _ok, png = cv2.imencode(".png", depth)
    np.testing.assert_array_equal(
        decode_depth({"format": "16UC1; png", "data": png.tobytes()}, "compressed_image"), depth
    )
    header = np.array([(0, 0.0, 0.0)], dtype="<i4,<f4,<f4").tobytes()
    got = decode_depth(
        {"format": "16UC1; compressedDepth", "data": header + png.tobytes()}, "compressed_image"
    )
    assert got.dtype == np.uint16
    np.testing.assert_array_equal(got, depth)
    with pytest.raises(FrameError, match="depth"):
        decode_image({"format": "16UC1; compressedDepth", "data": header + png.tobytes()}, "compressed_image")


def test_stamps_frames_and_header_peek():
    msg = {"header": {"stamp": {"sec": 12, "nanosec": 345}, "frame_id": "/cam"}}
    assert stamp_ns(msg) == 12_000_000_345
    assert stamp_ns({"timestamp": {"sec": 1, "nsec": 2}}) == 1_000_000_002
    from rosbags.typesys import Stores, get_typestore

    for store, enc, ser in (
        (Stores.ROS2_HUMBLE, "cdr", "serialize_cdr"),
        (Stores.ROS1_NOETIC, "ros1", "serialize_ros1"),
    ):
        ts = get_typestore(store)
        T = ts.types
        hdr = (
            T["std_msgs/msg/Header"](
                seq=3, stamp=T["builtin_interfaces/msg/Time"](sec=5, nanosec=7), frame_id="cam_opt"
            )
            if store == Stores.ROS1_NOETIC
            else T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=5, nanosec=7), frame_id="cam_opt"
            )
        )
        m = T["sensor_msgs/msg/CompressedImage"](header=hdr, format="jpeg", data=np.zeros(3, np.uint8))
        raw = getattr(ts, ser)(m, "sensor_msgs/msg/CompressedImage")
        assert peek_stamp(raw, enc) == (5_000_000_007, "cam_opt")


def test_camera_info_ros1_ros2_foxglove_binning_roi():
    K = [500.0, 0, 320.0, 0, 510.0, 240.0, 0, 0, 1]
    ros2 = {
        "header": {"frame_id": "c"},
        "width": 640,
        "height": 480,
        "k": K,
        "d": [0.1, 0, 0, 0, 0],
        "distortion_model": "plumb_bob",
        "p": [0] * 12,
    }
    ros1 = {
        "header": {"frame_id": "c"},
        "width": 640,
        "height": 480,
        "K": K,
        "D": [0.1, 0, 0, 0, 0],
        "distortion_model": "plumb_bob",
    }
    a, b = parse_camera_info(ros2), parse_camera_info(ros1)
    assert a.same_as(b) and a.calibrated and a.distortion_model == "plumb_bob"
    fox = {"frame_id": "c", "width": 640, "height": 480, "K": K, "D": [], "distortion_model": ""}
    assert parse_camera_info(fox).frame_id == "c"
    binned = parse_camera_info(
        {
            **ros2,
            "binning_x": 2,
            "binning_y": 2,
            "roi": {"x_offset": 100, "y_offset": 40, "width": 400, "height": 300},
        }
    )
    assert binned.image_size() == (200, 150)
    Kb = binned.image_K()
    # A full-resolution pixel centre u maps to binned (u - offset - (b - 1) / 2) / b.
    np.testing.assert_allclose(
        Kb, [[250.0, 0, (320 - 100 - 0.5) / 2], [0, 255.0, (240 - 40 - 0.5) / 2], [0, 0, 1]]
    )
    assert not parse_camera_info({**ros2, "k": [0.0] * 9}).calibrated


def test_transforms_legacy_and_foxglove_and_joints():
    ts = {
        "header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": "/world"},
        "child_frame_id": "/a",
        "transform": {"translation": {"x": 1, "y": 2, "z": 3}, "rotation": {"x": 0, "y": 0, "z": 0, "w": 1}},
    }
    for typ in ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage"):
        (tr,) = parse_transforms({"transforms": [ts]}, typ)
        assert (tr.parent, tr.child, tr.stamp_ns) == ("world", "a", 1_000_000_000)
    fox = {
        "timestamp": {"sec": 2, "nsec": 0},
        "parent_frame_id": "w",
        "child_frame_id": "b",
        "translation": {"x": 1},
        "rotation": {"w": 1},
    }
    (tr,) = parse_transforms({"transforms": [fox]}, "foxglove.FrameTransforms")
    assert tr.child == "b" and tr.t[0] == 1 and tr.q[3] == 1
    _st, names, pos = parse_joint_state(
        {"header": {"stamp": {"sec": 3, "nanosec": 0}}, "name": ["a", "b"], "position": [1.0, 2.0]},
        "sensor_msgs/msg/JointState",
    )
    assert names == ["a", "b"] and pos.tolist() == [1.0, 2.0]
    with pytest.raises(FrameError, match="names"):
        parse_joint_state({"name": ["a"], "position": []}, "sensor_msgs/msg/JointState")


def test_normalize_type():
    assert normalize_type("test_msgs/BasicTypes") == "test_msgs/msg/BasicTypes"
    assert normalize_type("sensor_msgs/msg/Image") == "sensor_msgs/msg/Image"
    assert normalize_type("foxglove.RawImage") == "foxglove.RawImage"


# ── TF buffer ───────────────────────────────────────────────────────────
def _random_T():
    return make_transform(rotvec_to_matrix(RNG.normal(size=3)), RNG.normal(size=3))


def test_tf_static_chains_match_pytransform3d():
    from pytransform3d.transform_manager import TransformManager

    tm = TransformManager()
    buf = TFBuffer()
    edges = [
        ("world", "base"),
        ("base", "l1"),
        ("l1", "l2"),
        ("l2", "ee"),
        ("world", "cam"),
        ("base", "arm2"),
    ]
    for parent, child in edges:
        T = _random_T()
        tm.add_transform(child, parent, T)  # pytransform3d: child -> parent maps child points into parent
        pos, q = matrix_to_pose(T)
        buf.add(parent, child, 0, pos, q, static=True)
    for target, source in [("world", "ee"), ("cam", "ee"), ("ee", "cam"), ("arm2", "l2"), ("l1", "l1")]:
        np.testing.assert_allclose(
            buf.lookup(target, source, 123), tm.get_transform(source, target), atol=1e-10
        )
    assert buf.roots() == ["world"] and buf.parent("ee") == "l2" and buf.is_static("ee")


def test_tf_dynamic_interpolation_slerp_and_no_extrapolation():
    from pytransform3d.rotations import quaternion_slerp

    buf = TFBuffer()
    times = np.array([0, 100, 250, 400])
    Ts = [_random_T() for _ in times]
    for t, T in zip(times, Ts, strict=True):
        pos, q = matrix_to_pose(T)
        buf.add("world", "ee", int(t), pos, q)
    T_static = _random_T()
    buf.add("ee", "cam", 0, *matrix_to_pose(T_static), static=True)
    for t in (0, 40, 100, 180, 399, 400):
        i = max(1, int(np.searchsorted(times, t)))
        f = (t - times[i - 1]) / (times[i] - times[i - 1])
        p0, q0 = matrix_to_pose(Ts[i - 1])
        p1, q1 = matrix_to_pose(Ts[i])
        wxyz = quaternion_slerp(np.roll(q0, 1), np.roll(q1, 1), f, shortest_path=True)
        expect = pose_to_matrix(p0 + f * (p1 - p0), np.roll(wxyz, -1)) @ T_static
        np.testing.assert_allclose(buf.lookup("world", "cam", t), expect, atol=1e-9)
    np.testing.assert_allclose(
        buf.lookup("cam", "world", [40, 180]),
        invert_transform(buf.lookup("world", "cam", [40, 180])),
        atol=1e-9,
    )
    with pytest.raises(ExtrapolationError, match="extrapolation"):
        buf.lookup("world", "cam", 401)
    assert TFBuffer(tolerance_ns=5).__class__ and buf.chain_span("world", "cam") == (0, 400)
    tol = TFBuffer(tolerance_ns=10)
    tol.add("w", "a", 0, [0, 0, 0], [0, 0, 0, 1])
    tol.add("w", "a", 10, [1, 0, 0], [0, 0, 0, 1])
    assert tol.lookup("w", "a", 15)[0, 3] == 1.0


def test_tf_unconnected_and_unknown_frames():
    buf = TFBuffer()
    buf.add("world", "a", 0, [0, 0, 0], [0, 0, 0, 1], static=True)
    buf.add("odom", "b", 0, [0, 0, 0], [0, 0, 0, 1], static=True)
    with pytest.raises(TFError, match="not connected"):
        buf.lookup("a", "b", 0)
    with pytest.raises(TFError, match="not in the TF tree"):
        buf.lookup("world", "zzz", 0)
    with pytest.raises(TFError, match="loop"):
        buf.add("a", "world", 0, [0, 0, 0], [0, 0, 0, 1])


# ── sync ────────────────────────────────────────────────────────────────
def test_sync_jitter_skew_drops_and_no_repeats():
    n = 50
    base = 10**18 + np.arange(n) * 33_333_333
    cams = {
        "ref": base + RNG.integers(-2_000_000, 2_000_000, n),
        "b": base + 9_000_000 + RNG.integers(-2_000_000, 2_000_000, n),  # clock skew 9 ms
        "c": np.delete(base + RNG.integers(-2_000_000, 2_000_000, n), [10, 11]),  # two dropped frames
    }
    res = synchronise(cams, "ref", fps=30)
    # every set pairs images of the same capture index
    c_index = np.delete(np.arange(n), [10, 11])
    np.testing.assert_array_equal(res.indices["ref"], res.indices["b"])
    np.testing.assert_array_equal(c_index[res.indices["c"]], res.indices["ref"])
    assert 10 not in res.indices["ref"] and 11 not in res.indices["ref"]
    assert len(np.unique(res.indices["c"])) == len(res)
    assert res.errors.max() < 0.0135 and res.dropped
    # resampling a 30 Hz camera to 10 Hz takes every third frame, no image twice
    res10 = synchronise(cams, "ref", fps=10)
    assert np.all(np.diff(res10.indices["ref"]) >= 2)
    # a skew near a whole period pairs the wrong images unless the mapping's time_offset corrects it
    far = {"ref": cams["ref"], "b": cams["b"] + 20_000_000}
    mis = synchronise(far, "ref", fps=30)
    assert np.all(mis.indices["b"] == mis.indices["ref"] - 1)
    fixed = synchronise({"ref": far["ref"], "b": far["b"] - 29_000_000}, "ref", fps=30)
    np.testing.assert_array_equal(fixed.indices["ref"], fixed.indices["b"])
    assert error_summary(res.errors)["max"] == pytest.approx(res.errors.max())


def test_stamp_fallback_interpolation_and_hold():
    st, n = effective_stamps(np.array([0, 5, 0]), np.array([1, 6, 9]))
    assert st.tolist() == [1, 5, 9] and n == 2
    v = interpolate(np.array([0, 10]), np.array([[0.0, 1.0], [10.0, 3.0]]), np.array([5, 10]))
    np.testing.assert_allclose(v, [[5.0, 2.0], [10.0, 3.0]])
    held, before = hold(np.array([10, 20]), np.array([1.0, 2.0]), np.array([5, 10, 19, 25]))
    assert held[:, 0].tolist() == [1.0, 1.0, 1.0, 2.0] and before == 1
    T0, T1 = make_transform(np.eye(3), [0, 0, 0]), make_transform(rotvec_to_matrix([0, 0, 1.0]), [2, 0, 0])
    mid = interpolate_poses(np.array([0, 10]), np.stack([T0, T1]), np.array([5]))[0]
    np.testing.assert_allclose(mid, make_transform(rotvec_to_matrix([0, 0, 0.5]), [1, 0, 0]), atol=1e-12)


# ── mapping ─────────────────────────────────────────────────────────────
def test_mapping_validation_messages():
    ok = mapping_from_dict({"fps": 15, "cameras": {"front": {"topic": "/f", "info": "/fi"}}})
    assert ok.reference == "front" and ok.slop_ns == int(0.5 / 15 * 1e9)
    for bad, match in [
        ({}, "cameras"),
        ({"cameras": {"Front!": "/f"}}, "lower-case"),
        ({"cameras": {"f": {"topic": "/f", "role": "moving"}}}, "role"),
        ({"cameras": {"f": "/f"}, "fps": 7.5}, "fps"),
        ({"cameras": {"f": "/f"}, "colour": 1}, "unknown key"),
        ({"cameras": {"f": {"topic": "/f", "K": [1, 2]}}}, "9 numbers"),
        ({"cameras": {"f": "/f"}, "reference_camera": "g"}, "reference_camera"),
        ({"cameras": {"f": "/f"}, "gripper": {"min": 0}}, "gripper"),
    ]:
        with pytest.raises(ConversionError, match=match):
            mapping_from_dict(bad, where="m.yaml")
    assert camera_name("/cam/front/image_raw/compressed") == "cam_front"
    assert mapping_from_dict(ok.to_dict()).to_dict() == ok.to_dict()


# ── the container registry and the converter's options ──────────────────
def test_one_container_registry_serves_detect_open_and_the_help(tmp_path):
    import converters.ros as ros
    from converters.ros.sources import CONTAINERS, READERS, RECORDING_SUFFIXES, container_names, open_recording
    from gafdata.errors import RecordingError

    assert RECORDING_SUFFIXES == (".mcap", ".bag", ".db3")
    assert all(c.storage in READERS for c in CONTAINERS.values())
    assert container_names() == ".mcap, .bag, .db3 or a ROS 2 bag folder"
    assert container_names() in ros.DESCRIPTION
    bag = tmp_path / "bag"
    bag.mkdir()
    assert not ros.detect([str(bag)])
    (bag / "metadata.yaml").write_text("")
    assert ros.detect([str(bag), str(tmp_path / "a.MCAP"), str(tmp_path / "b.db3"), str(tmp_path / "c.bag")])
    assert not ros.detect([]) and not ros.detect([str(tmp_path / "x.yaml")])
    (tmp_path / "x.txt").write_text("")
    with pytest.raises(RecordingError, match=r"'\.txt' \(expected \.mcap, \.bag, \.db3 or a bag folder\)"):
        open_recording(tmp_path / "x.txt")
    (tmp_path / "plain").mkdir()
    with pytest.raises(RecordingError, match=r"without metadata\.yaml is not a ROS 2 bag; .* its \.db3/\.mcap files"):
        open_recording(tmp_path / "plain")


def test_ros_options_come_from_the_command_line_and_are_checked():
    import argparse
    from pathlib import Path

    from converters.ros import RosOptions
    from converters.ros.cli import add_arguments, options_from_args

    p = argparse.ArgumentParser()
    for flag in ("--dt-frames", "--workers"):
        p.add_argument(flag, type=int, default=None)
    for flag in ("--images", "--overwrite", "--resume"):
        p.add_argument(flag, action="store_true")
    add_arguments(p.add_argument_group("ros"))
    o = options_from_args(p.parse_args(["--mapping", "m.yaml", "--fps", "5", "--dt-frames", "4", "--images"]))
    assert (o.mapping, o.fps, o.task, o.vcodec) == (Path("m.yaml"), 5, None, "copy")
    assert (o.common.video, o.common.workers, o.overrides()) == (False, 1, {"fps": 5, "dt_frames": 4, "task": None})
    assert options_from_args(p.parse_args([])).mapping is None
    with pytest.raises(SystemExit):
        p.parse_args(["--fps", "0"])
    with pytest.raises(ValueError, match="vcodec"):
        RosOptions(vcodec="mjpeg")
    with pytest.raises(ValueError, match="fps"):
        RosOptions(fps=0)
