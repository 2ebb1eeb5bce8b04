"""The init action: the gripper's rigid motion read off the current and future Gaussians.

GAF knows its correspondences (Gaussian k now at ``mu_k``, later at ``mu_k + delta_mu_k``), so the
gripper's transform has a closed form: weighted Kabsch / Umeyama without scale
(:func:`rigid_transform`, weights from opacity). Open3D ICP (:func:`icp`) is the option for point sets
whose correspondences are not trusted. :func:`interpolate_poses` turns the fitted end pose into
``n_steps`` absolute end-effector targets (linear position, SLERP rotation).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from torch import Tensor

from gafmodel.geometry import make_transform, matrix_to_quat, quat_slerp, quat_to_matrix, transform_points
from gafmodel.world_model import Gaussians


def _as_tensor(x: Tensor | np.ndarray) -> tuple[Tensor, bool]:
    if isinstance(x, np.ndarray):
        return torch.from_numpy(x), True
    return x, False


def rigid_transform(
    src: Tensor | np.ndarray, dst: Tensor | np.ndarray, weights: Tensor | np.ndarray | None = None
) -> Tensor | np.ndarray:
    """The rigid ``T_dst_from_src (..., 4, 4)`` minimising ``sum_k w_k |T src_k - dst_k|^2``.

    ``src``, ``dst``: corresponding points ``(..., N, 3)``; ``weights``: ``(..., N)`` >= 0 (None: all 1;
    zero weights drop points, which lets a batch hold sets of different sizes). Weighted Kabsch /
    Umeyama without scale, computed in float64, with the reflection fix (``det R = +1``). Numpy in ->
    numpy out. Raises ValueError when a set has fewer than 3 points of positive weight.
    """
    src_t, is_np = _as_tensor(src)
    dst_t, _ = _as_tensor(dst)
    if src_t.shape != dst_t.shape or src_t.shape[-1] != 3 or src_t.dim() < 2:
        raise ValueError(f"src and dst must be matching (..., N, 3) point sets, got {tuple(src_t.shape)} "
                         f"and {tuple(dst_t.shape)}")  # fmt: skip
    out_dtype = src_t.dtype
    s, d = src_t.double(), dst_t.double()
    if weights is None:
        w = torch.ones(s.shape[:-1], dtype=torch.float64, device=s.device)
    else:
        w = _as_tensor(weights)[0].to(device=s.device, dtype=torch.float64)
        if w.shape != s.shape[:-1]:
            raise ValueError(f"weights must be {tuple(s.shape[:-1])}, got {tuple(w.shape)}")
        if (w < 0).any() or not torch.isfinite(w).all():
            raise ValueError("weights must be finite and >= 0")
    n_pos = (w > 0).sum(-1)
    if (n_pos < 3).any():
        raise ValueError(
            f"rigid_transform needs at least 3 points of positive weight per set, got {n_pos.min().item()}"
        )
    wsum = w.sum(-1, keepdim=True)
    wn = (w / wsum)[..., None]  # (..., N, 1)
    cs = (wn * s).sum(-2)  # (..., 3)
    cd = (wn * d).sum(-2)
    H = (wn * (s - cs[..., None, :])).transpose(-1, -2) @ (d - cd[..., None, :])  # (..., 3, 3)
    U, _, Vh = torch.linalg.svd(H)
    V = Vh.transpose(-1, -2)
    sign = torch.sign(torch.linalg.det(V @ U.transpose(-1, -2)))
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    D = torch.diag_embed(torch.stack([torch.ones_like(sign), torch.ones_like(sign), sign], dim=-1))
    R = V @ D @ U.transpose(-1, -2)
    t = cd - (R @ cs[..., None])[..., 0]
    T = make_transform(R, t).to(out_dtype if out_dtype.is_floating_point else torch.float64)
    return T.numpy() if is_np else T


def icp(
    src: Tensor | np.ndarray,
    dst: Tensor | np.ndarray,
    method: Literal["point_to_point", "point_to_plane"] = "point_to_point",
    init: Tensor | np.ndarray | None = None,
    max_correspondence_distance: float = 0.02,
    max_iterations: int = 50,
    normal_radius: float = 0.01,
) -> Tensor | np.ndarray:
    """``T_dst_from_src (4, 4)`` by Open3D ICP, for point sets ``(N, 3)``, ``(M, 3)`` without known pairs.

    ``init``: a starting ``T_dst_from_src`` (None: identity); ``max_correspondence_distance`` (m);
    point-to-plane estimates the target's normals within ``normal_radius`` (m). Numpy in -> numpy out.
    """
    try:
        import open3d as o3d
    except ImportError as exc:  # pragma: no cover - open3d is a project dependency
        raise ImportError("icp needs open3d (pip install open3d)") from exc
    src_t, is_np = _as_tensor(src)
    dst_t, _ = _as_tensor(dst)
    if src_t.dim() != 2 or dst_t.dim() != 2 or src_t.shape[-1] != 3 or dst_t.shape[-1] != 3:
        raise ValueError("icp takes unbatched point sets (N, 3) and (M, 3)")
    if method not in ("point_to_point", "point_to_plane"):
        raise ValueError(f"icp method must be 'point_to_point' or 'point_to_plane', got {method!r}")
    reg = o3d.pipelines.registration
    p_src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src_t.detach().cpu().double().numpy()))
    p_dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(dst_t.detach().cpu().double().numpy()))
    if method == "point_to_plane":
        p_dst.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=normal_radius, max_nn=30))
        estimation = reg.TransformationEstimationPointToPlane()
    else:
        estimation = reg.TransformationEstimationPointToPoint()
    T0 = np.eye(4) if init is None else np.asarray(_as_tensor(init)[0].detach().cpu().double().numpy())
    result = reg.registration_icp(
        p_src, p_dst, max_correspondence_distance, T0, estimation,
        reg.ICPConvergenceCriteria(max_iteration=max_iterations),
    )  # fmt: skip
    T = np.array(result.transformation, dtype=np.float64)
    return T if is_np else torch.from_numpy(T).to(src_t.dtype if src_t.is_floating_point() else torch.float64)


def interpolate_poses(T_start: Tensor, T_end: Tensor, n_steps: int) -> Tensor:
    """``n_steps`` poses ``(..., n_steps, 4, 4)`` from ``T_start (..., 4, 4)`` to ``T_end (..., 4, 4)``.

    Step k sits at fraction ``(k + 1) / n_steps``: linear in position, SLERP in rotation; the last step
    is ``T_end`` exactly. The start pose itself is not among the steps (it is where the robot is).
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    f = torch.arange(1, n_steps + 1, dtype=T_start.dtype, device=T_start.device) / n_steps
    return interpolate_pose_at(T_start, T_end, f)


def interpolate_pose_at(T_start: Tensor, T_end: Tensor, fractions: Tensor) -> Tensor:
    """Poses ``(..., F, 4, 4)`` at ``fractions (F,)`` between ``T_start`` and ``T_end`` (``(..., 4, 4)``).

    Fraction 0 returns ``T_start`` and 1 returns ``T_end`` bit for bit; in between, position is linear
    and rotation follows the shorter SLERP arc (always a proper rotation).
    """
    batch = torch.broadcast_shapes(T_start.shape[:-2], T_end.shape[:-2])
    Ts, Te = T_start.expand(*batch, 4, 4), T_end.expand(*batch, 4, 4)
    F_ = fractions.shape[0]
    f = fractions.to(Ts.dtype).reshape(*([1] * len(batch)), F_)  # (..., F)
    q0 = matrix_to_quat(Ts[..., :3, :3])[..., None, :].expand(*batch, F_, 4)
    q1 = matrix_to_quat(Te[..., :3, :3])[..., None, :].expand(*batch, F_, 4)
    R = quat_to_matrix(quat_slerp(q0, q1, f.expand(*batch, F_)))
    p = Ts[..., None, :3, 3] * (1 - f[..., None]) + Te[..., None, :3, 3] * f[..., None]
    out = make_transform(R, p)
    at0 = (f == 0)[..., None, None]
    at1 = (f == 1)[..., None, None]
    out = torch.where(at0, Ts[..., None, :, :], out)
    return torch.where(at1, Te[..., None, :, :], out)


@dataclass
class GripperPoints:
    """Corresponding gripper points in one frame: ``now (B, N, 3)``, ``future (B, N, 3)``, ``weights (B, N)``.

    ``weights`` are the Gaussians' opacities inside the gripper mask and 0 outside it, so every batch
    element keeps all N points (different gripper sizes need no padding).
    """

    now: Tensor
    future: Tensor
    weights: Tensor

    def count(self) -> Tensor:
        """Gripper Gaussians per batch element, ``(B,)``."""
        return (self.weights > 0).sum(-1)


#: The fewest gripper Gaussians (of non-zero weight) a rigid fit of the gripper's motion takes: with fewer,
#: :func:`init_action` raises, and a policy holds still instead (``GafPolicy._init_action``).
MIN_GRIPPER_GAUSSIANS = 3


def gripper_gaussians(g: Gaussians, mask: Tensor) -> GripperPoints:
    """The Gaussians whose source pixel lies in the gripper ``mask (B, V, H, W)`` (bool).

    ``mask`` follows the model's flat index ``n = v * H * W + y * W + x``; at deployment it comes from
    the gripper mesh projected at the current end-effector pose. Points stay in ``g``'s frame.
    """
    B = g.batch_size
    if mask.shape != (B, g.n_views, g.height, g.width):
        raise ValueError(
            f"gripper mask must be (B, V, H, W) = {(B, g.n_views, g.height, g.width)}, "
            f"got {tuple(mask.shape)}"
        )
    m = mask.reshape(B, -1).to(g.opacities.dtype)
    return GripperPoints(now=g.means, future=g.means + g.delta_means, weights=g.opacities * m)


def init_action(
    gaussians: Gaussians,
    gripper_mask: Tensor,
    T_world_from_ee: Tensor,
    T_world_from_cam0: Tensor,
    n_steps: int = 8,
    method: Literal["kabsch", "icp_point_to_point", "icp_point_to_plane"] = "kabsch",
    min_points: int = MIN_GRIPPER_GAUSSIANS,
    icp_max_distance: float = 0.05,
) -> Tensor:
    """The init action: ``n_steps`` world-frame end-effector targets ``(B, n_steps, 4, 4)``.

    Args:
        gaussians: model output, in the first input camera's frame (``cam0``).
        gripper_mask: ``(B, V, H, W)`` bool, the gripper's pixels in the input views.
        T_world_from_ee: current end-effector pose ``(B, 4, 4)``.
        T_world_from_cam0: the first input camera's pose ``(B, 4, 4)`` (inverse of its extrinsics).
        n_steps: number of interpolated targets (paper: 8).
        method: ``kabsch`` (default: known correspondences, opacity weights) or Open3D ICP.
        min_points: fewer gripper Gaussians than this raise ValueError naming the batch element.
        icp_max_distance: ICP's correspondence distance (m); ICP starts from the identity, so it only
            suits motions smaller than this.

    The gripper's world-frame motion ``T_delta`` maps its current Gaussians onto their future copies;
    the final target is ``T_delta @ T_world_from_ee``, interpolated from ``T_world_from_ee``. With a
    gripper token (``gaussians.gripper_motion``, :mod:`gafmodel.gripper_motion`) ``T_delta`` is the
    token's motion itself: the fit on the hand's Gaussians returns it only where their gripper weight is 1.
    """
    pts = gripper_gaussians(gaussians, gripper_mask)
    counts = pts.count()
    need = max(min_points, MIN_GRIPPER_GAUSSIANS)
    if (counts < need).any():
        bad = int(torch.nonzero(counts < need)[0, 0])
        raise ValueError(
            f"batch element {bad}: only {int(counts[bad])} gripper Gaussians in the mask; "
            f"the init action needs at least {need} (is the gripper in view?)"
        )
    T_wc = T_world_from_cam0.to(torch.float64)
    now_w = transform_points(T_wc, pts.now.detach().double())
    fut_w = transform_points(T_wc, pts.future.detach().double())
    w = pts.weights.detach().double()
    if gaussians.gripper_motion is not None:
        T_delta = T_wc @ gaussians.gripper_motion.detach().double() @ torch.linalg.inv(T_wc)
    elif method == "kabsch":
        T_delta = rigid_transform(now_w, fut_w, w)
    else:
        icp_method = "point_to_plane" if method == "icp_point_to_plane" else "point_to_point"
        T_delta = torch.stack(
            [
                icp(  # type: ignore[misc]
                    now_w[b][w[b] > 0],
                    fut_w[b][w[b] > 0],
                    method=icp_method,
                    max_correspondence_distance=icp_max_distance,
                )
                for b in range(now_w.shape[0])
            ]
        )
    assert isinstance(T_delta, Tensor)
    T_ee = T_world_from_ee.to(torch.float64)
    T_end = T_delta @ T_ee
    return interpolate_poses(T_ee, T_end, n_steps).to(T_world_from_ee.dtype)


def predicted_opening(
    gaussians: Gaussians,
    part: Tensor,
    T_world_from_ee: Tensor,
    T_world_from_ee_future: Tensor,
    T_world_from_cam0: Tensor,
    opening: Tensor,
    min_points: int = 3,
) -> Tensor:
    """The gripper opening at t + dt ``(B,)`` in [0, 1], read off the fingers' future Gaussians.

    Args:
        gaussians: model output in cam0's frame.
        part: ``(B, V, H, W)`` int64 part id of each input pixel (:func:`gafmodel.gripper.render_gripper` at
            the current pose: 2 left finger, 3 right finger).
        T_world_from_ee, T_world_from_ee_future: ``(B, 4, 4)`` the current pose and the init action's end pose.
        T_world_from_cam0: ``(B, 4, 4)``.
        opening: ``(B,)`` the current opening in [0, 1].

    Each finger slides along the EE y axis (left +y, right -y; ``FINGER_MAX_TRAVEL`` m per unit of
    opening). The opacity-weighted mean y of a finger's Gaussians, now in the current EE frame and
    later (``mu + delta_mu``) in the future EE frame, gives its stroke; the opening changes by half the
    left stroke minus the right one. A sample with fewer than ``min_points`` Gaussians on either finger
    keeps its current opening. With a gripper token the opening change is the token's own
    (``gaussians.opening_change``).
    """
    from gafmodel.gripper import FINGER_MAX_TRAVEL, PART_LEFT, PART_RIGHT

    B = gaussians.batch_size
    if part.shape != (B, gaussians.n_views, gaussians.height, gaussians.width):
        raise ValueError(f"part must be (B, V, H, W), got {tuple(part.shape)}")
    if gaussians.opening_change is not None:
        change = gaussians.opening_change.detach().to(opening.device).double()
        return (opening.double() + change).clamp(0.0, 1.0).to(opening.dtype)
    p = part.reshape(B, -1)
    T_wc = T_world_from_cam0.double()
    now_ee = transform_points(torch.linalg.inv(T_world_from_ee.double()) @ T_wc, gaussians.means.detach().double())
    fut = (gaussians.means + gaussians.delta_means).detach().double()
    fut_ee = transform_points(torch.linalg.inv(T_world_from_ee_future.double()) @ T_wc, fut)
    w = gaussians.opacities.detach().double()
    strokes, ok = [], torch.ones(B, dtype=torch.bool, device=p.device)
    for pid in (PART_LEFT, PART_RIGHT):
        m = (p == pid).double() * w
        ok &= (p == pid).sum(-1) >= min_points
        den = m.sum(-1).clamp_min(1e-12)
        strokes.append(((fut_ee[..., 1] - now_ee[..., 1]) * m).sum(-1) / den)
    delta = (strokes[0] - strokes[1]) / 2 / FINGER_MAX_TRAVEL
    out = (opening.double() + delta).clamp(0.0, 1.0)
    return torch.where(ok, out, opening.double()).to(opening.dtype)
