"""Recordings -> frame-pair dataset, in two passes per input so memory stays flat.

Pass 1 (:func:`~converters.ros.planning.plan_input`) reads stamps and the small messages (CameraInfo,
TF, joints, gripper, end-effector pose, episode markers) without decoding images, synchronises the
cameras, and computes ``K``, ``T_cam_from_world`` per frame, state and action. Pass 2
(:func:`write_plans`) reads the file again and decodes only the selected images (in threads: OpenCV
releases the GIL), feeding :class:`gafdata.writer.FramePairWriter` in frame order. :func:`convert`
runs both for every input with the :class:`~converters.ros.options.RosOptions` of the command.

State and action follow the profile: ``x y z qx qy qz qw gripper`` of ``T_world_from_ee``; the
action of frame ``t`` is the state of frame ``t + 1`` (the last frame repeats its own state).
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Sequence
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from converters.ros.messages import FrameError, compressed_data, decode_depth, decode_image
from converters.ros.options import RosOptions
from converters.ros.planning import CameraPlan, DepthPlan, EpisodePlan, InputPlan, depth_key, plan_input
from converters.ros.poses import T_BODY_FROM_OPTICAL as T_BODY_FROM_OPTICAL  # re-exported
from converters.ros.sources import open_recording
from converters.ros.sync import error_summary
from gafdata.errors import ConversionError, RecordingError, one_line
from gafdata.profile import DEPTH_M, DEPTH_MM, CameraSpec, depth_feature
from gafdata.video import encode_jpeg, encoded_frame, jpeg_layout

log = logging.getLogger(__name__)

__all__ = [
    "CameraPlan",
    "DepthPlan",
    "EpisodePlan",
    "InputPlan",
    "convert",
    "depth_key",
    "iter_frames",
    "plan_all",
    "plan_input",
    "write_plans",
]

#: Extra per-frame feature: frame time since the episode start and the frame's sync error, s.
SYNC_KEY = "sync"
SYNC_FEATURE = {"dtype": "float32", "shape": (2,), "names": ["t_s", "sync_error_s"]}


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


def convert(inputs: Sequence[str], out: Path, options: RosOptions) -> Path:
    """Convert the recordings ``inputs`` (one mapping for all) into the frame-pair dataset ``out``;
    returns ``out``."""
    from gafdata.video import RECORDING_VCODEC
    from gafdata.writer import FramePairWriter, source_inputs

    inputs = [str(i) for i in inputs]
    common = options.common
    mapping_file = str(options.mapping) if options.mapping else None
    plans = plan_all(inputs, mapping_file, options.overrides(), common.workers)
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
    vcodec = options.vcodec or RECORDING_VCODEC
    if vcodec == "copy":
        vcodec = RECORDING_VCODEC  # for the cameras whose frames cannot be copied
        if common.video:
            _plan_copies(plans)
    source = {"kind": "ros", "inputs": source_inputs(inputs), "mapping": mapping.to_dict()}
    with FramePairWriter.create(
        out,
        space_needed=_space_needed(inputs, plans, common.video, vcodec),
        fps=mapping.fps,
        cameras=cameras,
        source=source,
        dt_frames=mapping.dt_frames,
        video=common.video,
        vcodec=vcodec,
        world_frame=mapping.world_frame or "world",
        ee_frame=first.ee_frame,
        extra_features=_extra_features(first),
        overwrite=common.overwrite,
        resume=common.resume,
        keep_partial=common.resume or len(inputs) > 1,
    ) as writer:
        summary = write_plans(plans, writer, common.workers)
        if summary["episodes"] == 0 and not writer.completed_sources:
            raise ConversionError(f"{', '.join(inputs)}: no frame could be written (every frame set was dropped)")
    _print_summary(plans, summary)
    return Path(out)


def _extra_features(plan: InputPlan) -> dict[str, dict[str, Any]]:
    """The dataset features besides images, state and action: :data:`SYNC_KEY` and each camera's depth."""
    extra_features: dict[str, dict[str, Any]] = {SYNC_KEY: SYNC_FEATURE}
    for c in plan.cameras:
        if c.depth is not None:
            unit = DEPTH_MM if c.depth.dtype == "uint16" else DEPTH_M
            extra_features[depth_key(c.name)] = depth_feature(c.size[0], c.size[1], unit)
    return extra_features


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
