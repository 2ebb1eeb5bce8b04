"""The mapping file (YAML): which topics and frames of a recording make a frame-pair dataset.

Example (every key but ``cameras`` is optional)::

    fps: 10                 # output frames per second (whole number)
    slop: 0.05              # s, largest camera-to-reference distance (default: half a period)
    dt_frames: 8
    task: "pick up the cube"
    world_frame: base_link  # frame the extrinsics and end-effector pose are expressed in
    ee_frame: tool0         # end-effector frame (TF), or use ee_pose_topic
    ee_pose_topic: null     # PoseStamped / TransformStamped topic instead of TF
    joints: /joint_states
    gripper: {joint: finger_joint, min: 0.0, max: 0.04}   # or {topic: /gripper, field: data, ...}
    reference_camera: front
    episode_marker: null    # topic whose messages start a new episode
    max_bad_frames: 0.05    # fraction of corrupt frames per camera tolerated (dropped and counted)
    tf_tolerance: 0.0       # s a TF lookup may sit outside the recorded span
    cameras:
      front:
        topic: /front/image_raw/compressed
        info: /front/camera_info
        role: static        # static | wrist | novel
        frame: null         # default: the image header's frame_id (an optical frame, z forward)
        optical: true       # false: the frame is a ROS body frame (x forward, z up), rotate it
        K: null             # 9 numbers overriding CameraInfo (needed when it is all zeros)
        resize: null        # [width, height] of the stored images (K is scaled to match)
        undistort: null     # default: undistort when CameraInfo has non-zero distortion
        time_offset: 0.0    # s added to this camera's stamps (known clock skew)
        depth: null         # depth topic registered to this camera (16UC1 / 32FC1 / 16-bit PNG /
                            # compressedDepth), stored losslessly as depth.<camera>
        # Camera pose without TF (at most one of these; default: TF from world_frame to frame):
        T_world_from_cam: null  # 4x4 fixed extrinsic, m, camera in OpenCV axes (or T_cam_from_world)
        pose_topic: null    # PoseStamped / TransformStamped / Odometry / PoseInFrame of the camera,
                            # interpolated at each image stamp (its frame chained to world by TF)
        T_cam_from_ee: null # 4x4, a camera on the end effector: chained with the EE pose per image

``frame: <world_frame>`` makes the camera the world origin (identity extrinsic, no TF needed).
See ``docs/recordings.md``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gafdata.errors import ConversionError
from gafdata.geometry import invert_transform, is_rigid

__all__ = ["CameraMap", "GripperMap", "Mapping", "camera_name", "load_mapping", "mapping_from_dict"]


@dataclass
class CameraMap:
    """One mapped camera (see module docstring)."""

    name: str
    topic: str
    info: str | None = None
    role: str = "static"
    frame: str | None = None
    optical: bool = True
    K: np.ndarray | None = None
    resize: tuple[int, int] | None = None
    undistort: bool | None = None
    time_offset_ns: int = 0
    depth: str | None = None
    T_world_from_cam: np.ndarray | None = None
    pose_topic: str | None = None
    T_cam_from_ee: np.ndarray | None = None

    @property
    def pose_source(self) -> str:
        """Where the camera pose comes from: ``fixed``, ``topic``, ``ee`` or ``tf``."""
        if self.T_world_from_cam is not None:
            return "fixed"
        if self.pose_topic:
            return "topic"
        if self.T_cam_from_ee is not None:
            return "ee"
        return "tf"


@dataclass
class GripperMap:
    """Gripper opening from a joint of the joint topic or from a scalar topic (held between messages);
    mapped linearly so ``min`` -> 0 (closed) and ``max`` -> 1 (open)."""

    joint: str | None = None
    topic: str | None = None
    field: str = "data"
    min: float = 0.0
    max: float = 1.0

    def normalise(self, value: np.ndarray) -> np.ndarray:
        span = self.max - self.min
        return np.clip((np.asarray(value, dtype=np.float64) - self.min) / (span if span else 1.0), 0.0, 1.0)


@dataclass
class Mapping:
    """A parsed mapping file (see module docstring)."""

    cameras: list[CameraMap]
    fps: int = 10
    slop_s: float | None = None
    dt_frames: int = 8
    task: str = ""
    world_frame: str | None = None
    ee_frame: str | None = None
    ee_pose_topic: str | None = None
    joints: str | None = None
    gripper: GripperMap | None = None
    reference_camera: str | None = None
    episode_marker: str | None = None
    max_bad_frames: float = 0.05
    tf_tolerance_s: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def reference(self) -> str:
        return self.reference_camera or self.cameras[0].name

    @property
    def slop_ns(self) -> int:
        return int((self.slop_s if self.slop_s is not None else 0.5 / self.fps) * 1e9)

    def to_dict(self) -> dict[str, Any]:
        cams: dict[str, Any] = {}
        for c in self.cameras:
            d: dict[str, Any] = {"topic": c.topic, "info": c.info, "role": c.role}
            if c.frame:
                d["frame"] = c.frame
            if not c.optical:
                d["optical"] = False
            if c.K is not None:
                d["K"] = [float(x) for x in np.asarray(c.K).reshape(-1)]
            if c.resize:
                d["resize"] = list(c.resize)
            if c.undistort is not None:
                d["undistort"] = c.undistort
            if c.time_offset_ns:
                d["time_offset"] = c.time_offset_ns / 1e9
            if c.depth:
                d["depth"] = c.depth
            if c.T_world_from_cam is not None:
                d["T_world_from_cam"] = np.asarray(c.T_world_from_cam, dtype=float).tolist()
            if c.pose_topic:
                d["pose_topic"] = c.pose_topic
            if c.T_cam_from_ee is not None:
                d["T_cam_from_ee"] = np.asarray(c.T_cam_from_ee, dtype=float).tolist()
            cams[c.name] = d
        out: dict[str, Any] = {
            "fps": self.fps,
            "slop": self.slop_s,
            "dt_frames": self.dt_frames,
            "task": self.task,
            "world_frame": self.world_frame,
            "ee_frame": self.ee_frame,
            "ee_pose_topic": self.ee_pose_topic,
            "joints": self.joints,
            "gripper": None,
            "reference_camera": self.reference,
            "episode_marker": self.episode_marker,
            "max_bad_frames": self.max_bad_frames,
            "tf_tolerance": self.tf_tolerance_s,
            "cameras": cams,
        }
        if self.gripper:
            g = self.gripper
            out["gripper"] = {k: v for k, v in (("joint", g.joint), ("topic", g.topic)) if v} | {
                **({"field": g.field} if g.topic else {}),
                "min": g.min,
                "max": g.max,
            }
        return out

    def to_yaml(self) -> str:
        import yaml

        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None, width=100)


def camera_name(topic: str) -> str:
    """A dataset camera name (``[a-z0-9_]``) from a topic: ``/cam/front/image_raw`` -> ``cam_front``."""
    parts = [p for p in topic.strip("/").split("/") if p]
    generic = {
        "image_raw",
        "image",
        "compressed",
        "image_color",
        "image_rect",
        "image_rect_color",
        "color",
        "rgb",
    }
    keep = [p for p in parts if p.lower() not in generic] or parts[:1] or ["camera"]
    name = re.sub(r"[^a-z0-9_]+", "_", "_".join(keep).lower()).strip("_")
    return name or "camera"


_CAM_KEYS = {
    "topic", "info", "role", "frame", "optical", "K", "resize", "undistort", "time_offset", "depth",
    "T_world_from_cam", "T_cam_from_world", "pose_topic", "T_cam_from_ee", "T_ee_from_cam",
}  # fmt: skip
_POSE_KEYS = ("T_world_from_cam", "T_cam_from_world", "pose_topic", "T_cam_from_ee", "T_ee_from_cam")
_TOP_KEYS = {
    "fps", "slop", "dt_frames", "task", "world_frame", "ee_frame", "ee_pose_topic", "joints", "gripper",
    "reference_camera", "episode_marker", "max_bad_frames", "tf_tolerance", "cameras",
}  # fmt: skip


def mapping_from_dict(d: Any, where: str = "mapping") -> Mapping:
    """Validate a mapping dict; every error names ``where`` and the key."""

    def bad(key: str, what: str) -> ConversionError:
        return ConversionError(f"{where}: {key}: {what}")

    if not isinstance(d, dict):
        raise ConversionError(f"{where}: expected a YAML mapping at the top level")
    unknown = set(d) - _TOP_KEYS
    if unknown:
        raise bad(sorted(unknown)[0], f"unknown key (known: {', '.join(sorted(_TOP_KEYS))})")
    cams_d = d.get("cameras")
    if not isinstance(cams_d, dict) or not cams_d:
        raise bad("cameras", "name at least one camera: cameras: {front: {topic: /front/image_raw}}")
    cams = [_camera_from_dict(name, cd, where) for name, cd in cams_d.items()]
    fps = d.get("fps", 10)
    if not isinstance(fps, int | float) or int(fps) != fps or fps <= 0:
        raise bad("fps", f"{fps!r}: give a positive whole number")
    gripper = _gripper_from_dict(d.get("gripper"), where)
    ref = d.get("reference_camera")
    if ref is not None and ref not in {c.name for c in cams}:
        raise bad("reference_camera", f"{ref!r} is not one of the cameras")
    slop = d.get("slop")
    if slop is not None and (not isinstance(slop, int | float) or slop <= 0):
        raise bad("slop", "give a positive number of seconds")
    dt = d.get("dt_frames", 8)
    if not isinstance(dt, int) or dt < 1:
        raise bad("dt_frames", "give a whole number >= 1")
    mbf = float(d.get("max_bad_frames", 0.05))
    if not 0 <= mbf <= 1:
        raise bad("max_bad_frames", "give a fraction between 0 and 1")
    return Mapping(
        cameras=cams,
        fps=int(fps),
        slop_s=None if slop is None else float(slop),
        dt_frames=int(dt),
        task=str(d.get("task", "") or ""),
        world_frame=d.get("world_frame"),
        ee_frame=d.get("ee_frame"),
        ee_pose_topic=d.get("ee_pose_topic"),
        joints=d.get("joints"),
        gripper=gripper,
        reference_camera=ref,
        episode_marker=d.get("episode_marker"),
        max_bad_frames=mbf,
        tf_tolerance_s=float(d.get("tf_tolerance", 0.0) or 0.0),
    )


def _camera_from_dict(name: Any, cd: Any, where: str) -> CameraMap:
    """Validate one entry of ``cameras:``; errors name ``where`` and ``cameras.NAME.KEY``."""

    def bad(key: str, what: str) -> ConversionError:
        return ConversionError(f"{where}: {key}: {what}")

    key = f"cameras.{name}"
    if not re.fullmatch(r"[a-z0-9_]+", str(name)):
        raise bad(key, "camera names use lower-case letters, digits and underscores only")
    if isinstance(cd, str):
        cd = {"topic": cd}
    if not isinstance(cd, dict) or not cd.get("topic"):
        raise bad(key, "needs a topic")
    unknown = set(cd) - _CAM_KEYS
    if unknown:
        raise bad(f"{key}.{sorted(unknown)[0]}", f"unknown key (known: {', '.join(sorted(_CAM_KEYS))})")
    given = [k for k in _POSE_KEYS if cd.get(k) is not None]
    if len(given) > 1:
        raise bad(key, f"give one camera pose source, not {' and '.join(given)}")
    T_world_from_cam = T_cam_from_ee = None
    if cd.get("T_world_from_cam") is not None:
        T_world_from_cam = _rigid(cd["T_world_from_cam"], f"{where}: {key}.T_world_from_cam")
    elif cd.get("T_cam_from_world") is not None:
        T_world_from_cam = invert_transform(_rigid(cd["T_cam_from_world"], f"{where}: {key}.T_cam_from_world"))
    if cd.get("T_cam_from_ee") is not None:
        T_cam_from_ee = _rigid(cd["T_cam_from_ee"], f"{where}: {key}.T_cam_from_ee")
    elif cd.get("T_ee_from_cam") is not None:
        T_cam_from_ee = invert_transform(_rigid(cd["T_ee_from_cam"], f"{where}: {key}.T_ee_from_cam"))
    pose_topic = cd.get("pose_topic")
    if pose_topic is not None and not (isinstance(pose_topic, str) and pose_topic):
        raise bad(f"{key}.pose_topic", "give a topic name, e.g. /camera/pose")
    role = str(cd.get("role", "wrist" if T_cam_from_ee is not None else "static"))
    if role not in ("static", "wrist", "novel"):
        raise bad(f"{key}.role", f"{role!r} is not static, wrist or novel")
    K = cd.get("K")
    if K is not None:
        K = np.asarray(K, dtype=np.float64).reshape(-1)
        if K.size != 9 or K[0] <= 0 or K[4] <= 0:
            raise bad(f"{key}.K", "give 9 numbers, row-major, with positive focal lengths")
        K = K.reshape(3, 3)
    resize = cd.get("resize")
    if resize is not None:
        if not (
            isinstance(resize, list | tuple) and len(resize) == 2 and all(int(v) > 0 for v in resize)
        ):
            raise bad(f"{key}.resize", "give [width, height] in pixels")
        resize = (int(resize[0]), int(resize[1]))
    return CameraMap(
        name=str(name),
        topic=str(cd["topic"]),
        info=cd.get("info"),
        role=role,
        frame=cd.get("frame"),
        optical=bool(cd.get("optical", True)),
        K=K,
        resize=resize,
        undistort=cd.get("undistort"),
        time_offset_ns=int(float(cd.get("time_offset", 0.0) or 0.0) * 1e9),
        depth=cd.get("depth"),
        T_world_from_cam=T_world_from_cam,
        pose_topic=pose_topic,
        T_cam_from_ee=T_cam_from_ee,
    )


def _gripper_from_dict(g: Any, where: str) -> GripperMap | None:
    """Validate ``gripper:`` (None when absent); errors name ``where``."""
    if g is None:
        return None
    if not isinstance(g, dict) or not (g.get("joint") or g.get("topic")):
        raise ConversionError(
            f"{where}: gripper: give {{joint: NAME}} or {{topic: /TOPIC, field: data}}, with min and max"
        )
    return GripperMap(
        joint=g.get("joint"),
        topic=g.get("topic"),
        field=str(g.get("field", "data")),
        min=float(g.get("min", 0.0)),
        max=float(g.get("max", 1.0)),
    )


def _rigid(value: Any, where: str) -> np.ndarray:
    """A 4x4 rigid transform (m) from nested lists or 16 row-major numbers."""
    try:
        T = np.asarray(value, dtype=np.float64).reshape(4, 4)
    except (TypeError, ValueError) as e:
        raise ConversionError(f"{where}: give a 4x4 matrix as [[...], [...], [...], [...]] (metres)") from e
    if not is_rigid(T):
        raise ConversionError(
            f"{where}: not a rigid transform (rotation must be orthonormal with det +1, last row 0 0 0 1)"
        )
    return T


def load_mapping(path: str | Path) -> Mapping:
    """Read and validate a mapping file."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise ConversionError(f"{path}: mapping file not found (write one from `gafdata inspect RECORDING`)")
    try:
        d = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as e:  # random bytes are no text
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark else ""
        raise ConversionError(f"{path}: not valid YAML{at}; fix the syntax") from e
    return mapping_from_dict(d, where=str(path))
