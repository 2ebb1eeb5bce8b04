"""Camera calibration in the gaf profile: the one owner of its layout, of K under resizing and of
the distortion models (``docs/format.md``).

- Layout: ``observation.calibration`` holds, for each camera in ``meta/gaf.json`` order, the row-major
  ``K`` (9 values, pixels) then the row-major ``T_cam_from_world`` (16 values, metres; OpenCV camera
  axes, ``p_cam = T_cam_from_world @ p_world``), named ``<cam>.K00 .. <cam>.K22, <cam>.T00 .. <cam>.T33``.
  :func:`pack_calibration` and :func:`unpack_calibration` write and read it by position,
  :func:`calibration_layout` finds a camera's elements by name.
- Resizing: pixel centres sit at integer coordinates, so a pixel ``u`` of an image scaled by ``s``
  lands at ``u' = (u + 0.5) * s - 0.5`` (:func:`resize_K`).
- Distortion: the OpenCV / ROS ``CameraInfo`` models in :data:`DISTORTION_MODELS`, with the number of
  coefficients each takes.

This module needs only numpy; :func:`unpack_calibration` and :func:`resize_K` also take torch tensors.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from gafdata.errors import GafDataError, ProfileError

#: Per camera: 9 values of K (row-major) then 16 of T_cam_from_world (row-major).
CALIB_PER_CAMERA = 25
K_VALUES = 9

#: Distortion models and their coefficient counts (OpenCV order): ``none`` (pinhole, no coefficients),
#: ``plumb_bob`` (k1, k2, p1, p2, k3), ``rational_polynomial`` (k1, k2, p1, p2, k3, k4, k5, k6),
#: ``equidistant`` (fisheye k1, k2, k3, k4).
DISTORTION_MODELS: dict[str, int] = {"none": 0, "plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}


def calibration_names(cameras: Sequence[str]) -> list[str]:
    """Element names of ``observation.calibration``: ``<cam>.K00 .. <cam>.K22, <cam>.T00 .. <cam>.T33``."""
    names: list[str] = []
    for cam in cameras:
        names += [f"{cam}.K{r}{c}" for r in range(3) for c in range(3)]
        names += [f"{cam}.T{r}{c}" for r in range(4) for c in range(4)]
    return names


def calibration_layout(names: Sequence[str]) -> dict[str, tuple[list[int], list[int]]]:
    """Per camera (in the order of the names), the indices of its 9 K and 16 T values in a calibration
    vector whose elements are called ``names`` (``observation.calibration``'s feature names)."""
    out: dict[str, tuple[list[int], list[int]]] = {}
    idx = {n: i for i, n in enumerate(names)}
    cams = [n[: -len(".K00")] for n in names if n.endswith(".K00")]
    for cam in cams:
        try:
            k = [idx[f"{cam}.K{r}{c}"] for r in range(3) for c in range(3)]
            t = [idx[f"{cam}.T{r}{c}"] for r in range(4) for c in range(4)]
        except KeyError as e:
            raise GafDataError(
                f"observation.calibration: camera {cam!r} lacks element {e.args[0]!r}; "
                "re-convert the dataset with gafdata"
            ) from None
        out[cam] = (k, t)
    return out


def pack_calibration(K: Any, T_cam_from_world: Any) -> np.ndarray:
    """The calibration vector ``float32 (25 * C,)`` of ``K (C, 3, 3)`` (pixels) and
    ``T_cam_from_world (C, 4, 4)`` (array-likes, or sequences of per-camera matrices)."""
    k = np.asarray(K, dtype=np.float64).reshape(-1, K_VALUES)
    t = np.asarray(T_cam_from_world, dtype=np.float64).reshape(-1, CALIB_PER_CAMERA - K_VALUES)
    if k.shape[0] != t.shape[0]:
        raise GafDataError(f"calibration: {k.shape[0]} K matrices but {t.shape[0]} T_cam_from_world")
    return np.concatenate([k, t], axis=1).astype(np.float32).reshape(-1)


def unpack_calibration[ArrayT](calibration: ArrayT, n_cameras: int) -> tuple[ArrayT, ArrayT]:
    """``K (..., C, 3, 3)`` and ``T_cam_from_world (..., C, 4, 4)`` of calibration vectors
    ``(..., 25 * C)`` (numpy array or torch tensor; views where the input allows, same dtype)."""
    c: Any = calibration
    if c.shape[-1] != CALIB_PER_CAMERA * n_cameras:
        raise ProfileError(
            f"observation.calibration: {c.shape[-1]} values per frame, expected {CALIB_PER_CAMERA * n_cameras} "
            f"({CALIB_PER_CAMERA} for each of {n_cameras} cameras); re-convert the dataset with gafdata"
        )
    lead = tuple(c.shape[:-1])
    c = c.reshape(*lead, n_cameras, CALIB_PER_CAMERA)
    return c[..., :K_VALUES].reshape(*lead, n_cameras, 3, 3), c[..., K_VALUES:].reshape(*lead, n_cameras, 4, 4)


def resize_K[ArrayT](K: ArrayT, in_hw: tuple[int, int], out_hw: tuple[int, int]) -> ArrayT:
    """Intrinsics ``(..., 3, 3)`` (pixels) of an image resized from ``in_hw`` to ``out_hw`` ``(height,
    width)``; pixel centres at integer coordinates: ``u' = (u + 0.5) * s - 0.5``.

    ``K`` is a numpy array (or array-like, taken as float64) or a torch tensor; the result is a new
    array of the same kind and dtype. ``K`` must be upper triangular (the profile's).
    """
    sy, sx = out_hw[0] / in_hw[0], out_hw[1] / in_hw[1]
    out: Any = K.clone() if hasattr(K, "clone") else np.array(K, dtype=np.result_type(np.asarray(K), np.float32))
    out[..., 0, 0] *= sx
    out[..., 0, 1] *= sx
    out[..., 0, 2] = (out[..., 0, 2] + 0.5) * sx - 0.5
    out[..., 1, 1] *= sy
    out[..., 1, 2] = (out[..., 1, 2] + 0.5) * sy - 0.5
    return out


def normalise_distortion(
    model: str, coeffs: Sequence[float], where: str, fix: str = "fix the distortion model"
) -> tuple[str, tuple[float, ...]]:
    """``(model, coefficients)`` as the profile records them: a known model with exactly its count of
    coefficients (missing trailing terms are zero, as in OpenCV; extra trailing zeros are dropped);
    all-zero coefficients become ``("none", ())``. An empty model is ROS's default, ``plumb_bob``.
    ``where`` names the source and ``fix`` what to do in the one-line error."""
    c = [float(v) for v in coeffs]
    if not any(abs(v) > 1e-12 for v in c):
        return "none", ()
    model = model or "plumb_bob"  # ROS leaves the model empty for the default pinhole + plumb_bob
    if model not in DISTORTION_MODELS or model == "none":
        known = [m for m in DISTORTION_MODELS if m != "none"]
        raise GafDataError(f"{where}: distortion model {model!r} is not one of {known}; {fix}")
    n = DISTORTION_MODELS[model]
    if any(abs(v) > 1e-12 for v in c[n:]):
        raise GafDataError(
            f"{where}: distortion model {model!r} takes {n} coefficients, got {len(c)} with non-zero terms "
            f"after the {n}th; {fix}"
        )
    return model, tuple(c[:n] + [0.0] * (n - len(c[:n])))


def distortion_problems(
    camera: str, model: str | None, coeffs: Sequence[float] | None, undistorted: bool | None
) -> list[str]:
    """What breaks the profile in one camera's distortion record (``meta/gaf.json``), one line each."""
    where = f"meta/gaf.json: camera {camera!r}"
    if model is None or coeffs is None or undistorted is None:
        missing = [k for k, v in (("distortion_model", model), ("distortion_coeffs", coeffs),
                                  ("undistorted", undistorted)) if v is None]  # fmt: skip
        return [f"{where} lacks {', '.join(missing)}; re-convert the dataset with gafdata"]
    if model not in DISTORTION_MODELS:
        return [f"{where}: distortion_model {model!r} is unknown (one of {list(DISTORTION_MODELS)})"]
    problems: list[str] = []
    n = DISTORTION_MODELS[model]
    if len(coeffs) != n:
        problems.append(f"{where}: distortion_model {model!r} takes {n} distortion_coeffs, got {len(coeffs)}")
    if not all(np.isfinite(v) for v in coeffs):
        problems.append(f"{where}: distortion_coeffs are not all finite")
    elif undistorted and any(abs(v) > 1e-12 for v in coeffs):
        problems.append(
            f"{where}: undistorted is true but distortion_coeffs are non-zero; "
            "undistorted images must record model 'none' or zero coefficients"
        )
    return problems
