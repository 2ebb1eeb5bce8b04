"""``gafdata validate``: check that a dataset follows the gaf profile (``docs/format.md``).

:func:`validate_dataset` returns one line per problem (empty when the dataset is valid). Problems are
aggregated per rule and camera, with a count and the first offending frame, so a broken dataset gives
a short, readable list rather than one line per frame.

It checks what a training run touches: the LeRobot layout (``codebase_version`` v3.0,
``meta/tasks.parquet``, ``meta/stats.json``, ``data_path`` / ``video_path`` templates that stay inside
the dataset folder), the totals of ``meta/info.json``, the global and episode indices against
``meta/episodes``, every data and video file that ``meta/episodes`` names, and each video file decoded
at its first and last referenced frame with the frame count and size ``meta/info.json`` states
(``deep=True`` decodes every frame and every stored image).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from gafdata.errors import GafDataError, NotADatasetError, ProfileError, one_line
from gafdata.profile import (
    ACTION_KEY,
    CALIB_PER_CAMERA,
    CALIBRATION_KEY,
    IMAGE_KEY_PREFIX,
    POSE_DIM,
    PROFILE_VERSIONS,
    STATE_KEY,
    calibration_names,
    image_key,
    mask_key,
)
from gafdata.reader import PATH_TEMPLATES, Episode, GafDataset, _pyav_decoder, dataset_file, read_info

QUAT_TOL = 1e-3
RIGID_TOL = 1e-3
TIME_TOL_S = 1e-4
CODEBASE_VERSION = "v3.0"
#: Files LeRobot's loader needs besides the data, and what they hold.
REQUIRED_META = {
    "meta/tasks.parquet": "the task text of every episode",
    "meta/stats.json": "the normalisation stats that training reads",
}
_REDO = "the dataset is damaged or incomplete; convert or pull it again"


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
    if meta.profile_version not in PROFILE_VERSIONS:
        problems.append(
            f"meta/gaf.json: profile_version {meta.profile_version!r} is not one of {list(PROFILE_VERSIONS)}; "
            "convert the dataset with this gafdata"
        )
    elif meta.profile_version != "1.0":  # 1.0 recorded no distortion
        for cam in meta.cameras:
            problems += cam.distortion_problems()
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
        k for k in feats if k.startswith(IMAGE_KEY_PREFIX) and k[len(IMAGE_KEY_PREFIX) :] not in names
    )
    if extra:
        problems.append(f"meta/gaf.json: image features {extra} are not in its cameras list")
    if meta.has_robot_masks and not meta.has_masks:
        problems.append("meta/gaf.json: has_robot_masks is true but has_masks is false (robot masks ride in the masks)")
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
                f" ({CALIB_PER_CAMERA} per camera for {len(names)} cameras)"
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


def _check_layout(root: Path, info: dict[str, Any]) -> list[str]:
    """The LeRobot v3 layout: codebase version, the meta files training needs, safe path templates."""
    problems: list[str] = []
    version = info.get("codebase_version")
    if version != CODEBASE_VERSION:
        problems.append(
            f"meta/info.json: codebase_version {version!r}, expected {CODEBASE_VERSION!r} (LeRobotDataset v3, "
            "the only layout gafdata and LeRobot 0.6 read); upgrade a v2.1 dataset with "
            "`python -m lerobot.scripts.convert_dataset_v21_to_v30`, then `gafdata convert` it"
        )
    for rel, what in REQUIRED_META.items():
        if not (root / rel).is_file():
            problems.append(f"{rel}: missing ({what}); {_REDO}")
    sample = {"video_key": image_key("cam"), "chunk_index": 0, "file_index": 0}
    for key, (_, fields) in PATH_TEMPLATES.items():
        try:
            dataset_file(root, info, key, **{f: sample[f] for f in fields})
        except ProfileError as e:
            problems.append(str(e))
    return problems


def _check_totals(ds: GafDataset) -> list[str]:
    problems: list[str] = []
    have = {"total_frames": (ds.num_frames, "frames in data/"),
            "total_episodes": (len(ds.episodes), "episodes in meta/episodes")}  # fmt: skip
    for key, (n, what) in have.items():
        stated = ds.info.get(key)
        if stated != n:
            problems.append(f"meta/info.json: {key} is {stated!r}, but the dataset has {n} {what}; {_REDO}")
    return problems


def _check_indices(ds: GafDataset) -> list[str]:
    """Global ``index`` unique and 0..F-1; every frame's ``episode_index`` the episode meta/episodes puts it in."""
    problems: list[str] = []
    idx = ds.index
    values, counts = np.unique(idx, return_counts=True)
    dup = values[counts > 1]
    if len(dup):
        problems.append(
            f"index: {len(dup)} value(s) on more than one frame, first {int(dup[0])}; "
            f"every frame needs its own global index, {_REDO}"
        )
    elif not np.array_equal(idx, np.arange(len(idx))):
        first = int(np.flatnonzero(idx != np.arange(len(idx)))[0])
        problems.append(f"index: does not run 0..{len(idx) - 1} (row {first} has {int(idx[first])}); {_REDO}")
    ep_ids = [ep.index for ep in ds.episodes]
    if len(set(ep_ids)) != len(ep_ids):
        problems.append(f"meta/episodes: episode_index values repeat ({sorted(ep_ids)[:10]}...); {_REDO}")
    expected = np.full(len(idx), -1, dtype=np.int64)
    for ep in ds.episodes:
        if ep.stop - ep.start != ep.length:
            problems.append(
                f"meta/episodes: episode {ep.index} has length {ep.length} but spans index "
                f"{ep.start}..{ep.stop - 1}; {_REDO}"
            )
        expected[(idx >= ep.start) & (idx < ep.stop)] = ep.index
    bad = ds.episode_index != expected
    if bad.any():
        r = int(np.flatnonzero(bad)[0])
        said = f"episode {int(expected[r])}" if expected[r] >= 0 else "no episode"
        problems.append(
            f"episode_index: {int(bad.sum())} frame(s) disagree with meta/episodes, first at index "
            f"{int(idx[r])} (episode_index {int(ds.episode_index[r])}, meta/episodes: {said}); {_REDO}"
        )
    return problems


def _check_data_files(ds: GafDataset) -> list[str]:
    missing = sorted({ep.data_file for ep in ds.episodes if ep.data_file and not (ds.root / ep.data_file).is_file()})
    return [f"{rel}: data file named by meta/episodes is missing; {_REDO}" for rel in missing]


def _probe_video(path: Path) -> tuple[int, int, int]:
    """``(frames, width, height)`` of the first video stream in ``path``, from the container header."""
    import av

    with av.open(str(path)) as container:
        if not container.streams.video:
            raise GafDataError("no video stream")
        stream = container.streams.video[0]
        return int(stream.frames or 0), int(stream.codec_context.width), int(stream.codec_context.height)


def _decode_every_frame(path: Path, shape: tuple[int, ...]) -> tuple[int, str | None]:
    """How many frames of ``path`` decode, and why decoding stopped early or a frame is wrong (or None)."""
    import av

    n = 0
    try:
        with av.open(str(path)) as container:
            for frame in container.decode(container.streams.video[0]):
                if (frame.height, frame.width) != shape[:2]:
                    return n, f"frame {n} is {frame.width}x{frame.height}"
                frame.to_ndarray(format="rgb24")
                n += 1
    except Exception as e:  # PyAV raises several types for damaged streams
        return n, f"frame {n} does not decode ({type(e).__name__}: {one_line(str(e))})"
    return n, None


def _check_video_file(ds: GafDataset, key: str, rel: str, episodes: list[Episode], deep: bool) -> str | None:
    path = ds.root / rel
    named = f"{key}, episode {episodes[0].index}" + (f" and {len(episodes) - 1} more" if len(episodes) > 1 else "")
    if not path.is_file():
        return f"{rel}: video file missing (named by meta/episodes for {named}); {_REDO}"
    if path.stat().st_size == 0:
        return f"{rel}: video file is empty (0 bytes; {named}); {_REDO}"
    shape = tuple(ds.features[key].get("shape", ()))
    fps = ds.fps or 1
    need = max(round((ep.video_from_timestamp[key] + ep.length / fps) * fps) for ep in episodes)
    try:
        frames, width, height = _probe_video(path)
    except Exception as e:  # PyAV raises several types for garbage
        return f"{rel}: not a readable video ({type(e).__name__}: {one_line(str(e))[:160]}); {_REDO}"
    if (height, width) != shape[:2]:
        return f"{rel}: video is {width}x{height}, meta/info.json gives {key} shape {list(shape)}; {_REDO}"
    if deep:
        frames, why = _decode_every_frame(path, shape)
        if why:
            return f"{rel}: {why} ({frames} frames decode, meta/episodes need {need}); {_REDO}"
    if frames and frames < need:
        return f"{rel}: has {frames} frames, meta/episodes need {need} ({named}); the video is truncated; {_REDO}"
    if deep:
        return None
    first = min(ep.video_from_timestamp[key] for ep in episodes)
    last = max(ep.video_from_timestamp[key] + (ep.length - 1) / fps for ep in episodes)
    decode = _pyav_decoder(path)  # PyAV, not torchcodec: importing torch would cost validate seconds
    for which, t in (("first", first), ("last", last)):
        try:
            got = decode([t])
        except Exception as e:  # PyAV raises several types for damaged streams
            cause = e.__cause__ or e
            why = one_line(f"{type(cause).__name__}: {cause}").replace(str(path), rel)[:160]
            return (
                f"{rel}: the {which} referenced frame ({t:.3f} s, {named}) does not decode ({why}); "
                f"the video is truncated or damaged; {_REDO}"
            )
        if tuple(got.shape[1:3]) != shape[:2]:
            return (
                f"{rel}: frames decode at {got.shape[2]}x{got.shape[1]}, meta/info.json gives {key} shape "
                f"{list(shape)}; {_REDO}"
            )
    return None


def _check_videos(ds: GafDataset, deep: bool) -> list[str]:
    """Every video file meta/episodes names: present, readable, big enough, decodable at both ends."""
    by_file: dict[tuple[str, str], list[Episode]] = {}
    for ep in ds.episodes:
        for key, rel in ep.video_file.items():
            by_file.setdefault((key, rel), []).append(ep)
    problems = [_check_video_file(ds, key, rel, eps, deep) for (key, rel), eps in by_file.items()]
    return [p for p in problems if p]


def _check_images(ds: GafDataset, deep: bool, skip: set[str]) -> list[str]:
    """Stored (PNG) image features decode at their stated size: first and last row of each data file, or
    every row with ``deep``."""
    problems: list[str] = []
    keys = [k for k, ft in ds.features.items() if ft.get("dtype") == "image" and k not in skip]
    if not keys or not ds.num_frames:
        return problems
    if deep:
        rows = np.arange(ds.num_frames)
    else:
        files = ds._image_file
        rows = np.unique([r for f in np.unique(files) for r in np.flatnonzero(files == f)[[0, -1]]])
    for key in keys:
        shape = tuple(ds.features[key].get("shape", ()))
        for start in range(0, len(rows), 64):
            try:
                got = ds._png_frames(key, rows[start : start + 64])
            except GafDataError as e:
                problems.append(f"{one_line(str(e))}; {_REDO}")
                break
            if tuple(got.shape[1:3]) != shape[:2]:
                problems.append(
                    f"{key}: images decode at {got.shape[2]}x{got.shape[1]}, meta/info.json gives shape "
                    f"{list(shape)}; {_REDO}"
                )
                break
    return problems


def validate_dataset(root: str | Path, deep: bool = False) -> list[str]:
    """Problems of the dataset at ``root`` against the gaf profile, one line each ([] when valid).

    Each video file is decoded at its first and last referenced frame; ``deep=True`` decodes every
    frame of every video and every stored image. Raises :class:`~gafdata.errors.NotADatasetError` when
    ``root`` is no dataset at all (no ``meta/info.json``, or the partial folder of an unfinished
    conversion); a dataset whose files cannot be read is reported as a problem.
    """
    root = Path(root)
    info = read_info(root)
    problems = _check_layout(root, info)
    if any(p.startswith(f"{root / 'meta' / 'info.json'}: ") for p in problems):
        return problems  # an unsafe or broken path template: open nothing it names
    try:
        ds = GafDataset(root)
    except NotADatasetError:
        raise
    except GafDataError as e:
        return [*problems, str(e)]
    problems += _check_meta(ds)
    problems += _check_values(ds)
    problems += _check_totals(ds)
    problems += _check_indices(ds)
    media = _check_data_files(ds) + _check_videos(ds, deep)
    mentioned = {k for k in ds.features if any(p.startswith(f"{k}: ") for p in problems)}
    media += _check_images(ds, deep, skip=mentioned)
    # Decoded sizes: video frames against their feature's shape, stored images and masks against theirs;
    # _check_meta compares each mask feature's shape to its camera's.
    return problems + media
