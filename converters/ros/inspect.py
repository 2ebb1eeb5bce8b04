"""What a recording holds: topics, counts, rates, time span, the TF tree, and a suggested mapping.

:func:`inspect_recording` reads every message once (raw, without decoding images), decodes TF, the
first message of each camera-like topic and the joint states, and checks the counts it read against
the file's own summary. :func:`suggest_mapping` turns the report into a :class:`Mapping`.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from converters.ros.mapping import CameraMap, GripperMap, Mapping, camera_name
from converters.ros.messages import (
    classify,
    parse_camera_info,
    parse_joint_state,
    parse_transforms,
    peek_stamp,
    stamp_ns,
)
from converters.ros.recording import Recording, TopicInfo
from converters.ros.sources import open_recording
from converters.ros.tf import TFBuffer

__all__ = ["inspect_recording", "render_text", "suggest_mapping"]

_EE_NAMES = re.compile(
    r"(^|_)(ee|eef|tcp|tool0?|end_effector|endeffector|flange|hand|gripper|grasp)(_|$)|link8$"
)
_WRIST_NAMES = re.compile(r"wrist|hand|gripper|eye_in_hand|ee_cam")
_IMAGE_SUFFIXES = {"image_raw", "image", "compressed", "image_color", "image_rect", "image_rect_color", "color", "rgb"}
#: Types whose first field is a ``std_msgs/Header``: their stamps are read from the raw bytes.
_HEADER_FIRST = {
    "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/CameraInfo",
    "sensor_msgs/msg/JointState", "sensor_msgs/msg/Imu", "sensor_msgs/msg/PointCloud2",
    "geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/TransformStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped", "nav_msgs/msg/Odometry",
}  # fmt: skip


def _rate_hz(stamps: list[int]) -> float | None:
    """Rate (Hz) from the median interval of ``stamps`` (ns): robust to dropped messages and bursts."""
    gaps = np.diff(np.sort(np.asarray(stamps, dtype=np.int64)))
    gaps = gaps[gaps > 0]
    return round(1e9 / float(np.median(gaps)), 3) if gaps.size else None


class _Reading:
    """What one read of every message of a recording gathers, per topic: counts, receive times and
    header stamps (ns), the first message of camera-like topics, joint ranges and decode errors; and
    the TF tree."""

    def __init__(self, rec: Recording):
        self.rec = rec
        self.stats: dict[str, dict[str, Any]] = {
            name: {"count": 0, "first": None, "last": None, "times": [], "stamps": []} for name in rec.topics
        }
        self.tf = TFBuffer()
        self.first_msg: dict[str, Any] = {}
        self.joint_ranges: dict[str, dict[str, list[float]]] = {}
        self.decode_errors: dict[str, str] = {}

    def add(self, topic: str, t: int, raw: bytes) -> None:
        s = self.stats[topic]
        s["count"] += 1
        s["times"].append(t)
        s["first"] = t if s["first"] is None else min(s["first"], t)
        s["last"] = t if s["last"] is None else max(s["last"], t)
        info = self.rec.topics[topic]
        kind = classify(info.msgtype)
        if info.usable and info.msgtype in _HEADER_FIRST:
            peek = peek_stamp(raw, info.encoding)
            if peek is not None and peek[0] > 0:
                s["stamps"].append(peek[0])
        if not info.usable or kind is None or topic in self.decode_errors:
            return
        if kind in ("image", "compressed_image", "camera_info", "pose") and topic in self.first_msg:
            return
        try:
            msg = self.rec.decode(topic, raw)
        except Exception as e:  # reported per topic, the rest of the file still inspected
            self.decode_errors[topic] = f"{type(e).__name__}: {' '.join(str(e).split())}"[:200]
            return
        if kind == "tf":
            self._add_tf(topic, info, t, msg)
        elif kind == "joints":
            self._add_joints(topic, info, msg)
        else:
            self.first_msg[topic] = msg

    def _add_tf(self, topic: str, info: TopicInfo, t: int, msg: Any) -> None:
        static = topic.endswith("tf_static") or (info.msgtype.startswith("foxglove.") and "static" in topic)
        for tr in parse_transforms(msg, info.msgtype):
            if tr.parent and tr.child and tr.parent != tr.child:
                try:
                    self.tf.add(tr.parent, tr.child, tr.stamp_ns or t, tr.t, tr.q, static=static)
                except Exception as e:
                    self.decode_errors.setdefault(topic, str(e))

    def _add_joints(self, topic: str, info: TopicInfo, msg: Any) -> None:
        try:
            st, names, pos = parse_joint_state(msg, info.msgtype)
        except Exception as e:
            self.decode_errors[topic] = str(e)
            return
        if st and info.msgtype not in _HEADER_FIRST:
            self.stats[topic]["stamps"].append(st)
        rng = self.joint_ranges.setdefault(topic, {})
        for n, p in zip(names, pos, strict=True):
            lo_hi = rng.setdefault(n, [float(p), float(p)])
            lo_hi[0], lo_hi[1] = min(lo_hi[0], float(p)), max(lo_hi[1], float(p))

    def entry(self, name: str, info: TopicInfo) -> dict[str, Any]:
        """The report's entry of one topic."""
        s = self.stats[name]
        # Header stamps when every message has one (bag receive times come in bursts), else receive times.
        by_header = s["count"] > 1 and len(s["stamps"]) == s["count"]
        entry: dict[str, Any] = {
            "topic": name,
            "type": info.msgtype,
            "encoding": info.encoding,
            "count": s["count"],
            "count_in_summary": info.count,
            "rate_hz": _rate_hz(s["stamps"] if by_header else s["times"]),
            "rate_from": "header" if by_header else "receive",
            "kind": classify(info.msgtype),
            "problem": info.problem or self.decode_errors.get(name),
        }
        msg = self.first_msg.get(name)
        if msg is not None:
            _describe_first(entry, classify(info.msgtype), msg)
        if name in self.joint_ranges:
            entry["joints"] = {n: [round(a, 6), round(b, 6)] for n, (a, b) in self.joint_ranges[name].items()}
        return entry


def _describe_first(entry: dict[str, Any], kind: str | None, msg: Any) -> None:
    """Add what the first message of a camera-like topic says (frame, calibration, image format)."""
    if kind == "camera_info":
        try:
            ci = parse_camera_info(msg)
            entry["frame_id"] = ci.frame_id
            entry["camera_info"] = {
                "width": ci.width, "height": ci.height, "K": ci.K.reshape(-1).tolist(),
                "distortion_model": ci.distortion_model, "D": ci.D.tolist(),
                "binning": [ci.binning_x, ci.binning_y], "roi": list(ci.roi),
            }  # fmt: skip
        except Exception as e:
            entry["problem"] = str(e)
        return
    header = getattr(msg, "header", None) if not isinstance(msg, dict) else msg.get("header")
    fid = getattr(header, "frame_id", None) if header is not None else None
    if fid is None:
        fid = msg.get("frame_id") if isinstance(msg, dict) else getattr(msg, "frame_id", None)
    entry["frame_id"] = str(fid or "").lstrip("/")
    entry["first_stamp_ns"] = stamp_ns(msg)
    fmt = msg.get("format") if isinstance(msg, dict) else getattr(msg, "format", None)
    enc = msg.get("encoding") if isinstance(msg, dict) else getattr(msg, "encoding", None)
    if fmt is not None or enc is not None:
        entry["image_format"] = str(fmt if fmt is not None else enc)


def inspect_recording(path: str | Path) -> dict[str, Any]:
    """A JSON-ready report of one recording (see module docstring)."""
    path = Path(path)
    with open_recording(path) as rec:
        reading = _Reading(rec)
        for topic, t, raw in rec.messages(list(rec.topics)):
            reading.add(topic, t, raw)
        topics = [reading.entry(name, info) for name, info in rec.topics.items()]
        warnings = list(rec.warnings)
        for e in topics:
            if e["count"] != e["count_in_summary"] and not (e["count_in_summary"] == 0 and e["count"] > 0):
                warnings.append(
                    f"{path}: topic {e['topic']}: read {e['count']} messages, the file's summary lists "
                    f"{e['count_in_summary']}"
                )
        tf, stats = reading.tf, reading.stats.values()
        report: dict[str, Any] = {
            "path": str(path),
            "container": rec.container,
            "start_ns": min((s["first"] for s in stats if s["first"] is not None), default=rec.start_ns),
            "end_ns": max((s["last"] for s in stats if s["last"] is not None), default=rec.end_ns),
            "message_count": sum(s["count"] for s in stats),
            "topics": topics,
            "tf": [
                {"frame": f, "parent": tf.parent(f), "static": tf.is_static(f), "samples": tf.samples(f)}
                for f in tf.frames
            ],
            "tf_roots": tf.roots(),
            "warnings": warnings,
        }
    report["duration_s"] = max(0.0, (report["end_ns"] - report["start_ns"]) / 1e9)
    mapping = suggest_mapping(report, tf)
    report["suggested_mapping"] = mapping.to_dict() if mapping else None
    report["suggestion_notes"] = mapping.notes if mapping else ["no image topic: nothing to convert"]
    return report


def _is_depth(entry: dict[str, Any]) -> bool:
    fmt = str(entry.get("image_format", "")).lower()
    return (
        "depth" in entry["topic"].lower() or fmt in ("16uc1", "32fc1", "mono16") or "compresseddepth" in fmt
    )


def suggest_mapping(report: dict[str, Any], tf: TFBuffer | None = None) -> Mapping | None:
    """A mapping guessed from an inspection report (``None`` when there is no image topic)."""
    topics = {e["topic"]: e for e in report["topics"]}
    usable = [e for e in report["topics"] if not e.get("problem") and e["count"] > 0]
    notes: list[str] = []
    cams = _suggest_cameras(report, usable, notes)
    if not cams:
        return None
    if tf is not None and tf.frames:
        world, ee = _suggest_from_tf(tf, cams, notes)
    else:
        world, ee = "world", None
        _poses_without_tf(cams, [e for e in usable if e["kind"] == "pose"], world, notes)
    joints_topic = next((e["topic"] for e in usable if e["kind"] == "joints"), None)
    gripper = None
    if joints_topic and topics[joints_topic].get("joints"):
        for jn, (lo, hi) in topics[joints_topic]["joints"].items():
            if re.search(r"finger|gripper|grip", jn.lower()):
                gripper = GripperMap(joint=jn, min=float(lo), max=float(hi) if hi > lo else float(lo) + 1.0)
                break
    if gripper is None:
        notes.append("no gripper signal found: the gripper opening is written as 0; map gripper: to fix")
    ee_pose_topic = None
    if ee is None:
        used = {c.pose_topic for c in cams}
        ee_pose_topic = next((e["topic"] for e in usable if e["kind"] == "pose" and e["topic"] not in used), None)
        if ee_pose_topic is None:
            notes.append("no end-effector pose found: set ee_frame (TF) or ee_pose_topic")
    rates = [topics[c.topic]["rate_hz"] for c in cams if topics[c.topic]["rate_hz"]]
    fps = max(1, round(min(rates))) if rates else 10
    ref = max(cams, key=lambda c: (c.role == "static", topics[c.topic]["count"])).name
    return Mapping(
        cameras=cams,
        fps=fps,
        world_frame=world,
        ee_frame=ee,
        ee_pose_topic=ee_pose_topic,
        joints=joints_topic,
        gripper=gripper,
        reference_camera=ref,
        notes=notes,
    )


def _suggest_cameras(report: dict[str, Any], usable: list[dict[str, Any]], notes: list[str]) -> list[CameraMap]:
    """One camera per colour image stream (the raw image preferred over its /compressed twin), with the
    CameraInfo topic that shares most of its namespace and its frame."""
    images = [e for e in usable if e["kind"] in ("image", "compressed_image")]
    by_base: dict[str, dict[str, Any]] = {}
    for e in images:
        if _is_depth(e):
            continue
        base = re.sub(r"/compressed$", "", e["topic"])
        if base not in by_base or (e["kind"] == "image" and by_base[base]["kind"] != "image"):
            by_base[base] = e
    infos = [e for e in usable if e["kind"] == "camera_info"]
    cams: list[CameraMap] = []
    names: set[str] = set()
    tf_frames = {f["frame"]: f for f in report.get("tf", [])}
    for base, e in sorted(by_base.items()):
        ns = base.rsplit("/", 1)[0]
        info = max(infos, key=lambda i: _common_prefix(i["topic"], ns), default=None)
        if info is not None and _common_prefix(info["topic"], ns) == 0:
            info = None
        name = camera_name(base)
        while name in names:
            name += "_2"
        names.add(name)
        frame = e.get("frame_id") or (info or {}).get("frame_id") or None
        if info is None:
            notes.append(f"camera {name}: no CameraInfo topic found; give cameras.{name}.K")
        if frame and tf_frames and frame not in tf_frames:
            notes.append(
                f"camera {name}: frame {frame!r} is not in the TF tree; record it, or give "
                f"cameras.{name}.T_world_from_cam, pose_topic or T_cam_from_ee (docs/recordings.md)"
            )
        cams.append(CameraMap(name=name, topic=e["topic"], info=info["topic"] if info else None, frame=frame))
    return cams


def _suggest_from_tf(tf: TFBuffer, cams: list[CameraMap], notes: list[str]) -> tuple[str, str | None]:
    """``(world frame, end-effector frame or None)`` from the TF tree; marks cameras that move (or sit
    below the end effector) as wrist cameras."""
    cam_frames = [c.frame for c in cams if c.frame and c.frame in tf.frames]
    roots = [tf.path_to_root(f)[-1] for f in cam_frames] or tf.roots()
    world = max(set(roots), key=roots.count)
    ee = None
    cands = [f for f in tf.frames if _EE_NAMES.search(f.lower()) and f not in cam_frames]
    if cands:
        ee = max(cands, key=lambda f: len(tf.path_to_root(f)))
    else:
        dyn = [f for f in tf.frames if tf.is_static(f) is False and f not in cam_frames]
        if dyn:
            ee = max(dyn, key=lambda f: len(tf.path_to_root(f)))
            notes.append(f"end-effector frame guessed as {ee!r} (deepest moving frame); check ee_frame")
    for c in cams:
        if c.frame in tf.frames:
            chain = tf.path_to_root(c.frame)
            moving = any(tf.is_static(f) is False for f in chain[:-1])
            if (ee and ee in chain) or moving:
                c.role = "wrist"
        elif _WRIST_NAMES.search(c.name):
            c.role = "wrist"
    return world, ee


def _poses_without_tf(cams: list[CameraMap], poses: list[dict[str, Any]], world: str, notes: list[str]) -> None:
    """Camera poses for a recording without TF: a pose topic in a camera's namespace, else the first
    camera as the world origin (``frame: world``); notes name the other options."""
    notes.append(
        "no TF in the recording: each camera needs a pose: T_world_from_cam: [[4x4]] (fixed, m), "
        "pose_topic: /TOPIC (PoseStamped, TransformStamped, Odometry, PoseInFrame), T_cam_from_ee: [[4x4]] "
        f"(on the end effector, with ee_pose_topic), or frame: {world} (the camera is the world origin); "
        "see docs/recordings.md"
    )
    origin = None
    for c in cams:
        ns = _camera_namespace(c.topic)
        match = next((e["topic"] for e in poses if ns and e["topic"].startswith(ns + "/")), None)
        if match:
            c.pose_topic, c.frame = match, None
            notes.append(f"camera {c.name}: pose from {match} (pose_topic); check that it is the camera's pose")
        elif origin is None:
            origin, c.frame = c.name, world
            notes.append(f"camera {c.name}: placed at the world origin (frame: {world})")
        else:
            c.frame = None
            notes.append(f"camera {c.name}: give cameras.{c.name}.T_world_from_cam (relative to camera {origin})")


def _camera_namespace(topic: str) -> str:
    """``/front/image_raw/compressed`` -> ``/front``: the topic without its image-stream suffixes
    (without its last part when none is such a suffix)."""
    parts = topic.rstrip("/").split("/")
    n = len(parts)
    while len(parts) > 2 and parts[-1].lower() in _IMAGE_SUFFIXES:
        parts.pop()
    if len(parts) == n:
        parts = parts[:-1]
    return "/".join(parts)


def _common_prefix(a: str, b: str) -> int:
    pa, pb = a.strip("/").split("/"), b.strip("/").split("/")
    n = 0
    for x, y in zip(pa, pb, strict=False):
        if x != y:
            break
        n += 1
    return n


def render_text(report: dict[str, Any]) -> str:
    """The human-readable form of a report (what ``gafdata inspect`` prints)."""
    import yaml

    lines = [
        f"{report['path']}: {report['container']}, {report['message_count']} messages, "
        f"{report['duration_s']:.3f} s",
        "",
        f"{'topic':<44} {'type':<40} {'count':>7} {'rate Hz':>8}  notes",
    ]
    for e in report["topics"]:
        note = e.get("problem") or ""
        if not note and e.get("frame_id"):
            note = f"frame {e['frame_id']}"
        if e["count"] != e["count_in_summary"]:
            note = (note + f"; summary lists {e['count_in_summary']}").lstrip("; ")
        rate = f"{e['rate_hz']:.2f}" if e["rate_hz"] else "-"
        lines.append(f"{e['topic']:<44} {e['type']:<40} {e['count']:>7} {rate:>8}  {note}")
    lines.append("")
    if report["tf"]:
        lines.append("TF tree (child <- parent):")
        for f in report["tf"]:
            if f["parent"] is None:
                continue
            kind = "static" if f["static"] else f"dynamic, {f['samples']} samples"
            lines.append(f"  {f['frame']} <- {f['parent']} ({kind})")
        lines.append(f"  roots: {', '.join(report['tf_roots'])}")
    else:
        lines.append("TF tree: none")
    for w in report["warnings"]:
        lines.append(f"warning: {w}")
    lines.append("")
    if report["suggested_mapping"]:
        lines.append("# suggested mapping (save as mapping.yaml, check it, pass --mapping mapping.yaml)")
        for n in report["suggestion_notes"]:
            lines.append(f"# note: {n}")
        lines.append(yaml.safe_dump(report["suggested_mapping"], sort_keys=False, width=100).rstrip())
    else:
        lines.append("# no suggested mapping: " + "; ".join(report["suggestion_notes"]))
    return "\n".join(lines)
