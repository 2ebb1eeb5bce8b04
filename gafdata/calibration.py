"""Camera calibration and distortion in the gaf profile: the implementation behind
:mod:`gafdata.profile`, which owns the contract and re-exports every name here (import them from there).

- Layout: ``observation.calibration`` holds, for each camera in ``meta/gaf.json`` order, the blocks of
  :data:`CALIBRATION_BLOCKS`: the row-major ``K`` (9 values, pixels) then the row-major
  ``T_cam_from_world`` (16 values, metres; OpenCV camera axes, ``p_cam = T_cam_from_world @ p_world``),
  named ``<cam>.K00 .. <cam>.K22, <cam>.T00 .. <cam>.T33`` (:func:`calibration_names`). Every function
  below derives its positions from that one description: :func:`pack_calibration` and
  :func:`unpack_calibration` write and read the stored order, :func:`calibration_layout` and
  :func:`unpack_calibration_by_name` find a camera's elements by name (a policy's batch).
- Resizing: pixel centres sit at integer coordinates, so a pixel ``u`` of an image scaled by ``s``
  lands at ``u' = (u + 0.5) * s - 0.5`` (:func:`resize_K`).
- Distortion: the OpenCV / ROS ``CameraInfo`` models in :data:`DISTORTION_MODELS`, with the number of
  coefficients each takes.

This module needs only numpy; :func:`unpack_calibration`, :func:`unpack_calibration_by_name` and
:func:`resize_K` also take torch tensors (same results, tested in ``tests/test_geometry_twins.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from gafdata.errors import GafDataError, ProfileError

#: One camera's block of ``observation.calibration``, in order: (element prefix, matrix side). ``K`` is
#: the 3x3 pixel intrinsics, ``T`` the 4x4 ``T_cam_from_world``; both row-major.
CALIBRATION_BLOCKS: tuple[tuple[str, int], ...] = (("K", 3), ("T", 4))
#: Values of ``K`` per camera (the first block).
K_VALUES = CALIBRATION_BLOCKS[0][1] ** 2
#: Values per camera: 9 of ``K`` then 16 of ``T_cam_from_world``.
CALIB_PER_CAMERA = sum(side * side for _, side in CALIBRATION_BLOCKS)

#: Distortion models and their coefficient counts (OpenCV order): ``none`` (pinhole, no coefficients),
#: ``plumb_bob`` (k1, k2, p1, p2, k3), ``rational_polynomial`` (k1, k2, p1, p2, k3, k4, k5, k6),
#: ``equidistant`` (fisheye k1, k2, k3, k4).
DISTORTION_MODELS: dict[str, int] = {"none": 0, "plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}


def camera_calibration_names(camera: str) -> list[str]:
    """One camera's element names, in :data:`CALIBRATION_BLOCKS` order: ``<cam>.K00 .. <cam>.T33``."""
    return [f"{camera}.{prefix}{r}{c}" for prefix, side in CALIBRATION_BLOCKS for r in range(side) for c in range(side)]


def calibration_names(cameras: Sequence[str]) -> list[str]:
    """Element names of ``observation.calibration``: ``<cam>.K00 .. <cam>.K22, <cam>.T00 .. <cam>.T33``."""
    return [name for cam in cameras for name in camera_calibration_names(cam)]


def calibration_layout(names: Sequence[str]) -> dict[str, tuple[list[int], list[int]]]:
    """Per camera (in the order of the names), the indices of its 9 K and 16 T values in a calibration
    vector whose elements are called ``names`` (``observation.calibration``'s feature names)."""
    out: dict[str, tuple[list[int], list[int]]] = {}
    idx = {n: i for i, n in enumerate(names)}
    first = camera_calibration_names("")[0]  # ".K00": the element that starts a camera's block
    cams = [n[: -len(first)] for n in names if n.endswith(first)]
    for cam in cams:
        try:
            indices = [idx[n] for n in camera_calibration_names(cam)]
        except KeyError as e:
            raise GafDataError(
                f"observation.calibration: camera {cam!r} lacks element {e.args[0]!r}; "
                "re-convert the dataset with gafdata"
            ) from None
        out[cam] = (indices[:K_VALUES], indices[K_VALUES:])
    return out


def pack_calibration(K: Any, T_cam_from_world: Any) -> np.ndarray:
    """The calibration vector ``float32 (25 * C,)`` of ``K (C, 3, 3)`` (pixels) and
    ``T_cam_from_world (C, 4, 4)`` (array-likes, or sequences of per-camera matrices)."""
    blocks = [np.asarray(m, dtype=np.float64).reshape(-1, side * side)
              for m, (_, side) in zip((K, T_cam_from_world), CALIBRATION_BLOCKS, strict=True)]  # fmt: skip
    if blocks[0].shape[0] != blocks[1].shape[0]:
        raise GafDataError(f"calibration: {blocks[0].shape[0]} K matrices but {blocks[1].shape[0]} T_cam_from_world")
    return np.concatenate(blocks, axis=1).astype(np.float32).reshape(-1)


def unpack_calibration[ArrayT](calibration: ArrayT, n_cameras: int) -> tuple[ArrayT, ArrayT]:
    """``K (..., C, 3, 3)`` and ``T_cam_from_world (..., C, 4, 4)`` of calibration vectors
    ``(..., 25 * C)`` in the stored order (numpy array or torch tensor; views where the input allows,
    same dtype)."""
    c: Any = calibration
    if c.shape[-1] != CALIB_PER_CAMERA * n_cameras:
        raise ProfileError(
            f"observation.calibration: {c.shape[-1]} values per frame, expected {CALIB_PER_CAMERA * n_cameras} "
            f"({CALIB_PER_CAMERA} for each of {n_cameras} cameras); re-convert the dataset with gafdata"
        )
    lead = tuple(c.shape[:-1])
    c = c.reshape(*lead, n_cameras, CALIB_PER_CAMERA)
    out, start = [], 0
    for _, side in CALIBRATION_BLOCKS:
        out.append(c[..., start : start + side * side].reshape(*lead, n_cameras, side, side))
        start += side * side
    return out[0], out[1]


def unpack_calibration_by_name[ArrayT](
    calibration: ArrayT, layout: dict[str, tuple[list[int], list[int]]], cameras: Sequence[str]
) -> tuple[ArrayT, ArrayT]:
    """``K (..., C, 3, 3)`` and ``T_cam_from_world (..., C, 4, 4)`` of ``cameras`` (in that order),
    read from calibration vectors ``(..., V)`` by element name: ``layout`` is
    :func:`calibration_layout` of the vector's names (numpy array or torch tensor, same dtype)."""
    c: Any = calibration
    picked = c[..., [i for cam in cameras for block in layout[cam] for i in block]]
    return unpack_calibration(picked, len(cameras))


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
