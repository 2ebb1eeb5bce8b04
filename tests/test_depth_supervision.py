"""The depth terms (gafmodel.depth_supervision): back-projection, the point-map and rendered-depth losses,
their masks and gradients, pooling, GafLoss's weights and their refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gafdata.geometry import project_points
from gafmodel.depth_supervision import (
    DepthSupervision,
    depth_points,
    point_map_loss,
    pool_depth,
    rendered_depth_loss,
    silhouette_loss,
)
from gafmodel.geometry import invert_transform, look_at
from gafmodel.losses import GafLoss
from gafmodel.world_model import Gaussians


def _rig(H: int = 12, W: int = 16) -> tuple[torch.Tensor, torch.Tensor]:
    """Two views of the origin, ``K (1, 2, 3, 3)`` and ``T_cam_from_world (1, 2, 4, 4)``."""
    K = np.array([[20.0, 0, (W - 1) / 2], [0, 21.0, (H - 1) / 2], [0, 0, 1]])
    eyes = torch.tensor([[1.2, 0.4, 0.6], [1.0, -0.6, 0.8]], dtype=torch.float64)
    T = torch.stack([look_at(eye, torch.zeros(3, dtype=torch.float64)) for eye in eyes])
    return torch.tensor(np.stack([K, K]))[None], T[None]


def test_depth_points_back_project_each_view_into_the_first_cameras_frame():
    H, W = 12, 16
    K, T = _rig(H, W)
    rng = np.random.default_rng(0)
    depth = torch.zeros(1, 2, H, W, dtype=torch.float64)
    expected = {}
    for v in range(2):  # world points seen at known pixels of view v
        for _ in range(5):
            p = rng.uniform(-0.2, 0.2, 3)
            uv, z = project_points(K[0, v].numpy(), T[0, v].numpy(), p[None])
            x, y = (int(np.rint(c)) for c in uv[0])
            if not (0 <= x < W and 0 <= y < H):
                continue
            # The point at that pixel's centre and the same depth.
            ray = np.linalg.inv(K[0, v].numpy()) @ np.array([x, y, 1.0])
            p_cam = ray * z[0]
            T_w_c = np.linalg.inv(T[0, v].numpy())
            depth[0, v, y, x] = z[0]
            expected[v * H * W + y * W + x] = T[0, 0].numpy() @ T_w_c @ np.append(p_cam, 1.0)
    assert len(expected) >= 6
    pts = depth_points(depth, K, T)
    assert pts.shape == (1, 2 * H * W, 3)
    for n, p0 in expected.items():
        np.testing.assert_allclose(pts[0, n].numpy(), p0[:3], atol=1e-9)
    # Pixels without depth land on their camera's centre.
    centre_1 = (T[0, 0] @ invert_transform(T[0, 1]))[:3, 3]
    np.testing.assert_allclose(pts[0, H * W + 0].numpy(), centre_1.numpy(), atol=1e-9)


def test_point_map_loss_is_the_masked_l1_and_ignores_pixels_without_depth():
    H, W = 12, 16
    K, T = _rig(H, W)
    depth = torch.full((1, 2, H, W), 1.3)
    depth[0, 1, :4] = 0.0  # no return: sky
    truth = depth_points(depth, K, T)
    assert float(point_map_loss(truth, depth, K, T)) == pytest.approx(0.0, abs=1e-6)
    means = (truth + torch.tensor([0.01, -0.02, 0.03])).requires_grad_(True)
    loss = point_map_loss(means, depth, K, T)
    assert float(loss.detach()) == pytest.approx(0.06, rel=1e-5)
    loss.backward()
    grad = means.grad.reshape(2, H, W, 3)
    assert (grad[1, :4] == 0).all() and (grad[0] != 0).all() and (grad[1, 4:] != 0).all()
    with pytest.raises(ValueError, match="resolution"):
        point_map_loss(truth[:, :-1], depth, K, T)
    empty = torch.zeros_like(depth)
    assert float(point_map_loss(means, empty, K, T).detach()) == 0.0


def test_rendered_depth_loss_compares_the_expected_depth_where_covered():
    target = torch.tensor([[1.0, 2.0, 0.0, 1.5]])
    alpha = torch.tensor([[0.8, 1.0, 1.0, 0.3]], requires_grad=True)
    composited = torch.tensor([[0.8 * 1.1, 2.4, 3.0, 0.3 * 9.0]], requires_grad=True)  # expected 1.1, 2.4
    loss = rendered_depth_loss(composited, alpha, target)
    assert float(loss.detach()) == pytest.approx((0.1 + 0.4) / 2, rel=1e-5)
    loss.backward()
    # No gradient where the target has no depth or the render does not cover the pixel.
    assert composited.grad[0, 2] == 0 and composited.grad[0, 3] == 0 and composited.grad[0, 0] != 0
    with pytest.raises(ValueError, match="one shape"):
        rendered_depth_loss(composited, alpha, target[:, :3])


#: A 16 x 16 px camera at the origin looking along +z (12 px focal length).
_WALL_K = torch.tensor([[[[12.0, 0, 7.5], [0, 12.0, 7.5], [0, 0, 1]]]])


def _wall(x_max: float = 1.2, x_min: float = -1.2, n: int = 40, scale: float = 0.05) -> Gaussians:
    """A wall of ``n x n`` grey Gaussians (opacity 0.99, isotropic ``scale`` m) at z = 2 m, x from ``x_min``
    to ``x_max`` and y from ``x_min`` to ``-x_min`` (m, camera frame of :data:`_WALL_K`)."""
    xs, ys = torch.meshgrid(torch.linspace(x_min, x_max, n), torch.linspace(x_min, -x_min, n), indexing="ij")
    means = torch.stack([xs.flatten(), ys.flatten(), torch.full((n * n,), 2.0)], -1)[None]
    N = means.shape[1]
    return Gaussians(
        means=means, delta_means=torch.zeros_like(means),
        quats=torch.tensor([0.0, 0.0, 0.0, 1.0]).expand(1, N, 4), scales=torch.full((1, N, 3), scale),
        opacities=torch.full((1, N), 0.99), colors=torch.full((1, N, 3), 0.5),
    )  # fmt: skip


def test_rendered_depth_of_a_wall_matches_its_depth():
    """The renderer's composited depth and the loss agree: a wall of Gaussians at z = 2 m in front of
    the camera renders an expected depth of 2 m."""
    _, alpha, depth = _wall().render(_WALL_K, torch.eye(4)[None, None], 16, 16, backend="torch")
    assert float(alpha.min()) > 0.9
    target = torch.full_like(depth, 2.0)
    assert float(rendered_depth_loss(depth, alpha, target)) < 0.02
    assert float(rendered_depth_loss(depth, alpha, target + 0.5)) == pytest.approx(0.5, abs=0.02)


def test_silhouette_loss_compares_alpha_with_the_surface_mask():
    # Two images: the first has returns in two of its four pixels, the second none (a padded future).
    target = torch.tensor([[[1.0, 0.0], [2.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]]])[None]  # (1, 2, 2, 2)
    alpha = torch.tensor([[[0.9, 0.2], [0.5, 0.0]], [[0.7, 0.7], [0.7, 0.7]]])[None].requires_grad_(True)
    loss = silhouette_loss(alpha, target)
    assert float(loss.detach()) == pytest.approx((0.1 + 0.2 + 0.5 + 0.0) / 4, rel=1e-6)
    loss.backward()
    assert bool((alpha.grad[0, 1] == 0).all()) and float(alpha.grad[0, 0, 0, 0]) < 0 < float(alpha.grad[0, 0, 0, 1])
    empty = silhouette_loss(alpha, torch.zeros_like(target))
    assert float(empty.detach()) == 0.0 and empty.requires_grad
    with pytest.raises(ValueError, match="one shape"):
        silhouette_loss(alpha, target[..., :1])


def test_silhouette_of_a_half_wall_rendered_by_the_rasterizer():
    """The real renderer's alpha scores against a surface mask: a wall of Gaussians over the left half
    of the image matches a target whose right half is sky, and a wall over the whole image does not."""
    target = torch.zeros(1, 1, 16, 16)
    target[..., :8] = 2.0

    def wall(x_max: float) -> torch.Tensor:
        g = _wall(x_max, x_min=-1.4, n=60, scale=0.03)
        return g.render(_WALL_K, torch.eye(4)[None, None], 16, 16, backend="torch")[1]

    half = silhouette_loss(wall(-0.08), target)  # the wall ends half a pixel left of the image's centre
    full = silhouette_loss(wall(1.4), target)
    assert float(half) < 0.08 and float(full) == pytest.approx(0.5, abs=0.03)


def test_pool_depth_averages_only_pixels_with_depth():
    d = torch.tensor([[1.0, 3.0, 0.0, 0.0], [0.0, 2.0, 0.0, 0.0]])[None, None]
    out = pool_depth(d, 2)
    assert out.shape == (1, 1, 1, 2)
    assert float(out[0, 0, 0, 0]) == pytest.approx(2.0) and float(out[0, 0, 0, 1]) == 0.0
    assert pool_depth(d, 1) is d


def _loss_inputs(B: int = 1, M: int = 2, H: int = 12, W: int = 16):
    K, T = _rig(H, W)
    depth = torch.full((B, 2, H, W), 1.3)
    means = depth_points(depth, K.float(), T.float()) + 0.02
    rendered = torch.rand(B, 2, M, 3, H, W)
    targets = torch.rand(B, 2, M, 3, H, W)
    sup = DepthSupervision(
        inputs=depth, K_inputs=K.float(), T_cam_from_world_inputs=T.float(),
        targets=torch.full((B, 2, M, H, W), 1.0), rendered=torch.full((B, 2, M, H, W), 1.2),
        alpha=torch.ones(B, 2, M, H, W),
    )  # fmt: skip
    return rendered, targets, means, sup


def test_gaf_loss_adds_the_weighted_depth_terms():
    rendered, targets, means, sup = _loss_inputs()
    base = GafLoss(lpips=None)(rendered, targets, means)
    out = GafLoss(lpips=None, depth_weight=0.5, depth_render_weight=2.0)(rendered, targets, means, depth=sup)
    assert float(out["depth"]) == pytest.approx(0.06, rel=1e-4)
    assert float(out["depth_render"]) == pytest.approx(0.2, rel=1e-4)
    assert float(out["loss"]) == pytest.approx(float(base["loss"]) + 0.5 * 0.06 + 2.0 * 0.2, rel=1e-4)
    assert "depth" not in base and not GafLoss(lpips=None).uses_depth
    sil = GafLoss(lpips=None, silhouette_weight=3.0)(rendered, targets, means, depth=sup)
    assert float(sil["silhouette"]) == 0.0  # every pixel has a return and alpha 1
    assert set(sil) - set(base) == {"silhouette"}
    # Half the alpha gone at t + dt: counted with the future (1/2 over both times), not at t only.
    sup.alpha[:, 1] = 0.0
    both = GafLoss(lpips=None, silhouette_weight=1.0)(rendered, targets, means, depth=sup)
    now = GafLoss(lpips=None, silhouette_weight=1.0, silhouette_future=False)(rendered, targets, means, depth=sup)
    assert float(both["silhouette"]) == pytest.approx(0.5) and float(now["silhouette"]) == 0.0


def test_gaf_loss_refuses_depth_weights_without_depth_maps():
    rendered, targets, means, sup = _loss_inputs()
    with pytest.raises(ValueError, match="depth_weight > 0 needs the input views' depth maps"):
        GafLoss(lpips=None, depth_weight=1.0)(rendered, targets, means)
    no_targets = DepthSupervision(sup.inputs, sup.K_inputs, sup.T_cam_from_world_inputs, None, sup.rendered, sup.alpha)
    with pytest.raises(ValueError, match="depth_render_weight > 0 needs the target views' depth maps"):
        GafLoss(lpips=None, depth_render_weight=1.0)(rendered, targets, means, depth=no_targets)
    with pytest.raises(ValueError, match="silhouette_weight > 0 needs the target views' depth maps"):
        GafLoss(lpips=None, silhouette_weight=1.0)(rendered, targets, means, depth=no_targets)
    with pytest.raises(ValueError, match="depth loss weights must be >= 0"):
        GafLoss(lpips=None, silhouette_weight=-1.0)
    with pytest.raises(ValueError, match="depth loss weights must be >= 0"):
        GafLoss(lpips=None, depth_weight=-1.0)
    with pytest.raises(ValueError, match="depth loss weights must be >= 0"):
        GafLoss(lpips=None, depth_render_weight=math.nan)


def test_depth_metrics_score_the_renders_and_the_input_gaussians():
    from gafmodel.evaluation import depth_metrics
    from gafmodel.world_model import PairBatch

    H, W, M = 12, 16, 1
    K, T = _rig(H, W)
    K, T = K.float(), T.float()
    d_in = torch.full((1, 2, H, W), 1.3)
    d_in[0, 0, 0] = 0.0
    means = depth_points(d_in, K, T) + torch.tensor([0.003, 0.004, 0.0])
    N = means.shape[1]
    g = Gaussians(
        means=means, delta_means=torch.zeros_like(means), quats=torch.zeros(1, N, 4), scales=torch.ones(1, N, 3),
        opacities=torch.ones(1, N), colors=torch.ones(1, N, 3), n_views=2, height=H, width=W,
    )  # fmt: skip
    target = torch.full((1, 2, M, H, W), 2.0)
    target[..., :3, :] = 0.0  # background: rows 0-2
    alpha = torch.ones(1, 2, M, H, W)
    alpha[..., 0, :] = 0.0  # row 0 uncovered: 1 of 3 background rows covered twice over
    alpha[:, 1, ..., 10:, :] = 0.0  # the future render leaves rows 10-11 uncovered
    depth = alpha * 2.1  # 100 mm too far where covered
    depth[:, 1, ..., 3:5, :] = 2.0 * alpha[:, 1, ..., 3:5, :]  # rows 3-4 right at t + dt
    arm = torch.zeros(1, 2, M, H, W, dtype=torch.bool)
    arm[..., 3:5, :2] = True
    batch = PairBatch(
        inputs=torch.zeros(1, 2, 3, H, W), K_inputs=K, T_cam_from_world_inputs=T,
        targets=torch.zeros(1, 2, M, 3, H, W), K_targets=K[:, None, :1].expand(1, 2, 1, 3, 3),
        T_cam_from_world_targets=T[:, None, :1].expand(1, 2, 1, 4, 4), masks_inputs=None,
        input_names=["a", "b"], target_names=["c"], depth_inputs=d_in, depth_targets=target,
    )  # fmt: skip
    out = depth_metrics(g, batch, alpha, depth, arm)
    assert out["depth_mm_now"] == pytest.approx(100.0, rel=1e-4)
    assert out["depth_mm_now_arm"] == pytest.approx(100.0, rel=1e-4)
    assert out["depth_mm_future_arm"] == pytest.approx(0.0, abs=1e-3)
    assert out["depth_mm_future"] == pytest.approx(100.0 * 5 / 7, rel=1e-4)  # rows 5-9 off, 3-4 right
    assert out["covered_now"] == 1.0 and out["floaters_now"] == pytest.approx(2 / 3)
    assert out["inputs_point_mm"] == pytest.approx(5.0, rel=1e-3)
