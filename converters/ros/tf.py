"""A small TF buffer: static and dynamic edges, per-edge interpolation, chain lookups.

Edges are stored as ``T_parent_from_child``. A dynamic edge is interpolated between its two samples
around the query time (linear translation, SLERP rotation); a query outside its sampled span is an
:class:`ExtrapolationError` (a ``tolerance_ns`` lets a query sit that far outside and take the end
sample). Static edges (``/tf_static``) hold at every time. A lookup composes the chain from each frame
up to their common ancestor. Times are integer nanoseconds; lookups are vectorised over times.
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass, field

import numpy as np

from gafdata.errors import ConversionError
from gafdata.geometry import invert_transform, normalize_quat, pose_to_matrix, quat_slerp

__all__ = ["BadTransforms", "ExtrapolationError", "TFBuffer", "TFError"]


class TFError(ConversionError):
    """Frames that do not connect, or an unknown frame."""


class ExtrapolationError(TFError):
    """A lookup outside the time span a dynamic edge was recorded for."""


def first_outside(times: np.ndarray, lo: int, hi: int) -> int | None:
    """The first of ``times (N,)`` (ns) outside ``[lo, hi]`` (ns), or None when every one is inside."""
    out = (times < lo) | (times > hi)
    return int(times[out][0]) if np.any(out) else None


def transform_problem(t_xyz, q_xyzw) -> str | None:
    """Why a TF sample cannot be used (a zero-length or non-finite quaternion, a non-finite translation),
    or ``None`` when it can."""
    t = np.asarray(t_xyz, dtype=np.float64).reshape(-1)
    q = np.asarray(q_xyzw, dtype=np.float64).reshape(-1)
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
        return "a non-finite translation or quaternion"
    if float(np.linalg.norm(q)) < 1e-12:
        return "a zero-length quaternion (it cannot be normalised)"
    return None


@dataclass
class _BadEdge:
    count: int
    topic: str
    stamp_ns: int
    why: str


@dataclass
class BadTransforms:
    """TF samples left out of a :class:`TFBuffer` because :func:`transform_problem` found them unusable,
    counted per edge; :meth:`verdict` skips them (a warning) or refuses the recording past
    ``max_bad_frames`` of the edge's samples, naming the topic, the first bad stamp and the frames."""

    edges: dict[tuple[str, str], _BadEdge] = field(default_factory=dict)

    def usable(self, topic: str, parent: str, child: str, stamp_ns: int, t_xyz, q_xyzw) -> bool:
        """Whether the sample can be added; an unusable one is counted (the first one of an edge kept)."""
        why = transform_problem(t_xyz, q_xyzw)
        if why is None:
            return True
        key = (parent.lstrip("/"), child.lstrip("/"))
        bad = self.edges.get(key)
        if bad is None:
            self.edges[key] = _BadEdge(1, topic, int(stamp_ns), why)
        else:
            bad.count += 1
        return False

    def verdict(self, where: str, tf: TFBuffer, max_bad: float) -> list[str]:
        """Warnings for the skipped samples; raises :class:`TFError` for an edge with too many."""
        warnings = []
        for (parent, child), bad in self.edges.items():
            good = tf.samples(child) if tf.parent(child) == parent else 0
            total = good + bad.count
            what = (
                f"{where}: topic {bad.topic}: TF {parent} -> {child} at stamp {bad.stamp_ns / 1e9:.6f} s has "
                f"{bad.why}; {bad.count} of {total} samples of that transform are unusable"
            )
            if good == 0 or bad.count / total > max_bad:
                raise TFError(
                    f"{what}, more than max_bad_frames={max_bad:g}; fix the recording's TF publisher or raise "
                    "max_bad_frames in the mapping"
                )
            warnings.append(f"{what}; skipped them")
        return warnings


@dataclass
class _Edge:
    """Samples of one edge, stored compactly (8 + 56 bytes per sample) so long recordings stay small."""

    parent: str
    static: bool
    stamps: array = field(default_factory=lambda: array("q"))
    values: array = field(default_factory=lambda: array("d"))  # t (3) then q (4) per sample
    _arrays: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._arrays is None:
            st = np.frombuffer(self.stamps, dtype=np.int64).copy()
            v = np.frombuffer(self.values, dtype=np.float64).reshape(-1, 7)
            order = np.argsort(st, kind="stable")
            st = st[order]
            t = v[order, :3]
            q = normalize_quat(v[order, 3:])
            # Keep the last sample of duplicated stamps.
            keep = np.append(st[1:] != st[:-1], True)
            self._arrays = (st[keep], t[keep], q[keep])
        return self._arrays


class TFBuffer:
    """Transforms between frames over time (see module docstring)."""

    def __init__(self, tolerance_ns: int = 0):
        self.tolerance_ns = int(tolerance_ns)
        self._edges: dict[str, _Edge] = {}  # child -> edge to its parent
        self.reparented: list[str] = []

    # ── filling ─────────────────────────────────────────────────────────
    def add(self, parent: str, child: str, stamp_ns: int, t_xyz, q_xyzw, static: bool = False) -> None:
        """Record ``T_parent_from_child`` (translation m, quaternion x, y, z, w) at ``stamp_ns``."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        if not parent or not child or parent == child:
            raise TFError(
                f"transform {parent!r} -> {child!r}: a frame id is empty or the edge is a self-loop"
            )
        edge = self._edges.get(child)
        if edge is None or (edge.parent != parent):
            if edge is not None:
                # tf2 allows a frame to change parent; we keep the latest parent (and say so).
                self.reparented.append(f"{child}: {edge.parent} -> {parent}")
            if self._is_ancestor(child, parent):
                raise TFError(f"transform {parent} -> {child} would make a loop in the TF tree")
            edge = _Edge(parent=parent, static=static)
            self._edges[child] = edge
        edge.static = edge.static and static
        if static:
            edge.stamps, edge.values = array("q"), array("d")
        edge.stamps.append(int(stamp_ns))
        edge.values.extend(np.asarray(t_xyz, dtype=np.float64).reshape(3).tolist())
        edge.values.extend(np.asarray(q_xyzw, dtype=np.float64).reshape(4).tolist())
        edge._arrays = None

    def _is_ancestor(self, frame: str, of: str) -> bool:
        cur, seen = of, set()
        while cur in self._edges and cur not in seen:
            seen.add(cur)
            cur = self._edges[cur].parent
            if cur == frame:
                return True
        return False

    # ── the tree ────────────────────────────────────────────────────────
    @property
    def frames(self) -> list[str]:
        """Every frame named by an edge, sorted."""
        names = set(self._edges)
        names.update(e.parent for e in self._edges.values())
        return sorted(names)

    def parent(self, frame: str) -> str | None:
        e = self._edges.get(frame)
        return e.parent if e else None

    def is_static(self, frame: str) -> bool | None:
        """Whether the edge from ``frame`` to its parent is static (``None`` for a root)."""
        e = self._edges.get(frame)
        return e.static if e else None

    def span(self, frame: str) -> tuple[int, int] | None:
        """Sampled time span of the edge above ``frame`` (``None`` when static or a root)."""
        e = self._edges.get(frame)
        if e is None or e.static:
            return None
        st = e.arrays()[0]
        return int(st[0]), int(st[-1])

    def samples(self, frame: str) -> int:
        e = self._edges.get(frame)
        return len(e.stamps) if e else 0

    def path_to_root(self, frame: str) -> list[str]:
        """``[frame, parent, ..., root]``."""
        out = [frame]
        while out[-1] in self._edges:
            out.append(self._edges[out[-1]].parent)
            if len(out) > 10_000:
                raise TFError(f"TF tree above {frame!r} loops")
        return out

    def roots(self) -> list[str]:
        return sorted({self.path_to_root(f)[-1] for f in self.frames})

    def chain_span(self, target: str, source: str) -> tuple[int, int] | None:
        """Intersection of the sampled spans of the dynamic edges between two frames
        (``None`` when the chain is all static)."""
        lo, hi = -(2**62), 2**62
        dynamic = False
        for frame in self._chain_frames(target, source):
            s = self.span(frame)
            if s is not None:
                dynamic = True
                lo, hi = max(lo, s[0] - self.tolerance_ns), min(hi, s[1] + self.tolerance_ns)
        return (lo, hi) if dynamic else None

    def _chain_frames(self, target: str, source: str) -> list[str]:
        """Frames whose edge-to-parent lies on the path between ``target`` and ``source`` (none when
        they are the same frame, which then need not be in the tree: a camera at the world origin)."""
        if target == source:
            return []
        for f in (target, source):
            if f not in self._edges and f not in self.frames:
                raise TFError(
                    f"frame {f!r} is not in the TF tree (frames: {', '.join(self.frames) or 'none'})"
                )
        up_t = self.path_to_root(target)
        up_s = self.path_to_root(source)
        common = next((f for f in up_s if f in set(up_t)), None)
        if common is None:
            raise TFError(
                f"frames {target!r} and {source!r} are not connected in the TF tree "
                f"(roots {up_t[-1]!r} and {up_s[-1]!r}); record the missing transform or fix the mapping"
            )
        return up_t[: up_t.index(common)] + up_s[: up_s.index(common)]

    # ── lookups ─────────────────────────────────────────────────────────
    def _edge_at(self, frame: str, times: np.ndarray) -> np.ndarray:
        """``T_parent_from_frame (N, 4, 4)`` at ``times (N,)``."""
        e = self._edges[frame]
        st, t, q = e.arrays()
        n = times.shape[0]
        if e.static:
            return np.broadcast_to(pose_to_matrix(t[-1], q[-1]), (n, 4, 4)).copy()
        tb = first_outside(times, st[0] - self.tolerance_ns, st[-1] + self.tolerance_ns)
        if tb is not None:
            raise ExtrapolationError(
                f"TF {e.parent} -> {frame}: no transform at t={tb / 1e9:.6f} s (recorded from "
                f"{st[0] / 1e9:.6f} to {st[-1] / 1e9:.6f} s); extrapolation is not allowed"
            )
        if st.size == 1:
            return np.broadcast_to(pose_to_matrix(t[0], q[0]), (n, 4, 4)).copy()
        tq = np.clip(times, st[0], st[-1])
        i1 = np.clip(np.searchsorted(st, tq, side="left"), 1, st.size - 1)
        i0 = i1 - 1
        frac = (tq - st[i0]).astype(np.float64) / (st[i1] - st[i0]).astype(np.float64)
        pos = t[i0] + frac[:, None] * (t[i1] - t[i0])
        rot = quat_slerp(q[i0], q[i1], frac)
        return pose_to_matrix(pos, rot)

    def lookup(self, target: str, source: str, times_ns) -> np.ndarray:
        """``T_target_from_source``: ``(4, 4)`` for a scalar time, ``(N, 4, 4)`` for ``(N,)`` times.

        Maps points in ``source`` coordinates into ``target`` coordinates at each time.
        """
        scalar = np.ndim(times_ns) == 0
        times = np.atleast_1d(np.asarray(times_ns, dtype=np.int64))
        n = times.shape[0]
        if target == source:  # identity, whether or not the frame is in the tree
            eye = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
            return eye[0] if scalar else eye
        self._chain_frames(target, source)  # validates connectivity
        up_t = self.path_to_root(target)
        up_s = self.path_to_root(source)
        common = next(f for f in up_s if f in set(up_t))
        T_common_from_source = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
        for frame in up_s[: up_s.index(common)]:
            T_common_from_source = self._edge_at(frame, times) @ T_common_from_source
        T_common_from_target = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
        for frame in up_t[: up_t.index(common)]:
            T_common_from_target = self._edge_at(frame, times) @ T_common_from_target
        out = invert_transform(T_common_from_target) @ T_common_from_source
        return out[0] if scalar else out

    def can_lookup(self, target: str, source: str, times_ns) -> np.ndarray:
        """Boolean ``(N,)``: which times a lookup between the frames would answer."""
        times = np.atleast_1d(np.asarray(times_ns, dtype=np.int64))
        span = self.chain_span(target, source)
        if span is None:
            return np.ones(times.shape, dtype=bool)
        return (times >= span[0]) & (times <= span[1])
