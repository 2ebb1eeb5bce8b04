"""Brute-force dense reference rasterizer: every Gaussian evaluated at every pixel, sorted by depth.

Memory is ``O(B * C * H * W * N)``: for tests on small scenes only. It follows exactly the rules of the
fast backends (see :mod:`gafmodel.render.projection`): alpha ``min(0.99, o exp(-0.5 d^T Sigma^-1 d))``,
alphas below 1/255 skipped, the front-to-back walk stops before the Gaussian that would bring the
transmittance to <= 1e-4, near-plane (z < 0.01 m) culling. Gradients come from plain autograd.
"""

from __future__ import annotations

import torch
from torch import Tensor

from gafmodel.render.projection import ALPHA_MIN, T_MIN, alpha_from_offsets, project_gaussians


# Same signature as gafmodel.render.tiles.rasterize_tiles on purpose (gsplat-style twins, tested against
# each other in tests/test_render.py).
def rasterize_dense(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    K: Tensor,
    T_cam_from_world: Tensor,
    width: int,
    height: int,
    background: Tensor,
) -> tuple[Tensor, Tensor, Tensor]:
    """Dense twin of :func:`gafmodel.render.tiles.rasterize_tiles`, batched inputs only.

    Args: means ``(B, N, 3)``, quats ``(B, N, 4)`` xyzw, scales ``(B, N, 3)``, opacities ``(B, N)``,
    colors ``(B, N, 3)``, K ``(B, C, 3, 3)``, T_cam_from_world ``(B, C, 4, 4)``, background ``(B, C, 3)``.
    Returns rgb ``(B, C, H, W, 3)``, alpha ``(B, C, H, W)``, depth ``(B, C, H, W)`` (``sum_i w_i z_i``).
    """
    B, N = means.shape[:2]
    C = K.shape[1]
    proj = project_gaussians(means, quats, scales, opacities, K, T_cam_from_world, width, height)
    order = torch.argsort(proj.depths.detach(), dim=-1, stable=True)  # (B, C, N) front to back

    def take(x: Tensor) -> Tensor:  # (B, C, N, ...) -> sorted along N
        idx = order.reshape(*order.shape, *([1] * (x.dim() - 3))).expand_as(x)
        return torch.gather(x, 2, idx)

    means2d = take(proj.means2d)
    conics = take(proj.conics)
    depths = take(proj.depths)
    near_ok = take(proj.depths.detach() >= 0.01)
    opac = take(opacities[:, None, :].expand(B, C, N))
    cols = take(colors[:, None].expand(B, C, N, 3))

    dt = means.dtype
    v, u = torch.meshgrid(
        torch.arange(height, dtype=dt, device=means.device),
        torch.arange(width, dtype=dt, device=means.device),
        indexing="ij",
    )
    # (B, C, P, N) with P = H * W
    dx = u.reshape(1, 1, -1, 1) - means2d[:, :, None, :, 0]
    dy = v.reshape(1, 1, -1, 1) - means2d[:, :, None, :, 1]
    alpha = alpha_from_offsets(dx, dy, conics[:, :, None], opac[:, :, None])
    alpha = torch.where((alpha >= ALPHA_MIN) & near_ok[:, :, None], alpha, torch.zeros_like(alpha))

    # Inclusion: the walk stops (exclusively) at the first Gaussian with T_before * (1 - a) <= T_MIN.
    with torch.no_grad():
        t_after = torch.cumprod(1.0 - alpha.detach(), dim=-1)
        included = t_after > T_MIN
    alpha = alpha * included
    one_minus = 1.0 - alpha
    T_after = torch.cumprod(one_minus, dim=-1)
    T_before = torch.cat([torch.ones_like(T_after[..., :1]), T_after[..., :-1]], dim=-1)
    w = alpha * T_before  # (B, C, P, N)
    T_final = T_after[..., -1]  # (B, C, P)

    rgb = torch.einsum("bcpn,bcnk->bcpk", w, cols) + T_final[..., None] * background[:, :, None, :]
    depth = torch.einsum("bcpn,bcn->bcp", w, depths)
    acc = 1.0 - T_final
    return (
        rgb.reshape(B, C, height, width, 3),
        acc.reshape(B, C, height, width),
        depth.reshape(B, C, height, width),
    )
