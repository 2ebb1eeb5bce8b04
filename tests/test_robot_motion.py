"""The robot motion term (gafmodel.robot_motion): chamfer distance of the robot's Gaussians (or of its
surface at t, moved) at t + dt to the robot's surface at t + dt, its targets from robot masks and depth
maps, and its place in GafLoss."""

from __future__ import annotations

import pytest
import torch

from gafmodel.depth_supervision import depth_points
from gafmodel.geometry import invert_transform, look_at
from gafmodel.losses import GafLoss
from gafmodel.robot_motion import RobotMotionTargets, chamfer_distance, even_subset, robot_motion_loss
from gafmodel.world_model import split_pair

H = W = 8
K1 = torch.tensor([[8.0, 0.0, 3.5], [0.0, 8.0, 3.5], [0.0, 0.0, 1.0]])


def test_chamfer_distance_against_hand_computed_values():
    a = torch.tensor([[0.0, 0.0, 0.0]])
    b = torch.tensor([[0.0, 0.0, 1.0], [3.0, 0.0, 0.0]])
    # a -> b: 1; b -> a: 1 and 3 (mean 2); the mean of both directions: 1.5.
    assert float(chamfer_distance(a, b, max_distance=10.0)) == pytest.approx(1.5)
    # Capped at 2 m: b -> a is (1 + 2) / 2.
    assert float(chamfer_distance(a, b, max_distance=2.0)) == pytest.approx(1.25)
    assert even_subset(5, 10, torch.device("cpu")).tolist() == [0, 1, 2, 3, 4]
    assert even_subset(9, 3, torch.device("cpu")).tolist() == [0, 4, 8]


def _wall_targets(
    z_future: float, B: int = 1, K: torch.Tensor = K1, z_now: float | None = None
) -> RobotMotionTargets:
    """One camera at the origin (OpenCV axes = cam0) that sees the robot as a wall at ``z_future`` m at
    t + dt in every pixel (and at ``z_now`` m at t, when given); the robot's Gaussians are every pixel of
    one input view."""
    eye = torch.eye(4).expand(B, 1, 4, 4)
    return RobotMotionTargets(
        source=torch.ones(B, 1, H, W, dtype=torch.bool), depth_future=torch.full((B, 1, H, W), z_future),
        masks_future=torch.ones(B, 1, H, W, dtype=torch.bool), K_future=K.expand(B, 1, 3, 3),
        T_cam_from_world_future=eye, T_cam0_from_world=eye[:, 0],
        depth_now=None if z_now is None else torch.full((B, 1, H, W), z_now),
        K_now=None if z_now is None else K.expand(B, 1, 3, 3), T_cam_from_world_now=None if z_now is None else eye,
    )  # fmt: skip


def _wall_means(z: float, B: int = 1, K: torch.Tensor = K1) -> torch.Tensor:
    """``(B, H * W, 3)`` the pixels of the camera above back-projected at depth ``z``."""
    return depth_points(torch.full((B, 1, H, W), z), K.expand(B, 1, 3, 3), torch.eye(4).expand(B, 1, 4, 4))


def test_robot_motion_loss_is_zero_where_the_gaussians_reach_the_future_surface():
    targets = _wall_targets(1.0)
    means = _wall_means(0.95)
    exact = _wall_means(1.0) - means
    assert float(robot_motion_loss(means, exact, targets)) == pytest.approx(0.0, abs=1e-6)
    # Left at t (the static copy) every Gaussian is about 5 cm in front of the wall.
    static = float(robot_motion_loss(means, torch.zeros_like(means), targets))
    assert 0.049 < static < 0.06
    # Capped: a Gaussian 1 m away counts as max_distance.
    far = float(robot_motion_loss(means, torch.zeros_like(means) - 1.0, targets, max_distance=0.1))
    assert far == pytest.approx(0.1, abs=1e-6)


def test_robot_motion_loss_moves_only_the_motion_and_skips_empty_samples():
    targets = _wall_targets(1.0, B=2)
    targets.source[1] = False  # the second sample shows no robot at t
    means = _wall_means(0.95, B=2).requires_grad_(True)
    delta = torch.zeros_like(means, requires_grad=True)
    loss = robot_motion_loss(means, delta, targets)
    one = robot_motion_loss(means[:1], delta[:1], _wall_targets(1.0))
    assert float(loss.detach()) == pytest.approx(float(one.detach()))  # the empty sample is left out, not counted as 0
    loss.backward()
    assert means.grad is None or float(means.grad.abs().max()) == 0.0  # mu detached: the geometry at t stays
    assert float(delta.grad[0].abs().max()) > 0 and float(delta.grad[1].abs().max()) == 0.0
    # No surface at t + dt (a padded future): 0, still in the graph.
    none = robot_motion_loss(means, delta, targets.without_future(torch.tensor([False, False])))
    assert float(none.detach()) == 0.0 and none.requires_grad
    with pytest.raises(ValueError, match=r"source must be \(B, V, H, W\)"):
        robot_motion_loss(means[:, :10], delta[:, :10], targets)


def test_robot_motion_loss_pulls_the_gaussians_across_a_gap_the_photometric_loss_has_no_basin_for():
    """Gradient descent on the motion alone brings Gaussians 8 cm off (a few pixels' worth on a 128 px
    view, far more than a Gaussian is wide) onto the future surface."""
    K = torch.tensor([[40.0, 0.0, 3.5], [0.0, 40.0, 3.5], [0.0, 0.0, 1.0]])  # points 2.5 cm apart
    targets = _wall_targets(1.0, K=K)
    means = _wall_means(1.0, K=K) + torch.tensor([0.08, 0.0, -0.04])  # off sideways and in front
    delta = torch.zeros_like(means, requires_grad=True)
    opt = torch.optim.Adam([delta], lr=0.005)
    start = float(robot_motion_loss(means, delta, targets).detach())
    for i in range(250):
        if i == 150:  # Adam's steps are ~lr: a smaller one to settle
            opt.param_groups[0]["lr"] = 0.0005
        opt.zero_grad()
        robot_motion_loss(means, delta, targets).backward()
        opt.step()
    end = float(robot_motion_loss(means, delta, targets).detach())
    assert start > 0.04 and end < 0.1 * start


def test_targets_read_every_camera_at_t_plus_dt_in_cam0():
    """A second camera that looks back at the scene sees the same surface points: in cam0 they land where
    cam0's own back-projection puts them."""
    T0 = look_at(torch.tensor([0.0, -1.0, 0.5]), torch.zeros(3))
    p_world = torch.tensor([[0.1, 0.05, 0.02]])
    T1 = look_at(torch.tensor([1.0, 0.2, 0.6]), torch.zeros(3))
    # Depth of the point in camera 1 at the pixel it projects to.
    p1 = (T1[:3, :3] @ p_world[0] + T1[:3, 3])
    u = K1 @ (p1 / p1[2])
    x, y = round(float(u[0])), round(float(u[1]))
    K_shift = K1.clone()
    K_shift[0, 2] += x - float(u[0])  # move the principal point so the point falls on a pixel centre
    K_shift[1, 2] += y - float(u[1])
    depth = torch.zeros(1, 1, H, W)
    depth[0, 0, y, x] = float(p1[2])
    mask = depth > 0
    t = RobotMotionTargets(
        source=torch.ones(1, 1, H, W, dtype=torch.bool), depth_future=depth, masks_future=mask,
        K_future=K_shift[None, None], T_cam_from_world_future=T1[None, None], T_cam0_from_world=T0[None],
    )  # fmt: skip
    points, valid = t.surface()
    assert int(valid.sum()) == 1
    want = (T0[:3, :3] @ p_world[0] + T0[:3, 3])
    assert torch.allclose(points[valid][0], want, atol=1e-5)
    assert torch.allclose(invert_transform(T0)[:3, :3] @ want + invert_transform(T0)[:3, 3], p_world[0], atol=1e-5)


def test_gaf_loss_adds_the_robot_motion_term_and_refuses_without_targets():
    B, M = 1, 1
    rendered = torch.rand(B, 2, M, 3, H, W)
    targets = _wall_targets(1.0)
    means = _wall_means(0.95)
    delta = torch.zeros_like(means, requires_grad=True)
    base = GafLoss(lpips_weight=0.0, lpips=None)(rendered, rendered, means, delta)
    out = GafLoss(lpips_weight=0.0, lpips=None, robot_motion_weight=2.0)(
        rendered, rendered, means, delta, robot_motion=targets
    )
    assert float(out["robot_motion"]) == pytest.approx(float(robot_motion_loss(means, delta, targets)))
    assert float(out["loss"]) == pytest.approx(float(base["loss"]) + 2.0 * float(out["robot_motion"]))
    assert "robot_motion" not in base
    with pytest.raises(ValueError, match="robot_motion_weight > 0 needs delta_means and the robot's masks"):
        GafLoss(lpips_weight=0.0, lpips=None, robot_motion_weight=1.0)(rendered, rendered, means, delta)
    with pytest.raises(ValueError, match="robot_motion_weight must be >= 0"):
        GafLoss(lpips_weight=0.0, lpips=None, robot_motion_weight=-1.0)


def test_split_pair_builds_the_targets_from_robot_masks_and_depth_at_two_times():
    C = 3
    names = ["a", "b", "c"]
    eye = torch.eye(4).expand(2, C, 4, 4).clone()
    eye[:, :, 0, 3] = torch.arange(C, dtype=torch.float32)  # camera c sits at x = -c
    sample = {
        "images": torch.rand(2, C, 3, H, W), "K": K1.expand(2, C, 3, 3), "T_cam_from_world": eye,
        "robot_masks": torch.zeros(2, C, H, W, dtype=torch.bool), "depth": torch.ones(2, C, H, W),
    }  # fmt: skip
    sample["robot_masks"][0, 1, 2, 3] = True  # input b at t
    sample["robot_masks"][1, 0, 4, 5] = True  # input a at t + dt
    sample["robot_masks"][1, 2, 1, 1] = True  # target c at t + dt: not the inputs' surface
    pair = split_pair(sample, names, input_cameras=["b", "a"])
    rm = pair.robot_motion
    assert rm is not None and rm.source.shape == (1, 2, H, W) and bool(rm.source[0, 0, 2, 3])
    assert rm.masks_future.shape == (1, 2, H, W) and bool(rm.masks_future[0, 1, 4, 5])
    assert int(rm.masks_future.sum()) == 1
    assert torch.equal(rm.T_cam0_from_world[0], eye[0, 1])  # the Gaussians' frame: input b at t
    # The inputs' depth and calibration at t, in the inputs' order, for the surface anchor.
    assert rm.depth_now.shape == (1, 2, H, W) and torch.equal(rm.T_cam_from_world_now[0], eye[0, [1, 0]])
    assert torch.equal(rm.K_now, pair.K_inputs)
    # Robot masks at t only, or no depth: no targets.
    assert split_pair({**sample, "robot_masks": sample["robot_masks"][:1]}, names, ["b", "a"]).robot_motion is None
    assert split_pair({k: v for k, v in sample.items() if k != "depth"}, names, ["b", "a"]).robot_motion is None


def test_the_surface_anchor_asks_only_for_the_motion_whatever_the_gaussians_placement():
    """The robot is a wall at 0.95 m at t and 1.0 m at t + dt; its Gaussians sit 10 cm off, at 0.85 m.
    Anchored on the Gaussians, the true motion (+5 cm in z) still leaves them 10 cm short; anchored on
    the surface at t, the true motion scores 0 and the static copy the motion's size."""
    targets = _wall_targets(1.0, z_now=0.95)
    means = _wall_means(0.85)
    true_motion = _wall_means(1.0) - _wall_means(0.95)
    still = torch.zeros_like(means)
    assert float(robot_motion_loss(means, true_motion, targets, max_distance=1.0)) > 0.09
    assert float(robot_motion_loss(means, true_motion, targets, anchor="surface")) == pytest.approx(0.0, abs=1e-6)
    static = float(robot_motion_loss(means, still, targets, anchor="surface"))
    assert 0.049 < static < 0.06
    # The surface at t holds only the robot's pixels with a return: a pixel without depth moves nothing.
    targets.depth_now[0, 0, :, : W // 2] = 0.0
    delta = still.clone().requires_grad_(True)
    robot_motion_loss(means, delta, targets, anchor="surface").backward()
    grad = delta.grad.reshape(H, W, 3)
    assert float(grad[:, : W // 2].abs().max()) == 0.0 and float(grad[:, W // 2 :].abs().max()) > 0
    with pytest.raises(ValueError, match="anchor must be one of"):
        robot_motion_loss(means, still, targets, anchor="pixels")
    with pytest.raises(ValueError, match="needs the input views' depth maps at t"):
        robot_motion_loss(means, still, _wall_targets(1.0), anchor="surface")
    # The copies keep the surface at t.
    kept = targets.to("cpu").without_future(torch.tensor([True]))
    assert kept.depth_now is not None and torch.equal(kept.depth_now, targets.depth_now)
    assert _wall_targets(1.0).to("cpu").depth_now is None


def test_gaf_loss_uses_the_configured_anchor():
    rendered = torch.rand(1, 2, 1, 3, H, W)
    targets = _wall_targets(1.0, z_now=0.95)
    means = _wall_means(0.85)
    delta = (_wall_means(1.0) - _wall_means(0.95)).requires_grad_(True)
    on_surface = GafLoss(lpips_weight=0.0, lpips=None, robot_motion_weight=1.0, robot_motion_anchor="surface")
    on_gaussians = GafLoss(lpips_weight=0.0, lpips=None, robot_motion_weight=1.0)
    assert float(on_surface(rendered, rendered, means, delta, robot_motion=targets)["robot_motion"]) < 1e-6
    assert float(on_gaussians(rendered, rendered, means, delta, robot_motion=targets)["robot_motion"]) > 0.05
    with pytest.raises(ValueError, match="robot_motion_anchor must be one of"):
        GafLoss(lpips_weight=0.0, lpips=None, robot_motion_anchor="pixels")
