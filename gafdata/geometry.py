"""Rigid-body and camera geometry in the project's one convention (numpy).

Conventions (see ``docs/architecture.md``):

- Camera axes are OpenCV's: x right, y down, z forward. ``K`` is 3x3 in pixels.
- Extrinsics are ``T_cam_from_world`` (4x4): ``p_cam = T_cam_from_world @ p_world``.
- Quaternions are ``(x, y, z, w)``. ROS messages already use this order; PyBullet does too.
- Everything here accepts a leading batch shape ``(...)`` and is vectorised.

OpenGL view and projection matrices (as PyBullet hands them out) are converted to ours in one place,
:mod:`gafsim.opengl`.

:mod:`gafmodel.geometry` holds the torch twins (same names, same results within float precision,
``tests/test_geometry_twins.py``). They differ on purpose in one place: a zero quaternion (norm below
:data:`QUAT_EPS`) raises here, where it is a broken recording to report, and stays finite there, where a
check would synchronise the device on every call of the model.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

#: A quaternion of norm below this has no direction (both twins).
QUAT_EPS = 1e-12
#: Below this ``sin(theta)`` between two quaternions, :func:`quat_slerp` interpolates linearly (both twins).
SLERP_EPS = 1e-8


def normalize_quat(q_xyzw: ArrayLike) -> Array:
    """Unit quaternion(s) ``(..., 4)`` x, y, z, w; raises ValueError on a zero quaternion (norm below
    :data:`QUAT_EPS`; the torch twin returns it divided by ``QUAT_EPS`` instead)."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < QUAT_EPS):
        raise ValueError("zero-length quaternion cannot be normalised")
    return q / n


def quat_to_matrix(q_xyzw: ArrayLike) -> Array:
    """Rotation matrices ``(..., 3, 3)`` from quaternions ``(..., 4)`` x, y, z, w (normalised first)."""
    x, y, z, w = np.moveaxis(normalize_quat(q_xyzw), -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    R = np.stack(
        [
            1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
            2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
            2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
        ],
        axis=-1,
    )  # fmt: skip
    return R.reshape(*R.shape[:-1], 3, 3)


def matrix_to_quat(R: ArrayLike) -> Array:
    """Quaternions ``(..., 4)`` x, y, z, w with ``w >= 0`` from rotation matrices ``(..., 3, 3)``."""
    R = np.asarray(R, dtype=np.float64)
    m = R.reshape(-1, 3, 3)
    out = np.empty((m.shape[0], 4))
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    # Pick the numerically largest of w, x, y, z per matrix (Shepperd's method).
    cand = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=-1)
    k = np.argmax(cand, axis=-1)
    for i in range(m.shape[0]):
        a = m[i]
        if k[i] == 0:
            s = np.sqrt(max(tr[i] + 1.0, 1e-12)) * 2
            out[i] = [(a[2, 1] - a[1, 2]) / s, (a[0, 2] - a[2, 0]) / s, (a[1, 0] - a[0, 1]) / s, s / 4]
        elif k[i] == 1:
            s = np.sqrt(max(1.0 + a[0, 0] - a[1, 1] - a[2, 2], 1e-12)) * 2
            out[i] = [s / 4, (a[0, 1] + a[1, 0]) / s, (a[0, 2] + a[2, 0]) / s, (a[2, 1] - a[1, 2]) / s]
        elif k[i] == 2:
            s = np.sqrt(max(1.0 + a[1, 1] - a[0, 0] - a[2, 2], 1e-12)) * 2
            out[i] = [(a[0, 1] + a[1, 0]) / s, s / 4, (a[1, 2] + a[2, 1]) / s, (a[0, 2] - a[2, 0]) / s]
        else:
            s = np.sqrt(max(1.0 + a[2, 2] - a[0, 0] - a[1, 1], 1e-12)) * 2
            out[i] = [(a[0, 2] + a[2, 0]) / s, (a[1, 2] + a[2, 1]) / s, s / 4, (a[1, 0] - a[0, 1]) / s]
    out *= np.where(out[:, 3:4] < 0, -1.0, 1.0)
    out /= np.linalg.norm(out, axis=-1, keepdims=True)
    return out.reshape(*R.shape[:-2], 4)


def quat_multiply(q1_xyzw: ArrayLike, q2_xyzw: ArrayLike) -> Array:
    """Hamilton product ``q1 * q2`` (rotate by q2, then by q1), shapes broadcast ``(..., 4)``."""
    x1, y1, z1, w1 = np.moveaxis(np.asarray(q1_xyzw, dtype=np.float64), -1, 0)
    x2, y2, z2, w2 = np.moveaxis(np.asarray(q2_xyzw, dtype=np.float64), -1, 0)
    return np.stack(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ],
        axis=-1,
    )


def quat_slerp(q0_xyzw: ArrayLike, q1_xyzw: ArrayLike, fraction: ArrayLike) -> Array:
    """Spherical linear interpolation along the shorter arc; ``fraction`` 0 gives q0, 1 gives q1."""
    q0 = normalize_quat(q0_xyzw)
    q1 = normalize_quat(q1_xyzw)
    f = np.asarray(fraction, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    theta = np.arccos(dot)
    sin_theta = np.sin(theta)
    small = sin_theta < SLERP_EPS
    safe = np.where(small, 1.0, sin_theta)
    w0 = np.where(small, 1.0 - f, np.sin((1.0 - f) * theta) / safe)
    w1 = np.where(small, f, np.sin(f * theta) / safe)
    return normalize_quat(w0 * q0 + w1 * q1)


def rotvec_to_matrix(rotvec: ArrayLike) -> Array:
    """Rotation matrices ``(..., 3, 3)`` from rotation vectors ``(..., 3)`` (axis * angle, rad)."""
    r = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    half = angle / 2
    scale = np.where(angle < 1e-12, 0.5, np.sin(half) / np.where(angle < 1e-12, 1.0, angle))
    q = np.concatenate([r * scale, np.cos(half)], axis=-1)
    return quat_to_matrix(q)


def matrix_to_rotvec(R: ArrayLike) -> Array:
    """Rotation vectors ``(..., 3)`` (axis * angle, angle in [0, pi]) from matrices ``(..., 3, 3)``."""
    q = matrix_to_quat(R)
    xyz, w = q[..., :3], np.clip(q[..., 3:], -1.0, 1.0)
    s = np.linalg.norm(xyz, axis=-1, keepdims=True)
    angle = 2 * np.arctan2(s, w)
    return np.where(s < 1e-12, 2 * xyz, xyz / np.where(s < 1e-12, 1.0, s) * angle)


def make_transform(R: ArrayLike | None = None, t: ArrayLike | None = None) -> Array:
    """4x4 rigid transforms ``(..., 4, 4)`` from rotations ``(..., 3, 3)`` and translations ``(..., 3)``."""
    R_ = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
    t_ = np.zeros(3) if t is None else np.asarray(t, dtype=np.float64)
    batch = np.broadcast_shapes(R_.shape[:-2], t_.shape[:-1])
    T = np.zeros((*batch, 4, 4))
    T[..., :3, :3] = R_
    T[..., :3, 3] = t_
    T[..., 3, 3] = 1.0
    return T


def pose_to_matrix(position: ArrayLike, quat_xyzw: ArrayLike) -> Array:
    """``T_parent_from_child`` ``(..., 4, 4)`` from a position ``(..., 3)`` and a quaternion ``(..., 4)``."""
    return make_transform(quat_to_matrix(quat_xyzw), position)


def matrix_to_pose(T: ArrayLike) -> tuple[Array, Array]:
    """Position ``(..., 3)`` and quaternion ``(..., 4)`` x, y, z, w of rigid transforms ``(..., 4, 4)``."""
    T = np.asarray(T, dtype=np.float64)
    return T[..., :3, 3].copy(), matrix_to_quat(T[..., :3, :3])


def invert_transform(T: ArrayLike) -> Array:
    """Inverse of rigid transforms ``(..., 4, 4)`` (uses the rotation's transpose)."""
    T = np.asarray(T, dtype=np.float64)
    R = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_transform(R, -np.einsum("...ij,...j->...i", R, T[..., :3, 3]))


def transform_points(T: ArrayLike, p: ArrayLike) -> Array:
    """Apply ``T (..., 4, 4)`` to points ``(..., N, 3)``; returns ``(..., N, 3)``."""
    T = np.asarray(T, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64)
    return np.einsum("...ij,...nj->...ni", T[..., :3, :3], p) + T[..., None, :3, 3]


def project_points(K: ArrayLike, T_cam_from_world: ArrayLike, p_world: ArrayLike) -> tuple[Array, Array]:
    """Pixel coordinates ``(..., N, 2)`` and camera depth ``(..., N)`` of world points ``(..., N, 3)``.

    Pixel centres sit at integer coordinates. Points behind the camera get depth <= 0; their pixel
    coordinates are meaningless and callers must mask them.
    """
    p_cam = transform_points(T_cam_from_world, p_world)
    z = p_cam[..., 2]
    uvw = np.einsum("...ij,...nj->...ni", np.asarray(K, dtype=np.float64), p_cam)
    safe = np.where(np.abs(z) < 1e-12, 1e-12, z)
    return uvw[..., :2] / safe[..., None], z


def is_rigid(T: ArrayLike, atol: float = 1e-4) -> bool:
    """True when ``T (4, 4)`` has an orthonormal, right-handed rotation and a ``[0, 0, 0, 1]`` last row."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[..., :3, :3]
    eye = np.broadcast_to(np.eye(3), R.shape)
    ok_orth = np.allclose(np.einsum("...ji,...jk->...ik", R, R), eye, atol=atol)
    ok_det = np.allclose(np.linalg.det(R), 1.0, atol=atol)
    ok_row = np.allclose(T[..., 3, :], [0, 0, 0, 1], atol=atol)
    return bool(ok_orth and ok_det and ok_row)


def intrinsics(fx: float, fy: float, cx: float, cy: float, skew: float = 0.0) -> Array:
    """The 3x3 pixel intrinsics matrix ``[[fx, skew, cx], [0, fy, cy], [0, 0, 1]]``."""
    return np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
