"""Camera and end-effector poses at the frame times, with or without TF.

Each mapped camera takes its pose from exactly one source (:attr:`CameraMap.pose_source`):

- ``tf``: TF from ``world_frame`` to the camera frame (``frame:`` or the images' ``frame_id``); a
  camera whose frame *is* the world frame sits at the origin (identity, no TF needed).
- ``fixed``: ``T_world_from_cam`` (or ``T_cam_from_world``) from the mapping, constant.
- ``topic``: a ``pose_topic`` (``PoseStamped``, ``TransformStamped``, ``nav_msgs/Odometry``,
  ``foxglove.PoseInFrame``) giving the camera in its header frame; interpolated at each image stamp
  like TF (linear translation, SLERP rotation; no extrapolation) and chained to the world by TF when
  that frame is not the world frame.
- ``ee``: ``T_cam_from_ee`` from the mapping, chained with the end-effector pose at each image stamp:
  ``T_world_from_cam = T_world_from_ee @ inv(T_cam_from_ee)``.

The end effector comes from ``ee_pose_topic`` (same message types, same interpolation) or TF's
``ee_frame``. All poses are ``T_world_from_<frame> (N, 4, 4)`` in metres; camera poses are in OpenCV
camera axes (``optical: false`` rotates a ROS body frame from TF or a pose topic into them). Times are
integer nanoseconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from converters.ros.mapping import CameraMap, Mapping
from converters.ros.sync import interpolate_poses
from converters.ros.tf import TFBuffer, TFError, first_outside, transform_problem
from gafdata.errors import ConversionError, RecordingError
from gafdata.geometry import invert_transform, pose_to_matrix

__all__ = ["T_BODY_FROM_OPTICAL", "PoseSeries", "PoseSources"]

#: ``T_body_from_optical`` for a camera frame that follows ROS body axes (x forward, y left, z up).
T_BODY_FROM_OPTICAL = np.array(
    [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)

Span = tuple[int, int]


@dataclass
class PoseSeries:
    """Samples of one pose topic: ``T_parent_from_child (N, 4, 4)`` at sorted ``stamps (N,)`` ns.

    ``parent`` is the header frame (``""`` when the message names none: the world frame); ``child``
    the ``child_frame_id`` of a ``TransformStamped`` / ``Odometry`` (``""`` for poses).
    """

    topic: str
    parent: str
    child: str
    stamps: np.ndarray
    T: np.ndarray

    @classmethod
    def from_samples(cls, path: Path, topic: str, samples: Sequence[Any]) -> PoseSeries:
        """From :func:`converters.ros.messages.parse_pose` results (stamps of 0 are an error)."""
        if not samples:
            raise RecordingError(f"{path}: pose topic {topic} has no messages")
        stamps = np.array([s.stamp_ns for s in samples], dtype=np.int64)
        if np.any(stamps == 0):
            raise RecordingError(
                f"{path}: pose topic {topic}: {int((stamps == 0).sum())} messages have a zero header.stamp; "
                "poses need their stamps (re-record with stamped poses)"
            )
        parents = {s.parent for s in samples}
        if len(parents) > 1:
            raise RecordingError(
                f"{path}: pose topic {topic} changes frame ({', '.join(sorted(parents))}); "
                "map a topic whose poses share one frame"
            )
        for s in samples:
            why = transform_problem(s.t, s.q)
            if why:
                raise RecordingError(
                    f"{path}: pose topic {topic}: the pose at stamp {s.stamp_ns / 1e9:.6f} s has {why}; "
                    "fix the publisher or map another pose topic"
                )
        order = np.argsort(stamps, kind="stable")
        T = pose_to_matrix(np.array([s.t for s in samples]), np.array([s.q for s in samples]))
        return cls(topic, samples[0].parent, samples[0].child, stamps[order], T[order])

    def span(self) -> Span:
        return int(self.stamps[0]), int(self.stamps[-1])

    def at(self, times_ns: np.ndarray) -> np.ndarray:
        """``T_parent_from_child (N, 4, 4)`` at ``times_ns (N,)``; a time outside the samples is an error."""
        times = np.asarray(times_ns, dtype=np.int64)
        lo, hi = self.span()
        t = first_outside(times, lo, hi)
        if t is not None:
            raise ConversionError(
                f"pose topic {self.topic}: no pose at t={t / 1e9:.6f} s (recorded from {lo / 1e9:.6f} to "
                f"{hi / 1e9:.6f} s); extrapolation is not allowed"
            )
        return interpolate_poses(self.stamps, self.T, times)


def _intersect(a: Span | None, b: Span | None) -> Span | None:
    if a is None:
        return b
    if b is None:
        return a
    return max(a[0], b[0]), min(a[1], b[1])


class PoseSources:
    """Resolves every camera pose and the end-effector pose of one recording (see module docstring).

    ``series`` holds the parsed pose topics by name (camera ``pose_topic`` and ``ee_pose_topic``).
    """

    def __init__(self, path: Path, mapping: Mapping, tf: TFBuffer, series: dict[str, PoseSeries]):
        if mapping.world_frame is None:
            raise ConversionError(f"{path}: no world_frame in the mapping and no TF to guess it from; set world_frame")
        self.path, self.mapping, self.tf, self.series = path, mapping, tf, series
        self.world: str = mapping.world_frame

    # ── a pose topic in the world frame ──
    def _topic(self, topic: str) -> PoseSeries:
        s = self.series.get(topic)
        if s is None:
            raise RecordingError(f"{self.path}: pose topic {topic} has no messages")
        return s

    def _topic_span(self, topic: str, what: str) -> Span:
        s = self._topic(topic)
        span: Span | None = s.span()
        parent = s.parent or self.world
        try:
            span = _intersect(span, self.tf.chain_span(self.world, parent))
        except TFError as e:
            raise ConversionError(
                f"{self.path}: {what} pose frame {parent} (topic {topic}): {e}; or publish the poses in "
                f"world_frame {self.world!r}"
            ) from e
        assert span is not None
        return span

    def _topic_at(self, topic: str, times: np.ndarray, what: str) -> np.ndarray:
        s = self._topic(topic)
        parent = s.parent or self.world
        try:
            T = s.at(times)
            if parent != self.world:
                T = self.tf.lookup(self.world, parent, times) @ T
        except ConversionError as e:
            raise ConversionError(f"{self.path}: {what}: {e}") from e
        return T

    # ── the end effector ──
    @property
    def ee_frame(self) -> str:
        """The end effector's frame name for ``meta/gaf.json`` (never a topic name)."""
        m = self.mapping
        if m.ee_frame:
            return m.ee_frame.lstrip("/")
        s = self.series.get(m.ee_pose_topic or "")
        return (s.child if s is not None and s.child else "") or "ee"

    def ee_span(self) -> Span | None:
        """Time span where the end-effector pose exists (``None``: at every time)."""
        m = self.mapping
        if m.ee_pose_topic:
            return self._topic_span(m.ee_pose_topic, "end-effector")
        if m.ee_frame:
            try:
                return self.tf.chain_span(self.world, m.ee_frame)
            except TFError as e:
                raise ConversionError(f"{self.path}: end-effector frame {m.ee_frame}: {e}") from e
        raise ConversionError(f"{self.path}: the mapping names no ee_frame and no ee_pose_topic; set one of them")

    def T_world_from_ee(self, times: np.ndarray) -> np.ndarray:
        """``T_world_from_ee (N, 4, 4)`` at ``times (N,)`` ns."""
        m = self.mapping
        if m.ee_pose_topic:
            return self._topic_at(m.ee_pose_topic, times, "end effector")
        assert m.ee_frame is not None
        return self.tf.lookup(self.world, m.ee_frame, times)

    # ── cameras ──
    def camera_span(self, cam: CameraMap, frame: str) -> Span | None:
        """Time span where the camera's pose exists (``None``: at every time)."""
        source = cam.pose_source
        if source == "fixed":
            return None
        if source == "topic":
            assert cam.pose_topic is not None
            return self._topic_span(cam.pose_topic, f"camera {cam.name}")
        if source == "ee":
            try:
                return self.ee_span()
            except ConversionError as e:
                raise ConversionError(f"camera {cam.name} (T_cam_from_ee): {e}") from e
        try:
            return self.tf.chain_span(self.world, frame)
        except TFError as e:
            raise ConversionError(f"{self.path}: camera {cam.name} (frame {frame}): {e}; {self._hint(cam)}") from e

    def _hint(self, cam: CameraMap) -> str:
        if self.tf.frames:
            return "record the missing transform or give the camera's pose in the mapping (docs/recordings.md)"
        return (
            f"the recording has no TF: give cameras.{cam.name}.T_world_from_cam, pose_topic or T_cam_from_ee, "
            f"or frame: {self.world} for a camera at the world origin (docs/recordings.md)"
        )

    def T_cam_from_world(self, cam: CameraMap, frame: str, times: np.ndarray) -> np.ndarray:
        """``T_cam_from_world (N, 4, 4)`` (OpenCV axes) at the camera's image stamps ``times (N,)`` ns."""
        times = np.asarray(times, dtype=np.int64)
        source = cam.pose_source
        if source == "fixed":
            assert cam.T_world_from_cam is not None
            T = np.broadcast_to(cam.T_world_from_cam, (times.shape[0], 4, 4)).copy()
        elif source == "ee":
            assert cam.T_cam_from_ee is not None
            T = self.T_world_from_ee(times) @ invert_transform(cam.T_cam_from_ee)
        else:
            if source == "topic":
                assert cam.pose_topic is not None
                T = self._topic_at(cam.pose_topic, times, f"camera {cam.name}")
            else:
                T = self.tf.lookup(self.world, frame, times)
            if not cam.optical:
                T = T @ T_BODY_FROM_OPTICAL
        return invert_transform(T)
