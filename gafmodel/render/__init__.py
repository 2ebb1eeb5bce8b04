"""Differentiable 3D Gaussian splatting: :func:`rasterize`.

Backends:
    ``"torch"``: the pure-PyTorch tile rasterizer (:mod:`gafmodel.render.tiles`), any device, analytic
    backward. ``"gsplat"``: gsplat's CUDA kernels (:mod:`gafmodel.render.gsplat_backend`), CUDA tensors and
    the ``gsplat`` package required. ``"auto"`` (default): gsplat for CUDA tensors when gsplat imports,
    else torch. ``"dense"``: the brute-force twin of the torch backend (:mod:`gafmodel.render._torch_impl`,
    every Gaussian at every pixel, autograd), a slow reference for tests.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from gafdata.errors import GafDataError


class RenderInputError(GafDataError, ValueError):
    """An argument of :func:`rasterize` has a wrong shape, dtype, device or value."""


class RenderBackendError(GafDataError, RuntimeError):
    """The requested backend cannot run here (e.g. gsplat without CUDA)."""


from gafmodel.render import gsplat_backend  # noqa: E402  (the error classes above come first)
from gafmodel.render._torch_impl import rasterize_dense  # noqa: E402
from gafmodel.render.tiles import rasterize_tiles  # noqa: E402

__all__ = ["RenderBackendError", "RenderInputError", "rasterize"]

Backend = Literal["auto", "torch", "gsplat", "dense"]


def _shape(t: Tensor) -> str:
    return "(" + ", ".join(str(s) for s in t.shape) + ")"


def _check(name: str, t: object, expected: tuple[int | None, ...], labels: str, what: str = "") -> Tensor:
    """``t`` must be a floating tensor of ``expected`` shape (None = any size); ``labels`` names the dims."""
    if not isinstance(t, Tensor):
        raise RenderInputError(f"rasterize: {name} must be a torch.Tensor of shape {labels}, got {type(t).__name__}")
    ok = t.dim() == len(expected) and all(e is None or e == s for e, s in zip(expected, t.shape, strict=False))
    if not ok:
        sizes = ", ".join("?" if e is None else str(e) for e in expected) + ("," if len(expected) == 1 else "")
        extra = f" {what}" if what else ""
        raise RenderInputError(f"rasterize: {name} has shape {_shape(t)}, expected {labels} = ({sizes}){extra}")
    if not t.is_floating_point():
        raise RenderInputError(f"rasterize: {name} must be a floating-point tensor, got {t.dtype}")
    return t


# Same signature as the backends (tiles.rasterize_tiles, ...) on purpose, plus the optional background/backend.
def rasterize(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    K: Tensor,
    T_cam_from_world: Tensor,
    width: int,
    height: int,
    background: Tensor | None = None,
    backend: Backend = "auto",
) -> tuple[Tensor, Tensor, Tensor]:
    """Render 3D Gaussians into pinhole cameras (EWA splatting, front-to-back alpha compositing).

    Args:
        means: ``(N, 3)`` world-frame centres (m), or ``(B, N, 3)`` for ``B`` scenes.
        quats: ``(N, 4)`` / ``(B, N, 4)`` rotations, x, y, z, w (normalised here; any sign).
        scales: ``(N, 3)`` / ``(B, N, 3)`` standard deviations along the rotated axes (m).
        opacities: ``(N,)`` / ``(B, N)`` in [0, 1].
        colors: ``(N, 3)`` / ``(B, N, 3)`` RGB in [0, 1].
        K: ``(C, 3, 3)`` / ``(B, C, 3, 3)`` pixel intrinsics ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.
        T_cam_from_world: ``(C, 4, 4)`` / ``(B, C, 4, 4)`` OpenCV world-to-camera transforms
            (x right, y down, z forward).
        width, height: image size (px).
        background: RGB composited under the remaining transmittance, anything that broadcasts to
            ``(C, 3)`` (``(B, C, 3)`` when batched), e.g. ``(3,)``; default black.
        backend: ``"auto"``, ``"torch"``, ``"gsplat"`` or ``"dense"`` (the slow reference, tests only).

    Returns:
        ``rgb (C, H, W, 3)``, ``alpha (C, H, W)`` (accumulated opacity ``1 - T_final``) and
        ``depth (C, H, W)``, each with the leading ``B`` when batched. ``depth`` is the alpha-composited
        camera z ``sum_i w_i z_i`` (m), NOT normalised by alpha (divide by ``alpha`` for the expected depth
        of covered pixels); background pixels have depth 0.

    Conventions: pixel ``(u, v)`` (column, row) has its centre at ``(u, v)`` in K's pixel frame, i.e.
    ``K @ p_cam / z`` lands on integer coordinates at pixel centres (``docs/architecture.md``).

    Rules (shared by all backends): 2D covariance ``J W Sigma W^T J^T + 0.3 I`` (px^2), per-Gaussian
    ``alpha = min(0.99, opacity * exp(-0.5 d^T Sigma2d^-1 d))``, alphas < 1/255 skipped, the walk
    stops before the Gaussian that would bring the transmittance to <= 1e-4, Gaussians with camera
    z < 0.01 m culled; Gaussians are composited in order of camera z. Differentiable in means, quats,
    scales, opacities, colors (and background); not in K or T_cam_from_world.
    """
    tensors = {
        "means": means,
        "quats": quats,
        "scales": scales,
        "opacities": opacities,
        "colors": colors,
        "K": K,
        "T_cam_from_world": T_cam_from_world,
    }
    batched = _check_inputs(tensors, width, height)
    bg = _background(background, means, K.shape[:-2], batched)
    if backend not in ("auto", "torch", "gsplat", "dense"):
        raise RenderInputError(f"rasterize: backend must be 'auto', 'torch', 'gsplat' or 'dense', got {backend!r}")
    if backend == "auto":
        backend = "gsplat" if gsplat_backend.usable(means, K) else "torch"

    args = tuple(tensors.values())  # in rasterize's argument order
    if not batched:
        args = tuple(a[None] for a in args)
        bg = bg[None]
    if backend == "torch":
        rgb, alpha, depth = rasterize_tiles(*args, width, height, bg)
    elif backend == "dense":
        rgb, alpha, depth = rasterize_dense(*args, width, height, bg)
    else:
        rgb, alpha, depth = gsplat_backend.rasterize_gsplat(*args, width, height, bg)
    if not batched:
        rgb, alpha, depth = rgb[0], alpha[0], depth[0]
    return rgb, alpha, depth


def _check_inputs(tensors: dict[str, Tensor], width: int, height: int) -> bool:
    """Check :func:`rasterize`'s tensors (by argument name), sizes, devices, dtypes and K; True when the
    inputs are batched."""
    means, K = tensors["means"], tensors["K"]
    if not isinstance(means, Tensor) or means.dim() not in (2, 3):
        got = _shape(means) if isinstance(means, Tensor) else type(means).__name__
        raise RenderInputError(f"rasterize: means has shape {got}, expected (N, 3) or (B, N, 3)")
    batched = means.dim() == 3
    lead = "B, " if batched else ""
    Bsz = (means.shape[0],) if batched else ()
    N = means.shape[-2]
    _check("means", means, (*Bsz, N, 3), f"({lead}N, 3)")
    _check("quats", tensors["quats"], (*Bsz, N, 4), f"({lead}N, 4)", "(x, y, z, w)")
    _check("scales", tensors["scales"], (*Bsz, N, 3), f"({lead}N, 3)", "(standard deviations, m)")
    _check("opacities", tensors["opacities"], (*Bsz, N), f"({lead}N,)")
    _check("colors", tensors["colors"], (*Bsz, N, 3), f"({lead}N, 3)", "(RGB)")
    if not isinstance(K, Tensor) or K.dim() != len(Bsz) + 3:
        got = _shape(K) if isinstance(K, Tensor) else type(K).__name__
        raise RenderInputError(f"rasterize: K has shape {got}, expected ({lead}C, 3, 3)")
    C = K.shape[-3]
    _check("K", K, (*Bsz, C, 3, 3), f"({lead}C, 3, 3)")
    T = tensors["T_cam_from_world"]
    _check("T_cam_from_world", T, (*Bsz, C, 4, 4), f"({lead}C, 4, 4)", "(one per camera of K)")
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise RenderInputError(f"rasterize: {name} must be a positive int (px), got {v!r}")
    for name, t in tensors.items():
        if t.device != means.device:
            raise RenderInputError(f"rasterize: {name} is on {t.device} but means is on {means.device}")
        if t.dtype != means.dtype:
            raise RenderInputError(f"rasterize: {name} has dtype {t.dtype} but means has {means.dtype}")
    with torch.no_grad():
        bad_k = (K[..., 0, 0] <= 0) | (K[..., 1, 1] <= 0) | (K[..., 1, 0] != 0) | (K[..., 2, 0] != 0)
        bad_k |= (K[..., 2, 1] != 0) | (K[..., 2, 2] != 1)
        if bool(bad_k.any()):
            raise RenderInputError(
                "rasterize: K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0 (pixels)"
            )
    return batched


def _background(background: Tensor | None, means: Tensor, cams: torch.Size, batched: bool) -> Tensor:
    """``background`` expanded to ``(*cams, 3)`` (``cams`` = ``(C,)`` or ``(B, C)``) in means' dtype and
    device; black when None."""
    target = (*cams, 3)
    if background is None:
        return torch.zeros(target, dtype=means.dtype, device=means.device)
    if not isinstance(background, Tensor):
        background = torch.as_tensor(background, dtype=means.dtype, device=means.device)
    try:
        return background.to(device=means.device, dtype=means.dtype).expand(target)
    except RuntimeError:
        raise RenderInputError(
            f"rasterize: background has shape {_shape(background)}, expected something that broadcasts "
            f"to {'(B, C, 3)' if batched else '(C, 3)'} = {target}, e.g. (3,)"
        ) from None
