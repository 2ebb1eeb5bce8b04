"""Tests of gafmodel.refiner: action parameterisation, guidance, loss, rigid-fit denoising, DDIM loop."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
import _gaf_synthetic as syn

from gafmodel.geometry import make_transform, pose_to_matrix, rotvec_to_matrix, transform_points
from gafmodel.gripper import render_gripper
from gafmodel.refiner.diffusion import (
    ActionRefiner,
    RefinerConfig,
    RefinerInputs,
    absolute_from_relative,
    decode_relative,
    encode_relative,
    relative_from_absolute,
)
from gafmodel.refiner.guidance import render_guidance, resize_K

S = 4  # horizon used in these tests


def _inputs(B: int = 2, size: int = 64, cams: int = 3) -> RefinerInputs:
    K, T, state = syn.scene(size)
    g = torch.Generator().manual_seed(0)
    T_world_from_ee = pose_to_matrix(state[:3], state[3:7])
    return RefinerInputs(
        images=torch.rand(B, cams, 3, size, size, generator=g),
        K=K[:cams].expand(B, -1, -1, -1).clone(),
        T_cam_from_world=T[:cams].expand(B, -1, -1, -1).clone(),
        T_world_from_ee=T_world_from_ee.expand(B, 4, 4).clone(),
        opening=torch.ones(B),
    )


def _targets(B: int = 2, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return make_transform(
        rotvec_to_matrix(torch.randn(B, S, 3, generator=g) * 0.15), torch.randn(B, S, 3, generator=g) * 0.03
    )


def _refiner(**kw) -> ActionRefiner:
    torch.manual_seed(0)
    return ActionRefiner(RefinerConfig.preset("tiny", n_cameras=3, horizon=S, image_size=(32, 32), **kw))


def test_parameterisation_round_trips():
    T = _targets()
    x = encode_relative(T, 0.15, 0.8)
    assert x.shape == (2, S, 6)
    assert torch.allclose(decode_relative(x, 0.15, 0.8), T, atol=1e-5)
    T_world_from_ee = pose_to_matrix(torch.tensor([[0.4, 0.1, 0.3]]), torch.tensor([[1.0, 0.0, 0.0, 0.0]]))
    T_abs = absolute_from_relative(T_world_from_ee, T[:1])
    assert torch.allclose(relative_from_absolute(T_world_from_ee, T_abs), T[:1], atol=1e-5)
    # a pure translation of 0.15 m along x maps to +1 in the first coordinate
    x1 = encode_relative(make_transform(None, torch.tensor([0.15, 0.0, 0.0])), 0.15, 0.8)
    assert torch.allclose(x1, torch.tensor([1.0, 0, 0, 0, 0, 0]))


def test_resize_K_keeps_projections():
    K = torch.tensor([[100.0, 0.0, 63.5], [0.0, 90.0, 60.0], [0.0, 0.0, 1.0]])
    p = torch.tensor([0.05, -0.02, 0.5])
    uv = (K @ p)[:2] / p[2]
    K2 = resize_K(K, (128, 128), (32, 32))
    uv2 = (K2 @ p)[:2] / p[2]
    assert torch.allclose(uv2, (uv + 0.5) * 0.25 - 0.5, atol=1e-5)


def test_guidance_paints_the_gripper_at_each_candidate():
    inp = _inputs()
    T_rel = _targets()
    g = render_guidance(
        inp.images, inp.K, inp.T_cam_from_world, inp.T_world_from_ee, T_rel, torch.ones(2, S), (32, 32)
    )
    assert g.rgb.shape == (2, 3, S, 3, 32, 32) and g.mask.shape == (2, 3, S, 32, 32)
    assert g.points_ee.shape == (2, 3, S, 32, 32, 3)
    assert g.mask[:, :2].flatten(2).sum(-1).min() > 5, "the static cameras see the gripper at every step"
    # The chain T_cam_from_world @ T_world_from_ee @ T_ee_from_candidate, checked against a direct render.
    b, c, s = 1, 0, 2
    K32 = resize_K(inp.K[b, c], (64, 64), (32, 32))
    direct = render_gripper(
        (inp.T_cam_from_world[b, c] @ inp.T_world_from_ee[b] @ T_rel[b, s])[None], K32[None], 32, 32, 1.0
    )
    assert torch.equal(direct.mask[0], g.mask[b, c, s])
    # Off the gripper the guidance is the (resized) image itself; the different steps differ.
    off = ~g.mask[b, c, s]
    assert torch.allclose(g.rgb[b, c, s][:, off], g.background[b, c, :3][:, off])
    assert not torch.equal(g.mask[b, c, 0], g.mask[b, c, 3])
    x = g.network_input()
    assert x.shape == (2, 3, S, 4, 32, 32)


def test_loss_is_finite_trains_and_ignores_padded_steps():
    r = _refiner()
    inp, T_rel = _inputs(), _targets()
    valid = torch.ones(2, S, dtype=torch.bool)
    valid[0, -1] = False
    gen = torch.Generator().manual_seed(3)
    out = r.loss(inp, T_rel, torch.ones(2, S), valid, generator=gen)
    assert set(out) == {"loss", "loss_D", "loss_eps", "loss_g"} and torch.isfinite(out["loss"])
    out["loss"].backward()
    assert r.net.d_head.weight.grad is not None and r.net.d_head.weight.grad.abs().sum() > 0
    # predictions at the padded step do not enter any term
    real_net = r._net

    def corrupt(g, x_t, opening, t, big):
        D, eps, logit = real_net(g, x_t, opening, t)
        D, eps, logit = D.clone(), eps.clone(), logit.clone()
        D[0, :, -1] += big
        eps[0, -1] += big
        logit[0, -1] -= big
        return D, eps, logit

    losses = []
    for big in (0.0, 100.0):
        r._net = lambda g, x, o, t, big=big: corrupt(g, x, o, t, big)
        losses.append(r.loss(inp, T_rel, torch.ones(2, S), valid, generator=torch.Generator().manual_seed(5)))
    for k in ("loss", "loss_D", "loss_eps", "loss_g"):
        assert torch.allclose(losses[0][k], losses[1][k]), k


def test_rigid_fit_of_oracle_directions_recovers_the_pose():
    """Moving the rendered points by the true D and fitting gives back the true pose (the alignment)."""
    r = _refiner()
    inp = _inputs()
    T_true = _targets(seed=2)
    T_noisy = _targets(seed=3)
    g = r.guidance(inp, T_noisy, torch.ones(2, S))
    p = g.points_ee
    x_noisy = (
        torch.einsum("bsij,bcshwj->bcshwi", T_noisy[..., :3, :3], p) + T_noisy[:, None, :, None, None, :3, 3]
    )
    x_true = (
        torch.einsum("bsij,bcshwj->bcshwi", T_true[..., :3, :3], p) + T_true[:, None, :, None, None, :3, 3]
    )
    D = (x_true - x_noisy) / r.config.translation_range
    T_fit, ok = r.denoised_from_points(g, T_noisy, D)
    assert ok.all()
    assert torch.allclose(T_fit, T_true, atol=1e-4)


def test_ddim_loop_with_an_oracle_network_lands_on_the_target(monkeypatch):
    r = _refiner()
    inp = _inputs()
    T_true = _targets(seed=4)

    def oracle(g, x_t, opening, t):
        p = g.points_ee
        T_n = r.decode(x_t)
        xn = torch.einsum("bsij,bcshwj->bcshwi", T_n[..., :3, :3], p) + T_n[:, None, :, None, None, :3, 3]
        xt = (
            torch.einsum("bsij,bcshwj->bcshwi", T_true[..., :3, :3], p)
            + T_true[:, None, :, None, None, :3, 3]
        )
        return (xt - xn) / r.config.translation_range, torch.zeros_like(x_t), torch.full(x_t.shape[:2], 4.0)

    monkeypatch.setattr(r, "_net", oracle)
    tm: dict[str, float] = {}
    for init in (T_true @ make_transform(rotvec_to_matrix(torch.tensor([0.0, 0.0, 0.2])), None), None):
        T_out, p_open = r.sample(inp, init, generator=torch.Generator().manual_seed(0), timings=tm)
        assert T_out.shape == (2, S, 4, 4) and p_open.shape == (2, S)
        assert torch.allclose(T_out, T_true, atol=2e-3)
        assert (p_open > 0.9).all()
    assert tm["guidance"] > 0 and tm["denoise"] > 0


def test_timesteps_start_at_the_init_noise_level():
    r = _refiner(init_noise_level=0.4, num_inference_steps=3)
    ts = r.timesteps(from_init=True)
    assert len(ts) == 3 and ts == sorted(ts, reverse=True)
    assert ts[0] <= 0.4 * r.config.num_train_timesteps
    full = r.timesteps(from_init=False)
    assert len(full) == 3 and full[0] == r.config.num_train_timesteps - 1
    with pytest.raises(ValueError, match="init_noise_level"):
        RefinerConfig(init_noise_level=0.0)
    # The lowest start, 3 steps over 50, is 0.06: it samples (0.05 used to crash inside DDIM's set_timesteps).
    low = _refiner(init_noise_level=0.06, num_inference_steps=3)
    assert low.timesteps(from_init=True) == sorted(low.timesteps(from_init=True), reverse=True)
    with pytest.raises(ValueError, match="lowest start"):
        RefinerConfig(init_noise_level=0.05, num_inference_steps=3, num_train_timesteps=50)


def test_sampling_is_reproducible_with_a_seeded_generator():
    r = _refiner().eval()
    inp = _inputs()
    a = r.sample(inp, _targets(), generator=torch.Generator().manual_seed(7))
    b = r.sample(inp, _targets(), generator=torch.Generator().manual_seed(7))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    # the final poses are proper rigid transforms
    R = a[0][..., :3, :3]
    assert torch.allclose(R @ R.transpose(-1, -2), torch.eye(3).expand_as(R), atol=1e-4)
    pts = transform_points(a[0][0, 0], torch.zeros(1, 3))
    assert torch.isfinite(pts).all()


def test_eps_ablation_skips_the_rigid_fit(monkeypatch):
    r = _refiner(x0_source="eps").eval()

    def no_fit(*a, **k):
        raise AssertionError("the eps ablation must not fit poses to points")

    monkeypatch.setattr(r, "denoised_from_points", no_fit)
    T_out, _ = r.sample(_inputs(), _targets(), generator=torch.Generator().manual_seed(0))
    assert T_out.shape == (2, S, 4, 4) and torch.isfinite(T_out).all()
    with pytest.raises(ValueError, match="x0_source"):
        RefinerConfig(x0_source="both")


def test_eps_fallback_never_amplifies_the_noise_from_pure_noise(monkeypatch):
    """Issue 13 bug 1: at t = 49, x0 = (x - sqrt(1 - a) eps) / sqrt(a) multiplies the network's eps error by
    about 1000 (5 % of chunk steps ended > 0.5 m off, up to 224 m). Below MIN_ALPHA_BAR_EPS the previous
    estimate is kept instead, so a wrong eps prediction can no longer throw the chunk away."""
    from gafmodel.refiner.diffusion import MIN_ALPHA_BAR_EPS

    r = _refiner(x0_source="eps", num_inference_steps=3).eval()
    assert float(r.scheduler.alphas_cumprod[49]) < 1e-3 < MIN_ALPHA_BAR_EPS  # the regime of the bug

    def wrong_eps(g, x_t, opening, t):  # an eps prediction that is off by 0.3 everywhere
        return torch.zeros(*g.points_ee.shape), torch.full_like(x_t, 0.3), torch.zeros(x_t.shape[:2])

    monkeypatch.setattr(r, "_net", wrong_eps)

    def worst_translation() -> float:
        worst = 0.0
        for seed in range(4):
            T_out, _ = r.sample(_inputs(), None, generator=torch.Generator().manual_seed(seed))
            assert torch.isfinite(T_out).all()
            worst = max(worst, float(T_out[..., :3, 3].abs().max()))
        return worst

    # At most sqrt(1 / MIN_ALPHA_BAR_EPS) = 2.2x the sampled noise: a few normalised units, not metres.
    assert worst_translation() < 8 * r.config.translation_range
    import gafmodel.refiner.diffusion as diffusion

    monkeypatch.setattr(diffusion, "MIN_ALPHA_BAR_EPS", 0.0)  # the old loop, for contrast
    assert worst_translation() > 50 * r.config.translation_range


def test_per_dimension_bounds_round_trip_and_size_each_axis():
    from gafmodel.refiner.diffusion import relative_action_bounds

    g = torch.Generator().manual_seed(0)
    t = torch.randn(500, 3, generator=g) * torch.tensor([0.05, 0.01, 0.002]) + torch.tensor([0.0, 0.02, 0.0])
    rv = torch.randn(500, 3, generator=g) * torch.tensor([0.2, 0.02, 0.01])
    T = make_transform(rotvec_to_matrix(rv), t)
    low, high = relative_action_bounds(T)
    assert len(low) == len(high) == 6 and all(h > lo for lo, h in zip(low, high, strict=True))
    # x is wide where the data is wide; the quiet z axis gets the 1 cm floor; y is centred at 2 cm
    assert high[0] - low[0] > 0.2 and high[2] - low[2] == pytest.approx(0.02, abs=1e-6)
    assert (low[1] + high[1]) / 2 == pytest.approx(0.02, abs=3e-3)
    x = encode_relative(T, 0.15, 0.8, low, high)
    assert float(x.abs().quantile(0.98)) <= 1.0  # the data fills [-1, 1]
    assert torch.allclose(decode_relative(x, 0.15, 0.8, low, high), T, atol=1e-5)
    r = _refiner(action_low=tuple(low), action_high=tuple(high))
    assert torch.allclose(r.decode(r.encode(T[:8].reshape(2, 4, 4, 4))), T[:8].reshape(2, 4, 4, 4), atol=1e-5)
    with pytest.raises(ValueError, match="go together"):
        RefinerConfig(action_low=tuple(low))
    with pytest.raises(ValueError, match="exceed"):
        RefinerConfig(action_low=tuple(high), action_high=tuple(low))
