"""Offline time synchronisation of cameras and robot signals (all times integer nanoseconds).

- :func:`effective_stamps`: ``header.stamp``, with the receive time only where a stamp is zero.
- :func:`synchronise`: resample a reference camera to the output fps, match every other camera to
  the nearest stamp within the slop, drop sets that do not match (no image is ever repeated), and
  record the per-frame sync error.
- :func:`interpolate`, :func:`interpolate_poses`, :func:`hold`: continuous signals (joints,
  end-effector pose, SLERP for rotations) and discrete ones (zero-order hold) at the frame times.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from gafdata.geometry import matrix_to_pose, pose_to_matrix, quat_slerp

__all__ = [
    "SyncResult",
    "effective_stamps",
    "error_summary",
    "hold",
    "interpolate",
    "interpolate_poses",
    "overlap_hint",
    "synchronise",
]


def effective_stamps(header_ns: np.ndarray, receive_ns: np.ndarray) -> tuple[np.ndarray, int]:
    """``(stamps (N,), number of zero header stamps replaced by the receive time)``."""
    header_ns = np.asarray(header_ns, dtype=np.int64)
    receive_ns = np.asarray(receive_ns, dtype=np.int64)
    zero = header_ns == 0
    return np.where(zero, receive_ns, header_ns), int(zero.sum())


@dataclass
class SyncResult:
    """Matched frame sets, one row per output frame.

    ``indices[cam] (F,)``: index into that camera's stamp array; ``stamps[cam] (F,)`` ns;
    ``times (F,)``: the reference camera's stamp of each frame (the frame time); ``errors (F,)``:
    the largest ``|stamp_cam - stamp_ref|`` of the set, s. ``dropped`` counts grid slots left out, by
    reason.
    """

    reference: str
    indices: dict[str, np.ndarray]
    stamps: dict[str, np.ndarray]
    times: np.ndarray
    errors: np.ndarray
    dropped: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.times.shape[0])

    def select(self, keep: np.ndarray, reason: str | None = None) -> SyncResult:
        """The subset of frames where ``keep (F,)`` is true; counts the others under ``reason``."""
        keep = np.asarray(keep, dtype=bool)
        dropped = dict(self.dropped)
        if reason and (~keep).any():
            dropped[reason] = dropped.get(reason, 0) + int((~keep).sum())
        return SyncResult(
            self.reference,
            {c: i[keep] for c, i in self.indices.items()},
            {c: s[keep] for c, s in self.stamps.items()},
            self.times[keep],
            self.errors[keep],
            dropped,
        )


def _nearest(sorted_stamps: np.ndarray, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest sorted stamp for each query, and the absolute distance (ns)."""
    i = np.clip(np.searchsorted(sorted_stamps, query), 1, max(1, sorted_stamps.size - 1))
    if sorted_stamps.size == 1:
        i0 = np.zeros_like(query)
        return i0, np.abs(sorted_stamps[i0] - query)
    left = sorted_stamps[i - 1]
    right = sorted_stamps[i]
    use_left = np.abs(query - left) <= np.abs(right - query)
    idx = np.where(use_left, i - 1, i)
    return idx, np.abs(sorted_stamps[idx] - query)


# A keyword signature: shares only its shape with gafmodel.world_model's forward; nothing to share.
def synchronise(
    stamps: Mapping[str, np.ndarray],
    reference: str,
    fps: float,
    slop_ns: int | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
) -> SyncResult:
    """Match cameras into frame sets at ``fps`` (see module docstring).

    stamps: per camera, ``(N_cam,)`` stamps in ns (any order); reference: the camera whose frames set
    the output times; slop_ns: the largest tolerated distance (default half a frame period), used both
    for the reference frame to its grid slot and for each other camera to the reference frame.
    """
    period = 1e9 / float(fps)
    slop = int(period / 2) if slop_ns is None else int(slop_ns)
    order = {c: np.argsort(np.asarray(s, dtype=np.int64), kind="stable") for c, s in stamps.items()}
    sorted_st = {c: np.asarray(stamps[c], dtype=np.int64)[order[c]] for c in stamps}
    cams = list(stamps)
    if any(s.size == 0 for s in sorted_st.values()) or reference not in stamps:
        return _no_frames(reference, cams, "no images")
    lo = max(int(s[0]) for s in sorted_st.values())
    hi = min(int(s[-1]) for s in sorted_st.values())
    if start_ns is not None:
        lo = max(lo, int(start_ns))
    if end_ns is not None:
        hi = min(hi, int(end_ns))
    if hi < lo:
        return _no_frames(reference, cams, "cameras do not overlap in time")
    dropped: dict[str, int] = {}
    ridx = _reference_frames(sorted_st[reference], reference, lo, hi, period, slop, end_ns, dropped)
    times = sorted_st[reference][ridx]
    indices = {reference: ridx}
    errors = np.zeros(times.shape[0])
    ok = np.ones(times.shape[0], dtype=bool)
    for cam in cams:
        if cam == reference:
            continue
        ci, cd = _nearest(sorted_st[cam], times)
        miss = cd > slop
        if miss.any():
            dropped[f"no {cam} frame within the slop"] = int((miss & ok).sum())
        ok &= ~miss
        indices[cam] = ci
        errors = np.maximum(errors, cd / 1e9)
    for cam in cams:
        if cam != reference:
            _drop_repeats(cam, np.abs(sorted_st[cam][indices[cam]] - times), indices[cam], ok, dropped)
    result_idx = {c: order[c][indices[c][ok]] for c in cams}
    return SyncResult(
        reference=reference,
        indices=result_idx,
        stamps={c: np.asarray(stamps[c], dtype=np.int64)[result_idx[c]] for c in cams},
        times=times[ok],
        errors=errors[ok],
        dropped=dropped,
    )


def _no_frames(reference: str, cams: list[str], reason: str) -> SyncResult:
    """An empty result: no frame set, for ``reason``."""
    empty = {c: np.zeros(0, np.int64) for c in cams}
    return SyncResult(reference, empty, dict(empty), np.zeros(0, np.int64), np.zeros(0), {reason: 1})


def _reference_frames(
    ref: np.ndarray,
    reference: str,
    lo: int,
    hi: int,
    period: float,
    slop: int,
    end_ns: int | None,
    dropped: dict[str, int],
) -> np.ndarray:
    """Indices into the sorted reference stamps ``ref (N,)`` ns of the frames nearest each slot of the
    output grid over ``[lo, hi]`` ns, within the slop and never one frame twice; counts the slots left
    out in ``dropped``, by reason."""
    # One slot past ``hi``: under jitter or skew the span is a little shorter than the reference frames'
    # spacing, and the last reference frame lies within the slop of that slot. It is kept when it is a new
    # frame inside the signals' span (``end_ns``).
    n_slots = int(np.floor((hi - lo) / period)) + 2
    grid = lo + np.round(np.arange(n_slots) * period).astype(np.int64)
    ridx, rdist = _nearest(ref, grid)
    last_ok = (
        rdist[-1] <= slop
        and (ridx.size < 2 or ridx[-1] != ridx[-2])
        and (end_ns is None or ref[ridx[-1]] <= int(end_ns))
    )
    if not last_ok:
        grid, ridx, rdist = grid[:-1], ridx[:-1], rdist[:-1]
    outside = int(np.count_nonzero((ref < grid[0] - slop) | (ref > grid[-1] + slop)))
    if outside:  # never candidates: before or after the time every camera and signal covers
        dropped[f"{reference} frames outside the time every camera and signal covers"] = outside
    keep = rdist <= slop
    if (~keep).any():
        dropped[f"no {reference} frame within the slop"] = int((~keep).sum())
    # Never repeat a reference image: a later slot that picks the same frame is dropped.
    first = np.ones_like(keep)
    first[1:] = ridx[1:] != ridx[:-1]
    rep = keep & ~first
    if rep.any():
        dropped["reference camera slower than the output fps"] = int(rep.sum())
    return ridx[keep & first]


def _drop_repeats(cam: str, dist: np.ndarray, ci: np.ndarray, ok: np.ndarray, dropped: dict[str, int]) -> None:
    """A non-reference image used by two neighbouring frame sets ``ok (F,)`` (its camera dropped a
    frame) is kept for the closer one (``dist (F,)`` ns to the frame time): the other set is dropped."""
    for k in np.nonzero(ok[1:] & ok[:-1] & (ci[1:] == ci[:-1]))[0]:
        loser = k if dist[k] > dist[k + 1] else k + 1
        if ok[loser]:
            ok[loser] = False
            reason = f"{cam} frame missing (would repeat an image)"
            dropped[reason] = dropped.get(reason, 0) + 1


def interpolate(times_ns: np.ndarray, values: np.ndarray, query_ns: np.ndarray) -> np.ndarray:
    """Linear interpolation ``(Q, D)`` of ``values (N, D)`` sampled at ``times_ns (N,)``; queries outside
    the samples take the end value (callers trim the frame range to the samples first)."""
    t = np.asarray(times_ns, dtype=np.int64)
    v = np.asarray(values, dtype=np.float64).reshape(t.shape[0], -1)
    order = np.argsort(t, kind="stable")
    t, v = t[order], v[order]
    q = np.asarray(query_ns, dtype=np.int64)
    tf = (t - t[0]).astype(np.float64)
    qf = (q - t[0]).astype(np.float64)
    return np.stack([np.interp(qf, tf, v[:, j]) for j in range(v.shape[1])], axis=-1)


def interpolate_poses(times_ns: np.ndarray, T: np.ndarray, query_ns: np.ndarray) -> np.ndarray:
    """Poses ``(Q, 4, 4)`` between samples ``T (N, 4, 4)``: linear translation, SLERP rotation;
    clamped at the ends."""
    t = np.asarray(times_ns, dtype=np.int64)
    order = np.argsort(t, kind="stable")
    t = t[order]
    pos, quat = matrix_to_pose(np.asarray(T)[order])
    q = np.clip(np.asarray(query_ns, dtype=np.int64), t[0], t[-1])
    if t.size == 1:
        return np.broadcast_to(pose_to_matrix(pos[0], quat[0]), (q.shape[0], 4, 4)).copy()
    i1 = np.clip(np.searchsorted(t, q, side="left"), 1, t.size - 1)
    i0 = i1 - 1
    frac = (q - t[i0]).astype(np.float64) / np.maximum(t[i1] - t[i0], 1).astype(np.float64)
    p = pos[i0] + frac[:, None] * (pos[i1] - pos[i0])
    r = quat_slerp(quat[i0], quat[i1], frac)
    return pose_to_matrix(p, r)


def hold(times_ns: np.ndarray, values: np.ndarray, query_ns: np.ndarray) -> tuple[np.ndarray, int]:
    """Zero-order hold: the last sample at or before each query, ``(Q, D)``; queries before the first
    sample take the first one (returned count of those)."""
    t = np.asarray(times_ns, dtype=np.int64)
    v = np.asarray(values, dtype=np.float64).reshape(t.shape[0], -1)
    order = np.argsort(t, kind="stable")
    t, v = t[order], v[order]
    q = np.asarray(query_ns, dtype=np.int64)
    i = np.searchsorted(t, q, side="right") - 1
    before = int((i < 0).sum())
    return v[np.clip(i, 0, None)], before


def error_summary(errors_s: np.ndarray) -> dict[str, float]:
    """Distribution of per-frame sync errors (s): mean, median, p95, max."""
    e = np.asarray(errors_s, dtype=np.float64)
    if e.size == 0:
        return {"mean": 0.0, "median": 0.0, "p95": 0.0, "max": 0.0}
    return {
        "mean": float(e.mean()),
        "median": float(np.median(e)),
        "p95": float(np.percentile(e, 95)),
        "max": float(e.max()),
    }


def overlap_hint(
    stamps: Mapping[str, np.ndarray], reference: str, offsets_ns: Mapping[str, int] | None = None
) -> str:
    """For cameras whose stamp spans do not overlap the reference camera's: the measured offset of
    each (its first stamp minus the reference's, s) and the ``time_offset`` (s) that would align their
    starts, given the ``offsets_ns`` already added to ``stamps``; ``""`` when every camera overlaps."""
    ref = np.asarray(stamps.get(reference, ()), dtype=np.int64)
    if ref.size == 0:
        return ""
    parts = []
    for cam, st in stamps.items():
        st = np.asarray(st, dtype=np.int64)
        if cam == reference or st.size == 0:
            continue
        if st.max() < ref.min() or st.min() > ref.max():
            offset_ns = int(st.min()) - int(ref.min())
            fix_s = (int((offsets_ns or {}).get(cam, 0)) - offset_ns) / 1e9
            parts.append(
                f"camera {cam} starts {offset_ns / 1e9:+.3f} s from {reference} (no common time); "
                f"set cameras.{cam}.time_offset: {fix_s:.3f} to align their starts"
            )
    return "; ".join(parts)
