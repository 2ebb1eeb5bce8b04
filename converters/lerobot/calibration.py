"""Camera calibration for LeRobot sources: a YAML file or the source's ``features[...]["info"]``.

YAML (``--calibration cams.yaml``), one entry per gaf camera::

    cameras:
      front:                              # gaf camera name ([a-z0-9_]+)
        source: observation.images.top    # the source's image key (or its short name); default: the name
        role: static                      # static | wrist | novel (default: wrist when on the EE)
        K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]    # or fx:, fy:, cx:, cy: (pixels)
        width: 640                        # optional: the image size K was calibrated at (K is scaled)
        height: 480
        T_cam_from_world: [[...], [...], [...], [...]]   # a fixed camera (or T_world_from_cam)
      wrist:
        K: ...
        T_cam_from_ee: [[...], ...]       # a camera on the end effector (or T_ee_from_cam); chained
                                          # per frame: T_cam_from_world = T_cam_from_ee @ inv(T_world_from_ee)

All transforms are 4x4 in metres with OpenCV camera axes (x right, y down, z forward).

The same keys (``K``, ``T_cam_from_world``, ``T_cam_from_ee``, ``role``), optionally prefixed ``gaf.``,
are read from a source feature's ``info`` when no YAML entry covers that camera.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gafdata.errors import ConversionError
from gafdata.geometry import intrinsics, invert_transform, is_rigid
from gafdata.profile import resize_K


@dataclass
class CameraCalibration:
    """One camera's calibration: ``K (3, 3)`` for an image of ``width x height`` and exactly one of
    ``T_cam_from_world (4, 4)`` (fixed camera) or ``T_cam_from_ee (4, 4)`` (on the end effector)."""

    K: np.ndarray
    T_cam_from_world: np.ndarray | None = None
    T_cam_from_ee: np.ndarray | None = None
    role: str | None = None
    source: str | None = None
    width: int | None = None
    height: int | None = None
    origin: str = ""

    def K_for(self, width: int, height: int) -> np.ndarray:
        """``K`` for an image of ``width x height`` (scaled when calibrated at another size)."""
        if self.width is None or self.height is None or (self.width, self.height) == (width, height):
            return self.K
        return resize_K(self.K, (self.height, self.width), (height, width))


def _matrix(value: Any, shape: tuple[int, int], where: str) -> np.ndarray:
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ConversionError(f"{where}: not a numeric matrix ({e})") from e
    if m.size == shape[0] * shape[1] and m.shape != shape:
        m = m.reshape(shape)
    if m.shape != shape or not np.all(np.isfinite(m)):
        raise ConversionError(
            f"{where}: expected a finite {shape[0]}x{shape[1]} matrix, got shape {list(m.shape)}"
        )
    return m


def _rigid(value: Any, where: str) -> np.ndarray:
    T = _matrix(value, (4, 4), where)
    if not is_rigid(T, atol=1e-3):
        raise ConversionError(
            f"{where}: not a rigid transform (rotation must be orthonormal, last row 0 0 0 1)"
        )
    return T


def parse_camera(entry: Mapping[str, Any], where: str, prefix: str = "") -> CameraCalibration | None:
    """A :class:`CameraCalibration` from a mapping of calibration keys; None when it has no ``K``."""

    def get(key: str) -> Any:
        return entry.get(prefix + key, entry.get(key))

    if get("K") is not None:
        K = _matrix(get("K"), (3, 3), f"{where}: K")
    elif all(get(k) is not None for k in ("fx", "fy", "cx", "cy")):
        K = intrinsics(float(get("fx")), float(get("fy")), float(get("cx")), float(get("cy")))
    else:
        return None
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise ConversionError(f"{where}: K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    poses = {k: get(k) for k in ("T_cam_from_world", "T_world_from_cam", "T_cam_from_ee", "T_ee_from_cam")}
    given = [k for k, v in poses.items() if v is not None]
    if len(given) != 1:
        raise ConversionError(
            f"{where}: give exactly one of T_cam_from_world / T_world_from_cam (fixed camera) or "
            f"T_cam_from_ee / T_ee_from_cam (camera on the end effector); found {given or 'none'}"
        )
    key = given[0]
    T = _rigid(poses[key], f"{where}: {key}")
    if key.startswith("T_world_from") or key.startswith("T_ee_from"):
        T = invert_transform(T)
    on_ee = "ee" in key
    role = get("role")
    size = (get("width"), get("height"))
    return CameraCalibration(
        K=K,
        T_cam_from_world=None if on_ee else T,
        T_cam_from_ee=T if on_ee else None,
        role=str(role) if role is not None else ("wrist" if on_ee else None),
        source=str(entry["source"]) if entry.get("source") is not None else None,
        width=int(size[0]) if size[0] is not None else None,
        height=int(size[1]) if size[1] is not None else None,
        origin=where,
    )


def load_calibration_yaml(path: str | Path) -> dict[str, CameraCalibration]:
    """gaf camera name -> calibration, from a ``--calibration`` YAML file (see the module docstring)."""
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError as e:
        raise ConversionError(f"{path}: calibration file not found (--calibration)") from e
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConversionError(f"{path}: not valid YAML{at}") from e
    cams = data.get("cameras") if isinstance(data, dict) else None
    if not isinstance(cams, dict) or not cams:
        raise ConversionError(f"{path}: expected a top-level 'cameras:' mapping of camera name -> K and pose")
    out: dict[str, CameraCalibration] = {}
    for name, entry in cams.items():
        where = f"{path}: cameras.{name}"
        if not isinstance(entry, dict):
            raise ConversionError(f"{where}: expected a mapping with K and T_cam_from_world or T_cam_from_ee")
        calib = parse_camera(entry, where)
        if calib is None:
            raise ConversionError(f"{where}: no intrinsics; add K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
        calib.origin = f"{path.name}: cameras.{name}"  # recorded in the dataset: no local folders
        out[str(name)] = calib
    return out


def calibration_from_info(feature: Mapping[str, Any], key: str, where: str) -> CameraCalibration | None:
    """The calibration a source stores in ``features[key]["info"]`` (keys as in YAML, ``gaf.`` optional)."""
    info = feature.get("info") or {}
    if not isinstance(info, dict):
        return None
    for prefix in ("gaf.", ""):
        if info.get(prefix + "K") is not None or info.get(prefix + "fx") is not None:
            calib = parse_camera(info, f"{where}: features.{key}.info", prefix=prefix)
            if calib is not None:
                calib.origin = f"features.{key}.info"
            return calib
    return None
