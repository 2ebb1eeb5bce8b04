"""The gaf profile of a LeRobotDataset v3: the contract every layer imports from here.

It owns the feature keys (:data:`IMAGE_KEY_PREFIX`, :data:`CALIBRATION_KEY`, :data:`STATE_KEY`,
:data:`ACTION_KEY`, :data:`MASK_KEY_PREFIX`), the 8-d pose of ``observation.state`` and ``action``
(:data:`POSE_NAMES` and the pose8 helpers), the calibration vector's layout with its pack / unpack by
element names, ``K`` under resizing and the distortion models (those five are implemented in
:mod:`gafdata.calibration` and re-exported here), and ``meta/gaf.json`` (:class:`GafMeta`). The writer,
reader, validator, converters, the env and policy plugins import these names from this module;
``docs/format.md`` is the human-readable specification.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gafdata.calibration import (
    CALIB_PER_CAMERA,
    CALIBRATION_BLOCKS,
    DISTORTION_MODELS,
    K_VALUES,
    calibration_layout,
    calibration_names,
    camera_calibration_names,
    distortion_problems,
    normalise_distortion,
    pack_calibration,
    resize_K,
    unpack_calibration,
    unpack_calibration_by_name,
)
from gafdata.errors import ProfileError
from gafdata.geometry import matrix_to_pose, pose_to_matrix

__all__ = [
    "ACTION_KEY",
    "CALIBRATION_BLOCKS",
    "CALIBRATION_KEY",
    "CALIB_PER_CAMERA",
    "CAMERA_ROLES",
    "DEFAULT_DT_FRAMES",
    "DISTORTION_MODELS",
    "GAF_META_FILE",
    "GRIPPER_MASK_CHANNEL",
    "IMAGE_KEY_PREFIX",
    "K_VALUES",
    "MASK_KEY_PREFIX",
    "NO_GRIPPER_OPENING",
    "POSE_DIM",
    "POSE_NAMES",
    "PROFILE_NAME",
    "PROFILE_VERSION",
    "PROFILE_VERSIONS",
    "ROBOT_MASK_CHANNEL",
    "STATE_KEY",
    "CameraSpec",
    "GafMeta",
    "calibration_layout",
    "calibration_names",
    "camera_calibration_names",
    "distortion_problems",
    "image_key",
    "mask_key",
    "normalise_distortion",
    "pack_calibration",
    "pose8_from_matrix",
    "pose8_to_matrix",
    "resize_K",
    "split_pose8",
    "unpack_calibration",
    "unpack_calibration_by_name",
]

PROFILE_NAME = "gaf"
#: 1.1 records each camera's distortion (``distortion_model``, ``distortion_coeffs``, ``undistorted``).
PROFILE_VERSION = "1.1"
#: Versions this code reads: 1.0 datasets record no distortion (their cameras read with ``None``).
PROFILE_VERSIONS: tuple[str, ...] = ("1.0", "1.1")
GAF_META_FILE = "meta/gaf.json"
DEFAULT_DT_FRAMES = 8

IMAGE_KEY_PREFIX = "observation.images."
MASK_KEY_PREFIX = "masks."
DEPTH_KEY_PREFIX = "depth."
#: Unit of a stored depth map (its feature's ``info["gaf.depth_unit"]``): ``uint16`` millimetres, 0 where
#: the sensor has no return (PyBullet, ROS 16UC1). LeRobot's own marker ``info["is_depth_map"]`` is set beside it.
DEPTH_UNIT_KEY, DEPTH_MM = "gaf.depth_unit", "mm"
#: The other unit: ``float32`` metres (ROS ``32FC1`` streams), stored as float TIFF.
DEPTH_M = "m"
#: Channels of a stored mask image ``uint8 (H, W, 3)``: the gripper in channel 0 (and 2), the whole robot
#: in channel 1 where ``meta/gaf.json`` has ``has_robot_masks`` (else the gripper again). 0 or 255.
GRIPPER_MASK_CHANNEL, ROBOT_MASK_CHANNEL = 0, 1
CALIBRATION_KEY = "observation.calibration"
STATE_KEY = "observation.state"
ACTION_KEY = "action"

POSE_DIM = 8  # x, y, z (m, world), qx, qy, qz, qw, gripper opening in [0, 1]
POSE_NAMES = ["x", "y", "z", "qx", "qy", "qz", "qw", "gripper"]
#: The gripper element when a source has no gripper: 1.0, open (0.0 is closed), for every converter.
NO_GRIPPER_OPENING = 1.0

CAMERA_ROLES: tuple[str, ...] = ("static", "wrist", "novel")


def image_key(camera: str) -> str:
    """The dataset feature key of a camera's RGB stream."""
    return IMAGE_KEY_PREFIX + camera


def mask_key(camera: str) -> str:
    """The dataset feature key of a camera's gripper mask (image storage, outside ``observation.``)."""
    return MASK_KEY_PREFIX + camera


def depth_key(camera: str) -> str:
    """The dataset feature key of a camera's depth map (lossless image storage, ``uint16 (H, W, 1)`` mm,
    outside ``observation.``: a training target, not a policy input)."""
    return DEPTH_KEY_PREFIX + camera


def depth_feature(width: int, height: int, unit: str = DEPTH_MM) -> dict[str, Any]:
    """The LeRobot feature of a depth map ``(height, width, 1)`` stored as an image in ``unit``."""
    return {
        "dtype": "image",
        "shape": (int(height), int(width), 1),
        "names": ["height", "width", "channels"],
        "info": {"is_depth_map": True, DEPTH_UNIT_KEY: unit},
    }


def split_pose8[ArrayT](pose8: ArrayT) -> tuple[ArrayT, ArrayT, ArrayT]:
    """Position ``(..., 3)`` (m, world), quaternion ``(..., 4)`` x, y, z, w and opening ``(...)`` of
    8-d poses ``(..., 8)`` (:data:`POSE_NAMES`; numpy array or torch tensor, views)."""
    p: Any = pose8
    return p[..., 0:3], p[..., 3:7], p[..., 7]


def pose8_to_matrix(pose8: Any) -> tuple[np.ndarray, np.ndarray]:
    """``T_world_from_ee`` ``float64 (..., 4, 4)`` and opening ``(...)`` of 8-d poses ``(..., 8)``
    (numpy; the torch twin is :func:`gafmodel.geometry.pose8_to_matrix`)."""
    position, quat_xyzw, opening = split_pose8(np.asarray(pose8))
    return pose_to_matrix(position, quat_xyzw), opening


def pose8_from_matrix(T_world_from_ee: Any, opening: Any) -> np.ndarray:
    """8-d poses ``float32 (..., 8)`` of ``T_world_from_ee (..., 4, 4)`` and openings ``(...)`` in
    [0, 1] (quaternion with ``w >= 0``)."""
    position, quat_xyzw = matrix_to_pose(T_world_from_ee)
    return np.concatenate([position, quat_xyzw, np.asarray(opening)[..., None]], axis=-1).astype(np.float32)


@dataclass(frozen=True)
class CameraSpec:
    """One camera of a dataset: name (``[a-z0-9_]+``), role, image size in pixels and distortion.

    ``distortion_model`` (one of :data:`DISTORTION_MODELS`) and ``distortion_coeffs`` (OpenCV order,
    as many as the model takes) describe the **stored** images together with the per-frame ``K``:
    ``("none", ())`` for pinhole images. ``undistorted`` says whether the converter undistorted the
    recorded images (then the model is ``none``). All three are ``None`` when read from a profile 1.0
    dataset, which did not record them.
    """

    name: str
    role: str
    width: int
    height: int
    distortion_model: str | None = "none"
    distortion_coeffs: tuple[float, ...] | None = ()
    undistorted: bool | None = False

    def __post_init__(self) -> None:
        if not self.name or not all(ch.isalnum() or ch == "_" for ch in self.name):
            raise ProfileError(f"camera name {self.name!r}: use letters, digits and underscores only")
        if self.role not in CAMERA_ROLES:
            raise ProfileError(f"camera {self.name!r}: role {self.role!r} is not one of {list(CAMERA_ROLES)}")
        if self.width <= 0 or self.height <= 0:
            raise ProfileError(f"camera {self.name!r}: size {self.width}x{self.height} must be positive")

    @property
    def distorted(self) -> bool:
        """Whether the stored images carry lens distortion that ``K`` alone does not describe."""
        return any(abs(v) > 1e-12 for v in self.distortion_coeffs or ())

    def distortion_problems(self) -> list[str]:
        """What breaks the profile in this camera's distortion record, one line each ([] when valid)."""
        return distortion_problems(self.name, self.distortion_model, self.distortion_coeffs, self.undistorted)

    def to_json(self) -> dict[str, Any]:
        """The camera's entry of ``meta/gaf.json`` (distortion fields left out when not recorded)."""
        d = asdict(self)
        if self.distortion_coeffs is not None:
            d["distortion_coeffs"] = [float(v) for v in self.distortion_coeffs]
        return {k: v for k, v in d.items() if v is not None}

    @classmethod
    def from_json(cls, c: dict[str, Any]) -> CameraSpec:
        """A camera entry of ``meta/gaf.json`` (profile 1.0 entries have no distortion fields)."""
        coeffs = c.get("distortion_coeffs")
        undistorted = c.get("undistorted")
        if undistorted is not None and not isinstance(undistorted, bool):
            raise TypeError(f"camera {c.get('name')!r}: undistorted is {undistorted!r}, not true or false")
        return cls(
            c["name"],
            c["role"],
            int(c["width"]),
            int(c["height"]),
            None if c.get("distortion_model") is None else str(c["distortion_model"]),
            None if coeffs is None else tuple(float(v) for v in coeffs),
            undistorted,
        )


@dataclass
class GafMeta:
    """Contents of ``meta/gaf.json``."""

    cameras: list[CameraSpec]
    dt_frames: int = DEFAULT_DT_FRAMES
    world_frame: str = "world"
    ee_frame: str = "ee"
    source: dict[str, Any] = field(default_factory=dict)
    profile: str = PROFILE_NAME
    profile_version: str = PROFILE_VERSION
    has_masks: bool = False
    has_robot_masks: bool = False

    @property
    def camera_names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["cameras"] = [c.to_json() for c in self.cameras]
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any], where: str = GAF_META_FILE) -> GafMeta:
        try:
            cams = [CameraSpec.from_json(c) for c in d["cameras"]]
            return cls(
                cameras=cams,
                dt_frames=int(d["dt_frames"]),
                world_frame=str(d.get("world_frame", "world")),
                ee_frame=str(d.get("ee_frame", "ee")),
                source=dict(d.get("source", {})),
                profile=str(d.get("profile", PROFILE_NAME)),
                profile_version=str(d.get("profile_version", "")),
                has_masks=bool(d.get("has_masks", False)),
                has_robot_masks=bool(d.get("has_robot_masks", False)),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise ProfileError(f"{where}: malformed ({type(e).__name__}: {e}); rewrite it with a converter") from e

    def write(self, root: Path) -> None:
        path = Path(root) / GAF_META_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_json(), indent=2) + "\n")

    @classmethod
    def read(cls, root: Path) -> GafMeta:
        path = Path(root) / GAF_META_FILE
        if not path.is_file():
            raise ProfileError(
                f"{path}: missing; this LeRobot dataset does not follow the gaf profile "
                f"(convert it with `gafdata convert {root} --out NEW`)"
            )
        try:
            d = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ProfileError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from e
        return cls.from_json(d, where=str(path))
