"""The cameras of a LeRobot conversion: which source streams, their names, calibration, frames and masks.

:func:`resolve_cameras` picks the image/video features (all, or ``--camera-map src=dst,...``), names
them, and finds each one's calibration (``--calibration`` YAML, else the feature's ``info``; see
:mod:`converters.lerobot.calibration`). :func:`episode_images` decodes one camera's frames of an episode;
:func:`gripper_masks` renders the Panda gripper at the end-effector pose into every camera.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from converters.lerobot.calibration import CameraCalibration, calibration_from_info, load_calibration_yaml
from converters.lerobot.source import Source, SourceEpisode, rows
from gafdata.errors import ConversionError
from gafdata.profile import IMAGE_KEY_PREFIX as IMAGE_PREFIX

#: Video frames decoded per call of LeRobot's decoder.
DECODE_CHUNK = 32


@dataclass
class Camera:
    """A source camera as it is converted: gaf name, source key, role, size (px) and pixel ``K (3, 3)``
    (scaled to ``width`` x ``height``)."""

    name: str
    key: str
    role: str
    width: int
    height: int
    calib: CameraCalibration
    K: np.ndarray


def camera_name(key: str) -> str:
    """A gaf camera name (``[a-z0-9_]+``) for a source image key."""
    short = key.removeprefix(IMAGE_PREFIX)
    name = re.sub(r"[^a-z0-9_]+", "_", short.lower()).strip("_")
    return name or "camera"


def image_size(feature: dict[str, Any], key: str) -> tuple[int, int]:
    """``(width, height)`` px of an image feature (``(H, W, C)``, or ``(C, H, W)`` by its names)."""
    shape = list(feature.get("shape") or [])
    names = feature.get("names") or []
    if len(shape) != 3:
        raise ConversionError(f"features.{key}: image shape {shape} is not (height, width, channels)")
    if names and str(names[0]).startswith("channel"):
        return int(shape[2]), int(shape[1])
    return int(shape[1]), int(shape[0])


def parse_camera_map(value: Sequence[str] | str | None) -> list[tuple[str, str]]:
    """``--camera-map`` texts (``SRC=DST,...``, the flag repeatable) as ``(source key, name)`` pairs."""
    if not value:
        return []
    items = [value] if isinstance(value, str) else list(value)
    pairs: list[tuple[str, str]] = []
    for item in items:
        for part in str(item).split(","):
            part = part.strip()
            if not part:
                continue
            if "=" not in part:
                raise ConversionError(
                    f"--camera-map {part!r}: use SOURCE_KEY=NAME pairs, e.g. observation.images.top=front"
                )
            src, dst = (s.strip() for s in part.split("=", 1))
            pairs.append((src, dst))
    return pairs


def resolve_key(src: str, keys: list[str], what: str) -> str:
    """The source key ``src`` names (in full, or without ``observation.images.``); ``what`` names the
    option in the error."""
    for k in keys:
        if src in (k, k.removeprefix(IMAGE_PREFIX)):
            return k
    raise ConversionError(f"{what} {src!r}: the source has no such camera (it has {', '.join(keys)})")


def _selected(
    src: Source, camera_map: Sequence[str] | None, yaml_cams: dict[str, CameraCalibration], calib_path: Path | None
) -> list[tuple[str, str]]:
    """``(source key, gaf name)`` of every camera to convert: the camera map's, else every stream (named
    by the YAML entry whose ``source`` it is, else after its key)."""
    cmap = parse_camera_map(camera_map)
    if cmap:
        return [(resolve_key(s, src.camera_keys, "--camera-map"), d) for s, d in cmap]
    selected = []
    for k in src.camera_keys:
        name = camera_name(k)
        for yname, yc in yaml_cams.items():
            if yc.source and resolve_key(yc.source, src.camera_keys, f"{calib_path}: cameras.{yname}.source") == k:
                name = yname
        selected.append((k, name))
    return selected


def _calibration(src: Source, key: str, name: str, yaml_cams: dict[str, CameraCalibration]) -> CameraCalibration | None:
    """The YAML entry of camera ``name`` (or the one whose ``source`` is ``key``), else the feature's info."""
    calib = yaml_cams.get(name)
    if calib is None:
        for yc in yaml_cams.values():
            if yc.source and resolve_key(yc.source, src.camera_keys, "source") == key:
                calib = yc
    if calib is None:
        calib = calibration_from_info(src.features[key], key, src.name)
    return calib


def resolve_cameras(src: Source, calibration: Path | None, camera_map: Sequence[str] | None) -> list[Camera]:
    """The cameras to convert, each with a name, role, size and calibration (or the one-line error)."""
    if not src.camera_keys:
        raise ConversionError(
            f"{src.name}: no camera streams (no image or video features; it has {', '.join(src.features)}); "
            "GAF needs calibrated images"
        )
    yaml_cams = load_calibration_yaml(calibration) if calibration else {}
    selected = _selected(src, camera_map, yaml_cams, calibration)
    names = [d for _, d in selected]
    if len(set(names)) != len(names):
        raise ConversionError(f"cameras {names}: two source cameras map to one name; fix --camera-map")
    cams: list[Camera] = []
    missing: list[str] = []
    for key, name in selected:
        calib = _calibration(src, key, name, yaml_cams)
        if calib is None:
            missing.append(key)
            continue
        width, height = image_size(src.features[key], key)
        info = src.features[key].get("info") or {}
        role = calib.role or (info.get("gaf.role") if isinstance(info, dict) else None) or "static"
        if role == "wrist" and calib.T_cam_from_ee is None:
            raise ConversionError(
                f"{calib.origin}: camera {name!r} has role wrist but a fixed T_cam_from_world; "
                "give T_cam_from_ee for a camera on the end effector"
            )
        cams.append(Camera(name, key, str(role), width, height, calib, calib.K_for(width, height)))
    if missing:
        raise ConversionError(
            f"{src.name}: no calibration for camera(s) {', '.join(missing)}; add them to --calibration "
            "cams.yaml (K and T_cam_from_world, or T_cam_from_ee for a wrist camera) or leave them out with "
            "--camera-map"
        )
    return cams


# ── frames and masks ─────────────────────────────────────────────────────
def _to_uint8_rgb(img: Any, key: str, size: tuple[int, int]) -> np.ndarray:
    """``uint8 (H, W, 3)`` of a PIL image or an array (float in [0, 1] or [0, 255], HWC or CHW)."""
    if hasattr(img, "convert"):  # PIL image
        img = img.convert("RGB")
    a = np.asarray(img)
    if a.dtype != np.uint8:
        scale = 255.0 if a.max() <= 1.0 else 1.0
        a = np.clip(np.round(a.astype(np.float64) * scale), 0, 255).astype(np.uint8)
    if a.ndim == 3 and a.shape[0] == 3 and a.shape[-1] != 3:
        a = np.moveaxis(a, 0, -1)
    if a.shape != (size[1], size[0], 3):
        raise ConversionError(f"{key}: a frame is {list(a.shape)}, the feature says {size[1]}x{size[0]}x3")
    return np.ascontiguousarray(a)


def _video_frames(src: Source, ep: SourceEpisode, cam: Camera, timestamps: np.ndarray) -> list[np.ndarray]:
    """The frames of a video feature at the episode's ``timestamps (N,)`` s, decoded in chunks."""
    from lerobot.datasets.video_utils import decode_video_frames

    size = (cam.width, cam.height)
    meta = src.dataset.meta
    row = meta.episodes[next(i for i, e in enumerate(meta.episodes["episode_index"]) if e == ep.index)]
    from_ts = float(row[f"videos/{cam.key}/from_timestamp"])
    path = src.root / meta.get_video_file_path(ep.index, cam.key)
    if not path.is_file():
        raise ConversionError(f"{path}: video of {cam.key} missing; the source dataset is incomplete")
    out = []
    for i in range(0, len(timestamps), DECODE_CHUNK):
        ts = [from_ts + float(t) for t in timestamps[i : i + DECODE_CHUNK]]
        try:
            frames = decode_video_frames(path, ts, src.dataset.tolerance_s, None, return_uint8=True)
        except Exception as e:
            raise ConversionError(f"{path}: cannot decode {cam.key} ({type(e).__name__}: {e})") from e
        out += [_to_uint8_rgb(f.permute(1, 2, 0).numpy(), cam.key, size) for f in frames]
    return out


def episode_images(src: Source, ep: SourceEpisode, cam: Camera, timestamps: np.ndarray) -> np.ndarray:
    """``uint8 (N, H, W, 3)`` frames of one camera over one episode (``timestamps (N,)`` s from its start)."""
    if src.features[cam.key].get("dtype") == "video":
        return np.stack(_video_frames(src, ep, cam, timestamps))
    col = rows(src, ep.start, ep.stop, [cam.key])[cam.key]
    return np.stack([_to_uint8_rgb(img, cam.key, (cam.width, cam.height)) for img in col])


def gripper_masks(
    cams: Sequence[Camera],
    T_cam_from_world: dict[str, np.ndarray],
    T_world_from_ee: np.ndarray,
    opening: np.ndarray,
) -> dict[str, np.ndarray]:
    """Gripper masks ``bool (N, H, W)`` per camera: the Panda hand mesh rendered at each EE pose.

    ``T_cam_from_world``: ``(N, 4, 4)`` per camera name; ``T_world_from_ee (N, 4, 4)``; ``opening (N,)``.
    """
    import torch

    from gafmodel.gripper import render_gripper

    out = {}
    for cam in cams:
        T_cam_from_ee = T_cam_from_world[cam.name] @ T_world_from_ee
        r = render_gripper(
            torch.as_tensor(T_cam_from_ee[:, None], dtype=torch.float64),
            torch.as_tensor(cam.K[None], dtype=torch.float64),
            cam.width,
            cam.height,
            opening=torch.as_tensor(opening, dtype=torch.float64),
            mesh="visual",  # what cameras see (the collision hulls are coarser)
        )
        out[cam.name] = r.mask[:, 0].numpy()
    return out
