"""Projection maths shared by every backend of :func:`gafmodel.render.rasterize`.

Conventions (``docs/architecture.md``): OpenCV camera axes (x right, y down, z forward), pixel intrinsics
``K`` (upper triangular, skew allowed), world-to-camera extrinsics ``T_cam_from_world``, quaternions
``(x, y, z, w)``, scales are standard deviations in metres. Pixel ``(u, v)`` has its centre at ``(u, v)``
in K's pixel frame and covers ``[u - 0.5, u + 0.5)``.

Everything here is plain differentiable torch (autograd), works on any device and dtype, and takes a
leading batch dimension ``B`` (the public API adds it when the caller has none).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from gafmodel.geometry import quat_to_matrix

NEAR_PLANE = 0.01
"""Gaussians with camera z below this (m) are culled."""
EPS2D = 0.3
"""Dilation (px^2) added to the diagonal of every 2D covariance (the usual EWA low-pass filter)."""
ALPHA_MAX = 0.99
"""Per-Gaussian alpha cap."""
ALPHA_MIN = 1.0 / 255.0
"""Alphas below this are skipped (as in 3DGS)."""
T_MIN = 1e-4
"""Front-to-back early stop: a Gaussian that would bring the transmittance to <= T_MIN is not composited,
nor is anything behind it (the rule of the 3DGS and gsplat kernels)."""
FRUSTUM_SLACK = 0.3
"""The Jacobian's x/z, y/z are clamped to the image plus this fraction of the half field of view."""


@dataclass
class Projected:
    """Screen-space Gaussians of ``B`` scenes seen by ``C`` cameras, ``N`` Gaussians each.

    Attributes:
        means2d: ``(B, C, N, 2)`` projected centres (px, integer-centre convention).
        conics: ``(B, C, N, 3)`` inverse 2D covariance ``(a, b, c)`` of ``[[a, b], [b, c]]`` (1/px^2),
            dilated covariance included.
        depths: ``(B, C, N)`` camera-frame z (m).
        cov2d: ``(B, C, N, 3)`` dilated 2D covariance ``(xx, xy, yy)`` (px^2).
        visible: ``(B, C, N)`` bool, not culled by the near plane, the image bounds or a tiny opacity.
        bbox: ``(B, C, N, 4)`` int64 ``(u0, u1, v0, v1)``, inclusive pixel bounds of the ellipse where
            ``opacity * exp(-0.5 d^T Sigma^-1 d) >= 1/255``, clipped to the image (meaningless where not
            visible). Every pixel a Gaussian can reach with an alpha that is not skipped lies inside.
    """

    means2d: Tensor
    conics: Tensor
    depths: Tensor
    cov2d: Tensor
    visible: Tensor
    bbox: Tensor


def project_gaussians(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    K: Tensor,
    T_cam_from_world: Tensor,
    width: int,
    height: int,
    analytic_backward: bool = False,
) -> Projected:
    """EWA projection of 3D Gaussians into pinhole cameras.

    Args:
        means: ``(B, N, 3)`` world-frame centres (m).
        quats: ``(B, N, 4)`` x, y, z, w (need not be unit).
        scales: ``(B, N, 3)`` standard deviations (m).
        opacities: ``(B, N)`` in [0, 1] (only used for the culling bound, not differentiated here).
        K: ``(B, C, 3, 3)`` intrinsics (px).
        T_cam_from_world: ``(B, C, 4, 4)`` OpenCV world-to-camera transforms.
        width, height: image size (px).
        analytic_backward: differentiate ``means2d``, ``conics`` and ``depths`` with the hand-written
            backward of :class:`_ProjectFunction` (a few dozen ops) instead of autograd through the
            forward (a few hundred); same values. Gradients w.r.t. K and T are not computed then.

    The 2D covariance is ``J W Sigma W^T J^T + 0.3 I`` with ``W`` the rotation of ``T_cam_from_world`` and
    ``J`` the Jacobian of the perspective projection at the centre (its x/z, y/z clamped to 1.3 times the
    field of view as in 3DGS/gsplat, so that off-screen Gaussians do not blow up).
    """
    if analytic_backward:
        means2d, conics, depths, cov2d, visible, bbox = _ProjectFunction.apply(
            means, quats, scales, opacities, K, T_cam_from_world, width, height
        )
        return Projected(means2d, conics, depths, cov2d, visible, bbox)
    return _project(means, quats, scales, opacities, K, T_cam_from_world, width, height)


# Same signature as project_gaussians on purpose (its maths; _ProjectFunction.forward adds keep).
def _project(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    K: Tensor,
    T_cam_from_world: Tensor,
    width: int,
    height: int,
    keep: dict[str, Tensor] | None = None,
) -> Projected:
    """The projection maths (see :func:`project_gaussians`); stores intermediates in ``keep`` if given."""
    R_cw = T_cam_from_world[..., :3, :3]  # (B, C, 3, 3)
    t_cw = T_cam_from_world[..., :3, 3]  # (B, C, 3)
    p_cam = torch.einsum("bcij,bnj->bcni", R_cw, means) + t_cw[:, :, None, :]  # (B, C, N, 3)
    x, y, z = p_cam.unbind(-1)

    # M = R_cw R_q diag(s), so Sigma_cam = M M^T.
    R_q = quat_to_matrix(quats)
    M_world = R_q * scales[..., None, :]  # (B, N, 3, 3)
    M = torch.einsum("bcij,bnjk->bcnik", R_cw, M_world)  # (B, C, N, 3, 3)

    fx = K[..., 0, 0, None]
    skew = K[..., 0, 1, None]
    cx = K[..., 0, 2, None]
    fy = K[..., 1, 1, None]
    cy = K[..., 1, 2, None]

    near_ok = z >= NEAR_PLANE
    z_safe = torch.where(near_ok, z, torch.ones_like(z))
    rz = 1.0 / z_safe
    xn, yn = x * rz, y * rz
    xc, yc = _clamp_to_frustum(xn, yn, fx, fy, cx, cy, width, height)

    # J = [[fx, skew], [0, fy]] @ [[1/z, 0, -xc/z], [0, 1/z, -yc/z]], applied to the rows of M.
    m0, m1, m2 = M[..., 0, :], M[..., 1, :], M[..., 2, :]  # (B, C, N, 3) each
    rz_ = rz[..., None]
    g0 = (m0 - xc[..., None] * m2) * rz_  # rows of the normalised Jacobian times M
    g1 = (m1 - yc[..., None] * m2) * rz_
    j0 = fx[..., None] * g0 + skew[..., None] * g1
    j1 = fy[..., None] * g1
    cxx = (j0 * j0).sum(-1) + EPS2D
    cxy = (j0 * j1).sum(-1)
    cyy = (j1 * j1).sum(-1) + EPS2D
    det = cxx * cyy - cxy * cxy
    inv_det = 1.0 / det
    conics = torch.stack([cyy * inv_det, -cxy * inv_det, cxx * inv_det], dim=-1)
    cov2d = torch.stack([cxx, cxy, cyy], dim=-1)
    means2d = torch.stack([fx * xn + skew * yn + cx, fy * yn + cy], dim=-1)
    if keep is not None:
        keep.update(
            R_q=R_q,
            R_cw=R_cw,
            M=M,
            x=x,
            y=y,
            rz=rz,
            near_ok=near_ok,
            xc=xc,
            yc=yc,
            g0=g0,
            g1=g1,
            j0=j0,
            j1=j1,
            conics=conics,
            fx=fx,
            fy=fy,
            skew=skew,
            in_x=(xn == xc),
            in_y=(yn == yc),
        )

    visible, bbox = _cull_and_bound(opacities, means2d, cov2d, near_ok & (det > 0), width, height)
    return Projected(means2d, conics, z, cov2d, visible, bbox)


def _clamp_to_frustum(
    xn: Tensor, yn: Tensor, fx: Tensor, fy: Tensor, cx: Tensor, cy: Tensor, width: int, height: int
) -> tuple[Tensor, Tensor]:
    """Normalised coordinates ``x/z``, ``y/z`` ``(B, C, N)`` clamped to the image plus
    :data:`FRUSTUM_SLACK` of the half field of view per side (``fx`` .. ``cy``: ``(B, C, 1)``, px)."""
    # The image spans u in [-0.5, width - 0.5], v in [-0.5, height - 0.5] (integer pixel centres).
    tan_x = 0.5 * width / fx
    tan_y = 0.5 * height / fy
    lim_x_pos = (width - 0.5 - cx) / fx + FRUSTUM_SLACK * tan_x
    lim_x_neg = (cx + 0.5) / fx + FRUSTUM_SLACK * tan_x
    lim_y_pos = (height - 0.5 - cy) / fy + FRUSTUM_SLACK * tan_y
    lim_y_neg = (cy + 0.5) / fy + FRUSTUM_SLACK * tan_y
    xc = torch.minimum(torch.maximum(xn, -lim_x_neg), lim_x_pos)
    yc = torch.minimum(torch.maximum(yn, -lim_y_neg), lim_y_pos)
    return xc, yc


@torch.no_grad()
def _cull_and_bound(
    opacities: Tensor, means2d: Tensor, cov2d: Tensor, ok: Tensor, width: int, height: int
) -> tuple[Tensor, Tensor]:
    """:attr:`Projected.visible` and :attr:`Projected.bbox` from the opacities ``(B, N)``, the screen
    centres ``(B, C, N, 2)`` and covariances ``(B, C, N, 3)`` (px, px^2); ``ok (B, C, N)``: in front of
    the near plane with a positive-definite covariance."""
    o = opacities.detach()[:, None, :].expand_as(ok)
    # Largest Mahalanobis distance^2 with an alpha >= 1/255: o * exp(-q/2) >= 1/255.
    q_max = 2.0 * torch.log((o * 255.0).clamp_min(1.0))
    margin = 1e-3  # px: candidates only; the exact alpha test decides
    rx = torch.sqrt(q_max * cov2d[..., 0].detach()) + margin
    ry = torch.sqrt(q_max * cov2d[..., 2].detach()) + margin
    mx, my = means2d.detach().unbind(-1)
    finite = torch.isfinite(mx) & torch.isfinite(my) & torch.isfinite(rx) & torch.isfinite(ry)
    big = float(max(width, height) + 1)
    u0 = torch.ceil((mx - rx).clamp(-big, big)).clamp_min(0)
    u1 = torch.floor((mx + rx).clamp(-big, big)).clamp_max(width - 1)
    v0 = torch.ceil((my - ry).clamp(-big, big)).clamp_min(0)
    v1 = torch.floor((my + ry).clamp(-big, big)).clamp_max(height - 1)
    visible = ok & finite & (o * 255.0 >= 1.0) & (u0 <= u1) & (v0 <= v1)
    bbox = torch.stack([u0, u1, v0, v1], dim=-1).to(torch.int64)
    return visible, bbox


class _ProjectFunction(torch.autograd.Function):
    """:func:`_project` with a hand-written backward to means, quats and scales."""

    @staticmethod
    def forward(ctx, means, quats, scales, opacities, K, T_cam_from_world, width, height):  # type: ignore[override]
        keep: dict[str, Tensor] = {}
        with torch.no_grad():
            p = _project(means, quats, scales, opacities, K, T_cam_from_world, width, height, keep)
        ctx.keep = keep
        ctx.save_for_backward(quats, scales)
        ctx.mark_non_differentiable(p.cov2d, p.visible, p.bbox)
        return p.means2d, p.conics, p.depths, p.cov2d, p.visible, p.bbox

    @staticmethod
    def backward(ctx, g_means2d, g_conics, g_depths, *_unused):  # type: ignore[override]
        quats, scales = ctx.saved_tensors
        k = ctx.keep
        fx, fy, skew, rz = k["fx"], k["fy"], k["skew"], k["rz"]  # (B, C, 1) x3, (B, C, N)
        a, b, c = k["conics"].unbind(-1)
        ga, gb, gc = g_conics.unbind(-1)
        # conic = inverse of the covariance (xx, xy, yy)
        g_xx = -(a * a * ga + a * b * gb + b * b * gc)
        g_yy = -(b * b * ga + b * c * gb + c * c * gc)
        g_xy = -(2.0 * a * b * ga + (a * c + b * b) * gb + 2.0 * b * c * gc)
        j0, j1 = k["j0"], k["j1"]
        d_j0 = 2.0 * g_xx[..., None] * j0 + g_xy[..., None] * j1
        d_j1 = 2.0 * g_yy[..., None] * j1 + g_xy[..., None] * j0
        d_g0 = fx[..., None] * d_j0
        d_g1 = skew[..., None] * d_j0 + fy[..., None] * d_j1
        M = k["M"]
        m2 = M[..., 2, :]
        xc, yc = k["xc"], k["yc"]
        rz_ = rz[..., None]
        d_M = torch.stack([rz_ * d_g0, rz_ * d_g1, -rz_ * (xc[..., None] * d_g0 + yc[..., None] * d_g1)], dim=-2)
        d_xc = -rz * (m2 * d_g0).sum(-1)
        d_yc = -rz * (m2 * d_g1).sum(-1)
        d_rz = ((k["g0"] * d_g0).sum(-1) + (k["g1"] * d_g1).sum(-1)) / rz  # g = (m - c m2) rz
        gu, gv = g_means2d.unbind(-1)
        d_xn = fx * gu + d_xc * k["in_x"]
        d_yn = skew * gu + fy * gv + d_yc * k["in_y"]
        d_rz = d_rz + k["x"] * d_xn + k["y"] * d_yn
        d_z = g_depths - rz * rz * d_rz * k["near_ok"]
        d_pcam = torch.stack([rz * d_xn, rz * d_yn, d_z], dim=-1)  # (B, C, N, 3)

        R_cw = k["R_cw"]
        g_means = torch.einsum("bcji,bcnj->bni", R_cw, d_pcam)
        d_Mw = torch.einsum("bcji,bcnjk->bnik", R_cw, d_M)  # (B, N, 3, 3)
        R_q = k["R_q"]
        g_scales = (d_Mw * R_q).sum(-2)
        G = d_Mw * scales[..., None, :]  # dL/dR_q
        qn_norm = quats.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        x, y, z, w = (quats / qn_norm).unbind(-1)
        G00, G01, G02 = G[..., 0, 0], G[..., 0, 1], G[..., 0, 2]
        G10, G11, G12 = G[..., 1, 0], G[..., 1, 1], G[..., 1, 2]
        G20, G21, G22 = G[..., 2, 0], G[..., 2, 1], G[..., 2, 2]
        s01, s02, s12 = G01 + G10, G02 + G20, G12 + G21
        d01, d20, d12 = G10 - G01, G02 - G20, G21 - G12
        g_qn = 2.0 * torch.stack(
            [
                y * s01 + z * s02 + w * d12 - 2.0 * x * (G11 + G22),
                x * s01 + z * s12 + w * d20 - 2.0 * y * (G00 + G22),
                x * s02 + y * s12 + w * d01 - 2.0 * z * (G00 + G11),
                x * d12 + y * d20 + z * d01,
            ],
            dim=-1,
        )
        qn = torch.stack([x, y, z, w], dim=-1)
        g_quats = (g_qn - qn * (qn * g_qn).sum(-1, keepdim=True)) / qn_norm
        return g_means, g_quats, g_scales, None, None, None, None, None


def alpha_from_offsets(dx: Tensor, dy: Tensor, conic: Tensor, opacity: Tensor) -> Tensor:
    """Per-pair alpha ``min(0.99, o exp(-0.5 d^T Sigma^-1 d))`` for offsets ``d = pixel - mean`` (px);
    ``conic`` ``(..., 3)`` broadcast against ``dx``. Skipping (< 1/255) is left to the caller."""
    a, b, c = conic.unbind(-1)
    q = a * dx * dx + 2.0 * b * dx * dy + c * dy * dy
    return torch.clamp(opacity * torch.exp(-0.5 * q), max=ALPHA_MAX)
