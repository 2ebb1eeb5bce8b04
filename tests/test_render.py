"""Tests of gafmodel.render: the torch tile rasterizer against the dense reference, conventions, rules,
input errors and the gsplat adapter (without CUDA)."""

from __future__ import annotations

import math
import types

import pytest
import torch

from gafmodel.geometry import make_transform, quat_to_matrix
from gafmodel.render import RenderBackendError, RenderInputError, gsplat_backend, rasterize, tiles
from gafmodel.render._torch_impl import rasterize_dense
from gafmodel.render.projection import project_gaussians

F64 = torch.float64


def random_scene(N=70, C=3, B=None, H=18, W=23, dtype=F64, seed=0, big=False, extreme=False):
    """Gaussians ~2 m in front of C cameras with random small rotations and translations; ``extreme`` adds
    Gaussians near / behind the near plane and off screen."""
    g = torch.Generator().manual_seed(seed)
    lead = () if B is None else (B,)

    def r(*s):
        return torch.rand(*s, generator=g, dtype=dtype)

    means = (r(*lead, N, 3) - 0.5) * torch.tensor([1.6, 1.4, 1.0], dtype=dtype) + torch.tensor([0, 0, 2.0], dtype=dtype)
    quats = torch.randn(*lead, N, 4, generator=g, dtype=dtype)
    scales = 0.01 + (0.25 if big else 0.08) * r(*lead, N, 3)
    if extreme:
        m = N // 5
        means[..., :m, 2] = torch.linspace(-0.3, 0.2, m, dtype=dtype)  # behind, at and past the near plane
        means[..., m : 2 * m, 0] = 3.0 * torch.linspace(-1, 1, m, dtype=dtype)  # off screen to the sides
        scales[..., m : 2 * m, :] = 0.6
    opac = r(*lead, N)
    colors = r(*lead, N, 3)
    fx = 0.9 * W
    K = torch.tensor([[fx, 0.0, (W - 1) / 2], [0.0, fx * 1.1, (H - 1) / 2], [0.0, 0.0, 1.0]], dtype=dtype)
    K = K.expand(*lead, C, 3, 3).clone()
    rotvec = 0.15 * (r(*lead, C, 3) - 0.5)
    angle = rotvec.norm(dim=-1, keepdim=True)
    q = torch.cat([rotvec / angle * torch.sin(angle / 2), torch.cos(angle / 2)], -1)
    T = make_transform(quat_to_matrix(q), 0.3 * (r(*lead, C, 3) - 0.5))
    return [means, quats, scales, opac, colors], K, T, W, H


def render_with_grads(params, K, T, W, H, backend, background=None, seed=1, weights=None):
    """Outputs and the gradients of a random linear loss (``weights`` per output, default random)."""
    params = [p.detach().clone().requires_grad_() for p in params]
    outs = rasterize(*params, K, T, W, H, background=background, backend=backend)
    if weights is None:
        g = torch.Generator().manual_seed(seed)
        weights = [torch.randn(o.shape, generator=g, dtype=o.dtype) for o in outs]
    loss = sum((o * wt).sum() for o, wt in zip(outs, weights, strict=True))
    grads = torch.autograd.grad(loss, params)
    return [o.detach() for o in outs], grads


def assert_close_outputs(a, b, atol):
    for x, y, name in zip(a, b, ("rgb", "alpha", "depth"), strict=True):
        assert x.shape == y.shape, name
        err = (x - y).abs().max().item()
        assert err <= atol, f"{name}: max |diff| {err:.3g} > {atol}"


def assert_close_grads(ga, gb, rtol):
    for x, y, name in zip(ga, gb, ("means", "quats", "scales", "opacities", "colors"), strict=True):
        err = (x - y).abs().max().item()
        scale = y.abs().max().item() + 1e-12
        assert err <= rtol * scale, f"grad {name}: max |diff| {err:.3g} vs max |grad| {scale:.3g}"


@pytest.mark.parametrize("kind", ["small", "big", "extreme"])
def test_tiles_match_dense_float64(kind):
    params, K, T, W, H = random_scene(big=kind == "big", extreme=kind == "extreme", seed=len(kind))
    bg = torch.tensor([[0.1, 0.2, 0.3], [0.9, 0.5, 0.0], [0.3, 0.3, 0.3]], dtype=F64)
    out_t, g_t = render_with_grads(params, K, T, W, H, "torch", background=bg)
    out_d, g_d = render_with_grads(params, K, T, W, H, "dense", background=bg)
    assert out_d[1].max() > 0.5  # the scene actually covers pixels
    assert_close_outputs(out_t, out_d, 1e-10)
    assert_close_grads(g_t, g_d, 1e-9)


def test_tiles_match_dense_float32():
    params, K, T, W, H = random_scene(dtype=torch.float32, seed=5)
    out_t, g_t = render_with_grads(params, K, T, W, H, "torch", background=torch.tensor([0.2, 0.4, 0.6]))
    out_d, g_d = render_with_grads(params, K, T, W, H, "dense", background=torch.tensor([0.2, 0.4, 0.6]))
    assert_close_outputs(out_t, out_d, 1e-5)
    assert_close_grads(g_t, g_d, 1e-4)


@pytest.mark.parametrize("shape", tiles._TILE_SHAPES)
def test_every_tile_shape_and_grouping_matches_dense(monkeypatch, shape):
    monkeypatch.setattr(tiles, "_TILE_SHAPES", (shape,))
    monkeypatch.setattr(tiles, "_GROUP_BUDGET", 300)  # many small groups
    params, K, T, W, H = random_scene(N=40, C=2, big=True, seed=7)
    out_t, g_t = render_with_grads(params, K, T, W, H, "torch")
    out_d, g_d = render_with_grads(params, K, T, W, H, "dense")
    assert_close_outputs(out_t, out_d, 1e-10)
    assert_close_grads(g_t, g_d, 1e-9)


def test_backward_recompute_path_matches(monkeypatch):
    params, K, T, W, H = random_scene(N=50, C=2, seed=11)
    out_s, g_s = render_with_grads(params, K, T, W, H, "torch")
    monkeypatch.setattr(tiles, "_SAVE_BUDGET", 0)  # backward recomputes alphas
    out_r, g_r = render_with_grads(params, K, T, W, H, "torch")
    assert_close_outputs(out_s, out_r, 0.0)
    assert_close_grads(g_s, g_r, 1e-12)


def test_batched_equals_loop_and_dense():
    params, K, T, W, H = random_scene(N=40, C=2, B=3, seed=2)
    bg = torch.rand(3, 2, 3, dtype=F64, generator=torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(3)
    weights = [torch.randn(shape, generator=g, dtype=F64) for shape in ((3, 2, H, W, 3), (3, 2, H, W), (3, 2, H, W))]
    out_b, g_b = render_with_grads(params, K, T, W, H, "torch", background=bg, weights=weights)
    assert [tuple(o.shape) for o in out_b] == [(3, 2, H, W, 3), (3, 2, H, W), (3, 2, H, W)]
    for b in range(3):
        out_1, g_1 = render_with_grads(
            [p[b] for p in params],
            K[b],
            T[b],
            W,
            H,
            "torch",
            background=bg[b],
            weights=[wt[b] for wt in weights],
        )
        assert_close_outputs([o[b] for o in out_b], out_1, 1e-12)
        assert_close_grads([gr[b] for gr in g_b], g_1, 1e-12)
    out_d, g_d = render_with_grads(params, K, T, W, H, "dense", background=bg, weights=weights)
    assert_close_outputs(out_b, out_d, 1e-10)
    assert_close_grads(g_b, g_d, 1e-9)


def single_gaussian(p_world, opacity=0.5, scale=0.02, dtype=F64):
    means = torch.tensor([p_world], dtype=dtype)
    quats = torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=dtype)
    scales = torch.full((1, 3), scale, dtype=dtype)
    return [
        means,
        quats,
        scales,
        torch.tensor([opacity], dtype=dtype),
        torch.tensor([[1.0, 0.5, 0.25]], dtype=dtype),
    ]


@pytest.mark.parametrize("backend", ["torch", "dense"])
def test_gaussian_lands_where_K_and_T_project_it(backend):
    W, H = 40, 30
    K = torch.tensor([[[50.0, 0.0, 17.25], [0.0, 55.0, 12.5], [0.0, 0.0, 1.0]]], dtype=F64)
    R = quat_to_matrix(torch.tensor([0.05, -0.1, 0.02, 1.0], dtype=F64))
    T = make_transform(R, torch.tensor([0.1, -0.05, 0.3], dtype=F64))[None]
    p_cam_target = torch.tensor([0.13, -0.04, 1.7], dtype=F64)
    # world point whose camera coordinates are p_cam_target
    p_world = R.T @ (p_cam_target - T[0, :3, 3])
    uvw = K[0] @ (T[0, :3, :3] @ p_world + T[0, :3, 3])
    u_exp, v_exp = (uvw[:2] / uvw[2]).tolist()
    _, alpha, depth = rasterize(*single_gaussian(p_world.tolist(), scale=0.04), K, T, W, H, backend=backend)
    a = alpha[0]
    v_grid, u_grid = torch.meshgrid(torch.arange(H, dtype=F64), torch.arange(W, dtype=F64), indexing="ij")
    # sampled at integer pixel centres, the alpha centroid is the projected centre (up to the 1/255
    # truncation); a half-pixel convention error would be 25 times the tolerance
    assert (a * u_grid).sum() / a.sum() == pytest.approx(u_exp, abs=0.02)
    assert (a * v_grid).sum() / a.sum() == pytest.approx(v_exp, abs=0.02)
    peak = int(a.argmax())
    assert (peak % W, peak // W) == (round(u_exp), round(v_exp))
    # depth is the composited camera z: depth / alpha is the Gaussian's z where it is seen
    covered = a > 0.1
    assert torch.allclose(depth[0][covered] / a[covered], torch.full_like(a[covered], 1.7), atol=1e-9)


def test_integer_projection_hits_pixel_centre_symmetrically():
    W, H = 21, 15
    K = torch.tensor([[[30.0, 0.0, 10.0], [0.0, 30.0, 7.0], [0.0, 0.0, 1.0]]], dtype=F64)
    T = torch.eye(4, dtype=F64)[None]
    # x = 2 px / fx * z lands on pixel u = 12, v = 7
    _, alpha, _ = rasterize(*single_gaussian([2 / 30 * 1.5, 0.0, 1.5], scale=0.05), K, T, W, H, backend="torch")
    a = alpha[0]
    assert int(a.argmax()) == 7 * W + 12
    assert a[7, 11] == pytest.approx(a[7, 13].item(), abs=1e-12)
    assert a[6, 12] == pytest.approx(a[8, 12].item(), abs=1e-12)


@pytest.mark.parametrize("backend", ["torch", "dense"])
def test_near_plane_culling(backend):
    K = torch.tensor([[[20.0, 0.0, 9.5], [0.0, 20.0, 9.5], [0.0, 0.0, 1.0]]], dtype=F64)
    T = torch.eye(4, dtype=F64)[None]
    for z, seen in ((0.009, False), (-0.5, False), (0.012, True), (0.5, True)):
        params = single_gaussian([0.0, 0.0, z], opacity=0.9, scale=0.2 * max(abs(z), 0.01))
        _, alpha, _ = rasterize(*params, K, T, 20, 20, backend=backend)
        assert bool(alpha.max() > 0.5) == seen, z


@pytest.mark.parametrize("backend", ["torch", "dense"])
def test_opacity_cap_and_early_stop(backend):
    K = torch.tensor([[[20.0, 0.0, 7.0], [0.0, 20.0, 7.0], [0.0, 0.0, 1.0]]], dtype=F64)
    T = torch.eye(4, dtype=F64)[None]

    def stack(opacities):
        ps = [single_gaussian([0.0, 0.0, 1.0 + 0.1 * k], opacity=o, scale=0.3) for k, o in enumerate(opacities)]
        return [torch.cat([p[i] for p in ps]) for i in range(5)]

    _, alpha, _ = rasterize(*stack([1.0]), K, T, 15, 15, backend=backend)
    assert alpha.max().item() == pytest.approx(0.99, abs=1e-12)  # min(0.99, opacity * G)
    # alphas 0.99 (capped), 0.5, 0.99: T = 0.01, 0.005, then 5e-5 <= 1e-4, so the walk stops before the third
    _, alpha, _ = rasterize(*stack([1.0, 0.5, 0.99]), K, T, 15, 15, backend=backend)
    assert alpha[0, 7, 7].item() == pytest.approx(0.995, abs=1e-12)
    # 0.95 each: T = 0.05, 0.0025, 1.25e-4, then 6.25e-6 (stop): three are composited
    _, alpha, _ = rasterize(*stack([0.95] * 5), K, T, 15, 15, backend=backend)
    assert alpha[0, 7, 7].item() == pytest.approx(1 - 1.25e-4, abs=1e-12)


def test_tiny_alpha_skipped_and_empty_scene():
    K = torch.tensor([[[20.0, 0.0, 7.0], [0.0, 20.0, 7.0], [0.0, 0.0, 1.0]]], dtype=F64)
    T = torch.eye(4, dtype=F64)[None]
    params = [p.requires_grad_() for p in single_gaussian([0.0, 0.0, 1.0], opacity=0.003, scale=0.3)]
    bg = torch.tensor([0.1, 0.2, 0.3], dtype=F64)
    rgb, alpha, depth = rasterize(*params, K, T, 15, 15, background=bg)
    assert alpha.abs().max() == 0 and depth.abs().max() == 0  # opacity < 1/255: never composited
    assert torch.allclose(rgb, bg.expand_as(rgb))
    (rgb.sum() + alpha.sum()).backward()
    assert all(p.grad is not None and p.grad.abs().max() == 0 for p in params)


def test_auto_backend_on_cpu_is_torch():
    params, K, T, W, H = random_scene(N=30, C=2, seed=4)
    a = rasterize(*params, K, T, W, H)
    b = rasterize(*params, K, T, W, H, backend="torch")
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


def test_gsplat_backend_without_cuda_raises():
    params, K, T, W, H = random_scene(N=10, C=1, seed=4)
    with pytest.raises(RenderBackendError, match=r"gsplat.*CUDA"):
        rasterize(*params, K, T, W, H, backend="gsplat")


def test_gsplat_arguments_convert_conventions():
    params, K, T, _, _ = random_scene(N=5, C=2, seed=6)
    params[3][0] = 1.0
    kw = gsplat_backend.gsplat_arguments(*params, K, T, torch.zeros(2, 3, dtype=F64))
    assert all(v.dtype == torch.float32 for v in kw.values())  # gsplat's kernels are float32
    q = params[1] / params[1].norm(dim=-1, keepdim=True)
    assert torch.allclose(kw["quats"], torch.cat([q[:, 3:], q[:, :3]], -1).float())  # wxyz
    assert torch.allclose(kw["Ks"][:, :2, 2], (K[:, :2, 2] + 0.5).float())  # pixel centres at +0.5 in gsplat
    assert torch.equal(kw["viewmats"], T.float()) and torch.equal(kw["scales"], params[2].float())
    assert kw["opacities"].max().item() == pytest.approx(0.99)


def _fake_gsplat() -> types.ModuleType:
    """A CPU stand-in with gsplat's conventions (wxyz quats, pixel centres at +0.5, RGB+D channel,
    (C, H, W, 1) alphas), built on the dense reference, to test the adapter's plumbing."""

    def rasterization(
        means,
        quats,
        scales,
        opacities,
        colors,
        viewmats,
        Ks,
        width,
        height,
        backgrounds=None,
        render_mode="RGB",
        **kwargs,
    ):
        assert render_mode == "RGB+D" and kwargs["near_plane"] == 0.01 and kwargs["eps2d"] == 0.3
        K_ours = Ks.clone()
        K_ours[:, :2, 2] -= 0.5
        rgb, alpha, depth = rasterize_dense(
            means[None],
            quats[None][..., [1, 2, 3, 0]],
            scales[None],
            opacities[None],
            colors[None],
            K_ours[None],
            viewmats[None],
            width,
            height,
            backgrounds[None],
        )
        return torch.cat([rgb[0], depth[0][..., None]], -1), alpha[0][..., None], {}

    return types.SimpleNamespace(rasterization=rasterization)  # type: ignore[return-value]


def test_gsplat_adapter_plumbing_with_fake_module():
    params, K, T, W, H = random_scene(N=30, C=2, B=2, seed=8, dtype=torch.float32)
    params[3] = params[3].clamp(max=0.95)  # the adapter's only approximation is above 0.99
    bg = torch.rand(2, 2, 3, generator=torch.Generator().manual_seed(1))
    got = gsplat_backend._call_gsplat(_fake_gsplat(), *params, K, T, W, H, bg)
    want = rasterize(*params, K, T, W, H, background=bg, backend="torch")
    assert_close_outputs(got, want, 1e-5)


def test_bad_shapes_raise_clear_errors():
    params, K, T, W, H = random_scene(N=6, C=2, seed=0)
    means, quats, scales, opac, colors = params

    def call(**over):
        kw = dict(
            means=means,
            quats=quats,
            scales=scales,
            opacities=opac,
            colors=colors,
            K=K,
            T_cam_from_world=T,
            width=W,
            height=H,
        )
        kw.update(over)
        return rasterize(**kw)

    cases = [
        (dict(means=means[:, :2]), r"means has shape \(6, 2\), expected \(N, 3\)"),
        (dict(means=torch.zeros(3)), r"means has shape \(3\), expected \(N, 3\) or \(B, N, 3\)"),
        (dict(quats=quats[:, :3]), r"quats has shape \(6, 3\), expected \(N, 4\) = \(6, 4\)"),
        (dict(scales=scales[:4]), r"scales has shape \(4, 3\), expected \(N, 3\) = \(6, 3\)"),
        (dict(opacities=opac[:, None]), r"opacities has shape \(6, 1\), expected \(N,\)"),
        (dict(colors=colors[:, :1]), r"colors has shape \(6, 1\), expected \(N, 3\)"),
        (dict(K=K[0]), r"K has shape \(3, 3\), expected \(C, 3, 3\)"),
        (
            dict(K=torch.zeros(2, 3, 4, dtype=F64)),
            r"K has shape \(2, 3, 4\), expected \(C, 3, 3\) = \(2, 3, 3\)",
        ),
        (
            dict(T_cam_from_world=T[:1]),
            r"T_cam_from_world has shape \(1, 4, 4\), expected \(C, 4, 4\) = \(2, 4, 4\)",
        ),
        (dict(width=0), r"width must be a positive int"),
        (dict(height=2.5), r"height must be a positive int"),
        (dict(quats=quats.float()), r"quats has dtype torch.float32 but means has torch.float64"),
        (dict(K=K * torch.tensor([-1.0, 1.0, 1.0], dtype=F64)[:, None]), r"K must be \[\[fx, s, cx\]"),
        (dict(background=torch.zeros(4, dtype=F64)), r"background has shape \(4\), expected .* \(C, 3\)"),
        (dict(backend="cuda"), r"backend must be"),
    ]
    for over, pattern in cases:
        with pytest.raises(RenderInputError, match=pattern):
            call(**over)
    with pytest.raises(ValueError, match="quats"):  # also a ValueError
        call(quats=quats[:, :3])
    with pytest.raises(RenderInputError, match=r"quats has shape \(2, 6, 3\), expected \(B, N, 4\) = \(2, 6, 4\)"):
        rasterize(
            means.expand(2, 6, 3),
            quats.expand(2, 6, 4)[..., :3],
            scales.expand(2, 6, 3),
            opac.expand(2, 6),
            colors.expand(2, 6, 3),
            K.expand(2, 2, 3, 3),
            T.expand(2, 2, 4, 4),
            W,
            H,
        )


def test_skewed_intrinsics_match_dense():
    params, K, T, W, H = random_scene(N=40, C=2, seed=9)
    K[:, 0, 1] = 3.0
    out_t, g_t = render_with_grads(params, K, T, W, H, "torch")
    out_d, g_d = render_with_grads(params, K, T, W, H, "dense")
    assert_close_outputs(out_t, out_d, 1e-10)
    assert_close_grads(g_t, g_d, 1e-9)


def test_gradients_move_a_gaussian_towards_a_target():
    """End to end: a few Adam steps on the mean reduce an image loss (gradients point the right way)."""
    K = torch.tensor([[[30.0, 0.0, 15.5], [0.0, 30.0, 11.5], [0.0, 0.0, 1.0]]])
    T = torch.eye(4)[None]
    target, _, _ = rasterize(
        *single_gaussian([0.1, 0.05, 1.0], opacity=0.8, dtype=torch.float32, scale=0.05), K, T, 32, 24
    )
    params = single_gaussian([0.0, 0.0, 1.0], opacity=0.8, dtype=torch.float32, scale=0.05)
    mean = params[0].requires_grad_()
    opt = torch.optim.Adam([mean], lr=0.01)
    losses = []
    for _ in range(30):
        rgb, _, _ = rasterize(mean, *params[1:], K, T, 32, 24)
        loss = ((rgb - target) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.2 * losses[0]
    assert math.isfinite(losses[-1])


@pytest.mark.parametrize("kind", ["big", "extreme"])
def test_projection_analytic_backward_matches_autograd(kind):
    params, K, T, W, H = random_scene(N=60, C=3, B=2, big=kind == "big", extreme=kind == "extreme", seed=3)
    results = []
    for analytic in (False, True):
        ps = [p.detach().clone().requires_grad_() for p in params[:4]]
        proj = project_gaussians(*ps, K, T, W, H, analytic_backward=analytic)
        g = torch.Generator().manual_seed(0)
        outs = (proj.means2d, proj.conics, proj.depths)
        loss = sum((o * torch.randn(o.shape, generator=g, dtype=F64)).sum() for o in outs)
        results.append(([o.detach() for o in (*outs, proj.bbox)], torch.autograd.grad(loss, ps[:3])))
    (o_ref, g_ref), (o_new, g_new) = results
    assert all(torch.equal(a, b) for a, b in zip(o_ref, o_new, strict=True))
    for a, b in zip(g_new, g_ref, strict=True):
        assert (a - b).abs().max() <= 1e-12 * b.abs().max()
