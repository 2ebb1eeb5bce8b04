"""Pass 1's reading: one collector per mapped stream, fed every message of its topic in one read.

:func:`collect` checks the mapped topics against the recording, builds the collectors, reads the
recording once (images only peeked for their stamps; the first decodable one of each stream decoded
for its size) and returns what they gathered as a :class:`Collected`. The pure steps that turn it into
a plan are in :mod:`converters.ros.planning`. Times are integer ns.
"""

from __future__ import annotations

from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from converters.ros.mapping import Mapping
from converters.ros.messages import (
    CameraInfo,
    FrameError,
    classify,
    decode_depth,
    decode_image,
    jpeg_layout_of,
    parse_camera_info,
    parse_joint_state,
    parse_pose,
    parse_scalar,
    parse_transforms,
    peek_stamp,
    stamp_ns,
)
from converters.ros.recording import Recording, TopicInfo
from converters.ros.tf import BadTransforms, TFBuffer
from gafdata.errors import GafDataError, RecordingError, one_line

__all__ = ["Collected", "DepthStream", "ImageStream", "collect"]

#: Types whose first field is a ``std_msgs/Header``: their stamps are peeked from the raw bytes.
_HEADER_FIRST = {"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"}

Handler = Callable[[int, bytes], None]  # (receive time ns, raw message)


class _Stream:
    """One image topic: ``header`` stamps and ``receive`` times (ns) of every message, in recording
    order, the first ``frame_id`` and, once, the first decodable image (``error``: why none was yet)."""

    def __init__(self, rec: Recording, path: Path, topic: str):
        self.rec, self.topic = rec, topic
        self.info: TopicInfo = rec.topics[topic]
        self.kind = classify(self.info.msgtype) or ""
        self.what = f"{path}: {topic}"
        self.header = array("q")
        self.receive = array("q")
        self.frame_id = ""
        self.error: str | None = None
        self._peek = self.info.msgtype in _HEADER_FIRST

    @property
    def has_first(self) -> bool:
        raise NotImplementedError

    def _first(self, msg: Any) -> None:
        """Decode the stream's first image (raises :class:`FrameError` when it is corrupt)."""
        raise NotImplementedError

    def add(self, t_rx: int, raw: bytes) -> None:
        peek = peek_stamp(raw, self.info.encoding) if self._peek else None
        if peek is None or not self.has_first:
            msg = self.rec.decode(self.topic, raw)
            st, fid = stamp_ns(msg), frame_of(msg)
            if not self.has_first:
                try:
                    self._first(msg)
                except FrameError as e:
                    if self.error is None:
                        self.error = one_line(str(e))
        else:
            st, fid = peek
        self.header.append(st)
        self.receive.append(t_rx)
        if fid and not self.frame_id:
            self.frame_id = fid.lstrip("/")


class ImageStream(_Stream):
    """A colour camera's topic: ``size`` ``(width, height)`` of its first decodable image and ``jpeg``
    (``(width, height, pix_fmt)`` when that is a JPEG that can be stored as recorded)."""

    size: tuple[int, int] | None = None
    jpeg: tuple[int, int, str] | None = None

    @property
    def has_first(self) -> bool:
        return self.size is not None

    def _first(self, msg: Any) -> None:
        img = decode_image(msg, self.kind, what=self.what)
        self.jpeg = jpeg_layout_of(msg) if self.kind == "compressed_image" else None
        self.size = (img.shape[1], img.shape[0])


class DepthStream(_Stream):
    """A depth topic: ``first`` ``((width, height), dtype)`` of its first decodable depth image."""

    first: tuple[tuple[int, int], str] | None = None

    @property
    def has_first(self) -> bool:
        return self.first is not None

    def _first(self, msg: Any) -> None:
        img = decode_depth(msg, self.kind, what=self.what)
        self.first = ((img.shape[1], img.shape[0]), str(img.dtype))


@dataclass
class _Info:
    """A CameraInfo topic: its first message and how many later ones differ from it."""

    first: CameraInfo | None = None
    changes: int = 0

    def add(self, ci: CameraInfo) -> None:
        if self.first is None:
            self.first = ci
        elif not self.first.same_as(ci):
            self.changes += 1


@dataclass
class Collected:
    """What pass 1's read gathered. Per camera name: ``images``, ``depths`` and ``infos`` (a depth or
    info topic mapped to several cameras belongs to the last of them); ``joints`` ``name -> (stamps ns,
    positions)``; ``poses`` the parsed samples per pose topic; ``gripper`` the stamps and values of a
    gripper topic; ``markers`` the episode-marker stamps."""

    images: dict[str, ImageStream]
    depths: dict[str, DepthStream]
    infos: dict[str, _Info]
    tf: TFBuffer
    bad_tf: BadTransforms
    joint_t: dict[str, array] = field(default_factory=dict)
    joint_v: dict[str, array] = field(default_factory=dict)
    poses: dict[str, list[Any]] = field(default_factory=dict)
    grip_t: list[int] = field(default_factory=list)
    grip_v: list[float] = field(default_factory=list)
    markers: list[int] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def check_topics(p: Path, rec: Recording, mapping: Mapping) -> None:
    """Every topic the mapping names is in the recording, decodable and of the expected kind."""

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
    for cam in mapping.cameras:
        need(cam.depth, f"camera {cam.name} depth", ("image", "compressed_image"))


def _stream_handlers(p: Path, rec: Recording, mapping: Mapping, out: Collected) -> dict[str, list[Handler]]:
    """The image, depth and CameraInfo collectors of ``out``, as handlers by topic."""
    handlers: dict[str, list[Handler]] = {}
    images: dict[str, ImageStream] = {}
    for cam in mapping.cameras:
        if cam.topic not in images:
            images[cam.topic] = ImageStream(rec, p, cam.topic)
            handlers.setdefault(cam.topic, []).append(images[cam.topic].add)
        out.images[cam.name] = images[cam.topic]
    depth_cam = {c.depth: c.name for c in mapping.cameras if c.depth}
    for topic, name in depth_cam.items():
        out.depths[name] = DepthStream(rec, p, topic)
        handlers.setdefault(topic, []).append(out.depths[name].add)
    info_cam = {c.info: c.name for c in mapping.cameras if c.info}
    for topic, name in info_cam.items():
        out.infos[name] = info = _Info()
        handlers.setdefault(topic, []).append(
            lambda _t, raw, info=info, topic=topic: info.add(parse_camera_info(rec.decode(topic, raw)))
        )
    return handlers


def _signal_handlers(rec: Recording, mapping: Mapping, out: Collected, handlers: dict[str, list[Handler]]) -> None:
    """Add the TF, joint, pose, gripper and episode-marker collectors of ``out`` to ``handlers``."""

    def on(topic: str, fn: Callable[[int, Any, str], None]) -> None:
        """``fn(receive ns, decoded message, type)`` for every message of ``topic``."""
        msgtype = rec.topics[topic].msgtype
        handlers.setdefault(topic, []).append(lambda t, raw: fn(t, rec.decode(topic, raw), msgtype))

    for topic in [t for t, i in rec.topics.items() if classify(i.msgtype) == "tf" and i.usable]:
        static = topic.rstrip("/").endswith("tf_static")
        on(topic, lambda t, msg, typ, topic=topic, static=static: _add_transforms(out, topic, t, msg, typ, static))
    if mapping.joints:
        on(mapping.joints, lambda t, msg, typ: _add_joints(out, t, msg, typ))
    pose_topics = [c.pose_topic for c in mapping.cameras] + [mapping.ee_pose_topic]
    for topic in dict.fromkeys(t for t in pose_topics if t):
        samples = out.poses.setdefault(topic, [])
        on(topic, lambda _t, msg, typ, samples=samples: samples.append(parse_pose(msg, typ)))
    grip = mapping.gripper
    if grip and grip.topic:
        on(grip.topic, lambda t, msg, _typ, name=grip.field: _add_gripper(out, name, t, msg))
    if mapping.episode_marker:
        marker = mapping.episode_marker
        handlers.setdefault(marker, []).append(lambda t, raw: out.markers.append(_marker_stamp(rec, marker, t, raw)))


def _add_transforms(out: Collected, topic: str, t_rx: int, msg: Any, msgtype: str, static: bool) -> None:
    for tr in parse_transforms(msg, msgtype):
        if tr.parent and tr.child and tr.parent != tr.child:
            stamp = tr.stamp_ns or t_rx
            if out.bad_tf.usable(topic, tr.parent, tr.child, stamp, tr.t, tr.q):
                out.tf.add(tr.parent, tr.child, stamp, tr.t, tr.q, static=static)


def _add_joints(out: Collected, t_rx: int, msg: Any, msgtype: str) -> None:
    st, names, pos = parse_joint_state(msg, msgtype)
    st = st or t_rx
    for n, v in zip(names, pos, strict=True):
        out.joint_t.setdefault(n, array("q")).append(st)
        out.joint_v.setdefault(n, array("d")).append(float(v))


def _add_gripper(out: Collected, field_name: str, t_rx: int, msg: Any) -> None:
    out.grip_t.append(stamp_ns(msg) or t_rx)
    out.grip_v.append(parse_scalar(msg, field_name))


def _marker_stamp(rec: Recording, topic: str, t_rx: int, raw: bytes) -> int:
    """An episode marker's stamp: its header's, else its receive time (any message type marks)."""
    try:
        return stamp_ns(rec.decode(topic, raw)) or t_rx
    except Exception:
        return t_rx


def collect(p: Path, rec: Recording, mapping: Mapping) -> Collected:
    """Read every mapped stream of ``rec`` once (see module docstring); a message that cannot be decoded
    is a one-line :class:`RecordingError` naming its topic and time."""
    check_topics(p, rec, mapping)
    out = Collected({}, {}, {}, TFBuffer(tolerance_ns=int(mapping.tf_tolerance_s * 1e9)), BadTransforms())
    out.warnings += rec.warnings
    handlers = _stream_handlers(p, rec, mapping, out)
    _signal_handlers(rec, mapping, out, handlers)
    for topic, t_rx, raw in rec.messages(list(handlers)):
        try:
            for handle in handlers[topic]:
                handle(t_rx, raw)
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
        n = len(out.images[cam.name].header)
        expect = rec.topics[cam.topic].count
        if expect and n != expect:
            out.warnings.append(f"{p}: topic {cam.topic}: read {n} messages, the file's summary lists {expect}")
    return out


def frame_of(msg: Any) -> str:
    """The ``frame_id`` of a message's header (or of a Foxglove message), without a leading ``/``."""
    header = msg.get("header") if isinstance(msg, dict) else getattr(msg, "header", None)
    if header is not None:
        fid = header.get("frame_id") if isinstance(header, dict) else getattr(header, "frame_id", "")
    else:
        fid = msg.get("frame_id") if isinstance(msg, dict) else getattr(msg, "frame_id", "")
    return str(fid or "").lstrip("/")
