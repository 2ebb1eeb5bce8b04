"""The gaf profile of a LeRobotDataset v3: feature keys, shapes and ``meta/gaf.json``.

See ``docs/format.md`` for the human-readable specification. This module is its single source of
truth in code: the writer, the reader and the validator all import these names.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from gafdata.errors import ProfileError

PROFILE_NAME = "gaf"
PROFILE_VERSION = "1.0"
GAF_META_FILE = "meta/gaf.json"
DEFAULT_DT_FRAMES = 8

IMAGE_KEY_PREFIX = "observation.images."
MASK_KEY_PREFIX = "masks."
CALIBRATION_KEY = "observation.calibration"
STATE_KEY = "observation.state"
ACTION_KEY = "action"

#: Per camera: 9 values of K (row-major) then 16 of T_cam_from_world (row-major).
CALIB_PER_CAMERA = 25
POSE_DIM = 8  # x, y, z (m, world), qx, qy, qz, qw, gripper opening in [0, 1]
POSE_NAMES = ["x", "y", "z", "qx", "qy", "qz", "qw", "gripper"]

CameraRole = Literal["static", "wrist", "novel"]
CAMERA_ROLES: tuple[str, ...] = ("static", "wrist", "novel")


def image_key(camera: str) -> str:
    """The dataset feature key of a camera's RGB stream."""
    return IMAGE_KEY_PREFIX + camera


def mask_key(camera: str) -> str:
    """The dataset feature key of a camera's gripper mask (image storage, outside ``observation.``)."""
    return MASK_KEY_PREFIX + camera


def calibration_names(cameras: list[str]) -> list[str]:
    """Element names of ``observation.calibration``: ``<cam>.K00 .. <cam>.K22, <cam>.T00 .. <cam>.T33``."""
    names: list[str] = []
    for cam in cameras:
        names += [f"{cam}.K{r}{c}" for r in range(3) for c in range(3)]
        names += [f"{cam}.T{r}{c}" for r in range(4) for c in range(4)]
    return names


@dataclass(frozen=True)
class CameraSpec:
    """One camera of a dataset: name (``[a-z0-9_]+``), role and image size in pixels."""

    name: str
    role: str
    width: int
    height: int

    def __post_init__(self) -> None:
        if not self.name or not all(ch.isalnum() or ch == "_" for ch in self.name):
            raise ProfileError(f"camera name {self.name!r}: use letters, digits and underscores only")
        if self.role not in CAMERA_ROLES:
            raise ProfileError(f"camera {self.name!r}: role {self.role!r} is not one of {list(CAMERA_ROLES)}")
        if self.width <= 0 or self.height <= 0:
            raise ProfileError(f"camera {self.name!r}: size {self.width}x{self.height} must be positive")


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

    @property
    def camera_names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["cameras"] = [asdict(c) for c in self.cameras]
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any], where: str = GAF_META_FILE) -> GafMeta:
        try:
            cams = [CameraSpec(c["name"], c["role"], int(c["width"]), int(c["height"])) for c in d["cameras"]]
            return cls(
                cameras=cams,
                dt_frames=int(d["dt_frames"]),
                world_frame=str(d.get("world_frame", "world")),
                ee_frame=str(d.get("ee_frame", "ee")),
                source=dict(d.get("source", {})),
                profile=str(d.get("profile", PROFILE_NAME)),
                profile_version=str(d.get("profile_version", "")),
                has_masks=bool(d.get("has_masks", False)),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise ProfileError(
                f"{where}: malformed ({type(e).__name__}: {e}); rewrite it with a converter"
            ) from e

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
