"""Image-quality metrics as the peers report them: PSNR, SSIM (scikit-image compatible) and LPIPS.

Images are ``(..., 3, H, W)`` float in [0, 1] (channels first, as the model renders them); every
function returns one value per image, shape ``(...)``.

- PSNR: both images clipped to [0, 1], ``10 log10(1 / MSE)``.
- SSIM: scikit-image's ``structural_similarity(a, b, gaussian_weights=True, sigma=1.5,
  use_sample_covariance=False, data_range=1, channel_axis=-1)``: an 11-tap Gaussian window (truncate
  3.5), K1 0.01, K2 0.03, the map averaged over pixels at least 5 from the border and over channels.
- LPIPS (VGG): :func:`gafmodel.losses.load_lpips`; None when the VGG weights are not on disk.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor


def psnr(pred: Tensor, target: Tensor, eps: float = 1e-10) -> Tensor:
    """PSNR (dB) per image ``(...)`` of ``(..., C, H, W)`` images, clipped to [0, 1] first."""
    mse = (pred.clamp(0, 1) - target.clamp(0, 1)).pow(2).flatten(-3).mean(-1)
    return -10.0 * torch.log10(mse.clamp_min(eps))


def _gaussian_taps(sigma: float, truncate: float, dtype: torch.dtype, device: torch.device) -> Tensor:
    radius = int(truncate * sigma + 0.5)
    x = torch.arange(-radius, radius + 1, dtype=dtype, device=device)
    k = torch.exp(-0.5 * (x / sigma) ** 2)
    return k / k.sum()


def ssim(pred: Tensor, target: Tensor, sigma: float = 1.5, truncate: float = 3.5) -> Tensor:
    """SSIM per image ``(...)`` of ``(..., C, H, W)`` images in [0, 1] (data range 1), scikit-image style.

    Only the window positions fully inside the image count (scikit-image crops ``(win - 1) / 2`` pixels
    per side after filtering, so its border mode never matters); computed in float64.
    """
    shape = pred.shape
    if pred.shape != target.shape:
        raise ValueError(f"ssim: shapes differ, {tuple(pred.shape)} vs {tuple(target.shape)}")
    C, H, W = shape[-3:]
    x = pred.reshape(-1, 1, H, W).double()
    y = target.reshape(-1, 1, H, W).double()
    taps = _gaussian_taps(sigma, truncate, torch.float64, pred.device)
    win = taps.numel()
    if win > H or win > W:
        raise ValueError(f"ssim needs images of at least {win}x{win}, got {H}x{W}")
    kx, ky = taps.reshape(1, 1, 1, win), taps.reshape(1, 1, win, 1)

    def filt(z: Tensor) -> Tensor:
        return F.conv2d(F.conv2d(z, kx), ky)

    ux, uy = filt(x), filt(y)
    uxx, uyy, uxy = filt(x * x), filt(y * y), filt(x * y)
    vx, vy, vxy = uxx - ux * ux, uyy - uy * uy, uxy - ux * uy
    c1, c2 = 0.01**2, 0.03**2
    s = ((2 * ux * uy + c1) * (2 * vxy + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2))
    per_channel = s.flatten(1).mean(-1).reshape(*shape[:-3], C)
    return per_channel.mean(-1).to(pred.dtype)


def lpips_distance(lpips_net: torch.nn.Module | None, pred: Tensor, target: Tensor) -> Tensor | None:
    """LPIPS per image ``(...)`` for ``(..., 3, H, W)`` images in [0, 1]; None when ``lpips_net`` is None."""
    if lpips_net is None:
        return None
    shape = pred.shape[:-3]
    a = pred.reshape(-1, *pred.shape[-3:]).clamp(0, 1) * 2 - 1
    b = target.reshape(-1, *target.shape[-3:]).clamp(0, 1) * 2 - 1
    return lpips_net(a, b).reshape(shape)


def image_metrics(
    pred: Tensor, target: Tensor, lpips_net: torch.nn.Module | None = None
) -> dict[str, Tensor | None]:
    """``{"psnr", "ssim", "lpips"}`` per image ``(...)`` for ``(..., 3, H, W)`` images (lpips may be None)."""
    with torch.no_grad():
        return {
            "psnr": psnr(pred, target),
            "ssim": ssim(pred, target),
            "lpips": lpips_distance(lpips_net, pred, target),
        }


def pair_metrics(
    rendered: Tensor, targets: Tensor, lpips_net: torch.nn.Module | None = None
) -> dict[str, float | None]:
    """Mean metrics for current and future views.

    ``rendered``, ``targets``: ``(B, 2, M, 3, H, W)`` (time axis: t, t + dt). Returns
    ``{"psnr_now", "ssim_now", "lpips_now", "psnr_future", ...}`` as floats (lpips None when absent).
    """
    out: dict[str, float | None] = {}
    for i, when in enumerate(("now", "future")):
        m = image_metrics(rendered[:, i], targets[:, i], lpips_net)
        for k, v in m.items():
            out[f"{k}_{when}"] = None if v is None else float(v.mean())
    return out


def mean_metrics(rows: Sequence[dict[str, float | None]]) -> dict[str, float | None]:
    """Average a list of :func:`pair_metrics` rows key by key (None stays None)."""
    if not rows:
        return {}
    out: dict[str, float | None] = {}
    for k in rows[0]:
        vals = [r[k] for r in rows if r.get(k) is not None]
        out[k] = float(sum(vals) / len(vals)) if vals else None  # type: ignore[arg-type]
    return out

