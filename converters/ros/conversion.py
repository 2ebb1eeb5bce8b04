"""Recordings -> frame-pair dataset, in two passes per input so memory stays flat.

Pass 1 (:func:`plan_input`) reads stamps and the small messages (CameraInfo, TF, joints, gripper,
end-effector pose, episode markers) without decoding images, synchronises the cameras, and computes
``K``, ``T_cam_from_world`` per frame, state and action. Pass 2 (:func:`write_plans`) reads the file
again and decodes only the selected images (in threads: OpenCV releases the GIL), feeding
:class:`gafdata.writer.FramePairWriter` in frame order.

State and action follow the profile: ``x y z qx qy qz qw gripper`` of ``T_world_from_ee``; the
action of frame ``t`` is the state of frame ``t + 1`` (the last frame repeats its own state).
"""

from __future__ import annotations

import argparse
import logging
import sys
from array import array
from collections.abc import Sequence
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from converters.ros.mapping import CameraMap, Mapping, load_mapping, mapping_from_dict
from converters.ros.messages import (
    CameraInfo,
    FrameError,
    classify,
    compressed_data,
    decode_depth,
    decode_image,
    jpeg_layout_of,
    max_image_pixels,
    parse_camera_info,
    parse_joint_state,
    parse_pose,
    parse_scalar,
    parse_transforms,
    peek_stamp,
    stamp_ns,
)
from converters.ros.poses import T_BODY_FROM_OPTICAL as T_BODY_FROM_OPTICAL  # re-exported
from converters.ros.poses import PoseSeries, PoseSources
from converters.ros.sources import open_recording
from converters.ros.sync import effective_stamps, error_summary, hold, interpolate, overlap_hint, synchronise
from converters.ros.tf import BadTransforms, TFBuffer
from gafdata.calibration import normalise_distortion, resize_K
from gafdata.errors import ConversionError, GafDataError, RecordingError, one_line
from gafdata.geometry import matrix_to_pose
from gafdata.profile import NO_GRIPPER_OPENING, CameraSpec
from gafdata.video import encode_jpeg, encoded_frame, jpeg_layout

log = logging.getLogger(__name__)

__all__ = [
    "CameraPlan",
    "EpisodePlan",
    "InputPlan",
    "convert",
    "iter_frames",
    "plan_all",
    "plan_input",
    "write_plans",
]

#: Extra per-frame feature: frame time since the episode start and the frame's sync error, s.
SYNC_KEY = "sync"
SYNC_FEATURE = {"dtype": "float32", "shape": (2,), "names": ["t_s", "sync_error_s"]}


def depth_key(camera: str) -> str:
    """Dataset feature key of a camera's depth map (lossless, ``(H, W, 1)``)."""
    return f"depth.{camera}"



_HEADER_FIRST = {"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"}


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


# ── pass 1 ──────────────────────────────────────────────────────────────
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
    """Pass 1 for one input (runs in a worker process with ``--workers``)."""
    p = Path(path)
    mapping = _resolve_mapping(p, mapping_file, overrides)
    warnings: list[str] = []
    with open_recording(p) as rec:
        warnings += rec.warnings

        def need(topic: str | None, what: str, kinds: tuple[str, ...] | None = None) -> None:
            if topic is None:
                return
            if topic not in rec.topics:
                raise RecordingError(f"{p}: {what} topic {topic!r} is not in the recording (run `gafdata inspect {p}`)")
            info = rec.topics[topic]
            if info.problem:
                raise RecordingError(f"{p}: {what} topic {topic}: {info.problem}")
            if kinds and classify(info.msgtype) not in kinds:
                raise RecordingError(f"{p}: {what} topic {topic} has type {info.msgtype}, expected {'/'.join(kinds)}")

        for cam in mapping.cameras:
            need(cam.topic, f"camera {cam.name}", ("image", "compressed_image"))
            need(cam.info, f"camera {cam.name} CameraInfo", ("camera_info",))
            need(cam.pose_topic, f"camera {cam.name} pose", ("pose",))
        need(mapping.joints, "joint", ("joints",))
        need(mapping.ee_pose_topic, "end-effector pose", ("pose",))
        if mapping.gripper and mapping.gripper.topic:
            need(mapping.gripper.topic, "gripper")
        need(mapping.episode_marker, "episode marker")
        tf_topics = [t for t, i in rec.topics.items() if classify(i.msgtype) == "tf" and i.usable]

        cam_by_topic: dict[str, list[CameraMap]] = {}
        for cam in mapping.cameras:
            cam_by_topic.setdefault(cam.topic, []).append(cam)
        info_by_topic = {c.info: c for c in mapping.cameras if c.info}
        depth_by_topic = {c.depth: c for c in mapping.cameras if c.depth}
        for cam in mapping.cameras:
            need(cam.depth, f"camera {cam.name} depth", ("image", "compressed_image"))
        d_header: dict[str, array] = {c.name: array("q") for c in mapping.cameras if c.depth}
        d_receive: dict[str, array] = {c.name: array("q") for c in mapping.cameras if c.depth}
        d_first: dict[str, tuple[tuple[int, int], str]] = {}
        header: dict[str, array] = {c.name: array("q") for c in mapping.cameras}
        receive: dict[str, array] = {c.name: array("q") for c in mapping.cameras}
        frame_ids: dict[str, str] = {}
        first_size: dict[str, tuple[int, int]] = {}
        first_jpeg: dict[str, tuple[int, int, str] | None] = {}
        first_error: dict[str, str] = {}
        infos: dict[str, CameraInfo] = {}
        info_changes: dict[str, int] = {}
        tf = TFBuffer(tolerance_ns=int(mapping.tf_tolerance_s * 1e9))
        bad_tf = BadTransforms()
        joint_t: dict[str, array] = {}
        joint_v: dict[str, array] = {}
        grip_t: list[int] = []
        grip_v: list[float] = []
        pose_samples: list[Any] = []
        cam_pose_samples: dict[str, list[Any]] = {c.pose_topic: [] for c in mapping.cameras if c.pose_topic}
        markers: list[int] = []
        gtopic = mapping.gripper.topic if mapping.gripper else None
        topics = (
            list(cam_by_topic) + list(info_by_topic) + list(depth_by_topic) + tf_topics
            + [t for t in (mapping.joints, mapping.ee_pose_topic, gtopic, mapping.episode_marker) if t]
            + list(cam_pose_samples)
        )  # fmt: skip
        for topic, t_rx, raw in rec.messages(topics):
            try:
                if topic in cam_by_topic:
                    info = rec.topics[topic]
                    peek = peek_stamp(raw, info.encoding) if info.msgtype in _HEADER_FIRST else None
                    cams = cam_by_topic[topic]
                    if peek is None or cams[0].name not in first_size:
                        msg = rec.decode(topic, raw)
                        st, fid = stamp_ns(msg), _frame_of(msg)
                        if cams[0].name not in first_size:
                            try:
                                img = decode_image(msg, classify(info.msgtype) or "", what=f"{p}: {topic}")
                                layout = jpeg_layout_of(msg) if classify(info.msgtype) == "compressed_image" else None
                                for c in cams:
                                    first_size[c.name] = (img.shape[1], img.shape[0])
                                    first_jpeg[c.name] = layout
                            except FrameError as e:
                                first_error.setdefault(cams[0].name, one_line(str(e)))
                    else:
                        st, fid = peek
                    for c in cams:
                        header[c.name].append(st)
                        receive[c.name].append(t_rx)
                        if fid and c.name not in frame_ids:
                            frame_ids[c.name] = fid.lstrip("/")
                if topic in depth_by_topic:
                    dcam = depth_by_topic[topic]
                    info = rec.topics[topic]
                    peek = peek_stamp(raw, info.encoding) if info.msgtype in _HEADER_FIRST else None
                    if peek is None or dcam.name not in d_first:
                        msg = rec.decode(topic, raw)
                        st = stamp_ns(msg)
                        if dcam.name not in d_first:
                            try:
                                dimg = decode_depth(msg, classify(info.msgtype) or "", what=f"{p}: {topic}")
                                d_first[dcam.name] = ((dimg.shape[1], dimg.shape[0]), str(dimg.dtype))
                            except FrameError as e:
                                first_error.setdefault(f"depth {dcam.name}", one_line(str(e)))
                    else:
                        st = peek[0]
                    d_header[dcam.name].append(st)
                    d_receive[dcam.name].append(t_rx)
                if topic in info_by_topic:
                    ci = parse_camera_info(rec.decode(topic, raw))
                    cname = info_by_topic[topic].name
                    if cname not in infos:
                        infos[cname] = ci
                    elif not infos[cname].same_as(ci):
                        info_changes[cname] = info_changes.get(cname, 0) + 1
                if topic in tf_topics:
                    static = topic.rstrip("/").endswith("tf_static")
                    for tr in parse_transforms(rec.decode(topic, raw), rec.topics[topic].msgtype):
                        if tr.parent and tr.child and tr.parent != tr.child:
                            stamp = tr.stamp_ns or t_rx
                            if bad_tf.usable(topic, tr.parent, tr.child, stamp, tr.t, tr.q):
                                tf.add(tr.parent, tr.child, stamp, tr.t, tr.q, static=static)
                if topic == mapping.joints:
                    st, names, pos = parse_joint_state(rec.decode(topic, raw), rec.topics[topic].msgtype)
                    st = st or t_rx
                    for n, v in zip(names, pos, strict=True):
                        joint_t.setdefault(n, array("q")).append(st)
                        joint_v.setdefault(n, array("d")).append(float(v))
                if topic == mapping.ee_pose_topic:
                    pose_samples.append(parse_pose(rec.decode(topic, raw), rec.topics[topic].msgtype))
                if topic in cam_pose_samples:
                    cam_pose_samples[topic].append(parse_pose(rec.decode(topic, raw), rec.topics[topic].msgtype))
                if gtopic and topic == gtopic:
                    msg = rec.decode(topic, raw)
                    assert mapping.gripper is not None
                    grip_t.append(stamp_ns(msg) or t_rx)
                    grip_v.append(parse_scalar(msg, mapping.gripper.field))
                if topic == mapping.episode_marker:
                    try:
                        markers.append(stamp_ns(rec.decode(topic, raw)) or t_rx)
                    except Exception:
                        markers.append(t_rx)
            except FrameError as e:
                raise RecordingError(f"{p}: topic {topic}: {one_line(str(e))}") from e
            except GafDataError:
                raise
            except Exception as e:  # a corrupt small message: name it, never a traceback
                raise RecordingError(
                    f"{p}: topic {topic}: the message at t={t_rx / 1e9:.6f} s cannot be decoded "
                    f"({type(e).__name__}: {one_line(str(e))}); the file is corrupt"
                ) from e
        for cam in mapping.cameras:
            n = len(header[cam.name])
            expect = rec.topics[cam.topic].count
            if expect and n != expect:
                warnings.append(f"{p}: topic {cam.topic}: read {n} messages, the file's summary lists {expect}")
    warnings += bad_tf.verdict(str(p), tf, mapping.max_bad_frames)
    if tf.reparented:
        warnings.append(f"{p}: TF frames changed parent during the recording: {', '.join(tf.reparented[:3])}")

    # ── calibration and timing per camera ──
    cam_plans: list[CameraPlan] = []
    stamps: dict[str, np.ndarray] = {}
    frames: dict[str, str] = {}
    for cam in mapping.cameras:
        if not header[cam.name]:
            raise RecordingError(f"{p}: camera {cam.name}: topic {cam.topic} has no messages")
        st, zeros = effective_stamps(np.array(header[cam.name]), np.array(receive[cam.name]))
        if zeros:
            warnings.append(f"{p}: camera {cam.name}: {zeros} images have a zero header.stamp; used their receive time")
        warnings += _stamp_order(p, f"camera {cam.name}", cam.topic, st, mapping.max_bad_frames)
        stamps[cam.name] = st + cam.time_offset_ns
        frame = cam.frame or frame_ids.get(cam.name) or ""
        if not frame and cam.pose_source == "tf":
            raise RecordingError(
                f"{p}: camera {cam.name}: the images on {cam.topic} carry no frame_id; set cameras.{cam.name}.frame"
            )
        frames[cam.name] = frame
        if cam.name not in first_size:
            why = first_error.get(cam.name, "no decodable image")
            raise RecordingError(
                f"{p}: camera {cam.name}: no image on {cam.topic} can be decoded ({why}); the stream is corrupt"
            )
        size = first_size[cam.name]
        kind = classify(rec.topics[cam.topic].msgtype) or "image"
        cp = _camera_plan(p, cam, kind, size, infos.get(cam.name), info_changes.get(cam.name, 0), zeros)
        cp.jpeg = first_jpeg.get(cam.name)
        if cam.depth:
            if cam.name not in d_first:
                why = first_error.get(f"depth {cam.name}", "no message")
                raise RecordingError(f"{p}: camera {cam.name}: no depth image on {cam.depth} can be decoded ({why})")
            dsize, dtype = d_first[cam.name]
            if dsize != size:
                raise RecordingError(
                    f"{p}: camera {cam.name}: depth on {cam.depth} is {dsize[0]}x{dsize[1]}, "
                    f"the colour images are {size[0]}x{size[1]}; map the depth topic registered to this "
                    "camera (aligned depth)"
                )
            dkind = classify(rec.topics[cam.depth].msgtype) or "image"
            cp.depth = DepthPlan(cam.depth, dkind, dsize, dtype)
        cam_plans.append(cp)

    # ── time range where every signal exists ──
    lo, hi = -(2**62), 2**62
    series = {t: PoseSeries.from_samples(p, t, v) for t, v in cam_pose_samples.items() if v}
    if mapping.ee_pose_topic and pose_samples:
        series[mapping.ee_pose_topic] = PoseSeries.from_samples(p, mapping.ee_pose_topic, pose_samples)
    poses = PoseSources(p, mapping, tf, series)
    for cam in mapping.cameras:
        span = poses.camera_span(cam, frames[cam.name])
        if span:
            lo, hi = max(lo, span[0]), min(hi, span[1])
    span = poses.ee_span()
    if span:
        lo, hi = max(lo, span[0]), min(hi, span[1])
    grip_j = mapping.gripper.joint if mapping.gripper else None
    if grip_j:
        if grip_j not in joint_t:
            have = ", ".join(sorted(joint_t)) or "none"
            raise RecordingError(f"{p}: gripper joint {grip_j!r} is not on {mapping.joints} (joints: {have})")
        jt = np.array(joint_t[grip_j])
        lo, hi = max(lo, int(jt.min())), min(hi, int(jt.max()))

    sync = synchronise(stamps, mapping.reference, mapping.fps, mapping.slop_ns, start_ns=lo, end_ns=hi)
    dropped = dict(sync.dropped)
    if len(sync) == 0:
        hint = overlap_hint(stamps, mapping.reference, {c.name: c.time_offset_ns for c in mapping.cameras})
        if hint:
            raise ConversionError(f"{p}: cameras do not overlap in time: {hint}")
        why = "; ".join(f"{k}: {v}" for k, v in dropped.items()) or "no overlap"
        raise ConversionError(
            f"{p}: no synchronised frame set (cameras, TF, joints do not overlap within the slop: {why}); "
            "check the mapping's slop and time_offset"
        )

    # ── depth: the nearest depth image to each selected colour image, within the slop ──
    depth_idx: dict[str, np.ndarray] = {}
    for cp in cam_plans:
        if cp.depth is None:
            continue
        cam = next(c for c in mapping.cameras if c.name == cp.name)
        dst, dz = effective_stamps(np.array(d_header[cp.name]), np.array(d_receive[cp.name]))
        assert cp.depth is not None
        warnings += _stamp_order(p, f"camera {cp.name} depth", cp.depth.topic, dst, mapping.max_bad_frames)
        dst = dst + cam.time_offset_ns
        order = np.argsort(dst, kind="stable")
        sd = dst[order]
        q = sync.stamps[cp.name]
        hi_i = np.clip(np.searchsorted(sd, q), 0, sd.size - 1)
        lo_i = np.clip(hi_i - 1, 0, sd.size - 1)
        nearest = np.where(np.abs(q - sd[lo_i]) <= np.abs(sd[hi_i] - q), lo_i, hi_i)
        ok = np.abs(sd[nearest] - q) <= mapping.slop_ns
        depth_idx[cp.name] = order[nearest]
        if not ok.all():
            depth_idx = {c: v[ok] for c, v in depth_idx.items()}
            sync = sync.select(ok, f"no {cp.name} depth within the slop")
        if dz:
            warnings.append(f"{p}: camera {cp.name}: {dz} depth images have a zero header.stamp; used receive time")
    dropped = dict(sync.dropped)
    if len(sync) == 0:
        raise ConversionError(f"{p}: no frame set has a depth image within the slop; check the depth topics")

    # ── poses at the frame times ──
    T_cam = {c.name: poses.T_cam_from_world(c, frames[c.name], sync.stamps[c.name]) for c in mapping.cameras}
    T_world_from_ee = poses.T_world_from_ee(sync.times)
    pos, quat = matrix_to_pose(T_world_from_ee)
    grip = np.full(len(sync), NO_GRIPPER_OPENING)  # no gripper mapped: open (docs/format.md)
    if mapping.gripper and grip_j:
        grip = mapping.gripper.normalise(
            interpolate(np.array(joint_t[grip_j]), np.array(joint_v[grip_j]), sync.times)[:, 0]
        )
    elif mapping.gripper and gtopic:
        if not grip_t:
            raise RecordingError(f"{p}: gripper topic {gtopic} has no messages")
        held, before = hold(np.array(grip_t), np.array(grip_v), sync.times)
        if before:
            warnings.append(f"{p}: gripper: {before} frames precede the first gripper message; held its first value")
        grip = mapping.gripper.normalise(held[:, 0])
    state = np.concatenate([pos, quat, grip[:, None]], axis=1).astype(np.float32)

    # ── episodes ──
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
        action = np.concatenate([st[1:], st[-1:]], axis=0)
        sid = str(Path(path).resolve()) + (f"#{k}" if mapping.episode_marker else "")
        episodes.append(
            EpisodePlan(
                source_id=sid,
                ordinals={c: sync.indices[c][sel] for c in sync.indices}
                | {depth_key(c): v[sel] for c, v in depth_idx.items()},
                T_cam_from_world={c: T_cam[c][sel] for c in T_cam},
                state=st,
                action=action,
                times=sync.times[sel],
                errors=sync.errors[sel],
            )
        )
        if b - a <= mapping.dt_frames:
            warnings.append(f"{p}: episode {k} has {b - a} frames, not more than dt_frames={mapping.dt_frames}")
    return InputPlan(
        path=str(path),
        mapping=mapping,
        cameras=cam_plans,
        episodes=episodes,
        dropped=dropped,
        warnings=warnings,
        ee_frame=poses.ee_frame,
    )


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


def _frame_of(msg: Any) -> str:
    header = msg.get("header") if isinstance(msg, dict) else getattr(msg, "header", None)
    if header is not None:
        fid = header.get("frame_id") if isinstance(header, dict) else getattr(header, "frame_id", "")
    else:
        fid = msg.get("frame_id") if isinstance(msg, dict) else getattr(msg, "frame_id", "")
    return str(fid or "").lstrip("/")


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


# ── pass 2 ──────────────────────────────────────────────────────────────
class _ImageMaker:
    """Decode, undistort and resize one camera's images (thread-safe; maps built once); for a camera
    whose JPEG frames are copied (``cp.copy``), wrap each recorded JPEG in an
    :class:`~gafdata.video.EncodedFrame` without decoding it."""

    def __init__(self, rec: Any, cp: CameraPlan, path: str):
        self.rec, self.cp, self.path = rec, cp, path
        self._maps = None
        if cp.undistort is not None:
            import cv2

            K_rec, D, model = cp.undistort
            w, h = cp.source_size
            if model == "equidistant":
                self._maps = cv2.fisheye.initUndistortRectifyMap(K_rec, D[:4], np.eye(3), K_rec, (w, h), cv2.CV_16SC2)
            else:
                self._maps = cv2.initUndistortRectifyMap(K_rec, D, np.eye(3), K_rec, (w, h), cv2.CV_16SC2)

    def __call__(self, raw: bytes) -> np.ndarray:
        import cv2

        what = f"{self.path}: camera {self.cp.name} ({self.cp.topic})"
        try:
            msg = self.rec.decode(self.cp.topic, raw)
        except Exception as e:
            raise FrameError(f"{what}: message cannot be deserialised ({type(e).__name__})") from e
        if self.cp.copy:
            assert self.cp.jpeg is not None
            w, h, pix_fmt = self.cp.jpeg
            data = compressed_data(msg)
            if jpeg_layout(data) == self.cp.jpeg:  # stored as recorded, never decoded here
                return encoded_frame(data.tobytes(), w, h, pix_fmt)
        img = decode_image(msg, self.cp.kind, what=what, expect=self.cp.source_size)
        if (img.shape[1], img.shape[0]) != self.cp.source_size:
            raise FrameError(
                f"{what}: image is {img.shape[1]}x{img.shape[0]}, the stream's first was {self.cp.source_size}"
            )
        if self.cp.copy:  # decodable, but not a JPEG of the stream's layout (PNG, 4:2:2, ...): re-encode
            return encoded_frame(encode_jpeg(img, pix_fmt), w, h, pix_fmt)
        if self._maps is not None:
            img = cv2.remap(img, self._maps[0], self._maps[1], cv2.INTER_LINEAR)
        if self.cp.size != self.cp.source_size:
            img = cv2.resize(img, self.cp.size, interpolation=cv2.INTER_AREA)
        return img


class _DepthMaker:
    """Decode one camera's depth images, resized (nearest neighbour) like its colour images."""

    def __init__(self, rec: Any, cp: CameraPlan, path: str):
        self.rec, self.cp, self.path = rec, cp, path

    def __call__(self, raw: bytes) -> np.ndarray:
        import cv2

        d = self.cp.depth
        assert d is not None
        what = f"{self.path}: camera {self.cp.name} depth ({d.topic})"
        try:
            msg = self.rec.decode(d.topic, raw)
        except Exception as e:
            raise FrameError(f"{what}: message cannot be deserialised ({type(e).__name__})") from e
        img = decode_depth(msg, d.kind, what=what, expect=d.source_size)
        if (img.shape[1], img.shape[0]) != d.source_size or str(img.dtype) != d.dtype:
            raise FrameError(
                f"{what}: depth is {img.dtype} {img.shape[1]}x{img.shape[0]}, the stream's first was "
                f"{d.dtype} {d.source_size}"
            )
        if self.cp.size != d.source_size:
            img = cv2.resize(img, self.cp.size, interpolation=cv2.INTER_NEAREST)
        return img[..., None]


#: Bytes of decoded images that pass 2 holds at most between reading and writing (about).
DECODE_BUDGET_BYTES = 512 * 2**20


def _inflight_limit(plan: InputPlan, workers: int, streams: int) -> int:
    """How many images pass 2 decodes ahead of the writer: ``3 x workers`` frame sets, fewer when that
    would hold more than :data:`DECODE_BUDGET_BYTES` of pixels, never less than one frame set."""
    per_image = 1
    for c in plan.cameras:
        w, h = c.source_size
        ow, oh = c.size
        per_image = max(per_image, 3 * (w * h + ow * oh))
        if c.depth is not None:
            per_image = max(per_image, 4 * (w * h + ow * oh))
    return max(streams, min(max(4, 3 * workers) * streams, DECODE_BUDGET_BYTES // per_image))


def iter_frames(plan: InputPlan, workers: int = 1):
    """Pass 2: yield ``(episode_index, frame_index, images or None)`` in order; ``None`` marks a set
    dropped because an image was corrupt. Counts corrupt images per camera in ``plan.dropped``."""
    streams: dict[str, str] = {}  # stream name (camera or depth.<camera>) -> topic
    for c in plan.cameras:
        streams[c.name] = c.topic
        if c.depth is not None:
            streams[depth_key(c.name)] = c.depth.topic
    need: dict[str, dict[int, tuple[int, int]]] = {name: {} for name in streams}
    for e, ep in enumerate(plan.episodes):
        for cam, ords in ep.ordinals.items():
            for f, o in enumerate(ords.tolist()):
                need[cam][o] = (e, f)
    topics: dict[str, list[str]] = {}
    for name, topic in streams.items():
        topics.setdefault(topic, []).append(name)
    order = [(e, f) for e, ep in enumerate(plan.episodes) for f in range(len(ep))]
    pending: dict[tuple[int, int], dict[str, Future]] = {}
    ncam = len(streams)
    next_i = 0
    counters = dict.fromkeys(topics, 0)
    limit = _inflight_limit(plan, workers, ncam)

    def ready(key: tuple[int, int], block: bool) -> dict[str, np.ndarray] | bool | None:
        futs = pending.get(key)
        if futs is None or len(futs) < ncam:
            return False
        if not block and not all(fu.done() for fu in futs.values()):
            return False
        out: dict[str, np.ndarray] = {}
        bad = False
        for cam, fu in futs.items():
            try:
                out[cam] = fu.result()
            except FrameError as err:
                plan.dropped[f"corrupt image ({cam})"] = plan.dropped.get(f"corrupt image ({cam})", 0) + 1
                log.warning("%s", one_line(str(err)))
                bad = True
        del pending[key]
        return None if bad else out

    with open_recording(plan.path) as rec, ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        makers: dict[str, Any] = {c.name: _ImageMaker(rec, c, plan.path) for c in plan.cameras}
        for c in plan.cameras:
            if c.depth is not None:
                makers[depth_key(c.name)] = _DepthMaker(rec, c, plan.path)
        for topic, _t, raw in rec.messages(list(topics)):
            o = counters[topic]
            counters[topic] += 1
            for cam in topics[topic]:
                key = need[cam].pop(o, None)
                if key is None:
                    continue
                pending.setdefault(key, {})[cam] = pool.submit(makers[cam], bytes(raw))
            inflight = sum(len(v) for v in pending.values())
            while next_i < len(order):
                res = ready(order[next_i], block=inflight > limit)
                if res is False:
                    break
                yield (*order[next_i], res)
                next_i += 1
                inflight = sum(len(v) for v in pending.values())
        missing = {c: len(v) for c, v in need.items() if v}
        if missing:
            raise RecordingError(
                f"{plan.path}: the second read found fewer images than the first ({missing}); "
                "the file changed "
                "during the conversion"
            )
        while next_i < len(order):
            res = ready(order[next_i], block=True)
            if res is False:
                raise RecordingError(f"{plan.path}: frame {order[next_i]} lost its images between the two reads")
            yield (*order[next_i], res)
            next_i += 1


def write_plans(plans: Sequence[InputPlan], writer: Any, workers: int = 1) -> dict[str, Any]:
    """Pass 2 for every plan into an open writer; returns a summary (frames, drops, sync errors)."""
    errors: list[np.ndarray] = []
    summary: dict[str, Any] = {"episodes": 0, "frames": 0, "skipped_sources": 0, "dropped": {}}
    for plan in plans:
        todo = [ep for ep in plan.episodes if ep.source_id not in writer.completed_sources]
        summary["skipped_sources"] += len(plan.episodes) - len(todo)
        if not todo:
            continue
        sub = InputPlan(plan.path, plan.mapping, plan.cameras, todo, plan.dropped, plan.warnings)
        K = {c.name: c.K for c in plan.cameras}
        task = plan.mapping.task or "manipulation"
        written = 0
        bad_frames = 0
        for e, f, images in iter_frames(sub, workers):
            ep = todo[e]
            if images is not None:
                extra = {SYNC_KEY: np.array([(ep.times[f] - ep.times[0]) / 1e9, ep.errors[f]], dtype=np.float32)}
                for c in plan.cameras:
                    if c.depth is not None:
                        extra[depth_key(c.name)] = images.pop(depth_key(c.name))
                writer.add_frame(
                    images=images,
                    K=K,
                    T_cam_from_world={c: ep.T_cam_from_world[c][f] for c in K},
                    state=ep.state[f],
                    action=ep.action[f],
                    task=task,
                    extra=extra,
                )
                written += 1
                errors.append(ep.errors[f : f + 1])
            else:
                bad_frames += 1
            if f == len(ep) - 1:
                frac = bad_frames / max(1, len(ep))
                if frac > plan.mapping.max_bad_frames:
                    counts = {k: v for k, v in plan.dropped.items() if k.startswith("corrupt")}
                    raise ConversionError(
                        f"{plan.path}: {bad_frames} of {len(ep)} frames have a corrupt image ({counts}), "
                        "more than "
                        f"max_bad_frames={plan.mapping.max_bad_frames:g}; re-record or raise max_bad_frames"
                    )
                if written:
                    writer.save_episode(source_id=ep.source_id)
                    summary["episodes"] += 1
                    summary["frames"] += written
                written = 0
                bad_frames = 0
        for k, v in plan.dropped.items():
            summary["dropped"][k] = summary["dropped"].get(k, 0) + v
    summary["sync_error_s"] = error_summary(np.concatenate(errors) if errors else np.zeros(0))
    return summary


# ── the command ─────────────────────────────────────────────────────────
def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    return {
        "fps": getattr(args, "fps", None),
        "dt_frames": getattr(args, "dt_frames", None),
        "task": getattr(args, "task", None),
    }


def plan_all(
    inputs: Sequence[str], mapping_file: str | None, overrides: dict[str, Any], workers: int
) -> list[InputPlan]:
    """Pass 1 for every input, in ``workers`` processes when there are several inputs."""
    if workers > 1 and len(inputs) > 1:
        import multiprocessing as mp

        with ProcessPoolExecutor(max_workers=min(workers, len(inputs)), mp_context=mp.get_context("spawn")) as ex:
            futs = [ex.submit(plan_input, str(p), mapping_file, overrides) for p in inputs]
            return [f.result() for f in futs]
    return [plan_input(str(p), mapping_file, overrides) for p in inputs]


def _plan_copies(plans: Sequence[InputPlan]) -> None:
    """``--vcodec copy``: store a camera's recorded JPEG frames as they are when every input records
    it as JPEG of one layout, stored at the recorded size without undistortion; the other cameras
    are encoded."""
    for i, cp in enumerate(plans[0].cameras):
        same = [plan.cameras[i] for plan in plans]
        ok = cp.jpeg is not None and all(
            c.jpeg == cp.jpeg and c.undistort is None and c.size == c.source_size for c in same
        )
        for c in same:
            c.copy = ok


def _camera_specs(plans: Sequence[InputPlan]) -> list[CameraSpec]:
    """The cameras of ``meta/gaf.json`` with their distortion, the same in every input; warns once per
    camera whose images are kept distorted (``undistort: false`` with non-zero coefficients)."""
    first = plans[0]
    for plan in plans[1:]:
        for a, b in zip(first.cameras, plan.cameras, strict=True):
            if (a.distortion, a.undistort is None) != (b.distortion, b.undistort is None):
                raise ConversionError(
                    f"{plan.path}: camera {b.name}: distortion {b.distortion} (undistorted: {b.undistort is not None}) "
                    f"differs from {first.path}'s {a.distortion} (undistorted: {a.undistort is not None}); "
                    "convert them separately or set one undistort: for the camera"
                )
    for c in first.cameras:
        if c.distortion[0] != "none":
            log.warning(
                "camera %s: images kept distorted (undistort: false); meta/gaf.json records its %s coefficients "
                "%s, K alone does not describe the images",
                c.name, c.distortion[0], list(c.distortion[1]),
            )  # fmt: skip
    return [
        CameraSpec(c.name, c.role, c.size[0], c.size[1], c.distortion[0], c.distortion[1], c.undistort is not None)
        for c in first.cameras
    ]


def convert(inputs: Sequence[str], args: argparse.Namespace) -> Path:
    """``gafdata convert`` for ROS / MCAP recordings (see module docstring)."""
    from gafdata.video import RECORDING_VCODEC
    from gafdata.writer import FramePairWriter, source_inputs

    inputs = [str(i) for i in inputs]
    workers = max(1, int(getattr(args, "workers", 1) or 1))
    mapping_file = getattr(args, "mapping", None)
    plans = plan_all(inputs, mapping_file, _overrides(args), workers)
    first = plans[0]
    for plan in plans[1:]:
        a = [(c.name, c.size) for c in first.cameras]
        b = [(c.name, c.size) for c in plan.cameras]
        if a != b:
            raise ConversionError(
                f"{plan.path}: cameras {b} differ from {first.path}'s {a}; use one mapping with resize: for every input"
            )
    for plan in plans:
        for w in plan.warnings:
            log.warning("%s", w)
    mapping = first.mapping
    cameras = _camera_specs(plans)
    video = not getattr(args, "images", False)
    vcodec = getattr(args, "vcodec", None) or RECORDING_VCODEC
    if vcodec == "copy":
        vcodec = RECORDING_VCODEC  # for the cameras whose frames cannot be copied
        if video:
            _plan_copies(plans)
    source = {
        "kind": "ros",
        "inputs": source_inputs(inputs),
        "mapping": mapping.to_dict(),
    }
    resume = bool(getattr(args, "resume", False))
    extra_features: dict[str, dict[str, Any]] = {SYNC_KEY: SYNC_FEATURE}
    for c in first.cameras:
        if c.depth is not None:
            extra_features[depth_key(c.name)] = {
                "dtype": "image",
                "shape": (c.size[1], c.size[0], 1),
                "names": ["height", "width", "channels"],
                "info": {"is_depth_map": True, "gaf.depth_unit": "mm" if c.depth.dtype == "uint16" else "m"},
            }
    with FramePairWriter.create(
        args.out,
        space_needed=_space_needed(inputs, plans, video, vcodec),
        fps=mapping.fps,
        cameras=cameras,
        source=source,
        dt_frames=mapping.dt_frames,
        video=video,
        vcodec=vcodec,
        world_frame=mapping.world_frame or "world",
        ee_frame=first.ee_frame,
        extra_features=extra_features,
        overwrite=bool(getattr(args, "overwrite", False)),
        resume=resume,
        keep_partial=resume or len(inputs) > 1,
    ) as writer:
        summary = write_plans(plans, writer, workers)
        if summary["episodes"] == 0 and not writer.completed_sources:
            raise ConversionError(f"{', '.join(inputs)}: no frame could be written (every frame set was dropped)")
    _print_summary(plans, summary)
    return Path(args.out)


def _space_needed(inputs: Sequence[str], plans: Sequence[InputPlan], video: bool, vcodec: str) -> int:
    """Bytes the dataset will take (:func:`gafdata.disk.estimate_bytes`): the frames of every camera at
    their stored size; a camera whose recorded JPEG frames are copied takes its share of the recordings."""
    from gafdata.disk import estimate_bytes, path_bytes

    frames = sum(len(ep) for plan in plans for ep in plan.episodes)
    cams = plans[0].cameras
    copied = [c for c in cams if video and c.copy]
    pixels = frames * sum(c.size[0] * c.size[1] for c in cams if c not in copied)
    depth = frames * sum(c.size[0] * c.size[1] for c in cams if c.depth is not None)
    copied_bytes = path_bytes(list(inputs)) * len(copied) // max(1, len(cams))
    return estimate_bytes(pixels + depth, vcodec if video else "png", copied_bytes)


def _print_summary(plans: Sequence[InputPlan], summary: dict[str, Any]) -> None:
    e = summary["sync_error_s"]
    dropped: dict[str, int] = {}
    zeros = 0
    for plan in plans:
        for k, v in plan.dropped.items():
            dropped[k] = dropped.get(k, 0) + v
        zeros += sum(c.zero_stamps for c in plan.cameras)
    copied = [c.name for c in plans[0].cameras if c.copy] if plans else []
    print(
        f"gafdata convert: {summary['episodes']} episodes, {summary['frames']} frames"
        + (f" ({summary['skipped_sources']} episodes already converted)" if summary["skipped_sources"] else "")
        + f"; sync error ms: mean {e['mean'] * 1e3:.2f}, median {e['median'] * 1e3:.2f}, "
        f"p95 {e['p95'] * 1e3:.2f}, max {e['max'] * 1e3:.2f}"
        + (f"; {zeros} zero stamps replaced by receive time" if zeros else "")
        + (f"; recorded JPEG copied: {', '.join(copied)}" if copied else "")
        + ("; dropped: " + ", ".join(f"{k}: {v}" for k, v in sorted(dropped.items())) if dropped else ""),
        file=sys.stderr,
    )
