"""Turn an existing LeRobot dataset (v3.0) into a gaf frame-pair dataset.

What the converter needs and where it comes from:

- **images**: every camera stream of the source (``image`` or ``video`` features, depth skipped), or the
  ones ``--camera-map src=dst,...`` selects and renames; frames, fps and timing are kept as they are.
- **calibration** per camera: ``--calibration cams.yaml`` (see :mod:`converters.lerobot.calibration`) or
  the source's ``features[key]["info"]``; a wrist camera given as ``T_cam_from_ee`` is chained with the
  end-effector pose of each frame.
- **end-effector pose** ``T_world_from_ee``: the source state itself when it is a pose (auto-detected
  from its names, or ``--state-is-pose`` with ``--pose-layout``), or forward kinematics of its joint
  states through ``--urdf`` (``--ee-link``, ``--joint-names``, ``--base-pose``) with headless PyBullet.
- **gripper opening** in [0, 1]: URDF finger joints, a state element (``--gripper NAME|INDEX`` with
  ``--gripper-range CLOSED,OPEN``), or ``--gripper none`` (always open).
- **action**: the source's ``action`` mapped like the state when it has the state's layout, else the
  next frame's pose (``--action``).
- **masks** (``--masks``): the Panda gripper mesh rendered at the EE pose into every camera
  (:func:`gafmodel.gripper.render_gripper`; the EE frame is the Panda TCP, ``panda_grasptarget``).

The stages live in their own modules: :mod:`~converters.lerobot.source` (opening the dataset, the Hub),
:mod:`~converters.lerobot.pose` (state -> EE pose and opening), :mod:`~converters.lerobot.cameras`
(camera selection, calibration, frames, masks). A source that lacks one of these gets one
:class:`~gafdata.errors.ConversionError` line naming what is missing and the option that supplies it,
before anything is written.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

from converters.lerobot.calibration import load_calibration_yaml
from converters.lerobot.cameras import (
    Camera,
    episode_images,
    gripper_masks,
    parse_camera_map,
    resolve_cameras,
    resolve_key,
)
from converters.lerobot.options import LeRobotOptions
from converters.lerobot.pose import PoseReader, choice_notes, feature_names, pose_reader
from converters.lerobot.source import (
    Source,
    SourceEpisode,
    check_not_gaf,
    check_version,
    check_video_files,
    open_source,
    parse_episode_list,
    read_info,
    rows,
    single_input,
)
from gafdata.errors import ConversionError
from gafdata.geometry import invert_transform
from gafdata.profile import pose8_from_matrix


def check_arguments(inp: str, options: LeRobotOptions) -> None:
    """Fail fast on argument mistakes, reading only JSON, YAML and parquet metadata (no LeRobot, no
    torch): a missing --calibration or --urdf file, --lerobot-episodes out of range, a --camera-map
    source the dataset lacks, and (local folders) video files the episodes need but the folder lacks."""
    for opt, value in (("calibration", options.calibration), ("urdf", options.urdf)):
        if value is not None and not Path(value).is_file():
            raise ConversionError(f"--{opt} {value}: file not found")
    if options.calibration is not None:
        load_calibration_yaml(options.calibration)
    cmap = parse_camera_map(options.camera_map)
    path = Path(inp)
    if not path.is_dir():
        return  # a Hub repo id: checked once its metadata is downloaded
    check_not_gaf(path)
    info = read_info(path)
    check_version(info, str(path))
    selected = parse_episode_list(options.lerobot_episodes, int(info.get("total_episodes", 0)), str(path))
    features = info.get("features") or {}
    cams = [k for k, f in features.items() if isinstance(f, dict) and f.get("dtype") in ("image", "video")]
    for src_key, _dst in cmap:
        resolve_key(src_key, cams, "--camera-map")
    check_video_files(path, info, selected)


def _action_reader(
    src: Source, options: LeRobotOptions, kin: Any | None, T_world_from_base: np.ndarray
) -> PoseReader | None:
    """How the source's ``action`` gives the target pose (``--action``); None: the next frame's pose."""
    mode = options.action or "auto"
    reader: PoseReader | None = None
    if mode in ("auto", "source") and "action" in src.features:
        af, sf = src.features["action"], src.features[options.state_key]
        same = feature_names(af) == feature_names(sf) and list(af.get("shape", [])) == list(sf.get("shape", []))
        if same or mode == "source":
            reader = pose_reader("action", af, options, kin, T_world_from_base, src.name)
    if mode == "source" and reader is None:
        raise ConversionError(f"{src.name}: --action source but the dataset has no action feature")
    return reader


def _source_meta(
    src: Source, cams: list[Camera], state_reader: PoseReader, action_reader: PoseReader | None
) -> dict[str, Any]:
    """The ``source`` block of ``meta/gaf.json``: where the dataset came from and how it was read."""
    meta: dict[str, Any] = {
        "kind": "lerobot",
        "inputs": [src.repo_id or src.root.name],  # no local folders in a dataset that may be shared
        "codebase_version": src.info.get("codebase_version"),
        "robot_type": src.info.get("robot_type"),
        "episodes": [e.index for e in src.episodes],
        "cameras": {c.name: c.key for c in cams},
        "calibration": {c.name: c.calib.origin for c in cams},
        "state": state_reader.describe,
        "action": action_reader.describe if action_reader else "next frame's end-effector pose",
        "timing": "kept: frame k of an episode at k / fps s",
    }
    if src.repo_id:
        meta["repo_id"] = src.repo_id
        meta["revision"] = src.revision or "main"
    wrist = [c.name for c in cams if c.calib.T_cam_from_ee is not None]
    if wrist:
        meta["wrist_cameras"] = wrist
    return meta


def _write_dataset(
    out: Path,
    src: Source,
    cams: list[Camera],
    options: LeRobotOptions,
    state_reader: PoseReader,
    action_reader: PoseReader | None,
) -> None:
    """Write every (not yet converted) episode of ``src`` into the frame-pair dataset at ``out``."""
    from gafdata.disk import estimate_bytes
    from gafdata.profile import DEFAULT_DT_FRAMES, CameraSpec
    from gafdata.writer import FramePairWriter

    common = options.common
    pixels = sum(ep.stop - ep.start for ep in src.episodes) * sum(c.width * c.height for c in cams)
    space = estimate_bytes(pixels, "libsvtav1" if common.video else "png", mask_pixels=pixels if options.masks else 0)
    with FramePairWriter.create(
        out,
        space_needed=space,
        resume=common.resume,
        keep_partial=common.resume,
        fps=src.fps,
        cameras=[CameraSpec(c.name, c.role, c.width, c.height) for c in cams],
        source=_source_meta(src, cams, state_reader, action_reader),
        dt_frames=int(common.dt_frames or DEFAULT_DT_FRAMES),
        video=common.video,
        masks=options.masks,
        robot_type=src.info.get("robot_type"),
        static_calibration={
            c.name: (c.K, c.calib.T_cam_from_world) for c in cams if c.calib.T_cam_from_world is not None
        },
        overwrite=common.overwrite,
    ) as writer:
        for ep in src.episodes:
            if episode_source_id(ep) in writer.completed_sources:
                continue  # converted before the interruption (--resume)
            _write_episode(writer, src, ep, cams, options, state_reader, action_reader)


def convert(inputs: list[str], out: Path, options: LeRobotOptions) -> Path:
    """Convert one LeRobot dataset (folder or repo id) into ``out``; returns the published path."""
    from converters.lerobot.kinematics import UrdfKinematics, parse_base_pose

    check_arguments(single_input(inputs), options)  # argument mistakes fail here, before LeRobot or torch
    src = open_source(inputs[0], options.source_revision, options.lerobot_episodes)
    cams = resolve_cameras(src, options.calibration, options.camera_map)
    T_world_from_base = parse_base_pose(options.base_pose)
    state_key = options.state_key
    if state_key not in src.features:
        raise ConversionError(
            f"{src.name}: no {state_key} feature (it has {', '.join(src.features)}); GAF needs the "
            "end-effector pose: pass --state-key with the feature that holds joint states or the pose"
        )
    urdf = options.urdf
    kin = UrdfKinematics(urdf, options.ee_link, T_world_from_base) if urdf else None
    try:
        state_reader = pose_reader(state_key, src.features[state_key], options, kin, T_world_from_base, src.name)
        for line in choice_notes(kin, state_reader):
            print(f"gafdata convert: note: {line}", file=sys.stderr)
        action_reader = _action_reader(src, options, kin, T_world_from_base)
        _write_dataset(Path(out), src, cams, options, state_reader, action_reader)
        return Path(out)
    finally:
        if kin is not None:
            kin.close()


def episode_source_id(ep: SourceEpisode) -> str:
    """What the writer records for a converted episode, so that ``--resume`` skips it."""
    return f"episode_{ep.index}"


def _check_timing(ts: np.ndarray, fps: int, where: str) -> None:
    """Frames ``ts (N,)`` s must sit at ``ts[0] + k / fps`` (within half a frame)."""
    expected = ts[0] + np.arange(len(ts)) / fps
    if len(ts) > 1 and np.max(np.abs(ts - expected)) > 0.5 / fps:
        k = int(np.argmax(np.abs(ts - expected)))
        raise ConversionError(
            f"{where}: frame {k} is at {ts[k]:.4f} s, not {expected[k]:.4f} s; frames must be evenly "
            f"spaced at {fps} fps (resample the dataset first)"
        )


def _cameras_from_world(cams: list[Camera], T_world_from_ee: np.ndarray) -> dict[str, np.ndarray]:
    """``T_cam_from_world (N, 4, 4)`` per camera: fixed, or chained with the EE pose for a wrist camera."""
    n = len(T_world_from_ee)
    T_cw: dict[str, np.ndarray] = {}
    for cam in cams:
        if cam.calib.T_cam_from_ee is not None:
            T_cw[cam.name] = cam.calib.T_cam_from_ee @ invert_transform(T_world_from_ee)
        else:
            T_cw[cam.name] = np.broadcast_to(cam.calib.T_cam_from_world, (n, 4, 4))
    return T_cw


def _write_episode(
    writer: Any,
    src: Source,
    ep: SourceEpisode,
    cams: list[Camera],
    options: LeRobotOptions,
    state_reader: PoseReader,
    action_reader: PoseReader | None,
) -> None:
    where = f"{src.name} episode {ep.index}"
    state_key = options.state_key
    cols = [state_key, "timestamp", "frame_index", "task_index"] + (["action"] if action_reader else [])
    table = rows(src, ep.start, ep.stop, cols)
    n = ep.stop - ep.start
    ts = np.asarray(table["timestamp"], dtype=np.float64)
    _check_timing(ts, src.fps, where)
    state_vals = np.asarray(table[state_key], dtype=np.float64).reshape(n, -1)
    T_world_from_ee, opening = state_reader(state_vals, f"{where}: {state_key}")
    state = pose8_from_matrix(T_world_from_ee, opening)
    if action_reader is not None:
        T_a, open_a = action_reader(np.asarray(table["action"], dtype=np.float64).reshape(n, -1), f"{where}: action")
        action = pose8_from_matrix(T_a, open_a)
    else:
        action = np.concatenate([state[1:], state[-1:]], axis=0)
    T_cw = _cameras_from_world(cams, T_world_from_ee)
    images = {cam.name: episode_images(src, ep, cam, ts) for cam in cams}
    mask = gripper_masks(cams, T_cw, T_world_from_ee, opening) if options.masks else None
    task_idx = table["task_index"]
    for i in range(n):
        writer.add_frame(
            images={c: images[c][i] for c in images},
            K={cam.name: cam.K for cam in cams},
            T_cam_from_world={c: T_cw[c][i] for c in T_cw},
            state=state[i],
            action=action[i],
            task=src.tasks.get(int(task_idx[i]), ""),
            masks={c: mask[c][i] for c in mask} if mask is not None else None,
        )
    writer.save_episode(source_id=episode_source_id(ep))
