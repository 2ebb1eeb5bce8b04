"""gsplat (CUDA) backend of :func:`gafmodel.render.rasterize`, written against gsplat 1.5's documented
``gsplat.rasterization(means, quats, scales, opacities, colors, viewmats, Ks, width, height, ...)``.

What the adapter converts so that both backends give the same images:

- quaternions: ours are ``(x, y, z, w)``, gsplat's ``(w, x, y, z)``;
- pixel centres: gsplat samples pixel ``(u, v)`` at ``(u + 0.5, v + 0.5)``, ours at ``(u, v)``, so ``cx``
  and ``cy`` are shifted by +0.5 px (this also makes gsplat's frustum clamp of the Jacobian match ours);
- ``T_cam_from_world`` is gsplat's ``viewmats`` (world-to-camera, OpenCV axes) as is; scales are standard
  deviations in both; ``render_mode="RGB+D"`` gives the un-normalised ``sum_i w_i z_i`` depth as ours;
  ``near_plane=0.01``, ``eps2d=0.3``, ``rasterize_mode="classic"``, and backgrounds ``(C, 3)``.

Known differences: gsplat caps alpha at 0.999 instead of 0.99, so opacities are clamped to 0.99 before
the call; this is exact for opacities <= 0.99 and differs by < 1 % of alpha above (where gsplat then also
gives no opacity gradient). gsplat has no intrinsic skew: a K with skew is refused here (``"auto"``
falls back to the torch backend).
"""

from __future__ import annotations

import importlib
from types import ModuleType

import torch
from torch import Tensor

from gafmodel.render.projection import ALPHA_MAX, EPS2D, NEAR_PLANE

_GSPLAT: ModuleType | bool | None = False  # False: not tried yet


def _import_gsplat() -> ModuleType | None:
    global _GSPLAT
    if _GSPLAT is False:
        try:
            _GSPLAT = importlib.import_module("gsplat")
        except Exception:  # ImportError, or a broken CUDA extension build
            _GSPLAT = None
    return _GSPLAT  # type: ignore[return-value]


def usable(means: Tensor, K: Tensor) -> bool:
    """Whether ``backend="auto"`` should use gsplat: CUDA tensors, gsplat importable, no skew in ``K``."""
    if not (means.is_cuda and torch.cuda.is_available()):
        return False
    if _import_gsplat() is None:
        return False
    return not bool((K[..., 0, 1] != 0).any())


def gsplat_arguments(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    K: Tensor,
    T_cam_from_world: Tensor,
    background: Tensor,
) -> dict[str, Tensor]:
    """Our conventions -> gsplat's, for ONE scene: means ``(N, 3)``, quats ``(N, 4)`` xyzw, scales ``(N, 3)``,
    opacities ``(N,)``, colors ``(N, 3)``, K ``(C, 3, 3)``, T ``(C, 4, 4)``, background ``(C, 3)``."""
    q = quats / quats.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    Ks = K.clone()
    Ks[..., 0, 2] = Ks[..., 0, 2] + 0.5
    Ks[..., 1, 2] = Ks[..., 1, 2] + 0.5
    args = {
        "means": means,
        "quats": q[..., [3, 0, 1, 2]],  # xyzw -> wxyz
        "scales": scales,
        "opacities": opacities.clamp(max=ALPHA_MAX),
        "colors": colors,
        "viewmats": T_cam_from_world,
        "Ks": Ks,
        "backgrounds": background,
    }
    return {k: v.float().contiguous() for k, v in args.items()}  # gsplat's kernels are float32


# Same signature as gafmodel.render.tiles.rasterize_tiles (plus the module) on purpose (gsplat-style twins).
def _call_gsplat(
    gsplat: ModuleType,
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
    """Run ``gsplat.rasterization`` scene by scene on batched inputs (see :func:`rasterize_gsplat`)."""
    rgbs, alphas, depths = [], [], []
    for b in range(means.shape[0]):
        kw = gsplat_arguments(
            means[b], quats[b], scales[b], opacities[b], colors[b], K[b], T_cam_from_world[b], background[b]
        )
        render_colors, render_alphas, _meta = gsplat.rasterization(
            **kw,
            width=width,
            height=height,
            near_plane=NEAR_PLANE,
            eps2d=EPS2D,
            render_mode="RGB+D",
            rasterize_mode="classic",
            camera_model="pinhole",
        )  # (C, H, W, 4), (C, H, W, 1)
        rgbs.append(render_colors[..., :3].to(means.dtype))
        depths.append(render_colors[..., 3].to(means.dtype))
        alphas.append(render_alphas[..., 0].to(means.dtype))
    return torch.stack(rgbs), torch.stack(alphas), torch.stack(depths)


# Same signature as gafmodel.render.tiles.rasterize_tiles on purpose (gsplat-style twins, tested against
# each other in tests/test_render.py).
def rasterize_gsplat(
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
    """gsplat backend on batched inputs: means ``(B, N, 3)``, quats ``(B, N, 4)`` xyzw, scales
    ``(B, N, 3)``, opacities ``(B, N)``, colors ``(B, N, 3)``, K ``(B, C, 3, 3)``, T ``(B, C, 4, 4)``,
    background ``(B, C, 3)``; returns rgb ``(B, C, H, W, 3)``, alpha ``(B, C, H, W)``, depth ``(B, C, H, W)``.
    """
    from gafmodel.render import RenderBackendError

    if not torch.cuda.is_available() or not means.is_cuda:
        where = "CUDA is not available" if not torch.cuda.is_available() else f"the tensors are on {means.device}"
        raise RenderBackendError(
            f"rasterize: backend='gsplat' needs CUDA tensors, but {where}; use backend='torch' or 'auto'"
        )
    gsplat = _import_gsplat()
    if gsplat is None:
        raise RenderBackendError(
            "rasterize: backend='gsplat' needs the gsplat package (pip install gsplat), which does not "
            "import here; use backend='torch' or 'auto'"
        )
    if bool((K[..., 0, 1] != 0).any()):
        raise RenderBackendError(
            "rasterize: backend='gsplat' does not support intrinsics with skew (K[0, 1] != 0); use backend='torch'"
        )
    return _call_gsplat(gsplat, means, quats, scales, opacities, colors, K, T_cam_from_world, width, height, background)
