"""The gripper token (``gafmodel.gripper_motion``): its rigid motion, the blend into the Gaussians'
motion, its losses, the init action and opening it gives, and the world model's inputs."""

from __future__ import annotations

import math

import pytest
import torch
from test_motion_supervision import SIZE, scene
from test_world_model import inputs, small_config

from gafmodel import geometry as geo
from gafmodel.gripper_motion import blend_gripper_motion, rigid_motion
from gafmodel.init_action import init_action, predicted_opening
from gafmodel.losses import GafLoss
from gafmodel.motion_supervision import gripper_targets, gripper_token_losses
from gafmodel.world_model import GaussianActionField, Gaussians


def test_rigid_motion_moves_the_ee_origin_by_the_translation_and_turns_about_it() -> None:
    d = torch.tensor([[0.05, -0.02, 0.01]])
    rotvec = torch.tensor([[0.0, 0.0, math.radians(30)]])
    p = torch.tensor([[0.4, 0.1, 0.9]])
    M = rigid_motion(d, rotvec, p)
    assert torch.allclose(geo.transform_points(M, p[:, None])[0, 0], p[0] + d[0], atol=1e-6)
    # A point 10 cm along x from the EE turns 30 deg about z around the EE, then shifts by d.
    q = p + torch.tensor([[0.1, 0.0, 0.0]])
    expected = p[0] + d[0] + 0.1 * torch.tensor([math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0])
    assert torch.allclose(geo.transform_points(M, q[:, None])[0, 0], expected, atol=1e-6)


def test_blend_keeps_the_dense_motion_at_weight_0_and_the_rigid_one_at_weight_1() -> None:
    gen = torch.Generator().manual_seed(0)
    means, delta = torch.rand(1, 4, 3, generator=gen), torch.rand(1, 4, 3, generator=gen) * 0.01
    M = rigid_motion(torch.tensor([[0.1, 0.0, 0.0]]), torch.tensor([[0.0, 0.2, 0.0]]), None)
    w = torch.tensor([[0.0, 1.0, 0.5, 0.0]])
    out = blend_gripper_motion(means, delta, w, M)
    rigid = geo.transform_points(M, means) - means
    assert torch.allclose(out[:, 0], delta[:, 0]) and torch.allclose(out[:, 1], rigid[:, 1], atol=1e-6)
    assert torch.allclose(out[:, 2], 0.5 * (delta[:, 2] + rigid[:, 2]), atol=1e-6)


def token_gaussians(K: torch.Tensor, T: torch.Tensor, state: torch.Tensor, M: torch.Tensor, change: float):
    """Gaussians on the gripper mesh (far background elsewhere) with a given token output."""
    tg = gripper_targets(K, T, state, SIZE, SIZE)
    N = tg.mask.shape[1]
    gen = torch.Generator().manual_seed(1)
    means = torch.where(tg.mask[..., None], tg.points, torch.rand(1, N, 3, generator=gen) + 1.0)
    g = Gaussians(
        means=means, delta_means=torch.zeros(1, N, 3), quats=torch.tensor([0.0, 0, 0, 1]).expand(1, N, 4),
        scales=torch.full((1, N, 3), 0.002), opacities=torch.ones(1, N), colors=torch.rand(1, N, 3, generator=gen),
        n_views=2, height=SIZE, width=SIZE, gripper_motion=M, opening_change=torch.tensor([change]),
        gripper_weight=tg.mask.float(),
    )  # fmt: skip
    return g, tg


def test_exact_token_has_zero_loss_and_gives_the_recorded_end_pose_and_opening() -> None:
    K, T, state = scene()
    tg = gripper_targets(K, T, state, SIZE, SIZE)
    change = float(state[0, 1, 7] - state[0, 0, 7])
    g, _ = token_gaussians(K, T, state, tg.T_motion, change)
    losses = gripper_token_losses(g.gripper_motion, g.opening_change, g.gripper_weight, tg)
    assert float(losses["gripper_token"]) < 1e-4 and float(losses["gripper_mask"]) < 1e-4
    T_w_ee = geo.pose_to_matrix(state[:, 0, :3], state[:, 0, 3:7])
    T_w_ee1 = geo.pose_to_matrix(state[:, 1, :3], state[:, 1, 3:7])
    T_w_c0 = geo.invert_transform(T[:, 0])
    mask = tg.mask.reshape(1, 2, SIZE, SIZE)
    steps = init_action(g, mask, T_w_ee, T_w_c0, n_steps=4)
    assert torch.allclose(steps[0, -1], T_w_ee1[0], atol=1e-4)
    part = tg.part.reshape(1, 2, SIZE, SIZE)
    opening = predicted_opening(g, part, T_w_ee, steps[:, -1], T_w_c0, state[:, 0, 7])
    assert opening.item() == pytest.approx(float(state[0, 1, 7]), abs=1e-5)
    # A wrong token is penalised: 3 cm off at the EE origin.
    off = tg.T_motion.clone()
    off[:, :3, 3] += torch.tensor([0.03, 0.0, 0.0])
    bad = gripper_token_losses(off, g.opening_change, g.gripper_weight, tg)["gripper_token"]
    assert float(bad) == pytest.approx(0.03, abs=1e-4)


def test_gaf_loss_trains_the_token_from_the_recorded_motion() -> None:
    """Ten steps on one scene: the token's loss falls, and only with state inputs is it asked for them."""
    K, T, state = scene()
    tg = gripper_targets(K, T, state, SIZE, SIZE)
    torch.manual_seed(0)
    model = GaussianActionField(small_config(gripper_token="images+state"))
    images = torch.rand(1, 2, 3, SIZE, SIZE, generator=torch.Generator().manual_seed(0))
    T_c0_ee = T[:, 0] @ geo.pose_to_matrix(state[:, 0, :3], state[:, 0, 3:7])
    opening = state[:, 0, 7]
    with pytest.raises(ValueError, match="T_cam0_from_ee"):
        model(images, K)
    loss_fn = GafLoss(lpips=None, lpips_weight=0, gripper_flow_weight=1.0, gripper_token_weight=1.0,
                      gripper_mask_weight=0.1)  # fmt: skip
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = last = None
    for _ in range(10):
        g = model(images, K, T_c0_ee, opening)
        assert g.gripper_motion is not None and g.gripper_weight is not None
        fake = torch.zeros(1, 2, 1, 3, 8, 8)
        out = loss_fn(fake, fake, g.means, g.delta_means, tg, gaussians=g)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        first = float(out["gripper_token"]) if first is None else first
        last = float(out["gripper_token"])
    assert first is not None and last is not None and last < 0.7 * first


def test_transform_carries_the_token_motion_into_the_new_frame() -> None:
    images, K = inputs(1, 2)
    model = GaussianActionField(small_config(gripper_token="images"))
    with torch.no_grad():
        model.gripper_head.mlp[-1].bias.copy_(torch.tensor([0.3, 0.1, -0.2, 0.5, 0.0, 0.2, 0.4]))
        g = model(images, K)
    assert g.gripper_motion is not None
    T = geo.make_transform(geo.rotvec_to_matrix(torch.tensor([0.1, -0.4, 0.2])), torch.tensor([0.2, 0.0, 1.0]))[None]
    p = torch.tensor([[[0.1, 0.2, 0.8]]])
    moved_then_mapped = geo.transform_points(T, geo.transform_points(g.gripper_motion, p))
    moved_in_new = geo.transform_points(g.transform(T).gripper_motion, geo.transform_points(T, p))
    assert torch.allclose(moved_then_mapped, moved_in_new, atol=1e-5)
    assert g.future().gripper_motion is None


def test_off_keeps_the_paper_model_and_bad_modes_are_refused() -> None:
    images, K = inputs(1, 2)
    g = GaussianActionField(small_config())(images, K)
    assert g.gripper_motion is None and g.gripper_weight is None
    with pytest.raises(ValueError, match="gripper_token"):
        small_config(gripper_token="state")


def test_with_state_the_mesh_mask_decides_which_gaussians_follow_the_token() -> None:
    """``predict`` renders the gripper at the current state: those Gaussians move exactly with the token."""
    from gafmodel.world_model import PairBatch, gripper_input_mask

    K, T, state = scene()
    images = torch.rand(1, 2, 3, SIZE, SIZE, generator=torch.Generator().manual_seed(0))
    model = GaussianActionField(small_config(gripper_token="images+state"))
    with torch.no_grad():
        model.gripper_head.mlp[-1].bias.copy_(torch.tensor([0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    batch = PairBatch(
        inputs=images, K_inputs=K, T_cam_from_world_inputs=T, targets=torch.zeros(1, 2, 1, 3, SIZE, SIZE),
        K_targets=K[:, None, :1].expand(1, 2, 1, 3, 3), T_cam_from_world_targets=T[:, None, :1].expand(1, 2, 1, 4, 4),
        masks_inputs=None, input_names=["a", "b"], target_names=["c"], state=state,
    )  # fmt: skip
    with torch.no_grad():
        g = model.predict(batch)
    mask = gripper_input_mask(K, T, state[:, 0], SIZE, SIZE).reshape(1, -1)
    assert int(mask.sum()) > 50
    shift = torch.tensor([0.05, 0.0, 0.0])  # 0.5 raw = 5 cm along camera 1's x, no rotation
    assert torch.allclose(g.delta_means[mask], shift.expand(int(mask.sum()), 3), atol=1e-5)
    assert float(g.delta_means[~mask].norm(dim=-1).max()) < 0.01


def test_the_head_predicts_the_future_opening_so_the_common_answer_closes_an_open_gripper() -> None:
    """Issue 13: push_button's demos close the gripper in 1 pair of 26; regressed on the change, the
    fitted token answered "no change" (-0.016) there too and the init action never closed. The head now
    predicts the opening at t + dt: its common answer ("closed") is a change of -1 from an open gripper."""
    K, T, state = scene()
    images = torch.rand(1, 2, 3, SIZE, SIZE, generator=torch.Generator().manual_seed(0))
    model = GaussianActionField(small_config(gripper_token="images+state"))
    with torch.no_grad():
        model.gripper_head.mlp[-1].bias[6] = -3.0  # a constant "closed" (sigmoid(-12)), whatever the inputs
    T_c0_ee = T[:, 0] @ geo.pose_to_matrix(state[:, 0, :3], state[:, 0, 3:7])
    with torch.no_grad():
        opened = model(images, K, T_c0_ee, torch.ones(1))
        closed = model(images, K, T_c0_ee, torch.zeros(1))
    assert opened.opening_change is not None and closed.opening_change is not None
    assert float(opened.opening_change) == pytest.approx(-1.0, abs=1e-4)
    assert float(closed.opening_change) == pytest.approx(0.0, abs=1e-4)
    # Without the current opening there is no change to report (the token's loss then refuses).
    assert GaussianActionField(small_config(gripper_token="images"))(images, K).opening_change is None


def test_token_cameras_feed_the_token_only_and_are_required() -> None:
    """``token_cameras``: the token reads those images too (its motion changes with them), the Gaussians
    do not (their centres and colours stay the same), and a forward without them is refused."""
    images, K = inputs(1, 2)
    model = GaussianActionField(small_config(gripper_token="images", token_cameras=("wrist",))).eval()
    with pytest.raises(ValueError, match="token camera"):
        model(images, K)
    wrist_a, _ = inputs(1, 1, seed=1)
    wrist_b = 1.0 - wrist_a
    with torch.no_grad():
        model.gripper_head.mlp[-1].weight.normal_(0.0, 0.5)
        a = model(images, K, token_images=wrist_a)
        b = model(images, K, token_images=wrist_b)
    assert torch.equal(a.means, b.means) and torch.equal(a.colors, b.colors)
    assert float((a.gripper_motion - b.gripper_motion).abs().max()) > 1e-5  # exactly 0 if ignored
    with pytest.raises(ValueError, match="token_images"):
        model(images, K, token_images=torch.cat([wrist_a, wrist_a], dim=1))
    with pytest.raises(ValueError, match="need a gripper token"):
        small_config(token_cameras=("wrist",))


def test_split_pair_gives_the_token_cameras_at_t_and_keeps_them_as_targets() -> None:
    from gafmodel.world_model import split_pair

    images = torch.rand(2, 3, 3, 8, 8)  # (T=2, C=3, 3, H, W): front_left, front_right, wrist
    K, T = torch.eye(3).expand(2, 3, 3, 3), torch.eye(4).expand(2, 3, 4, 4)
    names = ["front_left", "front_right", "wrist"]
    b = split_pair({"images": images, "K": K, "T_cam_from_world": T}, names, token_cameras=["wrist"])
    assert b.target_names == ["wrist"] and torch.equal(b.token_inputs[0, 0], images[0, 2])
    assert b.token_inputs.shape == (1, 1, 3, 8, 8)
    assert split_pair({"images": images, "K": K, "T_cam_from_world": T}, names).token_inputs is None
    with pytest.raises(ValueError, match="token cameras"):
        split_pair({"images": images, "K": K, "T_cam_from_world": T}, names, token_cameras=["top"])
