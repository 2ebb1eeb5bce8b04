"""Recordings with known ground truth, written with the real writers of each container.

:class:`Scene` is a 3-camera set-up (two static cameras, one on the wrist) with a robot whose
end-effector moves at constant linear and angular velocity, so TF interpolation (linear + SLERP)
between samples is exact and the true ``T_cam_from_world`` at any time is known in closed form.
Every image is a flat colour: red encodes the frame number, green the camera, so pairing can be read
back from the pixels.

Writers: :func:`write_rosbag2` (rosbags, sqlite3 or mcap storage, optional per-message zstd),
:func:`write_rosbag1` (rosbags, plain/lz4/bz2, legacy ``tf/tfMessage`` option), :func:`write_mcap_ros2`
(``mcap_ros2.writer``, zstd/lz4/no chunk compression), :func:`write_mcap_ros1` (``mcap.writer`` with
the ``ros1`` profile and rosbags' ROS 1 serialiser) and :func:`write_mcap_foxglove`
(``mcap_protobuf.writer`` with Foxglove schemas).

With ``Scene(ee_pose=...)`` the end effector is also published as a pose topic for a tool tip
``T_ee_from_tip`` beyond the TF frame ``ee_link``: ``"pose"`` (``geometry_msgs/PoseStamped`` on
``/ee_pose`` in ``base_link``; ``foxglove.PoseInFrame`` in the Foxglove writer) or ``"transform"``
(``geometry_msgs/TransformStamped`` on ``/ee_transform``, ``world`` -> ``tool_tip``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from gafdata.geometry import invert_transform, make_transform, matrix_to_pose, rotvec_to_matrix

T0_NS = 1_700_000_000_000_000_000
CAMERAS = ("front", "side", "wrist")


def _look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_world_from_cam`` of an OpenCV camera at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_transform(np.stack([x, y, z], axis=1), eye)


@dataclass
class Scene:
    """Ground truth and recording knobs (times in ns, sizes in pixels)."""

    n_frames: int = 20
    cam_hz: float = 10.0
    tf_hz: float = 50.0
    joint_hz: float = 50.0
    width: int = 64
    height: int = 48
    jitter_ns: int = 3_000_000
    skew_ns: dict[str, int] = field(default_factory=lambda: {"side": 12_000_000})
    latency_ns: tuple[int, int] = (10_000_000, 70_000_000)
    drop: dict[str, list[int]] = field(default_factory=lambda: {"side": [7]})
    zero_stamps: dict[str, list[int]] = field(default_factory=dict)
    corrupt: dict[str, list[int]] = field(default_factory=dict)
    raw_cameras: tuple[str, ...] = ("side",)
    markers: list[int] = field(default_factory=list)
    info_zero_K: bool = False
    distortion: dict[str, list[float]] = field(default_factory=dict)  # camera -> plumb_bob D
    info_change_at: int | None = None  # frame from which CameraInfo of "front" changes
    depth: dict[str, str] = field(default_factory=dict)  # camera -> "raw" (16UC1) or "compressedDepth"
    ee_pose: str | None = None  # "pose" (PoseStamped on /ee_pose) or "transform" (TransformStamped)
    ee_pose_frame: str = "base_link"  # header.frame_id of the PoseStamped (its values stay base-relative)
    tf: bool = True  # False: no /tf nor /tf_static at all (poses come from the mapping or pose topics)
    #: camera -> message type of its own pose topic ``/<camera>/pose`` (``T_world_from_cam`` in ``world``,
    #: at ``tf_hz``): "pose" (PoseStamped), "transform" (TransformStamped) or "odometry" (nav_msgs/Odometry)
    camera_pose: dict[str, str] = field(default_factory=dict)
    seed: int = 0

    def __post_init__(self) -> None:
        self.K = {
            "front": np.array([[50.0, 0.0, 31.5], [0.0, 52.0, 23.5], [0.0, 0.0, 1.0]]),
            "side": np.array([[45.0, 0.0, 32.25], [0.0, 45.0, 24.0], [0.0, 0.0, 1.0]]),
            "wrist": np.array([[40.0, 0.0, 31.0], [0.0, 41.0, 23.0], [0.0, 0.0, 1.0]]),
        }
        self.T_world_from_base = make_transform(rotvec_to_matrix([0, 0, 0.2]), [0.1, -0.05, 0.02])
        self.T_world_from_static = {
            "front": _look_at([1.2, 0.1, 0.8], [0.4, 0.0, 0.1]),
            "side": _look_at([0.3, -1.0, 0.7], [0.4, 0.0, 0.1]),
        }
        self.T_ee_from_wrist = make_transform(rotvec_to_matrix([0.0, 0.0, np.pi / 2]), [0.0, 0.05, 0.04])
        self.T_ee_from_tip = make_transform(rotvec_to_matrix([0.0, 0.3, 0.0]), [0.01, -0.02, 0.12])
        self.p0 = np.array([0.4, 0.0, 0.3])
        self.v = np.array([0.05, 0.02, -0.03])  # m/s
        self.R0 = rotvec_to_matrix([np.pi, 0.0, 0.0])  # gripper pointing down
        self.axis = np.array([0.2, 0.3, 0.9]) / np.linalg.norm([0.2, 0.3, 0.9])
        self.omega = 0.4  # rad/s about a body-fixed axis
        rng = np.random.default_rng(self.seed)
        n = self.n_frames
        self.frame_times = {c: T0_NS + (np.arange(n) * (1e9 / self.cam_hz)).astype(np.int64) for c in CAMERAS}
        self.stamps = {
            c: self.frame_times[c] + rng.integers(-self.jitter_ns, self.jitter_ns + 1, n) + int(self.skew_ns.get(c, 0))
            for c in CAMERAS
        }
        self.receive = {c: self.stamps[c] + rng.integers(*self.latency_ns, n) for c in CAMERAS}

    # ── ground truth ──
    def T_base_from_ee(self, t_ns) -> np.ndarray:
        dt = (np.asarray(t_ns, dtype=np.int64) - T0_NS) / 1e9
        R = self.R0 @ rotvec_to_matrix(np.multiply.outer(dt, self.axis * self.omega))
        return make_transform(R, self.p0 + np.multiply.outer(dt, self.v))

    def T_world_from_ee(self, t_ns) -> np.ndarray:
        return self.T_world_from_base @ self.T_base_from_ee(t_ns)

    def T_world_from_tip(self, t_ns) -> np.ndarray:
        return self.T_world_from_ee(t_ns) @ self.T_ee_from_tip

    def T_world_from_state(self, t_ns) -> np.ndarray:
        """What the dataset's state holds: the pose topic's tool tip, else TF's ``ee_link``."""
        return self.T_world_from_tip(t_ns) if self.ee_pose else self.T_world_from_ee(t_ns)

    @property
    def ee_pose_topic(self) -> str | None:
        return {"pose": "/ee_pose", "transform": "/ee_transform", None: None}[self.ee_pose]

    def T_cam_from_world(self, cam: str, t_ns) -> np.ndarray:
        if cam == "wrist":
            return invert_transform(self.T_world_from_ee(t_ns) @ self.T_ee_from_wrist)
        T = invert_transform(self.T_world_from_static[cam])
        return np.broadcast_to(T, (*np.shape(t_ns), 4, 4)).copy()

    def gripper(self, t_ns) -> np.ndarray:
        """Finger joint position (m), 0 .. 0.04, linear in time."""
        dt = (np.asarray(t_ns, dtype=np.int64) - T0_NS) / 1e9
        return 0.04 * np.clip(dt / (self.n_frames / self.cam_hz), 0.0, 1.0)

    def color(self, cam: str, k: int) -> tuple[int, int, int]:
        """RGB of frame ``k`` of ``cam``: red = 10 + 10 k, green = camera."""
        return (10 + 10 * k) % 256, 40 + 80 * CAMERAS.index(cam), 100

    def _info_change(self, cam: str, k: int, info: dict[str, Any]) -> dict[str, Any]:
        if cam != "front" or self.info_change_at is None or k < self.info_change_at:
            return {}
        return {"k": [v * 1.01 for v in info["k"]]}

    def depth_image(self, cam: str, k: int) -> np.ndarray:
        """Depth ``uint16 (H, W)`` mm of frame ``k``: 500 + 10 k + 7 column (beyond 8 bits)."""
        cols = np.arange(self.width, dtype=np.uint16)
        return np.ascontiguousarray(np.broadcast_to(500 + 10 * k + 7 * cols, (self.height, self.width)), np.uint16)

    def image(self, cam: str, k: int) -> np.ndarray:
        img = np.zeros((self.height, self.width, 3), np.uint8)
        img[:] = self.color(cam, k)
        return img

    @property
    def t_start(self) -> int:
        return T0_NS - 300_000_000

    @property
    def t_end(self) -> int:
        return T0_NS + int(self.n_frames / self.cam_hz * 1e9) + 300_000_000

    # ── messages as plain dicts (ROS 2 field names) ──
    def events(self) -> Iterator[tuple[int, str, str, dict[str, Any]]]:
        """``(receive ns, topic, type, fields)`` in receive-time order."""
        ev: list[tuple[int, str, str, dict[str, Any]]] = []
        hdr = lambda st, frame: {"stamp": _time(st), "frame_id": frame}  # noqa: E731
        statics = [
            ("world", "base_link", self.T_world_from_base),
            ("ee_link", "wrist_cam", self.T_ee_from_wrist),
        ]
        statics += [("world", f"{c}_cam", self.T_world_from_static[c]) for c in ("front", "side")]
        if self.tf:
            ev.append(
                (
                    self.t_start,
                    "/tf_static",
                    "tf2_msgs/msg/TFMessage",
                    {"transforms": [_tfs(p, c, T, 0) for p, c, T in statics]},
                )
            )
        period = int(1e9 / self.tf_hz)
        for cam, kind in self.camera_pose.items():
            for t in range(self.t_start, self.t_end, period):
                T_world_from_cam = invert_transform(self.T_cam_from_world(cam, t))
                ev.append((t + 1200, f"/{cam}/pose", *_pose_message(kind, T_world_from_cam, t)))
        for t in range(self.t_start, self.t_end, period) if self.tf else ():
            tfs = {"transforms": [_tfs("base_link", "ee_link", self.T_base_from_ee(t), t)]}
            ev.append((t + 1000, "/tf", "tf2_msgs/msg/TFMessage", tfs))
        if self.ee_pose is not None:
            for t in range(self.t_start, self.t_end, period):
                if self.ee_pose == "pose":
                    pos, quat = matrix_to_pose(self.T_base_from_ee(t) @ self.T_ee_from_tip)
                    fields = {
                        "header": hdr(t, self.ee_pose_frame),
                        "pose": {
                            "position": dict(zip("xyz", map(float, pos), strict=True)),
                            "orientation": dict(zip("xyzw", map(float, quat), strict=True)),
                        },
                    }
                    ev.append((t + 1500, "/ee_pose", "geometry_msgs/msg/PoseStamped", fields))
                elif self.ee_pose == "transform":
                    fields = _tfs("world", "tool_tip", self.T_world_from_tip(t), t)
                    ev.append((t + 1500, "/ee_transform", "geometry_msgs/msg/TransformStamped", fields))
                else:
                    raise ValueError(f"ee_pose {self.ee_pose!r}: 'pose' or 'transform'")
        period = int(1e9 / self.joint_hz)
        for t in range(self.t_start, self.t_end, period):
            q = [0.1 * np.sin(t / 1e9), -0.2, 0.3, float(self.gripper(t))]
            ev.append(
                (
                    t + 2000,
                    "/joint_states",
                    "sensor_msgs/msg/JointState",
                    {
                        "header": hdr(t, ""),
                        "name": ["j1", "j2", "j3", "finger_joint"],
                        "position": q,
                        "velocity": [],
                        "effort": [],
                    },
                )
            )
        for k in self.markers:
            t = int(T0_NS + k * 1e9 / self.cam_hz) - 20_000_000
            ev.append((t, "/episode_start", "std_msgs/msg/String", {"data": f"episode from frame {k}"}))
        for cam in CAMERAS:
            K = self.K[cam] * (0.0 if self.info_zero_K else 1.0)
            info = {
                "header": hdr(0, f"{cam}_cam"),
                "height": self.height,
                "width": self.width,
                "distortion_model": "plumb_bob",
                "d": list(self.distortion.get(cam, [0.0] * 5)),
                "k": K.reshape(-1).tolist(),
                "r": np.eye(3).reshape(-1).tolist(),
                "p": np.hstack([K, np.zeros((3, 1))]).reshape(-1).tolist(),
                "binning_x": 0,
                "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
            }
            for k in range(self.n_frames):
                st = int(self.stamps[cam][k])
                rx = int(self.receive[cam][k])
                ev.append(
                    (
                        rx + 500,
                        f"/{cam}/camera_info",
                        "sensor_msgs/msg/CameraInfo",
                        {**info, "header": hdr(st, f"{cam}_cam"), **self._info_change(cam, k, info)},
                    )
                )
                if k in self.drop.get(cam, []):
                    continue
                stamp = 0 if k in self.zero_stamps.get(cam, []) else st
                if cam in self.depth:
                    dimg = self.depth_image(cam, k)
                    dh = hdr(st, f"{cam}_cam")
                    if self.depth[cam] == "raw":
                        fields = {
                            "header": dh,
                            "height": self.height,
                            "width": self.width,
                            "encoding": "16UC1",
                            "is_bigendian": 0,
                            "step": self.width * 2,
                            "data": dimg.view(np.uint8).reshape(-1),
                        }
                        ev.append((rx + 300, f"/{cam}/depth/image_raw", "sensor_msgs/msg/Image", fields))
                    else:
                        _ok, png = cv2.imencode(".png", dimg)
                        head = np.array([(0, 0.0, 0.0)], dtype="<i4,<f4,<f4").view(np.uint8).reshape(-1)
                        data = np.concatenate([head, png.reshape(-1)])
                        fields = {"header": dh, "format": "16UC1; compressedDepth", "data": data}
                        ev.append((rx + 300, f"/{cam}/depth/compressed", "sensor_msgs/msg/CompressedImage", fields))
                img = self.image(cam, k)
                if cam in self.raw_cameras:
                    pad = 8  # row padding: step > width * 3
                    buf = np.zeros((self.height, self.width * 3 + pad), np.uint8)
                    buf[:, : self.width * 3] = img[..., ::-1].reshape(self.height, -1)  # bgr8
                    data = buf.reshape(-1)
                    if k in self.corrupt.get(cam, []):
                        data = data[:10]
                    fields = {
                        "header": hdr(stamp, f"{cam}_cam"),
                        "height": self.height,
                        "width": self.width,
                        "encoding": "bgr8",
                        "is_bigendian": 0,
                        "step": self.width * 3 + pad,
                        "data": data,
                    }
                    ev.append((rx, f"/{cam}/image_raw", "sensor_msgs/msg/Image", fields))
                else:
                    ok, jpg = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
                    assert ok
                    data = jpg.reshape(-1)
                    if k in self.corrupt.get(cam, []):
                        data = data[:10]
                    fields = {"header": hdr(stamp, f"{cam}_cam"), "format": "jpeg", "data": data}
                    ev.append((rx, f"/{cam}/image_raw/compressed", "sensor_msgs/msg/CompressedImage", fields))
        ev.sort(key=lambda e: e[0])
        return iter(ev)

    def mapping(self, **over: Any) -> dict[str, Any]:
        cams = {}
        for cam in CAMERAS:
            topic = f"/{cam}/image_raw" if cam in self.raw_cameras else f"/{cam}/image_raw/compressed"
            cams[cam] = {
                "topic": topic,
                "info": f"/{cam}/camera_info",
                "role": "wrist" if cam == "wrist" else "static",
            }
            if cam in self.depth:
                kind = self.depth[cam]
                cams[cam]["depth"] = f"/{cam}/depth/image_raw" if kind == "raw" else f"/{cam}/depth/compressed"
        d = {
            "fps": int(self.cam_hz),
            "dt_frames": 4,
            "task": "test task",
            "world_frame": "world",
            "ee_frame": "ee_link",
            "joints": "/joint_states",
            "gripper": {"joint": "finger_joint", "min": 0.0, "max": 0.04},
            "reference_camera": "front",
            "cameras": cams,
        }
        if self.ee_pose_topic:
            d["ee_pose_topic"] = self.ee_pose_topic
            d["ee_frame"] = None
        d.update(over)
        return d


# ── checks shared by the tests ──────────────────────────────────────────
def capture_index(scene: Scene, cam: str, ordinals: np.ndarray) -> np.ndarray:
    """Frame numbers of the messages a plan selected (the recording skips dropped frames)."""
    kept = np.array([k for k in range(scene.n_frames) if k not in scene.drop.get(cam, [])])
    return kept[ordinals]


def check_plan(scene: Scene, plan: Any, atol: float = 1e-5) -> list[list[int]]:
    """Ground truth vs plan; returns the per-frame capture index of every camera, read from pixels."""
    for cp in plan.cameras:
        np.testing.assert_allclose(cp.K, scene.K[cp.name], atol=atol)
    for ep in plan.episodes:
        for cam in CAMERAS:
            k = capture_index(scene, cam, ep.ordinals[cam])
            truth = scene.T_cam_from_world(cam, scene.stamps[cam][k])
            np.testing.assert_allclose(ep.T_cam_from_world[cam], truth, atol=atol)
        pos, quat = matrix_to_pose(scene.T_world_from_state(ep.times))
        np.testing.assert_allclose(ep.state[:, :3], pos, atol=atol)
        dots = np.abs(np.sum(ep.state[:, 3:7] * quat, axis=1))
        np.testing.assert_allclose(dots, 1.0, atol=atol)
        np.testing.assert_allclose(ep.state[:, 7], scene.gripper(ep.times) / 0.04, atol=1e-4)
        np.testing.assert_allclose(ep.action[:-1], ep.state[1:])
    from converters.ros.conversion import iter_frames

    sets = []
    for _e, _f, images in iter_frames(plan, workers=2):
        assert images is not None
        reds = [(int(images[c][0, 0, 0]) - 10) / 10 for c in CAMERAS]
        greens = [int(images[c][0, 0, 1]) for c in CAMERAS]
        assert all(abs(g - (40 + 80 * i)) <= 3 for i, g in enumerate(greens)), greens
        sets.append([round(r) for r in reds])
    return sets


def _pose_message(kind: str, T_world_from_child: np.ndarray, t: int) -> tuple[str, dict[str, Any]]:
    """``(type, fields)`` of a pose of ``T_world_from_child`` stamped ``t`` in frame ``world``."""
    if kind == "transform":
        return "geometry_msgs/msg/TransformStamped", _tfs("world", "camera", T_world_from_child, t)
    pos, quat = matrix_to_pose(T_world_from_child)
    pose = {
        "position": dict(zip("xyz", map(float, pos), strict=True)),
        "orientation": dict(zip("xyzw", map(float, quat), strict=True)),
    }
    header = {"stamp": _time(t), "frame_id": "world"}
    if kind == "pose":
        return "geometry_msgs/msg/PoseStamped", {"header": header, "pose": pose}
    if kind == "odometry":
        return "nav_msgs/msg/Odometry", {"header": header, "child_frame_id": "camera", "pose": {"pose": pose}}
    raise ValueError(f"camera pose kind {kind!r}: 'pose', 'transform' or 'odometry'")


def _time(ns: int) -> dict[str, int]:
    return {"sec": int(ns // 1_000_000_000), "nanosec": int(ns % 1_000_000_000)}


def _tfs(parent: str, child: str, T: np.ndarray, t: int) -> dict[str, Any]:
    pos, q = matrix_to_pose(T)
    return {
        "header": {"stamp": _time(t), "frame_id": parent},
        "child_frame_id": child,
        "transform": {
            "translation": dict(zip("xyz", map(float, pos), strict=True)),
            "rotation": dict(zip("xyzw", map(float, q), strict=True)),
        },
    }


# ── rosbags message objects from dicts ──────────────────────────────────
_NP = {
    "uint8": np.uint8, "int8": np.int8, "uint16": np.uint16, "int16": np.int16, "uint32": np.uint32,
    "int32": np.int32, "uint64": np.uint64, "int64": np.int64, "float32": np.float32, "float64": np.float64,
    "bool": np.bool_, "byte": np.uint8, "char": np.uint8, "octet": np.uint8,
}  # fmt: skip


def build(ts: Any, typename: str, d: dict[str, Any]) -> Any:
    """A rosbags message object of ``typename`` from a dict (field names matched case-insensitively)."""
    lower = {k.lower(): v for k, v in (d or {}).items()}
    kw = {}
    for fname, desc in ts.fielddefs[typename][1]:
        kw[fname] = _value(ts, desc, lower.get(fname.lower()))
    return ts.types[typename](**kw)


def _value(ts: Any, desc: Any, v: Any) -> Any:
    node, arg = desc
    node = int(node)
    if node == 2:  # NAME
        return build(ts, arg, v or {})
    if node == 1:  # BASE
        typ = arg[0]
        if typ == "string":
            return "" if v is None else str(v)
        if typ == "bool":
            return bool(v)
        return (float if "float" in typ else int)(v or 0)
    sub, n = arg  # ARRAY (3) or SEQUENCE (4)
    if int(sub[0]) == 1 and sub[1][0] != "string":
        vals = [0] * n if v is None and node == 3 else ([] if v is None else v)
        return np.asarray(vals, dtype=_NP[sub[1][0]])
    return [_value(ts, sub, x) for x in (v or [])]


def _ros1_dict(d: Any) -> Any:
    """ROS 2 dict -> ROS 1 field names (CameraInfo K/D/R/P are upper-case in ROS 1)."""
    if isinstance(d, dict):
        out = {}
        for k, v in d.items():
            out[k.upper() if k in ("k", "d", "r", "p") else k] = _ros1_dict(v)
        return out
    if isinstance(d, list):
        return [_ros1_dict(x) for x in d]
    return d


def write_rosbag2(scene: Scene, path: Path, storage: str = "sqlite3", zstd_messages: bool = False) -> Path:
    """A ROS 2 bag folder (rosbags writer, ``storage`` sqlite3 or mcap; ``zstd_messages``: every
    message compressed on its own, rosbag2's ``message`` compression mode)."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    conns: dict[str, Any] = {}
    w = Writer(path, version=8, storage_plugin=plugin)
    if zstd_messages:
        w.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
    with w:
        for t, topic, typ, fields in scene.events():
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[topic], t, ts.serialize_cdr(build(ts, typ, fields), typ))
    return path


def write_rosbag1(scene: Scene, path: Path, compression: str | None = None, legacy_tf: bool = False) -> Path:
    """A ROS 1 bag (rosbags writer; ``compression`` None, ``lz4`` or ``bz2``; ``legacy_tf`` writes /tf
    as ``tf/tfMessage``)."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = _ros1_typestore(get_typestore(Stores.ROS1_NOETIC))
    w = Writer(path)
    if compression:
        w.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
    conns: dict[str, Any] = {}
    with w:
        for t, topic, typ, fields in scene.events():
            if topic not in conns:
                if legacy_tf and topic == "/tf":
                    msgdef, md5 = ts.generate_msgdef(typ)
                    conns[topic] = w.add_connection(topic, "tf/msg/tfMessage", msgdef=msgdef, md5sum=md5)
                else:
                    conns[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[topic], t, ts.serialize_ros1(build(ts, typ, _ros1_dict(fields)), typ))
    return path


def _compression(name: str) -> Any:
    from mcap.writer import CompressionType

    return {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[name]


def write_mcap_ros2(scene: Scene, path: Path, compression: str = "zstd") -> Path:
    """A standalone ROS 2 MCAP written with ``mcap_ros2.writer`` (chunks ``zstd``, ``lz4`` or ``none``)."""
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    schemas: dict[str, Any] = {}
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=64 * 1024, compression=_compression(compression))
        for t, topic, typ, fields in scene.events():
            if typ not in schemas:
                schemas[typ] = w.register_msgdef(typ, ts.generate_msgdef(typ, ros_version=2)[0])
            w.write_message(topic, schemas[typ], _plain(fields), log_time=t, publish_time=t)
        w.finish()
    return path


def write_mcap_ros1(scene: Scene, path: Path, compression: str = "lz4") -> Path:
    """A standalone MCAP with the ``ros1`` profile: ``ros1msg`` schemas (the full ROS 1 definition
    text, as in a bag's connection header) and ``ros1``-serialised messages (rosbags' serialiser),
    written with ``mcap.writer``."""
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = _ros1_typestore(get_typestore(Stores.ROS1_NOETIC))
    schemas: dict[str, int] = {}
    channels: dict[str, int] = {}
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=64 * 1024, compression=_compression(compression))
        w.start(profile="ros1", library="gaf-tests")
        for t, topic, typ, fields in scene.events():
            if typ not in schemas:
                text = ts.generate_msgdef(typ)[0]
                schemas[typ] = w.register_schema(typ.replace("/msg/", "/"), "ros1msg", text.encode())
            if topic not in channels:
                channels[topic] = w.register_channel(topic, "ros1", schemas[typ])
            data = ts.serialize_ros1(build(ts, typ, _ros1_dict(fields)), typ)
            w.add_message(channels[topic], log_time=t, data=bytes(data), publish_time=t)
        w.finish()
    return path


def _ros1_typestore(ts: Any) -> Any:
    """Noetic's typestore plus ``tf2_msgs/msg/TFMessage`` where it lacks it."""
    if "tf2_msgs/msg/TFMessage" not in ts.types:
        from rosbags.typesys import get_types_from_msg

        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return ts


def _plain(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _plain(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_plain(x) for x in d]
    if isinstance(d, np.ndarray):
        return d.tobytes() if d.dtype == np.uint8 else d.tolist()
    return d


def write_mcap_foxglove(scene: Scene, path: Path) -> Path:
    """A Foxglove-schema protobuf MCAP: CompressedImage / RawImage, CameraCalibration,
    FrameTransforms on /tf and /tf_static, JointStates."""
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from google.protobuf.timestamp_pb2 import Timestamp
    from mcap_protobuf.writer import Writer

    def stamp(d: dict[str, int]) -> Timestamp:
        return Timestamp(seconds=d["sec"], nanos=d["nanosec"])

    def frame_transform(tf: dict[str, Any]) -> FrameTransform:
        tr, rot = tf["transform"]["translation"], tf["transform"]["rotation"]
        ft = FrameTransform(
            timestamp=stamp(tf["header"]["stamp"]),
            parent_frame_id=tf["header"]["frame_id"],
            child_frame_id=tf["child_frame_id"],
        )
        ft.translation.x, ft.translation.y, ft.translation.z = tr["x"], tr["y"], tr["z"]
        ft.rotation.x, ft.rotation.y, ft.rotation.z, ft.rotation.w = rot["x"], rot["y"], rot["z"], rot["w"]
        return ft

    convert: dict[str, Callable[[dict[str, Any]], Any]] = {
        "tf2_msgs/msg/TFMessage": lambda d: FrameTransforms(transforms=[frame_transform(x) for x in d["transforms"]]),
        "sensor_msgs/msg/CompressedImage": lambda d: CompressedImage(
            timestamp=stamp(d["header"]["stamp"]),
            frame_id=d["header"]["frame_id"],
            data=bytes(d["data"]),
            format=d["format"],
        ),
        "sensor_msgs/msg/Image": lambda d: RawImage(
            timestamp=stamp(d["header"]["stamp"]),
            frame_id=d["header"]["frame_id"],
            width=d["width"],
            height=d["height"],
            encoding=d["encoding"],
            step=d["step"],
            data=bytes(d["data"]),
        ),
        "sensor_msgs/msg/CameraInfo": lambda d: CameraCalibration(
            timestamp=stamp(d["header"]["stamp"]),
            frame_id=d["header"]["frame_id"],
            width=d["width"],
            height=d["height"],
            distortion_model=d["distortion_model"],
            D=d["d"],
            K=d["k"],
            R=d["r"],
            P=d["p"],
        ),
        "sensor_msgs/msg/JointState": lambda d: _joint_states(JointStates, stamp(d["header"]["stamp"]), d),
        "geometry_msgs/msg/PoseStamped": lambda d: _pose_in_frame(PoseInFrame, stamp(d["header"]["stamp"]), d),
    }
    with open(path, "wb") as f:
        w = Writer(f)
        for t, topic, typ, fields in scene.events():
            w.write_message(topic, convert[typ](fields), log_time=t, publish_time=t)
        w.finish()
    return path


def _joint_states(cls: Any, ts: Any, d: dict[str, Any]) -> Any:
    msg = cls(timestamp=ts)
    for n, p in zip(d["name"], d["position"], strict=True):
        j = msg.joints.add()
        j.name = n
        j.position = float(p)
    return msg


def _pose_in_frame(cls: Any, ts: Any, d: dict[str, Any]) -> Any:
    msg = cls(timestamp=ts, frame_id=d["header"]["frame_id"])
    pos, ori = d["pose"]["position"], d["pose"]["orientation"]
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = pos["x"], pos["y"], pos["z"]
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = ori["x"], ori["y"], ori["z"], ori["w"]
    return msg


def write_mapping(scene: Scene, path: Path, **over: Any) -> Path:
    import yaml

    path.write_text(yaml.safe_dump(scene.mapping(**over), sort_keys=False))
    return path


def write_mcap_foxglove_json(scene: Scene, path: Path) -> Path:
    """A Foxglove-schema JSON MCAP (``jsonschema`` schemas, ``json`` messages, bytes as base64)."""
    import base64
    import json

    from mcap.writer import Writer

    def ts(d: dict[str, int]) -> dict[str, int]:
        return {"sec": d["sec"], "nsec": d["nanosec"]}

    def b64(a: Any) -> str:
        return base64.b64encode(bytes(a)).decode()

    def frame_transform(tf: dict[str, Any]) -> dict[str, Any]:
        return {
            "timestamp": ts(tf["header"]["stamp"]),
            "parent_frame_id": tf["header"]["frame_id"],
            "child_frame_id": tf["child_frame_id"],
            "translation": tf["transform"]["translation"],
            "rotation": tf["transform"]["rotation"],
        }

    convert: dict[str, tuple[str, Callable[[dict[str, Any]], Any]]] = {
        "tf2_msgs/msg/TFMessage": (
            "foxglove.FrameTransforms",
            lambda d: {"transforms": [frame_transform(x) for x in d["transforms"]]},
        ),
        "sensor_msgs/msg/CompressedImage": (
            "foxglove.CompressedImage",
            lambda d: {
                "timestamp": ts(d["header"]["stamp"]),
                "frame_id": d["header"]["frame_id"],
                "data": b64(d["data"]),
                "format": d["format"],
            },
        ),
        "sensor_msgs/msg/Image": (
            "foxglove.RawImage",
            lambda d: {
                "timestamp": ts(d["header"]["stamp"]),
                "frame_id": d["header"]["frame_id"],
                "width": d["width"],
                "height": d["height"],
                "encoding": d["encoding"],
                "step": d["step"],
                "data": b64(d["data"]),
            },
        ),
        "sensor_msgs/msg/CameraInfo": (
            "foxglove.CameraCalibration",
            lambda d: {
                "timestamp": ts(d["header"]["stamp"]),
                "frame_id": d["header"]["frame_id"],
                "width": d["width"],
                "height": d["height"],
                "distortion_model": d["distortion_model"],
                "D": d["d"],
                "K": d["k"],
                "R": d["r"],
                "P": d["p"],
            },
        ),
        "sensor_msgs/msg/JointState": (
            "foxglove.JointStates",
            lambda d: {
                "timestamp": ts(d["header"]["stamp"]),
                "joints": [{"name": n, "position": float(p)} for n, p in zip(d["name"], d["position"], strict=True)],
            },
        ),
    }
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="gaf-tests")
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        for t, topic, typ, fields in scene.events():
            name, fn = convert[typ]
            if name not in schemas:
                schemas[name] = w.register_schema(name, "jsonschema", json.dumps({"type": "object"}).encode())
            if topic not in channels:
                channels[topic] = w.register_channel(topic, "json", schemas[name])
            w.add_message(channels[topic], log_time=t, data=json.dumps(fn(fields)).encode(), publish_time=t)
        w.finish()
    return path


#: Every container the converter reads, as ``writer(scene, folder) -> recording path``.
CONTAINER_WRITERS: dict[str, Callable[[Scene, Path], Path]] = {
    "rosbag2_sqlite3": lambda sc, d: write_rosbag2(sc, d / "bag2_sqlite"),
    "rosbag2_mcap": lambda sc, d: write_rosbag2(sc, d / "bag2_mcap", storage="mcap"),
    "rosbag1_plain": lambda sc, d: write_rosbag1(sc, d / "plain.bag"),
    "rosbag1_lz4_legacy_tf": lambda sc, d: write_rosbag1(sc, d / "lz4.bag", "lz4", legacy_tf=True),
    "rosbag1_bz2": lambda sc, d: write_rosbag1(sc, d / "bz2.bag", "bz2"),
    "mcap_ros2": lambda sc, d: write_mcap_ros2(sc, d / "ros2.mcap"),
    "mcap_ros1": lambda sc, d: write_mcap_ros1(sc, d / "ros1.mcap"),
    "mcap_foxglove": lambda sc, d: write_mcap_foxglove(sc, d / "foxglove.mcap"),
    "mcap_foxglove_json": lambda sc, d: write_mcap_foxglove_json(sc, d / "foxglove_json.mcap"),
}
