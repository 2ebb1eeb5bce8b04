"""``gafdata validate``: check that a dataset follows the gaf profile (``docs/format.md``).

:func:`validate_dataset` returns one line per problem (empty when the dataset is valid). Problems are
aggregated per rule and camera, with a count and the first offending frame, so a broken dataset gives
a short, readable list rather than one line per frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gafdata.errors import GafDataError, ProfileError
from gafdata.profile import (
    ACTION_KEY,
    CALIB_PER_CAMERA,
    CALIBRATION_KEY,
    POSE_DIM,
    STATE_KEY,
    calibration_names,
    image_key,
    mask_key,
)
from gafdata.reader import GafDataset

QUAT_TOL = 1e-3
RIGID_TOL = 1e-3
TIME_TOL_S = 1e-4


def _first(mask: np.ndarray, ds: GafDataset) -> str:
    rows = np.flatnonzero(mask)
    return f"{len(rows)} frame(s), first at index {int(ds.index[rows[0]])}"


def _check_meta(ds: GafDataset) -> list[str]:
    problems: list[str] = []
    meta = ds.meta
    feats = ds.features
    names = meta.camera_names
    if meta.profile != "gaf":
        problems.append(f"meta/gaf.json: profile is {meta.profile!r}, expected 'gaf'")
    if meta.dt_frames < 1:
        problems.append(f"meta/gaf.json: dt_frames is {meta.dt_frames}, must be at least 1")
    if not names:
        problems.append("meta/gaf.json: cameras list is empty")
    if len(set(names)) != len(names):
        problems.append(f"meta/gaf.json: camera names are not unique: {names}")
    for cam in meta.cameras:
        ft = feats.get(image_key(cam.name))
        if ft is None:
            problems.append(f"meta/gaf.json: camera {cam.name!r} has no feature {image_key(cam.name)!r}")
            continue
        shape = tuple(ft.get("shape", ()))
        if shape != (cam.height, cam.width, 3):
            problems.append(
                f"{image_key(cam.name)}: shape {list(shape)} disagrees with meta/gaf.json size "
                f"{cam.width}x{cam.height} (expected [{cam.height}, {cam.width}, 3])"
            )
    extra = sorted(
        k for k in feats if k.startswith("observation.images.") and k.split(".", 2)[2] not in names
    )
    if extra:
        problems.append(f"meta/gaf.json: image features {extra} are not in its cameras list")
    if meta.has_masks:
        for cam in meta.cameras:
            mft = feats.get(mask_key(cam.name))
            img_shape = tuple(feats.get(image_key(cam.name), {}).get("shape", (cam.height, cam.width)))[:2]
            if mft is None:
                problems.append(f"{mask_key(cam.name)}: missing although meta/gaf.json has_masks is true")
            elif tuple(mft.get("shape", ()))[:2] != img_shape:
                problems.append(
                    f"{mask_key(cam.name)}: masks of the wrong size {list(mft.get('shape', ()))[:2]}, "
                    f"the images of camera {cam.name!r} are {list(img_shape)}"
                )
    calib = feats.get(CALIBRATION_KEY)
    if calib is None:
        problems.append(f"{CALIBRATION_KEY}: missing calibration (per-frame K and T_cam_from_world)")
    else:
        if tuple(calib.get("shape", ())) != (CALIB_PER_CAMERA * len(names),):
            want = CALIB_PER_CAMERA * len(names)
            problems.append(
                f"{CALIBRATION_KEY}: shape {list(calib.get('shape', ()))}, expected [{want}]"
                f" (25 per camera for {len(names)} cameras)"
            )
        elif calib.get("names") != calibration_names(names):
            problems.append(
                f"{CALIBRATION_KEY}: element names do not spell <cam>.K00..<cam>.T33 "
                "in meta/gaf.json camera order"
            )
        if calib.get("dtype") != "float32":
            problems.append(f"{CALIBRATION_KEY}: dtype {calib.get('dtype')!r}, expected 'float32'")
    for key in (STATE_KEY, ACTION_KEY):
        ft = feats.get(key)
        if ft is None:
            problems.append(f"{key}: missing")
        elif tuple(ft.get("shape", ())) != (POSE_DIM,) or ft.get("dtype") != "float32":
            problems.append(f"{key}: expected float32 shape [8] (x y z qx qy qz qw gripper)")
    return problems


def _check_values(ds: GafDataset) -> list[str]:
    problems: list[str] = []
    names = ds.camera_names
    if ds.calibration is not None and ds.calibration.shape[1] == CALIB_PER_CAMERA * len(names):
        K, T = ds.camera_calibration(np.arange(ds.num_frames))
        K = K.astype(np.float64)
        T = T.astype(np.float64)
        for c, cam in enumerate(names):
            k, t = K[:, c], T[:, c]
            finite = np.isfinite(k).all(axis=(1, 2)) & np.isfinite(t).all(axis=(1, 2))
            if not finite.all():
                problems.append(
                    f"{CALIBRATION_KEY}: camera {cam!r} has non-finite values in {_first(~finite, ds)}"
                )
            kk = np.nan_to_num(k)
            bad_k = (
                (np.abs(kk[:, 1, 0]) > 1e-6)
                | (np.abs(kk[:, 2, 0]) > 1e-6)
                | (np.abs(kk[:, 2, 1]) > 1e-6)
                | (np.abs(kk[:, 2, 2] - 1) > 1e-6)
                | (kk[:, 0, 0] <= 0)
                | (kk[:, 1, 1] <= 0)
            ) & finite
            if bad_k.any():
                problems.append(
                    f"{CALIBRATION_KEY}: camera {cam!r} K is not upper triangular with positive focal "
                    f"lengths (and K22 = 1) in {_first(bad_k, ds)}"
                )
            tt = np.nan_to_num(t)
            R = tt[:, :3, :3]
            orth = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2)) > RIGID_TOL
            det = np.abs(np.linalg.det(R) - 1) > RIGID_TOL
            row = np.abs(tt[:, 3] - [0, 0, 0, 1]).max(axis=1) > RIGID_TOL
            bad_t = (orth | det | row) & finite
            if bad_t.any():
                problems.append(
                    f"{CALIBRATION_KEY}: camera {cam!r} T_cam_from_world is not rigid "
                    f"(rotation not orthonormal, det != 1 or last row != 0 0 0 1) in {_first(bad_t, ds)}"
                )
    for key, arr in ((STATE_KEY, ds.state), (ACTION_KEY, ds.action)):
        if arr is None or arr.ndim != 2 or arr.shape[1] != POSE_DIM:
            continue
        finite = np.isfinite(arr).all(axis=1)
        if not finite.all():
            problems.append(f"{key}: non-finite values in {_first(~finite, ds)}")
        norm = np.linalg.norm(np.nan_to_num(arr[:, 3:7].astype(np.float64)), axis=1)
        bad_q = (np.abs(norm - 1) > QUAT_TOL) & finite
        if bad_q.any():
            problems.append(f"{key}: quaternions (qx qy qz qw) not unit in {_first(bad_q, ds)}")
    if ds.fps <= 0:
        problems.append(f"meta/info.json: fps is {ds.fps}, must be positive")
    else:
        bad_ts = np.abs(ds.timestamp - ds.frame_index / ds.fps) > TIME_TOL_S
        if bad_ts.any():
            problems.append(f"timestamp: not frame_index / fps ({ds.fps}) in {_first(bad_ts, ds)}")
    # Frame indices within each episode must run 0..length-1 over its global rows.
    for ep in ds.episodes:
        fi = ds.frame_index[ep.start : ep.stop]
        if len(fi) != ep.length or not np.array_equal(fi, np.arange(ep.length)):
            problems.append(f"episode {ep.index}: frame_index does not run 0..{ep.length - 1} over its rows")
            break
    return problems


def _check_masks(ds: GafDataset) -> list[str]:
    problems: list[str] = []
    if not ds.meta.has_masks or not ds.episodes:
        return problems
    row = ds.episodes[0].start
    for cam in ds.meta.cameras:
        if mask_key(cam.name) not in ds.features:
            continue
        m = ds.masks(cam.name, [row])[0]
        img = ds.images(cam.name, [row])[0]
        if m.shape != img.shape[:2]:
            problems.append(
                f"{mask_key(cam.name)}: masks of the wrong size {list(m.shape)} "
                f"(the images of camera {cam.name!r} are {list(img.shape[:2])})"
            )
    return problems


def validate_dataset(root: str | Path) -> list[str]:
    """Problems of the dataset at ``root`` against the gaf profile, one line each ([] when valid).

    Raises :class:`GafDataError` when ``root`` cannot be opened at all (not a dataset, damaged files).
    """
    try:
        ds = GafDataset(root)
    except ProfileError as e:
        return [str(e)]
    problems = _check_meta(ds)
    problems += _check_values(ds)
    if not any(p.startswith("masks.") for p in problems):
        try:
            problems += _check_masks(ds)
        except GafDataError as e:
            problems.append(str(e))
    return problems
