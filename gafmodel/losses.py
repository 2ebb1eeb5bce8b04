"""The GAF training objective: ``MSE + lambda LPIPS`` on current and future target views, plus the
far-centre regulariser.

``L = sum_{t, t+dt} [MSE + lambda * LPIPS(vgg)] + far``, ``lambda = 0.05`` (the paper's release), with
``far = log(sum of mu^2 over the coordinates where |mu| > 8 m) / 10`` (0 when no coordinate is that
far). LPIPS needs torchvision's ImageNet VGG16 weights in the local torch cache
(``$TORCH_HOME/hub/checkpoints/vgg16-397923af.pth``, usually ``~/.cache/torch/...``); nothing is ever
downloaded. Without them :func:`load_lpips` warns once and the loss is MSE only.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import torch
from torch import Tensor, nn

VGG16_FILE = "vgg16-397923af.pth"
_WARNED: set[str] = set()


def vgg16_weights_path() -> Path:
    """Where torchvision keeps its VGG16 ImageNet weights: ``<hub dir>/checkpoints/vgg16-397923af.pth``."""
    return Path(torch.hub.get_dir()) / "checkpoints" / VGG16_FILE


def load_lpips(
    weights_path: str | Path | None = None, device: torch.device | str = "cpu"
) -> nn.Module | None:
    """LPIPS (VGG) built without any download, or None (with one warning) when the VGG weights are absent.

    The VGG trunk is created with random weights (so torchvision never fetches anything) and then
    loaded from ``weights_path`` (default :func:`vgg16_weights_path`); LPIPS's linear layers ship inside
    the ``lpips`` wheel. The returned module is frozen and in eval mode; call it on images in [-1, 1].
    """
    path = Path(weights_path) if weights_path is not None else vgg16_weights_path()
    if not path.is_file():
        key = str(path)
        if key not in _WARNED:
            _WARNED.add(key)
            warnings.warn(
                f"LPIPS disabled: VGG16 weights not found at {path}; copy torchvision's {VGG16_FILE} "
                "there to "
                "enable it (nothing is downloaded). Using MSE only.",
                RuntimeWarning,
                stacklevel=2,
            )
        return None
    try:
        import lpips
    except ImportError:  # pragma: no cover - lpips is a project dependency
        warnings.warn(
            "LPIPS disabled: the lpips package is not installed; using MSE only.",
            RuntimeWarning,
            stacklevel=2,
        )
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torchvision's deprecation notes about `pretrained=`
        net = lpips.LPIPS(net="vgg", pretrained=True, pnet_rand=True, verbose=False)
    state = torch.load(path, map_location="cpu", weights_only=True)
    trunk = net.net
    mapped: dict[str, Tensor] = {}
    for s in range(1, trunk.N_slices + 1):
        for name, module in getattr(trunk, f"slice{s}").named_children():
            for pname, _ in module.named_parameters():
                src = f"features.{name}.{pname}"
                if src not in state:
                    raise RuntimeError(f"{path}: key {src} missing; is this torchvision's VGG16 file?")
                mapped[f"slice{s}.{name}.{pname}"] = state[src]
    trunk.load_state_dict(mapped, strict=True)
    net = net.eval().to(device)
    for p in net.parameters():
        p.requires_grad_(False)
    return net


def far_centre_regulariser(means: Tensor, threshold: float = 8.0) -> Tensor:
    """``log(sum(mu^2 where |mu| > threshold)) / 10`` over the coordinates of ``means (..., 3)``, or 0."""
    far = means.abs() > threshold
    if not bool(far.any()):
        return means.sum() * 0.0  # zero, still in the graph (zero gradient, never NaN)
    return torch.log((means * far).pow(2).sum()) / 10.0


class GafLoss(nn.Module):
    """``forward(rendered (B, 2, M, 3, H, W), targets (B, 2, M, 3, H, W), means (B, N, 3)) -> dict``.

    Time axis: t, t + dt. Returns ``loss`` (to backpropagate) and its parts ``mse_now``,
    ``mse_future``, ``lpips_now``, ``lpips_future`` (absent without LPIPS) and ``far``, detached.

    Args:
        lpips_weight: lambda (paper 0.05); 0 disables LPIPS.
        lpips: an LPIPS module, ``"auto"`` (:func:`load_lpips`, None when absent) or None.
        far_threshold: |coordinate| (m) beyond which a centre is penalised.
        future_weight: weight of the t + dt terms (paper 1).
    """

    def __init__(
        self,
        lpips_weight: float = 0.05,
        lpips: nn.Module | str | None = "auto",
        far_threshold: float = 8.0,
        future_weight: float = 1.0,
    ) -> None:
        super().__init__()
        self.lpips_weight = lpips_weight
        if lpips == "auto":
            lpips = load_lpips() if lpips_weight > 0 else None
        if isinstance(lpips, str):
            raise ValueError(f"lpips must be a module, 'auto' or None, got {lpips!r}")
        self.lpips = lpips
        self.far_threshold = far_threshold
        self.future_weight = future_weight

    @property
    def uses_lpips(self) -> bool:
        return self.lpips is not None and self.lpips_weight > 0

    def forward(self, rendered: Tensor, targets: Tensor, means: Tensor) -> dict[str, Tensor]:
        if rendered.shape != targets.shape or rendered.dim() != 6 or rendered.shape[1] != 2:
            raise ValueError(f"rendered and targets must both be (B, 2, M, 3, H, W), got "
                             f"{tuple(rendered.shape)} and {tuple(targets.shape)}")  # fmt: skip
        out: dict[str, Tensor] = {}
        total = rendered.new_zeros(())
        for i, when in enumerate(("now", "future")):
            w = 1.0 if i == 0 else self.future_weight
            mse = (rendered[:, i] - targets[:, i]).pow(2).mean()
            total = total + w * mse
            out[f"mse_{when}"] = mse.detach()
            if self.uses_lpips:
                assert self.lpips is not None
                a = rendered[:, i].flatten(0, 1) * 2 - 1
                b = targets[:, i].flatten(0, 1) * 2 - 1
                lp = self.lpips(a, b).mean()
                total = total + w * self.lpips_weight * lp
                out[f"lpips_{when}"] = lp.detach()
        far = far_centre_regulariser(means, self.far_threshold)
        out["far"] = far.detach()
        out["loss"] = total + far
        return out
