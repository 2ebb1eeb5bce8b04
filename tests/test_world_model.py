"""GAF world model: backbone shapes, cross-view attention, flat index, frames, heads, losses."""

from __future__ import annotations

import math

import pytest
import torch

from gafmodel import geometry as geo
from gafmodel.backbone import Backbone, RoPE2D
from gafmodel.config import GafModelConfig
from gafmodel.heads import centres_from_raw, pixel_capped_scales, pixel_rays
from gafmodel.losses import GafLoss, far_centre_regulariser, pyramid_mse
from gafmodel.world_model import GaussianActionField, Gaussians, split_pair

H = W = 32


def small_config(**kw) -> GafModelConfig:
    base = dict(enc_depth=2, enc_dim=48, enc_heads=2, dec_depth=4, dec_dim=32, dec_heads=2,
                dpt_feature_dim=16, dpt_layer_dims=(8, 8, 16, 16), dpt_last_dim=8)  # fmt: skip
    return GafModelConfig(**{**base, **kw})


def inputs(B: int, V: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    images = torch.rand(B, V, 3, H, W, generator=gen)
    K = torch.tensor([[30.0, 0, 15.5], [0, 30.0, 15.5], [0, 0, 1]]).expand(B, V, 3, 3).clone()
    K[:, :, 0, 0] += torch.rand(B, V, generator=gen)
    return images, K


@pytest.mark.parametrize("V", [2, 3])
def test_shapes_for_two_and_three_views(V: int) -> None:
    torch.manual_seed(0)
    model = GaussianActionField(small_config(separate_view_heads=(V == 3), sh_degree=(V == 3)))
    images, K = inputs(2, V)
    g = model(images, K)
    N = V * H * W
    assert g.means.shape == (2, N, 3) and g.delta_means.shape == (2, N, 3)
    assert g.quats.shape == (2, N, 4) and g.scales.shape == (2, N, 3)
    assert g.opacities.shape == (2, N) and g.colors.shape == (2, N, 3)
    assert (g.n_views, g.height, g.width) == (V, H, W)
    torch.testing.assert_close(g.quats.norm(dim=-1), torch.ones(2, N))
    assert (g.scales > 0).all() and (g.scales <= model.config.scale_max).all()
    assert ((g.opacities > 0) & (g.opacities < 1)).all()
    assert ((g.colors >= 0) & (g.colors <= 1)).all()
    if V == 3:
        assert g.sh is not None and g.sh.shape == (2, N, 3, 4)
    hooks = model.backbone(images, K)
    assert [h.shape for h in hooks] == [
        (2, V, (H // 16) * (W // 16), d) for d in model.config.hook_dims
    ]  # intrinsics token dropped
    # One backward pass reaches every parameter.
    (g.means.sum() + g.delta_means.sum() + g.colors.sum() + g.scales.sum() + g.opacities.sum()
     + g.quats[..., :3].sum()).backward()  # fmt: skip
    # Every parameter is used, except DPT's refinenet4.resConfUnit1 (the deepest fusion has no skip
    # input; the module exists so MASt3R checkpoints map one to one).
    no_grad = [n for n, p in model.named_parameters() if p.grad is None and "refinenet4.resConfUnit1" not in n]
    assert no_grad == []


def test_each_view_attends_to_all_others() -> None:
    torch.manual_seed(0)
    model = GaussianActionField(small_config()).eval()
    images, K = inputs(1, 3)
    HW = H * W
    with torch.no_grad():
        base = model(images, K)
        enc_base, _ = model.backbone.encode(images, K)
        for changed in range(3):
            pert = images.clone()
            pert[:, changed] = torch.rand_like(pert[:, changed])
            g = model(pert, K)
            enc, _ = model.backbone.encode(pert, K)
            for v in range(3):
                delta = (g.means[0, v * HW : (v + 1) * HW] - base.means[0, v * HW : (v + 1) * HW]).abs().max()
                assert delta > 1e-6, f"view {v} ignores view {changed}"
                # The encoder is per view: only the changed view's tokens move.
                enc_delta = (enc[0, v] - enc_base[0, v]).abs().max()
                assert (enc_delta > 1e-6) == (v == changed)
        # Views 2 and 3 form one unordered set for view 1 (cross-attention over their concatenation).
        swapped = model(images[:, [0, 2, 1]], K[:, [0, 2, 1]])
        torch.testing.assert_close(swapped.means[0, :HW], base.means[0, :HW], atol=1e-5, rtol=1e-4)
        torch.testing.assert_close(swapped.means[0, HW : 2 * HW], base.means[0, 2 * HW :], atol=1e-5, rtol=1e-4)
        # The intrinsics token matters.
        K2 = K.clone()
        K2[:, 1, 0, 0] *= 1.5
        assert (model(images, K2).means - base.means).abs().max() > 1e-6


def test_flat_index_convention_and_colour_from_pixel() -> None:
    torch.manual_seed(0)
    model = GaussianActionField(small_config())
    last = model.heads.param_heads[0].head[4]
    with torch.no_grad():  # zero colour residual: colours equal the (clamped) source pixels
        last.weight[8:] = 0
        last.bias[8:] = 0
    images, K = inputs(1, 2)
    g = model(images, K)
    for v, y, x in [(0, 0, 0), (0, 5, 7), (1, 31, 2), (1, 9, 30)]:
        n = v * H * W + y * W + x
        torch.testing.assert_close(g.colors[0, n], images[0, v, :, y, x].clamp(0.01, 0.99))


def test_initial_centres_lie_on_pixel_rays() -> None:
    torch.manual_seed(0)
    cfg = small_config(init_depth=1.5)
    model = GaussianActionField(cfg)
    with torch.no_grad():
        for h in model.heads.center_heads:
            h.head[4].weight.zero_()
    images, K = inputs(1, 2)
    g = model(images, K)
    rays = pixel_rays(K[0, 0], H, W).reshape(3, -1).T  # view 1's pixels
    torch.testing.assert_close(g.means[0, : H * W], rays * 1.5, atol=1e-5, rtol=1e-5)
    # MASt3R's 'exp' depth mode.
    v = torch.tensor([[0.0, 0.0, math.log1p(2.0)]])
    torch.testing.assert_close(centres_from_raw(v, dim=-1), torch.tensor([[0.0, 0.0, 2.0]]))
    # Future starts (nearly) at now.
    assert g.delta_means.abs().max() < 1e-2


def test_gaussians_future_transform_to_world() -> None:
    gen = torch.Generator().manual_seed(1)
    B, N = 2, 50
    q = geo.normalize_quat(torch.randn(B, N, 4, generator=gen, dtype=torch.float64))
    g = Gaussians(
        means=torch.randn(B, N, 3, generator=gen, dtype=torch.float64),
        delta_means=torch.randn(B, N, 3, generator=gen, dtype=torch.float64) * 0.1,
        quats=q,
        scales=torch.rand(B, N, 3, generator=gen, dtype=torch.float64),
        opacities=torch.rand(B, N, generator=gen, dtype=torch.float64),
        colors=torch.rand(B, N, 3, generator=gen, dtype=torch.float64),
        n_views=2, height=5, width=5,
    )  # fmt: skip
    f = g.future()
    torch.testing.assert_close(f.means, g.means + g.delta_means)
    assert torch.equal(f.quats, g.quats) and torch.equal(f.colors, g.colors) and (f.delta_means == 0).all()
    R = geo.rotvec_to_matrix(torch.randn(B, 3, generator=gen, dtype=torch.float64))
    T_cam_from_world = geo.make_transform(R, torch.randn(B, 3, generator=gen, dtype=torch.float64))
    w = g.to_world(T_cam_from_world)
    T_world_from_cam = geo.invert_transform(T_cam_from_world)
    torch.testing.assert_close(w.means, geo.transform_points(T_world_from_cam, g.means))
    torch.testing.assert_close(w.future().means, geo.transform_points(T_world_from_cam, f.means))
    # Orientation: R_world = R_world_from_cam @ R_cam.
    torch.testing.assert_close(
        geo.quat_to_matrix(w.quats), T_world_from_cam[:, None, :3, :3] @ geo.quat_to_matrix(g.quats)
    )
    back = w.transform(T_cam_from_world)
    torch.testing.assert_close(back.means, g.means)
    torch.testing.assert_close(geo.quat_to_matrix(back.quats), geo.quat_to_matrix(g.quats))
    idx = torch.tensor([[0, 3], [4, 1]])
    sel = g.select(idx)
    assert sel.means.shape == (2, 2, 3) and torch.equal(sel.means[1, 0], g.means[1, 4])


def test_split_pair_and_bad_inputs() -> None:
    C, Hs = 5, 8
    names = ["front_left", "front_right", "wrist", "novel_0", "novel_1"]
    sample = {
        "images": torch.rand(2, C, 3, Hs, Hs),
        "K": torch.eye(3).expand(2, C, 3, 3),
        "T_cam_from_world": torch.eye(4).expand(2, C, 4, 4),
        "masks": torch.zeros(2, C, Hs, Hs, dtype=torch.bool),
    }
    b = split_pair(sample, names)
    assert b.inputs.shape == (1, 2, 3, Hs, Hs) and b.targets.shape == (1, 2, 3, 3, Hs, Hs)
    assert b.target_names == ["wrist", "novel_0", "novel_1"] and b.masks_inputs.shape == (1, 2, Hs, Hs)
    assert torch.equal(b.targets[0, 1, 0], sample["images"][1, 2])
    with pytest.raises(ValueError, match="not in the sample"):
        split_pair(sample, names, input_cameras=["front_left", "top"])
    model = GaussianActionField(small_config())
    images, K = inputs(1, 2)
    with pytest.raises(ValueError, match="at least 2"):
        model(images[:, :1], K[:, :1])
    with pytest.raises(ValueError, match="multiple of the patch"):
        model(images[..., :30], K)
    with pytest.raises(ValueError, match="head width"):
        GafModelConfig(enc_dim=36, enc_heads=6)
    with pytest.raises(ValueError, match="unknown preset"):
        GafModelConfig.preset("huge")


def test_presets_and_config_round_trip() -> None:
    large = GafModelConfig.preset("large")
    assert (large.enc_depth, large.enc_dim, large.enc_heads) == (24, 1024, 16)
    assert (large.dec_depth, large.dec_dim, large.dec_heads, large.patch_size) == (12, 768, 12, 16)
    assert large.hooks == (0, 6, 9, 12) and large.hook_dims == (1024, 768, 768, 768)
    assert large.dpt_scales == (4.0, 2.0, 1.0, 0.5) and large.gaussian_param_channels == 11
    assert GafModelConfig.preset("tiny", sh_degree=2).gaussian_param_channels == 1 + 7 + 27
    cfg = GafModelConfig.preset("base")
    assert GafModelConfig.from_dict(cfg.to_dict()) == cfg
    # Other patch sizes: the DPT's resampling follows, and the output lands at the input size.
    model = GaussianActionField(small_config(patch_size=8))
    images, K = inputs(1, 2)
    assert model(images, K).means.shape == (1, 2 * H * W, 3)


def test_rope_is_relative() -> None:
    rope = RoPE2D(100.0)
    gen = torch.Generator().manual_seed(0)
    q = torch.randn(1, 1, 1, 16, generator=gen)
    k = torch.randn(1, 1, 1, 16, generator=gen)

    def score(pq: tuple[int, int], pk: tuple[int, int]) -> torch.Tensor:
        return (rope(q, torch.tensor([[pq]])) * rope(k, torch.tensor([[pk]]))).sum()

    torch.testing.assert_close(score((2, 3), (5, 1)), score((4, 6), (7, 4)))
    assert not torch.allclose(score((2, 3), (5, 1)), score((2, 3), (1, 5)))


def test_backbone_layout_has_mast3r_names() -> None:
    keys = set(Backbone(small_config()).state_dict())
    for k in ("patch_embed.proj.weight", "enc_blocks.0.attn.qkv.weight", "enc_norm.weight",
              "decoder_embed.weight",
              "dec_blocks.0.cross_attn.projq.weight", "dec_blocks2.3.norm_y.weight", "dec_norm.bias",
              "dec_blocks.1.norm3.weight", "dec_blocks.1.mlp.fc2.weight"):  # fmt: skip
        assert k in keys, k


def test_far_regulariser_and_mse_only_loss(tmp_path, monkeypatch) -> None:
    means = torch.zeros(1, 4, 3, requires_grad=True)
    r = far_centre_regulariser(means)
    assert r.item() == 0.0
    r.backward()  # safe: a zero gradient, no NaN, when nothing is far
    assert means.grad is not None and (means.grad == 0).all()
    far = torch.tensor([[[9.0, 0.0, 1.0], [0.0, -10.0, 2.0]]])
    assert far_centre_regulariser(far).item() == pytest.approx(math.log(81 + 100) / 10)
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))  # no VGG weights there
    with pytest.warns(RuntimeWarning, match="LPIPS disabled"):
        loss = GafLoss()
    assert loss.lpips is None
    gen = torch.Generator().manual_seed(0)
    rendered = torch.rand(2, 2, 3, 3, 8, 8, generator=gen, requires_grad=True)
    targets = torch.rand(2, 2, 3, 3, 8, 8, generator=gen)
    out = loss(rendered, targets, far)
    mse = (rendered - targets).pow(2)
    torch.testing.assert_close(out["loss"], mse[:, 0].mean() + mse[:, 1].mean() + far_centre_regulariser(far))
    assert "lpips_now" not in out
    out["loss"].backward()
    assert rendered.grad is not None


def test_view_pose_head_moves_other_views_rigidly() -> None:
    torch.manual_seed(0)
    model = GaussianActionField(small_config()).eval()
    images, K = inputs(1, 3)
    HW = H * W
    with torch.no_grad():
        g0 = model(images, K)  # pose head starts at the identity
        last = model.heads.view_pose[2]
        last.bias.copy_(torch.tensor([0.0, 0.3, 0.0, -0.2, 0.0, 0.1, 0.25, -0.1, 0.05]))
        hooks = model.backbone(images, K)
        T = model.heads.view_poses(hooks[-1])[0]  # (V, 4, 4)
        g1 = model(images, K)
    assert torch.equal(T[0], torch.eye(4))
    R = T[1:, :3, :3]
    torch.testing.assert_close(R @ R.transpose(-1, -2), torch.eye(3).expand(2, 3, 3), atol=1e-6, rtol=0)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(2), atol=1e-6, rtol=0)
    torch.testing.assert_close(g1.means[0, :HW], g0.means[0, :HW])  # view 1 is the frame itself
    for v in (1, 2):
        sl = slice(v * HW, (v + 1) * HW)
        torch.testing.assert_close(g1.means[0, sl], geo.transform_points(T[v], g0.means[0, sl]), atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(g1.delta_means[0, sl], g0.delta_means[0, sl] @ T[v, :3, :3].T, atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(
            geo.quat_to_matrix(g1.quats[0, sl]),
            T[v, :3, :3] @ geo.quat_to_matrix(g0.quats[0, sl]),
            atol=1e-5,
            rtol=0,
        )


def _look_down_rig() -> torch.Tensor:
    """Two cameras 1.2 m above the plane z = 0, looking down at it obliquely (T_cam_from_world)."""
    Ts = []
    for x in (0.3, -0.3):
        eye = torch.tensor([x, -0.8, 1.2], dtype=torch.float64)
        z = -eye / eye.norm()  # looking at the world origin
        xa = torch.linalg.cross(z, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
        xa = xa / xa.norm()
        ya = torch.linalg.cross(z, xa)
        R_wc = torch.stack([xa, ya, z], dim=1)
        Ts.append(geo.invert_transform(geo.make_transform(R_wc, eye)))
    return torch.stack(Ts).float()


def test_scene_priors_start_every_view_on_the_table_plane() -> None:
    torch.manual_seed(0)
    model = GaussianActionField(small_config())
    T = _look_down_rig()
    assert not model.has_scene_priors
    info = model.set_scene_priors(T, plane_height=0.0)
    assert model.has_scene_priors
    assert info["depth"] == pytest.approx(float(T[0, 2, 3]), abs=1e-6)
    assert info["rig_baseline_m"] == pytest.approx(0.6, abs=1e-5)
    with torch.no_grad():
        for h in model.heads.center_heads:
            h.head[4].weight.zero_()
        model.heads.view_pose[2].weight.zero_()
    images, K = inputs(1, 2)
    g = model(images, K).to_world(T[None, 0])
    # Every pixel of both views starts on z = 0 (all rays of this rig hit the plane within 3x depth).
    assert g.means[0, :, 2].abs().max() < 1e-3
    # The priors are buffers: saved and restored with the weights.
    fresh = GaussianActionField(small_config())
    fresh.load_state_dict(model.state_dict())
    assert fresh.has_scene_priors
    torch.testing.assert_close(fresh(images, K).means, model(images, K).means)
    # Rays that miss the plane (camera looking up) start at 3x the prior depth instead.
    from gafmodel.heads import plane_depth

    rays = torch.tensor([[0.0, 0.0, 1.0]]).reshape(1, 3, 1, 1)
    behind = torch.tensor([[0.0, 0.0, 1.0, -2.0]])  # the plane z = -2: behind the camera
    assert float(plane_depth(rays, behind, far=4.5)) == pytest.approx(4.5)
    assert float(plane_depth(rays, torch.zeros(1, 4), far=4.5)) == pytest.approx(4.5)  # no plane
    ahead = torch.tensor([[0.0, 0.0, 1.0, 2.0]])
    assert float(plane_depth(rays, ahead, far=4.5)) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="V, 4, 4"):
        model.set_scene_priors(torch.eye(4))


def test_image_skip_heads_config() -> None:
    cfg = small_config(image_skip_heads=("centres", "params"))
    model = GaussianActionField(cfg)
    assert model.heads.center_heads[0].extra_conv is not None
    assert model.heads.motion_heads[0].extra_conv is None
    assert GafModelConfig.from_dict(cfg.to_dict()).image_skip_heads == ("centres", "params")
    with pytest.raises(ValueError, match="unknown heads"):
        small_config(image_skip_heads=("depth",))


def test_pyramid_mse_sums_box_filtered_levels() -> None:
    gen = torch.Generator().manual_seed(1)
    a = torch.rand(2, 2, 3, 3, 8, 8, generator=gen)
    b = torch.rand(2, 2, 3, 3, 8, 8, generator=gen)
    assert pyramid_mse(a, b, (1,)).item() == pytest.approx((a - b).pow(2).mean().item())

    # level s: the MSE of the s x s block means, computed here by reshaping instead of pooling
    def blocks(x: torch.Tensor, s: int) -> torch.Tensor:
        return x.reshape(*x.shape[:-2], 8 // s, s, 8 // s, s).mean((-3, -1))

    want = sum((blocks(a, s) - blocks(b, s)).pow(2).mean() for s in (1, 2, 4))
    assert pyramid_mse(a, b, (1, 2, 4)).item() == pytest.approx(float(want), rel=1e-5)
    # a 1 px shift of a sharp edge costs less at the coarse levels: the pyramid still sees it
    edge = torch.zeros(1, 3, 8, 8)
    edge[..., 4:] = 1.0
    shifted = torch.roll(edge, 1, dims=-1)
    assert 0 < pyramid_mse(edge, shifted, (4,)) < pyramid_mse(edge, shifted, (1,))
    loss = GafLoss(lpips=None, pyramid=(1, 2))
    out = loss(a, b, torch.zeros(1, 4, 3))
    assert out["loss"].item() == pytest.approx(
        float(pyramid_mse(a[:, 0], b[:, 0], (1, 2)) + pyramid_mse(a[:, 1], b[:, 1], (1, 2)))
    )
    with pytest.raises(ValueError, match="do not divide"):
        pyramid_mse(a, b, (3,))
    with pytest.raises(ValueError, match="box sizes"):
        GafLoss(lpips=None, pyramid=(0,))


def test_scales_stay_under_the_pixel_cap() -> None:
    torch.manual_seed(0)
    K = torch.tensor([[40.0, 0, 15.5], [0, 40.0, 15.5], [0, 0, 1]]).expand(1, 2, 3, 3)
    images = torch.rand(1, 2, 3, 32, 32)
    capped = GaussianActionField(small_config(scale_max_px=1.0, init_scale=0.2, scale_max=0.29))
    free = GaussianActionField(small_config(scale_max_px=0.0, init_scale=0.2, scale_max=0.29))
    free.load_state_dict(capped.state_dict())
    with torch.no_grad():
        g, g_free = capped(images, K), free(images, K)
    HW = 32 * 32
    z = g.means[0, :HW, 2]  # view 1 is the frame of the means: z is its own depth
    cap = z / 40.0
    assert (g.scales[0, :HW] <= cap[:, None] * (1 + 1e-5)).all()
    assert (g_free.scales[0, :HW] > cap[:, None]).any()  # 0.2 m is several pixels at these depths
    # well under the cap the tanh leaves a scale as it is
    small = torch.full((1, 1, 3, 2, 2), 1e-4)
    out = pixel_capped_scales(small, torch.ones(1, 1, 1, 2, 2), K[:, :1], 1.0)
    torch.testing.assert_close(out, small, rtol=1e-4, atol=0)
    with pytest.raises(ValueError, match="scale_max_px"):
        small_config(scale_max_px=-1.0)
