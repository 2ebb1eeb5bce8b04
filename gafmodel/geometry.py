"""Torch twins of the rigid-body helpers in :mod:`gafdata.geometry` (same names, same meaning).

Conventions (``docs/architecture.md``): quaternions are ``(x, y, z, w)``; transforms are 4x4 and named
``T_<to>_from_<from>``; every function takes any leading batch shape ``(...)`` and is differentiable
(except where a branch picks a formula, as in :func:`matrix_to_quat`). Dtype and device follow the input.

The twins agree within float precision (``tests/test_geometry_twins.py``) and share the thresholds
:data:`QUAT_EPS` and :data:`SLERP_EPS`, with one deliberate difference: a zero quaternion stays finite
here (divided by ``QUAT_EPS``: a check would synchronise the device on every call), while the numpy twin
raises, since there it is a broken recording to report.
"""

from __future__ import annotations

import torch
from torch import Tensor

from gafdata.geometry import QUAT_EPS, SLERP_EPS
from gafdata.profile import split_pose8


def normalize_quat(q_xyzw: Tensor, eps: float = QUAT_EPS) -> Tensor:
    """Unit quaternions ``(..., 4)`` x, y, z, w (a zero quaternion stays finite: divided by ``eps``)."""
    return q_xyzw / q_xyzw.norm(dim=-1, keepdim=True).clamp_min(eps)


# Twin of gafdata.geometry.quat_to_matrix (numpy); tests/test_geometry_twins.py keeps them equal.
def quat_to_matrix(q_xyzw: Tensor) -> Tensor:
    """Rotation matrices ``(..., 3, 3)`` from quaternions ``(..., 4)`` x, y, z, w (normalised first)."""
    x, y, z, w = normalize_quat(q_xyzw).unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, wx, wy, wz = x * y, x * z, y * z, w * x, w * y, w * z
    R = torch.stack(
        [
            1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
            2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
            2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
        ],
        dim=-1,
    )  # fmt: skip
    return R.reshape(*R.shape[:-1], 3, 3)


def matrix_to_quat(R: Tensor) -> Tensor:
    """Quaternions ``(..., 4)`` x, y, z, w with ``w >= 0`` from rotation matrices ``(..., 3, 3)``.

    Shepperd's method, vectorised: all four candidate formulas are evaluated and the numerically
    best one (largest of w, x, y, z) is kept per matrix.
    """
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    s_w = 2 * torch.sqrt((1 + tr).clamp_min(1e-12))
    s_x = 2 * torch.sqrt((1 + m00 - m11 - m22).clamp_min(1e-12))
    s_y = 2 * torch.sqrt((1 + m11 - m00 - m22).clamp_min(1e-12))
    s_z = 2 * torch.sqrt((1 + m22 - m00 - m11).clamp_min(1e-12))
    cands = torch.stack(
        [
            torch.stack([(m21 - m12) / s_w, (m02 - m20) / s_w, (m10 - m01) / s_w, s_w / 4], -1),
            torch.stack([s_x / 4, (m01 + m10) / s_x, (m02 + m20) / s_x, (m21 - m12) / s_x], -1),
            torch.stack([(m01 + m10) / s_y, s_y / 4, (m12 + m21) / s_y, (m02 - m20) / s_y], -1),
            torch.stack([(m02 + m20) / s_z, (m12 + m21) / s_z, s_z / 4, (m10 - m01) / s_z], -1),
        ],
        dim=-2,
    )  # (..., 4 candidates, 4)
    k = torch.stack([tr, m00, m11, m22], dim=-1).argmax(dim=-1)
    q = torch.gather(cands, -2, k[..., None, None].expand(*k.shape, 1, 4)).squeeze(-2)
    q = torch.where(q[..., 3:4] < 0, -q, q)
    return normalize_quat(q)


# Twin of gafdata.geometry.quat_multiply (numpy); tests/test_geometry_twins.py keeps them equal.
def quat_multiply(q1_xyzw: Tensor, q2_xyzw: Tensor) -> Tensor:
    """Hamilton product ``q1 * q2`` (rotate by q2, then by q1), shapes broadcast ``(..., 4)``."""
    x1, y1, z1, w1 = q1_xyzw.unbind(-1)
    x2, y2, z2, w2 = q2_xyzw.unbind(-1)
    return torch.stack(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ],
        dim=-1,
    )


def quat_slerp(q0_xyzw: Tensor, q1_xyzw: Tensor, fraction: Tensor | float) -> Tensor:
    """Spherical linear interpolation along the shorter arc, ``(..., 4)``; fraction 0 -> q0, 1 -> q1.

    ``fraction`` broadcasts against the quaternions' batch shape (``(...)``, no trailing 4).
    """
    q0 = normalize_quat(q0_xyzw)
    q1 = normalize_quat(q1_xyzw)
    f = torch.as_tensor(fraction, dtype=q0.dtype, device=q0.device)[..., None]
    dot = (q0 * q1).sum(-1, keepdim=True)
    q1 = torch.where(dot < 0, -q1, q1)
    dot = dot.abs().clamp(max=1.0)
    theta = torch.arccos(dot)
    sin_theta = torch.sin(theta)
    small = sin_theta < SLERP_EPS
    safe = torch.where(small, torch.ones_like(sin_theta), sin_theta)
    w0 = torch.where(small, 1.0 - f, torch.sin((1.0 - f) * theta) / safe)
    w1 = torch.where(small, f, torch.sin(f * theta) / safe)
    return normalize_quat(w0 * q0 + w1 * q1)


def rotvec_to_matrix(rotvec: Tensor) -> Tensor:
    """Rotation matrices ``(..., 3, 3)`` from rotation vectors ``(..., 3)`` (axis * angle, rad)."""
    angle = rotvec.norm(dim=-1, keepdim=True)
    half = angle / 2
    small = angle < 1e-8
    # sin(a/2)/a -> 1/2 - a^2/48 near zero.
    scale = torch.where(small, 0.5 - angle**2 / 48, torch.sin(half) / torch.where(small, 1.0, angle))
    return quat_to_matrix(torch.cat([rotvec * scale, torch.cos(half)], dim=-1))


def matrix_to_rotvec(R: Tensor) -> Tensor:
    """Rotation vectors ``(..., 3)`` (axis * angle, angle in [0, pi]) from matrices ``(..., 3, 3)``."""
    q = matrix_to_quat(R)
    xyz, w = q[..., :3], q[..., 3:].clamp(-1.0, 1.0)
    s = xyz.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(s, w)
    small = s < 1e-8
    return torch.where(small, 2 * xyz, xyz / torch.where(small, 1.0, s) * angle)


def make_transform(R: Tensor | None = None, t: Tensor | None = None) -> Tensor:
    """4x4 rigid transforms ``(..., 4, 4)`` from rotations ``(..., 3, 3)`` and translations ``(..., 3)``."""
    if R is None and t is None:
        return torch.eye(4)
    ref = R if R is not None else t
    assert ref is not None
    R_ = torch.eye(3, dtype=ref.dtype, device=ref.device) if R is None else R
    t_ = torch.zeros(3, dtype=ref.dtype, device=ref.device) if t is None else t
    batch = torch.broadcast_shapes(R_.shape[:-2], t_.shape[:-1])
    top = torch.cat([R_.expand(*batch, 3, 3), t_.expand(*batch, 3)[..., None]], dim=-1)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=ref.dtype, device=ref.device).expand(*batch, 1, 4)
    return torch.cat([top, bottom], dim=-2)


def pose_to_matrix(position: Tensor, quat_xyzw: Tensor) -> Tensor:
    """``T_parent_from_child`` ``(..., 4, 4)`` from a position ``(..., 3)`` and a quaternion ``(..., 4)``."""
    return make_transform(quat_to_matrix(quat_xyzw), position)


def pose8_to_matrix(pose8: Tensor) -> tuple[Tensor, Tensor]:
    """``T_world_from_ee (..., 4, 4)`` and opening ``(...)`` of 8-d poses ``(..., 8)``
    (:data:`gafdata.profile.POSE_NAMES`; the numpy twin is :func:`gafdata.profile.pose8_to_matrix`)."""
    position, quat_xyzw, opening = split_pose8(pose8)
    return pose_to_matrix(position, quat_xyzw), opening


def pose8_from_matrix(T_world_from_ee: Tensor, opening: Tensor) -> Tensor:
    """8-d poses ``(..., 8)`` (dtype of ``T``) of ``T_world_from_ee (..., 4, 4)`` and openings ``(...)``
    (quaternion with ``w >= 0``; the numpy twin is :func:`gafdata.profile.pose8_from_matrix`)."""
    position, quat_xyzw = matrix_to_pose(T_world_from_ee)
    return torch.cat([position, quat_xyzw, opening[..., None].to(position.dtype)], dim=-1)


def matrix_to_pose(T: Tensor) -> tuple[Tensor, Tensor]:
    """Position ``(..., 3)`` and quaternion ``(..., 4)`` x, y, z, w of rigid transforms ``(..., 4, 4)``."""
    return T[..., :3, 3], matrix_to_quat(T[..., :3, :3])


def invert_transform(T: Tensor) -> Tensor:
    """Inverse of rigid transforms ``(..., 4, 4)`` (uses the rotation's transpose)."""
    R_inv = T[..., :3, :3].transpose(-1, -2)
    return make_transform(R_inv, -(R_inv @ T[..., :3, 3:4])[..., 0])


def transform_points(T: Tensor, p: Tensor) -> Tensor:
    """Apply ``T (..., 4, 4)`` to points ``(..., N, 3)``; returns ``(..., N, 3)``."""
    return p @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]


def rotate_vectors(T_or_R: Tensor, v: Tensor) -> Tensor:
    """Rotate direction vectors ``(..., N, 3)`` by the rotation part of ``(..., 4, 4)`` or ``(..., 3, 3)``."""
    return v @ T_or_R[..., :3, :3].transpose(-1, -2)


def rotation_angle(R: Tensor) -> Tensor:
    """Angle (rad) of rotation matrices ``(..., 3, 3)``, robust near 0 and pi."""
    return matrix_to_rotvec(R).norm(dim=-1)


def look_at(eye: Tensor, target: Tensor, up: Tensor | None = None) -> Tensor:
    """``T_cam_from_world (4, 4)`` of an OpenCV camera at ``eye (3,)`` looking at ``target (3,)`` (world
    units), its image's up along ``up (3,)`` (default world +z), in ``eye``'s dtype."""
    up_ = torch.tensor([0.0, 0.0, 1.0], dtype=eye.dtype) if up is None else up
    z = (target - eye) / (target - eye).norm()
    x = torch.linalg.cross(z, up_)
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    return invert_transform(make_transform(torch.stack([x, y, z], dim=1), eye))
