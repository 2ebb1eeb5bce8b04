"""Init action: weighted Kabsch, ICP, pose interpolation and the gripper-Gaussian pipeline."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gafdata import geometry as npgeo
from gafmodel import geometry as geo
from gafmodel.init_action import (
    gripper_gaussians,
    icp,
    init_action,
    interpolate_pose_at,
    interpolate_poses,
    rigid_transform,
)
from gafmodel.world_model import Gaussians


def random_T(
    gen: torch.Generator, batch: tuple[int, ...] = (), max_angle: float = math.pi, max_t: float = 0.5
):
    axis = torch.randn(*batch, 3, generator=gen, dtype=torch.float64)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    angle = torch.rand(*batch, 1, generator=gen, dtype=torch.float64) * max_angle
    t = (torch.rand(*batch, 3, generator=gen, dtype=torch.float64) * 2 - 1) * max_t
    return geo.make_transform(geo.rotvec_to_matrix(axis * angle), t)


def errors(
    T_est: torch.Tensor, T_true: torch.Tensor, at: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotation error (deg) and translation error (mm) of the point ``at (..., 3)`` (default: origin).

    Measuring translation at the gripper (the cloud's centroid) keeps the rotation error's lever arm to
    a far-away frame origin out of the translation figure.
    """
    dR = T_est[..., :3, :3] @ T_true[..., :3, :3].transpose(-1, -2)
    p = torch.zeros((*T_est.shape[:-2], 1, 3), dtype=T_est.dtype) if at is None else at[..., None, :]
    dp = geo.transform_points(T_est, p) - geo.transform_points(T_true, p)
    return torch.rad2deg(geo.rotation_angle(dR)), dp[..., 0, :].norm(dim=-1) * 1e3


def gripper_cloud(gen: torch.Generator, n: int, batch: int) -> torch.Tensor:
    """Points roughly the size of a Panda hand (20 x 6 x 10 cm box), ``(batch, n, 3)`` m."""
    u = torch.rand(batch, n, 3, generator=gen, dtype=torch.float64) - 0.5
    return u * torch.tensor([0.20, 0.06, 0.10], dtype=torch.float64) + torch.tensor([0.4, 0.0, 0.3])


def test_kabsch_noise_and_downweighted_outliers_batched() -> None:
    gen = torch.Generator().manual_seed(0)
    # The statistical floor of the rotation error is about sigma / sqrt(N * extent^2): for 2 mm noise on
    # this hand-sized box it is 0.06 / sqrt(N) rad per axis, so 0.1 deg needs N in the ten thousands.
    B, N = 8, 20000
    T_true = random_T(gen, (B,))
    src = gripper_cloud(gen, N, B)
    dst = geo.transform_points(T_true, src) + torch.randn(B, N, 3, generator=gen, dtype=torch.float64) * 0.002
    # 5% outliers: their targets are replaced by points up to 10 cm away; they get a low weight, as
    # low-opacity Gaussians do (opacity weights are what init_action passes).
    n_out = N // 20
    idx = torch.stack([torch.randperm(N, generator=gen)[:n_out] for _ in range(B)])
    junk = (
        dst.gather(1, idx[..., None].expand(-1, -1, 3))
        + (torch.rand(B, n_out, 3, generator=gen, dtype=torch.float64) * 2 - 1) * 0.1
    )
    dst.scatter_(1, idx[..., None].expand(-1, -1, 3), junk)
    w = torch.ones(B, N, dtype=torch.float64)
    w.scatter_(1, idx, 1e-3)
    T_est = rigid_transform(src, dst, w)
    assert T_est.shape == (B, 4, 4)
    rot_deg, trans_mm = errors(T_est, T_true, at=src.mean(1))
    assert rot_deg.max() < 0.1, rot_deg.max()
    assert trans_mm.max() < 0.1, trans_mm.max()
    # The same outliers at full weight do bias the fit: the weights are what makes it robust.
    _, trans_u = errors(rigid_transform(src, dst), T_true, at=src.mean(1))
    assert trans_u.max() > trans_mm.max()
    # Batched == one at a time.
    single = torch.stack([rigid_transform(src[b], dst[b], w[b]) for b in range(B)])
    torch.testing.assert_close(single, T_est, atol=1e-12, rtol=0)


def test_kabsch_exact_reflection_numpy_and_errors() -> None:
    gen = torch.Generator().manual_seed(1)
    T = random_T(gen)
    src = gripper_cloud(gen, 50, 1)[0]
    dst = geo.transform_points(T, src)
    torch.testing.assert_close(rigid_transform(src, dst), T, atol=1e-10, rtol=0)
    # Numpy in, numpy out.
    out = rigid_transform(src.numpy(), dst.numpy())
    assert isinstance(out, np.ndarray) and np.allclose(out, T.numpy(), atol=1e-10)
    # A mirrored target: the result is still a proper rotation (det +1), not a reflection.
    mirrored = dst * torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)
    R = rigid_transform(src, mirrored)[:3, :3]
    assert torch.linalg.det(R).item() == pytest.approx(1.0, abs=1e-9)
    torch.testing.assert_close(R @ R.T, torch.eye(3, dtype=torch.float64), atol=1e-9, rtol=0)
    # Zero weights drop points; fewer than 3 left is an error that says so.
    w = torch.zeros(50, dtype=torch.float64)
    w[:2] = 1
    with pytest.raises(ValueError, match="at least 3 points"):
        rigid_transform(src, dst, w)
    with pytest.raises(ValueError, match="matching"):
        rigid_transform(src, dst[:10])
    with pytest.raises(ValueError, match=">= 0"):
        rigid_transform(src, dst, -torch.ones(50, dtype=torch.float64))


def test_icp_point_to_point_and_point_to_plane() -> None:
    gen = torch.Generator().manual_seed(2)
    # Points on the surface of a 10 cm box (planar patches give point-to-plane its normals).
    n = 3000
    u = torch.rand(n, 3, generator=gen, dtype=torch.float64) - 0.5
    face = torch.randint(0, 3, (n,), generator=gen)
    side = torch.where(torch.rand(n, generator=gen) < 0.5, -0.5, 0.5).double()
    u[torch.arange(n), face] = side
    src = u * 0.1
    T = geo.make_transform(
        geo.rotvec_to_matrix(torch.tensor([0.02, -0.03, 0.04], dtype=torch.float64)),
        torch.tensor([0.004, -0.003, 0.002], dtype=torch.float64),
    )
    dst = geo.transform_points(T, src)
    for method in ("point_to_point", "point_to_plane"):
        T_est = icp(src, dst, method=method, max_correspondence_distance=0.02, max_iterations=100)
        rot_deg, trans_mm = errors(T_est, T)
        assert rot_deg < 0.2 and trans_mm < 0.5, (method, rot_deg, trans_mm)
    with pytest.raises(ValueError, match="method"):
        icp(src, dst, method="nope")  # type: ignore[arg-type]


def test_interpolation_hits_both_ends_and_stays_on_so3() -> None:
    gen = torch.Generator().manual_seed(3)
    T0, T1 = random_T(gen, (5,)), random_T(gen, (5,))
    n = 8
    steps = interpolate_poses(T0, T1, n)
    assert steps.shape == (5, n, 4, 4)
    assert torch.equal(steps[:, -1], T1)  # last step is T_end exactly
    ends = interpolate_pose_at(T0, T1, torch.tensor([0.0, 1.0], dtype=torch.float64))
    assert torch.equal(ends[:, 0], T0) and torch.equal(ends[:, 1], T1)
    f = torch.linspace(0, 1, 33, dtype=torch.float64)
    path = interpolate_pose_at(T0, T1, f)
    R = path[..., :3, :3]
    eye = torch.eye(3, dtype=torch.float64).expand_as(R)
    torch.testing.assert_close(R @ R.transpose(-1, -2), eye, atol=1e-12, rtol=0)
    torch.testing.assert_close(
        torch.linalg.det(R), torch.ones(R.shape[:-2], dtype=torch.float64), atol=1e-12, rtol=0
    )
    torch.testing.assert_close(
        path[..., 3, :], torch.tensor([0, 0, 0, 1.0], dtype=torch.float64).expand(5, 33, 4)
    )
    # Constant angular speed along the shorter arc; linear position.
    total = geo.rotation_angle(T1[:, :3, :3] @ T0[:, :3, :3].transpose(-1, -2))
    along = geo.rotation_angle(R @ T0[:, None, :3, :3].transpose(-1, -2))
    torch.testing.assert_close(along, total[:, None] * f, atol=1e-9, rtol=0)
    torch.testing.assert_close(path[..., :3, 3], T0[:, None, :3, 3] + f[:, None] * (T1 - T0)[:, None, :3, 3])
    # Step k sits at fraction (k + 1) / n.
    torch.testing.assert_close(steps, interpolate_pose_at(T0, T1, torch.arange(1, n + 1).double() / n))
    # Matches the numpy SLERP of gafdata.geometry.
    q = npgeo.quat_slerp(
        npgeo.matrix_to_quat(T0[0, :3, :3].numpy()), npgeo.matrix_to_quat(T1[0, :3, :3].numpy()), 0.3
    )
    mid = interpolate_pose_at(T0[0], T1[0], torch.tensor([0.3], dtype=torch.float64))[0]
    assert np.allclose(npgeo.quat_to_matrix(q), mid[:3, :3].numpy(), atol=1e-10)
    with pytest.raises(ValueError):
        interpolate_poses(T0, T1, 0)


def _scene_gaussians(gen: torch.Generator, B: int, V: int, H: int, W: int) -> Gaussians:
    N = V * H * W
    return Gaussians(
        means=torch.randn(B, N, 3, generator=gen, dtype=torch.float64) * 0.3 + torch.tensor([0, 0, 1.0]),
        delta_means=torch.zeros(B, N, 3, dtype=torch.float64),
        quats=torch.tensor([0, 0, 0, 1.0], dtype=torch.float64).expand(B, N, 4).clone(),
        scales=torch.full((B, N, 3), 0.01, dtype=torch.float64),
        opacities=torch.rand(B, N, generator=gen, dtype=torch.float64) * 0.9 + 0.1,
        colors=torch.rand(B, N, 3, generator=gen, dtype=torch.float64),
        n_views=V,
        height=H,
        width=W,
    )


def test_init_action_recovers_gripper_motion_in_world() -> None:
    gen = torch.Generator().manual_seed(4)
    B, V, H, W = 3, 2, 16, 20
    g = _scene_gaussians(gen, B, V, H, W)
    mask = torch.zeros(B, V, H, W, dtype=torch.bool)
    mask[:, 0, 4:10, 5:12] = True
    mask[:, 1, 2:6, 0:8] = True
    T_world_from_cam0 = random_T(gen, (B,))
    T_world_from_ee = random_T(gen, (B,))
    T_delta_world = random_T(gen, (B,), max_angle=0.3, max_t=0.05)  # gripper motion over dt, world frame
    # Gripper Gaussians move rigidly by T_delta (expressed in camera 0's frame); the rest moves randomly.
    T_delta_cam0 = geo.invert_transform(T_world_from_cam0) @ T_delta_world @ T_world_from_cam0
    flat = mask.reshape(B, -1)
    moved = geo.transform_points(T_delta_cam0, g.means)
    junk = torch.randn(B, V * H * W, 3, generator=gen, dtype=torch.float64) * 0.05
    g.delta_means = torch.where(flat[..., None], moved - g.means, junk)
    pts = gripper_gaussians(g, mask)
    assert torch.equal(pts.count(), flat.sum(-1))
    # Index convention n = v * H * W + y * W + x.
    n = 1 * H * W + 3 * W + 4
    assert pts.weights[0, n] > 0 and flat[0, n]
    steps = init_action(g, mask, T_world_from_ee, T_world_from_cam0, n_steps=8)
    assert steps.shape == (B, 8, 4, 4)
    rot_deg, trans_mm = errors(steps[:, -1], T_delta_world @ T_world_from_ee, at=T_world_from_ee[:, :3, 3])
    assert rot_deg.max() < 1e-6 and trans_mm.max() < 1e-6
    # The ICP option (no correspondences, starts from the identity) on a small motion of a dense cloud.
    small = geo.make_transform(
        geo.rotvec_to_matrix(torch.tensor([0.0, 0.02, 0.01], dtype=torch.float64)),
        torch.tensor([0.003, 0.0, -0.002], dtype=torch.float64),
    ).expand(B, 4, 4)
    g.means = torch.where(flat[..., None], gripper_cloud(gen, V * H * W, B), g.means)
    moved = geo.transform_points(geo.invert_transform(T_world_from_cam0) @ small @ T_world_from_cam0, g.means)
    g.delta_means = torch.where(flat[..., None], moved - g.means, junk)
    steps_icp = init_action(
        g, mask, T_world_from_ee, T_world_from_cam0, n_steps=4, method="icp_point_to_point"
    )
    rot_i, trans_i = errors(steps_icp[:, -1], small @ T_world_from_ee, at=T_world_from_ee[:, :3, 3])
    assert steps_icp.shape == (B, 4, 4, 4)
    assert rot_i.max() < 0.5 and trans_i.max() < 2.0, (rot_i, trans_i)
    # An empty mask is a clear error.
    with pytest.raises(ValueError, match="gripper Gaussians"):
        init_action(g, torch.zeros_like(mask), T_world_from_ee, T_world_from_cam0)
    with pytest.raises(ValueError, match=r"\(B, V, H, W\)"):
        gripper_gaussians(g, mask[:, :1])


def test_torch_geometry_matches_numpy_twin() -> None:
    gen = torch.Generator().manual_seed(5)
    T = random_T(gen, (64,))
    R = T[:, :3, :3]
    q = geo.matrix_to_quat(R)
    assert np.allclose(q.numpy(), npgeo.matrix_to_quat(R.numpy()), atol=1e-10)
    assert np.allclose(geo.quat_to_matrix(q).numpy(), R.numpy(), atol=1e-10)
    rv = geo.matrix_to_rotvec(R)
    assert np.allclose(rv.numpy(), npgeo.matrix_to_rotvec(R.numpy()), atol=1e-8)
    assert np.allclose(geo.rotvec_to_matrix(rv).numpy(), R.numpy(), atol=1e-10)
    assert np.allclose(geo.invert_transform(T).numpy(), npgeo.invert_transform(T.numpy()), atol=1e-12)
    p = torch.randn(64, 7, 3, generator=gen, dtype=torch.float64)
    assert np.allclose(
        geo.transform_points(T, p).numpy(), npgeo.transform_points(T.numpy(), p.numpy()), atol=1e-12
    )
    q2 = geo.matrix_to_quat(random_T(gen, (64,))[:, :3, :3])
    assert np.allclose(
        geo.quat_multiply(q, q2).numpy(), npgeo.quat_multiply(q.numpy(), q2.numpy()), atol=1e-12
    )
    assert np.allclose(
        geo.quat_slerp(q, q2, 0.25).numpy(), npgeo.quat_slerp(q.numpy(), q2.numpy(), 0.25), atol=1e-10
    )
    # Rotations by pi and tiny rotations survive the round trip.
    for v in ([math.pi, 0, 0], [0, math.pi / math.sqrt(2), math.pi / math.sqrt(2)], [1e-9, 0, 0], [0, 0, 0]):
        Rv = geo.rotvec_to_matrix(torch.tensor(v, dtype=torch.float64))
        assert np.allclose(geo.quat_to_matrix(geo.matrix_to_quat(Rv)).numpy(), Rv.numpy(), atol=1e-9)
