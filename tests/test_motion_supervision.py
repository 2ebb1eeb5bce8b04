"""Motion supervision of the world model: gripper targets from the states, the three loss terms, and the
init action / predicted opening they make exact."""

from __future__ import annotations

import math

import pytest
import torch

from gafmodel import geometry as geo
from gafmodel.gripper import FINGER_MAX_TRAVEL, PART_HAND, PART_LEFT, PART_RIGHT, render_gripper
from gafmodel.init_action import init_action, predicted_opening
from gafmodel.losses import GafLoss
from gafmodel.motion_supervision import (
    gripper_depth_loss,
    gripper_flow_loss,
    gripper_targets,
    masked_mse,
)
from gafmodel.world_model import Gaussians

SIZE = 64


def look_at(eye: tuple[float, float, float], target: tuple[float, float, float]) -> torch.Tensor:
    """``T_cam_from_world`` of an OpenCV camera at ``eye`` looking at ``target`` (world z up)."""
    e, t = torch.tensor(eye, dtype=torch.float64), torch.tensor(target, dtype=torch.float64)
    z = (t - e) / (t - e).norm()
    x = torch.linalg.cross(z, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    return geo.invert_transform(geo.make_transform(torch.stack([x, y, z], dim=1), e)).float()


def scene() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Two cameras on the gripper, ``K (1, 2, 3, 3)``, ``T (1, 2, 4, 4)``, and states ``(1, 2, 8)``: the EE
    moves 6 cm and turns 20 deg about z over dt, and the fingers close from 0.8 to 0.3."""
    ee = (0.5, 0.0, 0.3)
    T = torch.stack([look_at((0.9, 0.35, 0.55), ee), look_at((0.9, -0.35, 0.55), ee)])[None]
    f = 70.0
    K = torch.tensor([[f, 0, (SIZE - 1) / 2], [0, f, (SIZE - 1) / 2], [0, 0, 1.0]]).expand(1, 2, 3, 3).clone()
    # EE pointing down (z to -world z), as at a grasp.
    q_down = geo.matrix_to_quat(geo.rotvec_to_matrix(torch.tensor([math.pi, 0.0, 0.0])))
    R1 = geo.rotvec_to_matrix(torch.tensor([0.0, 0.0, math.radians(20)])) @ geo.quat_to_matrix(q_down)
    q1 = geo.matrix_to_quat(R1)
    s0 = torch.cat([torch.tensor(ee), q_down, torch.tensor([0.8])])
    s1 = torch.cat([torch.tensor([0.52, 0.03, 0.25]), q1, torch.tensor([0.3])])
    return K, T, torch.stack([s0, s1])[None].float()


def exact_gaussians(K: torch.Tensor, T: torch.Tensor, state: torch.Tensor) -> tuple[Gaussians, object]:
    """Gaussians on the mesh where the gripper is seen (a far background elsewhere), moving exactly as
    the flow target says."""
    tg = gripper_targets(K, T, state, SIZE, SIZE)
    N = tg.mask.shape[1]
    gen = torch.Generator().manual_seed(0)
    means = torch.where(tg.mask[..., None], tg.points, torch.rand(1, N, 3, generator=gen) + 1.0)
    M = tg.T_motion
    delta = means @ M[:, :3, :3].transpose(-1, -2) + M[:, None, :3, 3] - means + tg.finger_shift
    delta = torch.where(tg.mask[..., None], delta, torch.zeros_like(delta))
    g = Gaussians(
        means=means, delta_means=delta, quats=torch.tensor([0.0, 0, 0, 1]).expand(1, N, 4),
        scales=torch.full((1, N, 3), 0.002), opacities=torch.ones(1, N), colors=torch.rand(1, N, 3, generator=gen),
        n_views=2, height=SIZE, width=SIZE,
    )  # fmt: skip
    return g, tg


def test_gripper_targets_lie_on_the_mesh_and_move_rigidly() -> None:
    K, T, state = scene()
    tg = gripper_targets(K, T, state, SIZE, SIZE)
    assert int(tg.mask[0, : SIZE * SIZE].sum()) > 50 and int(tg.mask[0, SIZE * SIZE :].sum()) > 50
    # Points seen by camera 1 (v = 1), mapped into camera 1, sit at the rendered depth of their pixels.
    T_w_ee = geo.pose_to_matrix(state[0, 0, :3], state[0, 0, 3:7])
    r = render_gripper(T[0] @ T_w_ee, K[0], SIZE, SIZE, state[0, 0, 7])
    T_c1_c0 = T[0, 1] @ geo.invert_transform(T[0, 0])
    p1 = geo.transform_points(T_c1_c0, tg.points[0, SIZE * SIZE :])
    m1 = r.mask[1].flatten()
    assert torch.allclose(p1[m1, 2], r.depth[1].flatten()[m1], atol=1e-4)
    # The motion is the EE's, expressed in cam0.
    T_w_ee1 = geo.pose_to_matrix(state[0, 1, :3], state[0, 1, 3:7])
    M_world = T_w_ee1 @ geo.invert_transform(T_w_ee)
    expect = T[0, 0] @ M_world @ geo.invert_transform(T[0, 0])
    assert torch.allclose(tg.T_motion[0], expect, atol=1e-5)
    # Finger strokes: 0.5 of the stroke closing, opposite for the two fingers, 0 on the hand.
    stroke = (0.3 - 0.8) * FINGER_MAX_TRAVEL
    n = tg.finger_shift[0].norm(dim=-1)
    on_left = n[tg.part[0] == PART_LEFT]
    assert torch.allclose(on_left, torch.full_like(on_left, abs(stroke)), atol=1e-6)
    assert float(n[tg.part[0] == PART_HAND].abs().max()) == 0.0
    left = tg.finger_shift[0][tg.part[0] == PART_LEFT].mean(0)
    right = tg.finger_shift[0][tg.part[0] == PART_RIGHT].mean(0)
    assert torch.allclose(left, -right, atol=1e-6)


def test_exact_motion_has_zero_loss_and_gives_the_exact_init_action_and_opening() -> None:
    K, T, state = scene()
    g, tg = exact_gaussians(K, T, state)
    assert float(gripper_flow_loss(g.means, g.delta_means, tg)) < 1e-6
    assert float(gripper_depth_loss(g.means, tg)) < 1e-6
    T_w_ee = geo.pose_to_matrix(state[:, 0, :3], state[:, 0, 3:7])
    T_w_ee1 = geo.pose_to_matrix(state[:, 1, :3], state[:, 1, 3:7])
    T_w_c0 = geo.invert_transform(T[:, 0])
    hand = (tg.part == PART_HAND).reshape(1, 2, SIZE, SIZE)
    steps = init_action(g, hand, T_w_ee, T_w_c0, n_steps=4)
    assert torch.allclose(steps[0, -1], T_w_ee1[0], atol=1e-4)
    part = tg.part.reshape(1, 2, SIZE, SIZE)
    opening = predicted_opening(g, part, T_w_ee, steps[:, -1], T_w_c0, state[:, 0, 7])
    assert float(opening[0]) == pytest.approx(0.3, abs=2e-3)
    # A world model that predicts no motion reads as "keep the current opening".
    still = Gaussians(**{**g.__dict__, "delta_means": torch.zeros_like(g.delta_means)})
    assert float(predicted_opening(still, part, T_w_ee, T_w_ee, T_w_c0, state[:, 0, 7])[0]) == pytest.approx(0.8)


def test_flow_loss_grows_with_the_error_and_trains_only_the_motion() -> None:
    K, T, state = scene()
    g, tg = exact_gaussians(K, T, state)
    means = g.means.clone().requires_grad_(True)
    delta = (g.delta_means + 0.01 * tg.mask[..., None]).requires_grad_(True)  # 1 cm off on every axis
    loss = gripper_flow_loss(means, delta, tg)
    assert float(loss.detach()) == pytest.approx(0.03, rel=1e-3)  # L1 over xyz, m
    loss.backward()
    assert means.grad is None or float(means.grad.abs().max()) == 0.0  # the target's mu is detached
    assert float(delta.grad[~tg.mask].abs().max()) == 0.0 and float(delta.grad[tg.mask].abs().max()) > 0
    # Depth: 2 cm along z costs 0.02 m.
    assert float(gripper_depth_loss(g.means + torch.tensor([0, 0, 0.02]), tg)) == pytest.approx(0.02, rel=1e-3)


def test_gaf_loss_adds_the_gripper_terms_only_when_asked() -> None:
    K, T, state = scene()
    g, tg = exact_gaussians(K, T, state)
    rendered = torch.rand(1, 2, 1, 3, SIZE, SIZE)
    targets = torch.rand(1, 2, 1, 3, SIZE, SIZE)
    paper = GafLoss(lpips=None)
    base = paper(rendered, targets, g.means)
    assert not paper.uses_gripper and "gripper_flow" not in base
    fut = torch.zeros(1, 1, SIZE, SIZE, dtype=torch.bool)
    fut[..., :8, :8] = True
    tg.future_masks = fut
    loss = GafLoss(lpips=None, gripper_flow_weight=1.0, gripper_depth_weight=0.1, gripper_future_weight=2.0)
    with pytest.raises(ValueError, match="pass delta_means and gripper"):
        loss(rendered, targets, g.means)
    moved = g.delta_means + 0.01 * tg.mask[..., None]
    out = loss(rendered, targets, g.means, moved, tg)
    expected_future = float(masked_mse(rendered[:, 1], targets[:, 1], fut))
    manual = ((rendered[:, 1, :, :, :8, :8] - targets[:, 1, :, :, :8, :8]) ** 2).mean()
    assert expected_future == pytest.approx(float(manual), rel=1e-5)
    assert float(out["loss"]) == pytest.approx(float(base["loss"]) + 0.03 + 0.0 + 2 * expected_future, rel=1e-4)
    with pytest.raises(ValueError, match=">= 0"):
        GafLoss(lpips=None, gripper_flow_weight=-1.0)


def test_current_masks_are_the_gripper_at_t_in_the_target_views() -> None:
    K, T, state = scene()
    # Targets: the input rig itself, at t and at t + dt, so the masks at t are the input masks.
    tg = gripper_targets(K, T, state, SIZE, SIZE, K, T, (SIZE, SIZE), K_current_targets=K,
                         T_cam_from_world_current_targets=T)  # fmt: skip
    assert tg.current_masks is not None and tg.future_masks is not None
    assert torch.equal(tg.current_masks.reshape(1, -1), tg.mask)
    assert not torch.equal(tg.current_masks, tg.future_masks)  # the gripper moved 6 cm
    assert gripper_targets(K, T, state, SIZE, SIZE).current_masks is None


def test_gripper_now_term_is_the_current_mse_over_the_gripper_at_t() -> None:
    K, T, state = scene()
    g, tg = exact_gaussians(K, T, state)
    rendered = torch.rand(1, 2, 1, 3, SIZE, SIZE, requires_grad=True)
    targets = torch.rand(1, 2, 1, 3, SIZE, SIZE)
    now = torch.zeros(1, 1, SIZE, SIZE, dtype=torch.bool)
    now[..., 10:20, 30:40] = True
    loss = GafLoss(lpips=None, gripper_now_weight=3.0)
    with pytest.raises(ValueError, match="current_masks"):
        loss(rendered, targets, g.means, g.delta_means, tg)
    tg.current_masks = now
    out = loss(rendered, targets, g.means, g.delta_means, tg)
    manual = float(((rendered[:, 0, :, :, 10:20, 30:40] - targets[:, 0, :, :, 10:20, 30:40]) ** 2).mean().detach())
    assert float(out["gripper_now"]) == pytest.approx(manual, rel=1e-5)
    base = GafLoss(lpips=None)(rendered, targets, g.means)
    assert float(out["loss"].detach()) == pytest.approx(float(base["loss"].detach()) + 3 * manual, rel=1e-5)
    # Its gradient reaches only the current render, only inside the mask (beyond the plain MSE's).
    (out["loss"] - base["loss"]).backward()
    grad = rendered.grad.abs().sum((0, 2, 3))  # (2, H, W)
    assert float(grad[1].max()) == 0.0 and float(grad[0][~now[0, 0]].max()) == 0.0
    assert float(grad[0][now[0, 0]].min()) > 0


def test_robot_now_term_is_the_current_mse_over_the_robot_masks_at_t() -> None:
    rendered = torch.rand(2, 2, 3, 3, 16, 16, requires_grad=True)
    targets = torch.rand(2, 2, 3, 3, 16, 16)
    means = torch.zeros(2, 10, 3)
    robot = torch.zeros(2, 1, 3, 16, 16, dtype=torch.bool)
    robot[0, 0, 1, 2:9, 4:6] = True  # an arm link in one target of the first sample only
    loss = GafLoss(lpips=None, robot_now_weight=2.0)
    with pytest.raises(ValueError, match="robot masks of the targets at t"):
        loss(rendered, targets, means)
    out = loss(rendered, targets, means, robot_masks=robot)
    sel = (slice(0, 1), 0, slice(1, 2), slice(None), slice(2, 9), slice(4, 6))
    manual = float(((rendered[sel] - targets[sel]) ** 2).mean().detach())
    assert float(out["robot_now"]) == pytest.approx(manual, rel=1e-5)
    base = GafLoss(lpips=None)(rendered, targets, means)
    assert "robot_now" not in base
    assert float(out["loss"].detach()) == pytest.approx(float(base["loss"].detach()) + 2 * manual, rel=1e-5)
    # Masks at t and t + dt (T = 2) use the ones at t; the gradient stays inside the mask at t.
    both = torch.cat([robot, ~robot], 1)
    out2 = loss(rendered, targets, means, robot_masks=both)
    assert float(out2["robot_now"]) == pytest.approx(manual, rel=1e-5)
    (out2["loss"] - base["loss"]).backward()
    grad = rendered.grad.abs().sum(3)  # (B, 2, M, H, W)
    assert float(grad[:, 1].max()) == 0.0 and float(grad[:, 0][~robot[:, 0]].max()) == 0.0
    assert float(grad[:, 0][robot[:, 0]].min()) > 0
    with pytest.raises(ValueError, match="robot_now_weight must be >= 0"):
        GafLoss(lpips=None, robot_now_weight=-1.0)


def test_split_pair_and_subset_targets_carry_the_robot_masks() -> None:
    from gafmodel.training import subset_targets
    from gafmodel.world_model import split_pair

    names = ["front_left", "front_right", "novel_0", "novel_1"]
    robot = torch.zeros(2, 4, 8, 8, dtype=torch.bool)
    robot[0, 3, 2, 5] = True  # novel_1 at t: one pixel
    sample = {
        "images": torch.rand(2, 4, 3, 8, 8), "K": torch.eye(3).expand(2, 4, 3, 3),
        "T_cam_from_world": torch.eye(4).expand(2, 4, 4, 4), "robot_masks": robot,
    }  # fmt: skip
    batch = split_pair(sample, names)
    assert batch.robot_masks_targets is not None and batch.robot_masks_targets.shape == (1, 2, 2, 8, 8)
    assert bool(batch.robot_masks_targets[0, 0, 1, 2, 5]) and int(batch.robot_masks_targets.sum()) == 1
    sub = subset_targets(batch, torch.tensor([1]), render_scale=2)
    assert sub.robot_masks_targets is not None and sub.robot_masks_targets.shape == (1, 2, 1, 4, 4)
    assert bool(sub.robot_masks_targets[0, 0, 0, 1, 2]) and int(sub.robot_masks_targets.sum()) == 1
    assert split_pair({k: v for k, v in sample.items() if k != "robot_masks"}, names).robot_masks_targets is None
