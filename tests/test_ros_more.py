"""Converter paths that tests/test_ros_recordings.py leaves out, on recordings written by real writers.

- the end effector from a pose topic instead of TF: ``geometry_msgs/PoseStamped`` (in ``base_link``,
  so the pose is chained through TF to the world), ``geometry_msgs/TransformStamped`` (in ``world``)
  and Foxglove's ``PoseInFrame``; the topic describes a tool tip 12 cm beyond TF's ``ee_link``, so a
  converter that read TF instead would be off by that much;
- MCAP with the ``ros1`` profile (``ros1msg`` schemas, ROS 1 serialisation: rosbags' deserialiser);
- MCAP chunks compressed with zstd and lz4 (and none), and ROS 2 bags compressed per message (zstd);
- the stored video: H.264 by default for recordings, AV1 on request, or the recorded JPEG frames
  copied (``--vcodec copy``), the codec recorded in ``meta/info.json`` and every frame read back.
"""

from __future__ import annotations

import json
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
    write_mcap_ros1,
    write_mcap_ros2,
    write_rosbag2,
)

from converters.ros.conversion import plan_input
from converters.ros.sources import open_recording
from gafdata.geometry import matrix_to_pose


def _plan(scene: Scene, rec: Path, tmp_path: Path, **over):
    return plan_input(str(rec), str(write_mapping(scene, tmp_path / "m.yaml", **over)), {})


def _paired(sets: list[list[int]], scene: Scene) -> None:
    assert all(len(set(s)) == 1 for s in sets), sets
    assert len(sets) >= scene.n_frames - 3


@pytest.mark.parametrize(
    "container, ee_pose",
    [
        ("rosbag2_sqlite3", "pose"),
        ("rosbag2_sqlite3", "transform"),
        ("rosbag1_plain", "pose"),
        ("rosbag1_plain", "transform"),
        ("mcap_ros2", "transform"),
        ("mcap_ros1", "pose"),
        ("mcap_foxglove", "pose"),
    ],
)
def test_end_effector_from_a_pose_topic(container, ee_pose, tmp_path):
    scene = Scene(n_frames=12, ee_pose=ee_pose)
    rec = CONTAINER_WRITERS[container](scene, tmp_path)
    plan = _plan(scene, rec, tmp_path)
    _paired(check_plan(scene, plan), scene)  # the state is the topic's tool tip (1e-5)
    ep = plan.episodes[0]
    tf_pos, _q = matrix_to_pose(scene.T_world_from_ee(ep.times))
    assert np.linalg.norm(ep.state[:, :3] - tf_pos, axis=1).min() > 0.1  # not TF's ee_link


def test_pose_topic_in_a_frame_tf_does_not_know(tmp_path):
    from gafdata.errors import GafDataError

    scene = Scene(n_frames=8, ee_pose="pose", ee_pose_frame="odom")
    rec = write_rosbag2(scene, tmp_path / "bag")
    with pytest.raises(GafDataError, match="end-effector pose frame odom") as e:
        _plan(scene, rec, tmp_path)
    assert "\n" not in str(e.value)


def test_mcap_with_the_ros1_profile(tmp_path):
    scene = Scene(n_frames=12)
    rec = write_mcap_ros1(scene, tmp_path / "ros1.mcap")
    with open_recording(rec) as r:
        assert r.container == "MCAP (ROS 1)"
        assert {t.encoding for t in r.topics.values()} == {"ros1"}
        assert all(t.usable for t in r.topics.values())
        assert r.topics["/front/camera_info"].msgtype == "sensor_msgs/msg/CameraInfo"
    plan = _plan(scene, rec, tmp_path)
    sets = check_plan(scene, plan)
    _paired(sets, scene)
    assert 7 not in [s[0] for s in sets]  # side dropped frame 7
    from converters.ros.inspect import inspect_recording

    report = inspect_recording(rec)
    assert report["suggested_mapping"]["world_frame"] == "world"


def _chunk_compressions(path: Path) -> set[str]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return {c.compression for c in summary.chunk_indexes}


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_mcap_chunk_compression(compression, tmp_path):
    scene = Scene(n_frames=12)
    rec = write_mcap_ros2(scene, tmp_path / f"{compression}.mcap", compression=compression)
    assert _chunk_compressions(rec) == {"" if compression == "none" else compression}
    _paired(check_plan(scene, _plan(scene, rec, tmp_path)), scene)


def test_mcap_ros1_profile_with_zstd_chunks(tmp_path):
    scene = Scene(n_frames=10, drop={})
    rec = write_mcap_ros1(scene, tmp_path / "z.mcap", compression="zstd")
    assert _chunk_compressions(rec) == {"zstd"}
    _paired(check_plan(scene, _plan(scene, rec, tmp_path)), scene)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_rosbag2_per_message_zstd(storage, tmp_path):
    import yaml

    scene = Scene(n_frames=12)
    rec = write_rosbag2(scene, tmp_path / f"zstd_{storage}", storage=storage, zstd_messages=True)
    meta = yaml.safe_load((rec / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert (meta["compression_mode"], meta["compression_format"]) == ("message", "zstd")
    _paired(check_plan(scene, _plan(scene, rec, tmp_path)), scene)


# ── the stored video ────────────────────────────────────────────────────
def _video_info(out: Path, cam: str) -> dict:
    info = json.loads((out / "meta" / "info.json").read_text())
    return info["features"][f"observation.images.{cam}"]["info"]


def _frames_in(out: Path, cam: str) -> int:
    import av

    (mp4,) = sorted((out / "videos" / f"observation.images.{cam}").rglob("*.mp4"))
    with av.open(str(mp4)) as c:
        return sum(1 for _ in c.decode(video=0))


def test_copy_keeps_recorded_jpeg_and_reencodes_the_rest():
    import cv2

    from converters.ros.conversion import CameraPlan, _ImageMaker
    from converters.ros.messages import FrameError
    from gafdata.video import EncodedFrame, jpeg_layout

    scene = Scene()
    img = scene.image("front", 3)
    img[10:20, 5:30] = (200, 30, 60)
    jpg = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
    layout = jpeg_layout(jpg)
    assert layout == (64, 48, "yuvj420p")

    class Rec:  # the "raw" message is already the decoded message
        def decode(self, topic, raw):
            return raw

    cp = CameraPlan("front", "static", "/front", "compressed_image", scene.K["front"], (64, 48), (64, 48))
    cp.jpeg, cp.copy = layout, True
    make = _ImageMaker(Rec(), cp, "rec.mcap")
    out = make({"format": "jpeg", "data": np.frombuffer(jpg, np.uint8)})
    assert isinstance(out, EncodedFrame) and out.jpeg == jpg  # the recorded bytes, not decoded
    j422 = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, 0x211111])[1]
    for other in (cv2.imencode(".png", img[..., ::-1])[1], j422):  # joins the stream re-encoded
        out = make({"format": "png", "data": other})
        assert isinstance(out, EncodedFrame) and jpeg_layout(out.jpeg) == layout
        assert np.abs(out.decode().astype(int) - img).mean() < 3
    with pytest.raises(FrameError, match="corrupt"):
        make({"format": "jpeg", "data": np.frombuffer(jpg[:10], np.uint8)})
    small = cv2.imencode(".jpg", img[::2, ::2, ::-1])[1]
    with pytest.raises(FrameError, match="the stream's first was"):
        make({"format": "jpeg", "data": small})


@pytest.mark.slow
@pytest.mark.parametrize("vcodec", [None, "h264", "av1"])
def test_convert_stores_video_and_records_its_codec(vcodec, tmp_path):
    from gaf.cli import main
    from gafdata import FramePairs
    from gafdata.validate import validate_dataset

    scene = Scene(n_frames=20, markers=[0, 10])  # two episodes: LeRobot appends the second to each video
    rec = write_mcap_ros2(scene, tmp_path / "r.mcap")
    m = write_mapping(scene, tmp_path / "m.yaml", episode_marker="/episode_start")
    out = tmp_path / "ds"
    argv = ["convert", str(rec), "--mapping", str(m), "--out", str(out)]
    assert main(argv + (["--vcodec", vcodec] if vcodec else [])) == 0
    assert validate_dataset(out) == []
    plan = plan_input(str(rec), str(m), {})
    assert len(plan.episodes) == 2
    for cam in CAMERAS:
        vi = _video_info(out, cam)
        # side is a raw Image topic: nothing to copy, it gets H.264.
        copied = vcodec is None and cam not in scene.raw_cameras  # the default is copy
        codec = "mjpeg" if copied else {"av1": "av1", "h264": "h264", None: "h264"}[vcodec]
        assert vi["video.codec"] == codec
        assert vi["video.pix_fmt"] == ("yuvj420p" if copied else "yuv420p")
        if codec == "h264":
            assert (vi["video.preset"], vi["video.crf"], vi["video.g"]) == ("ultrafast", 23, 2)
        if copied:
            assert (vi["video.g"], vi["video.crf"]) == (1, None) and "copied" in vi["gaf.video"]
        assert _frames_in(out, cam) == sum(len(ep) for ep in plan.episodes)  # no frame dropped
    fp = FramePairs(out, dt_frames=4)
    for i in (0, len(fp) // 2, len(fp) - 1):
        s = fp[i]
        ep = plan.episodes[int(s["episode_index"])]
        f = int(s["frame_index"])
        for j, ff in enumerate((f, f + 4)):
            for c, cam in enumerate(CAMERAS):
                k = capture_index(scene, cam, ep.ordinals[cam][ff : ff + 1])[0]
                rgb = s["images"][j, c].numpy().reshape(3, -1).mean(axis=1) * 255
                assert np.abs(rgb - np.array(scene.color(cam, k))).max() < 4, (cam, k, rgb)
    assert int(fp[len(fp) - 1]["episode_index"]) == 1
