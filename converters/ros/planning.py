"""Pass 1 of a conversion: one input -> an :class:`InputPlan` (what pass 2 reads and writes).

:func:`plan_input` reads the input once through the per-stream collectors of
:mod:`converters.ros.collect` (stamps and the small messages: CameraInfo, TF, joints, gripper,
end-effector pose, episode markers; images only peeked), then runs pure steps on what they gathered:
each camera's calibration and timing (:func:`_plan_camera`, :func:`_camera_plan`), the time span every
signal covers, the synchronisation of the cameras, the depth images nearest each frame, the state
(``x y z qx qy qz qw gripper`` of ``T_world_from_ee``) and the episodes. Times are integer ns.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from converters.ros.collect import Collected, DepthStream, collect
from converters.ros.mapping import CameraMap, Mapping, load_mapping, mapping_from_dict
from converters.ros.messages import CameraInfo, classify, max_image_pixels
from converters.ros.poses import PoseSeries, PoseSources
from converters.ros.sources import open_recording
from converters.ros.sync import SyncResult, effective_stamps, hold, interpolate, overlap_hint, synchronise
from gafdata.calibration import normalise_distortion, resize_K
from gafdata.errors import ConversionError, RecordingError
from gafdata.geometry import matrix_to_pose
from gafdata.profile import NO_GRIPPER_OPENING, depth_key

__all__ = ["CameraPlan", "DepthPlan", "EpisodePlan", "InputPlan", "depth_key", "plan_input"]


@dataclass
class CameraPlan:
    """How to turn one camera's selected messages into stored images.

    ``K (3, 3)`` is for the stored image (after undistortion and resize); ``size`` is the stored
    ``(width, height)``; ``source_size`` the recorded one; ``undistort`` holds ``(K_rec, D, model)``.
    ``jpeg`` is the ``(width, height, pix_fmt)`` of the stream's first image when it is a JPEG that
    can be stored as recorded; ``copy`` says that pass 2 stores the JPEG frames as they are
    (``--vcodec copy``). ``distortion`` is the ``(model, coefficients)`` of the stored images
    (``meta/gaf.json``): ``("none", ())`` unless they are kept distorted (``undistort: false``).
    """

    name: str
    role: str
    topic: str
    kind: str
    K: np.ndarray
    size: tuple[int, int]
    source_size: tuple[int, int]
    undistort: tuple[np.ndarray, np.ndarray, str] | None = None
    zero_stamps: int = 0
    depth: DepthPlan | None = None
    jpeg: tuple[int, int, str] | None = None
    copy: bool = False
    distortion: tuple[str, tuple[float, ...]] = ("none", ())


@dataclass
class DepthPlan:
    """A depth stream registered to a camera: recorded ``(width, height)``, ``dtype`` ``uint16``
    (millimetres, as recorded) or ``float32`` (metres)."""

    topic: str
    kind: str
    source_size: tuple[int, int]
    dtype: str


@dataclass
class EpisodePlan:
    """One episode: per camera the ordinal (message number within its topic) of each frame's image,
    ``T_cam_from_world (F, 4, 4)`` per camera, ``state``/``action (F, 8)``, ``times (F,)`` ns and
    per-frame ``errors (F,)`` s."""

    source_id: str
    ordinals: dict[str, np.ndarray]
    T_cam_from_world: dict[str, np.ndarray]
    state: np.ndarray
    action: np.ndarray
    times: np.ndarray
    errors: np.ndarray

    def __len__(self) -> int:
        return int(self.times.shape[0])


@dataclass
class InputPlan:
    """Everything pass 2 needs for one input, plus what pass 1 found (for the summary)."""

    path: str
    mapping: Mapping
    cameras: list[CameraPlan]
    episodes: list[EpisodePlan]
    dropped: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    ee_frame: str = "ee"  # the end effector's frame name (never a topic name)


def _resolve_mapping(path: Path, mapping_file: str | None, overrides: dict[str, Any]) -> Mapping:
    if mapping_file:
        mapping = load_mapping(mapping_file)
    else:
        from converters.ros.inspect import inspect_recording

        report = inspect_recording(path)
        if not report["suggested_mapping"]:
            raise RecordingError(
                f"{path}: no image topic to convert ({'; '.join(report['suggestion_notes'])}); "
                "check the recording with `gafdata inspect`"
            )
        mapping = mapping_from_dict(report["suggested_mapping"], where=f"{path} (suggested mapping)")
        print(
            f"gafdata convert: no --mapping given; using the mapping suggested for {path}:\n"
            + "\n".join(f"# note: {n}" for n in report["suggestion_notes"])
            + ("\n" if report["suggestion_notes"] else "")
            + mapping.to_yaml(),
            file=sys.stderr,
        )
    for key, value in overrides.items():
        if value is not None:
            setattr(mapping, key, value)
    return mapping


def plan_input(path: str, mapping_file: str | None, overrides: dict[str, Any]) -> InputPlan:
    """Pass 1 for one input (runs in a worker process with ``--workers``): collect its streams, then
    the pure steps: cameras, the time span every signal covers, sync, depth, state, episodes."""
    p = Path(path)
    mapping = _resolve_mapping(p, mapping_file, overrides)
    with open_recording(p) as rec:
        got = collect(p, rec, mapping)
        kinds = {t: classify(i.msgtype) or "image" for t, i in rec.topics.items()}
    warnings = got.warnings + got.bad_tf.verdict(str(p), got.tf, mapping.max_bad_frames)
    if got.tf.reparented:
        warnings.append(f"{p}: TF frames changed parent during the recording: {', '.join(got.tf.reparented[:3])}")
    cams = [_plan_camera(p, cam, got, kinds, mapping.max_bad_frames, warnings) for cam in mapping.cameras]
    cam_plans = [c.plan for c in cams]
    stamps = {c.plan.name: c.stamps for c in cams}
    frames = {c.plan.name: c.frame for c in cams}
    series = {t: PoseSeries.from_samples(p, t, v) for t, v in got.poses.items() if v}
    poses = PoseSources(p, mapping, got.tf, series)
    lo, hi = _signal_span(p, mapping, poses, frames, got)
    sync = _synchronise(p, mapping, stamps, lo, hi)
    sync, depth_idx = _match_depth(p, mapping, cam_plans, got, sync, warnings)
    T_cam = {c.name: poses.T_cam_from_world(c, frames[c.name], sync.stamps[c.name]) for c in mapping.cameras}
    state = _state(p, mapping, poses.T_world_from_ee(sync.times), sync.times, got, warnings)
    episodes, dropped = _episodes(path, mapping, sync, state, T_cam, depth_idx, got.markers, warnings)
    # Keyword construction: shares only its shape with gafdata.writer's _create_dataset call.
    return InputPlan(
        path=str(path),
        mapping=mapping,
        cameras=cam_plans,
        episodes=episodes,
        dropped=dropped,
        warnings=warnings,
        ee_frame=poses.ee_frame,
    )


@dataclass
class _Camera:
    """One camera after pass 1: its plan, its effective stamps ``(N,)`` ns (time offset added) and
    the frame its pose is looked up for."""

    plan: CameraPlan
    stamps: np.ndarray
    frame: str


def _plan_camera(
    p: Path, cam: CameraMap, got: Collected, kinds: dict[str, str], max_bad: float, warnings: list[str]
) -> _Camera:
    """Calibration, stored size and timing of one camera, checked; appends its warnings."""
    stream = got.images[cam.name]
    if not stream.header:
        raise RecordingError(f"{p}: camera {cam.name}: topic {cam.topic} has no messages")
    st, zeros = effective_stamps(np.array(stream.header), np.array(stream.receive))
    if zeros:
        warnings.append(f"{p}: camera {cam.name}: {zeros} images have a zero header.stamp; used their receive time")
    warnings += _stamp_order(p, f"camera {cam.name}", cam.topic, st, max_bad)
    frame = cam.frame or stream.frame_id or ""
    if not frame and cam.pose_source == "tf":
        raise RecordingError(
            f"{p}: camera {cam.name}: the images on {cam.topic} carry no frame_id; set cameras.{cam.name}.frame"
        )
    if stream.size is None:
        why = stream.error or "no decodable image"
        raise RecordingError(
            f"{p}: camera {cam.name}: no image on {cam.topic} can be decoded ({why}); the stream is corrupt"
        )
    size = stream.size
    info = got.infos.get(cam.name)
    cp = _camera_plan(p, cam, kinds[cam.topic], size, info.first if info else None, info.changes if info else 0, zeros)
    cp.jpeg = stream.jpeg
    if cam.depth:
        cp.depth = _depth_plan(p, cam, got.depths.get(cam.name), size, kinds)
    return _Camera(cp, st + cam.time_offset_ns, frame)


def _depth_plan(
    p: Path, cam: CameraMap, stream: DepthStream | None, size: tuple[int, int], kinds: dict[str, str]
) -> DepthPlan:
    """The depth stream of a camera whose colour images are ``size`` ``(width, height)``, checked."""
    assert cam.depth is not None
    if stream is None or stream.first is None:
        why = (stream.error if stream else None) or "no message"
        raise RecordingError(f"{p}: camera {cam.name}: no depth image on {cam.depth} can be decoded ({why})")
    dsize, dtype = stream.first
    if dsize != size:
        raise RecordingError(
            f"{p}: camera {cam.name}: depth on {cam.depth} is {dsize[0]}x{dsize[1]}, "
            f"the colour images are {size[0]}x{size[1]}; map the depth topic registered to this "
            "camera (aligned depth)"
        )
    return DepthPlan(cam.depth, kinds[cam.depth], dsize, dtype)


def _signal_span(
    p: Path, mapping: Mapping, poses: PoseSources, frames: dict[str, str], got: Collected
) -> tuple[int, int]:
    """``(first, last)`` ns where every camera pose, the end-effector pose and the gripper joint exist."""
    lo, hi = -(2**62), 2**62
    spans = [poses.camera_span(cam, frames[cam.name]) for cam in mapping.cameras] + [poses.ee_span()]
    for span in spans:
        if span:
            lo, hi = max(lo, span[0]), min(hi, span[1])
    grip_j = mapping.gripper.joint if mapping.gripper else None
    if grip_j:
        if grip_j not in got.joint_t:
            have = ", ".join(sorted(got.joint_t)) or "none"
            raise RecordingError(f"{p}: gripper joint {grip_j!r} is not on {mapping.joints} (joints: {have})")
        jt = np.array(got.joint_t[grip_j])
        lo, hi = max(lo, int(jt.min())), min(hi, int(jt.max()))
    return lo, hi


def _synchronise(p: Path, mapping: Mapping, stamps: dict[str, np.ndarray], lo: int, hi: int) -> SyncResult:
    """The cameras' frame sets within ``[lo, hi]`` ns; an error that says why when there is none."""
    sync = synchronise(stamps, mapping.reference, mapping.fps, mapping.slop_ns, start_ns=lo, end_ns=hi)
    if len(sync) == 0:
        hint = overlap_hint(stamps, mapping.reference, {c.name: c.time_offset_ns for c in mapping.cameras})
        if hint:
            raise ConversionError(f"{p}: cameras do not overlap in time: {hint}")
        why = "; ".join(f"{k}: {v}" for k, v in sync.dropped.items()) or "no overlap"
        raise ConversionError(
            f"{p}: no synchronised frame set (cameras, TF, joints do not overlap within the slop: {why}); "
            "check the mapping's slop and time_offset"
        )
    return sync


def _match_depth(
    p: Path, mapping: Mapping, cam_plans: list[CameraPlan], got: Collected, sync: SyncResult, warnings: list[str]
) -> tuple[SyncResult, dict[str, np.ndarray]]:
    """The nearest depth image to each selected colour image, within the slop: the frame sets that
    have one, and per camera with depth the index ``(F,)`` of its depth image."""
    depth_idx: dict[str, np.ndarray] = {}
    for cp in cam_plans:
        if cp.depth is None:
            continue
        cam = next(c for c in mapping.cameras if c.name == cp.name)
        stream = got.depths[cp.name]
        dst, dz = effective_stamps(np.array(stream.header), np.array(stream.receive))
        warnings += _stamp_order(p, f"camera {cp.name} depth", cp.depth.topic, dst, mapping.max_bad_frames)
        nearest, ok = _nearest_within(dst + cam.time_offset_ns, sync.stamps[cp.name], mapping.slop_ns)
        depth_idx[cp.name] = nearest
        if not ok.all():
            depth_idx = {c: v[ok] for c, v in depth_idx.items()}
            sync = sync.select(ok, f"no {cp.name} depth within the slop")
        if dz:
            warnings.append(f"{p}: camera {cp.name}: {dz} depth images have a zero header.stamp; used receive time")
    if len(sync) == 0:
        raise ConversionError(f"{p}: no frame set has a depth image within the slop; check the depth topics")
    return sync, depth_idx


def _nearest_within(stamps: np.ndarray, query: np.ndarray, slop_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """For each ``query (F,)`` ns: the index into ``stamps (N,)`` ns (any order) of the nearest stamp,
    and whether it lies within ``slop_ns``."""
    order = np.argsort(stamps, kind="stable")
    sd = stamps[order]
    hi_i = np.clip(np.searchsorted(sd, query), 0, sd.size - 1)
    lo_i = np.clip(hi_i - 1, 0, sd.size - 1)
    nearest = np.where(np.abs(query - sd[lo_i]) <= np.abs(sd[hi_i] - query), lo_i, hi_i)
    return order[nearest], np.abs(sd[nearest] - query) <= slop_ns


def _state(
    p: Path, mapping: Mapping, T_world_from_ee: np.ndarray, times: np.ndarray, got: Collected, warnings: list[str]
) -> np.ndarray:
    """``state (F, 8)`` float32 at the frame ``times (F,)`` ns: the end-effector pose and the gripper
    opening (interpolated from its joint, held from its topic, open when none is mapped)."""
    pos, quat = matrix_to_pose(T_world_from_ee)
    grip = np.full(times.shape[0], NO_GRIPPER_OPENING)  # no gripper mapped: open (docs/format.md)
    gripper = mapping.gripper
    if gripper and gripper.joint:
        j = gripper.joint
        grip = gripper.normalise(interpolate(np.array(got.joint_t[j]), np.array(got.joint_v[j]), times)[:, 0])
    elif gripper and gripper.topic:
        if not got.grip_t:
            raise RecordingError(f"{p}: gripper topic {gripper.topic} has no messages")
        held, before = hold(np.array(got.grip_t), np.array(got.grip_v), times)
        if before:
            warnings.append(f"{p}: gripper: {before} frames precede the first gripper message; held its first value")
        grip = gripper.normalise(held[:, 0])
    return np.concatenate([pos, quat, grip[:, None]], axis=1).astype(np.float32)


def _episodes(
    path: str,
    mapping: Mapping,
    sync: SyncResult,
    state: np.ndarray,
    T_cam: dict[str, np.ndarray],
    depth_idx: dict[str, np.ndarray],
    markers: list[int],
    warnings: list[str],
) -> tuple[list[EpisodePlan], dict[str, int]]:
    """The input's frame sets split into episodes (at each marker stamp, when a marker topic is mapped),
    and the frame sets dropped, by reason; the action of a frame is the next frame's state."""
    p = Path(path)
    dropped = dict(sync.dropped)
    bounds = _episode_bounds(sync.times, markers, mapping.episode_marker)
    if bounds and bounds[0][0] > 0:
        dropped["before the first episode marker"] = bounds[0][0]
    if mapping.episode_marker and not markers:
        raise RecordingError(f"{p}: episode marker topic {mapping.episode_marker} has no messages")
    episodes: list[EpisodePlan] = []
    for k, (a, b) in enumerate(bounds):
        if b - a < 1:
            continue
        sel = np.arange(a, b)
        st = state[sel]
        episodes.append(
            EpisodePlan(
                source_id=str(p.resolve()) + (f"#{k}" if mapping.episode_marker else ""),
                ordinals={c: sync.indices[c][sel] for c in sync.indices}
                | {depth_key(c): v[sel] for c, v in depth_idx.items()},
                T_cam_from_world={c: T_cam[c][sel] for c in T_cam},
                state=st,
                action=np.concatenate([st[1:], st[-1:]], axis=0),
                times=sync.times[sel],
                errors=sync.errors[sel],
            )
        )
        if b - a <= mapping.dt_frames:
            warnings.append(f"{p}: episode {k} has {b - a} frames, not more than dt_frames={mapping.dt_frames}")
    return episodes, dropped


def _stamp_order(p: Path, what: str, topic: str, stamps: np.ndarray, max_bad: float) -> list[str]:
    """Check that ``stamps (N,)`` ns (in the order the images were recorded) never run backwards.

    A few images stamped out of order (a late delivery) are sorted by stamp, as the sync does, and
    reported; more than ``max_bad`` of them mean the stamps contradict the recording order (a clock
    running backwards) and the conversion is refused: the camera would play backwards against the others.
    """
    back = int(np.count_nonzero(np.diff(stamps) < 0))
    if not back:
        return []
    n = int(stamps.shape[0])
    if back / max(1, n) > max_bad:
        raise RecordingError(
            f"{p}: {what}: header.stamp runs backwards on {topic} at {back} of {n} images (more than "
            f"max_bad_frames={max_bad:g}); the stamps contradict the recording order: fix the camera clock "
            "or re-stamp the recording"
        )
    return [f"{p}: {what}: header.stamp runs backwards on {topic} at {back} of {n} images; sorted by stamp"]


def _camera_plan(
    p: Path,
    cam: CameraMap,
    kind: str,
    size: tuple[int, int],
    info: CameraInfo | None,
    changes: int,
    zeros: int,
) -> CameraPlan:
    """Intrinsics of the stored image, checked against the recorded image size."""
    undistort = None
    distortion: tuple[str, tuple[float, ...]] = ("none", ())
    if cam.K is not None:
        K = np.asarray(cam.K, dtype=np.float64)
    else:
        if cam.info is None or info is None:
            where = f"topic {cam.info} has no messages" if cam.info else "no info topic is mapped"
            raise RecordingError(
                f"{p}: camera {cam.name}: no CameraInfo ({where}); map cameras.{cam.name}.info or give K"
            )
        if not (np.isfinite(info.K).all() and np.isfinite(info.D).all()):
            raise RecordingError(
                f"{p}: camera {cam.name}: CameraInfo on {cam.info} has non-finite values (NaN or inf) in K or D; "
                f"fix the camera's calibration or give cameras.{cam.name}.K"
            )
        if changes:
            raise RecordingError(
                f"{p}: camera {cam.name}: CameraInfo on {cam.info} changes during the recording "
                f"({changes} messages "
                "differ from the first); split the recording where the calibration changes"
            )
        if not info.calibrated and np.any(info.K):
            raise RecordingError(
                f"{p}: camera {cam.name}: CameraInfo on {cam.info} has non-positive focal lengths "
                f"(fx {info.K[0, 0]:g}, fy {info.K[1, 1]:g}); fix the camera's calibration or give "
                f"cameras.{cam.name}.K"
            )
        if not info.calibrated:
            raise RecordingError(
                f"{p}: camera {cam.name}: CameraInfo on {cam.info} has K all zeros (uncalibrated); "
                f"calibrate the camera or give cameras.{cam.name}.K"
            )
        expect = info.image_size()
        if expect != size and info.width and info.height:
            raise RecordingError(
                f"{p}: camera {cam.name}: images on {cam.topic} are {size[0]}x{size[1]} but CameraInfo "
                f"on {cam.info} "
                f"describes {expect[0]}x{expect[1]} (after ROI and binning); fix the mapping's info topic"
            )
        K = info.image_K()
        nonzero = info.D.size and np.any(np.abs(info.D) > 1e-12)
        do = cam.undistort if cam.undistort is not None else bool(nonzero)
        if do and nonzero:
            model = info.distortion_model or "plumb_bob"
            if model not in ("plumb_bob", "rational_polynomial", "equidistant"):
                raise RecordingError(
                    f"{p}: camera {cam.name}: distortion model {model!r} is not supported; "
                    f"give cameras.{cam.name}.K to take the images as undistorted"
                )
            undistort = (K.copy(), info.D.copy(), model)
        elif nonzero:  # kept distorted: meta/gaf.json records the model (warned once in convert)
            distortion = normalise_distortion(
                info.distortion_model, info.D.tolist(), f"{p}: camera {cam.name}: CameraInfo on {cam.info}",
                f"give cameras.{cam.name}.K to take the images as undistorted",
            )  # fmt: skip
    out_size = cam.resize or size
    if cam.resize and out_size[0] * out_size[1] > max_image_pixels():
        raise RecordingError(
            f"{p}: camera {cam.name}: cameras.{cam.name}.resize {out_size[0]}x{out_size[1]} is more than "
            f"{max_image_pixels()} pixels (GAF_MAX_IMAGE_PIXELS); choose a smaller resize"
        )
    if cam.resize:
        K = resize_K(K, (size[1], size[0]), (out_size[1], out_size[0]))
    return CameraPlan(
        cam.name, cam.role, cam.topic, kind, K, tuple(out_size), size, undistort, zeros, distortion=distortion
    )


def _episode_bounds(times: np.ndarray, markers: list[int], marker_topic: str | None) -> list[tuple[int, int]]:
    """``[(first, end)]`` frame ranges: the whole input, or split at each marker stamp."""
    if not marker_topic:
        return [(0, int(times.shape[0]))]
    cuts = np.searchsorted(times, np.sort(np.asarray(markers, dtype=np.int64)))
    cuts = sorted(set(int(c) for c in cuts) | {int(times.shape[0])})
    out, prev = [], cuts[0] if cuts else 0
    for c in cuts[1:]:
        out.append((prev, c))
        prev = c
    return out
