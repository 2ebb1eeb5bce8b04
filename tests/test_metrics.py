"""Metrics: PSNR known values, SSIM against scikit-image, LPIPS loading without downloads."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from skimage.metrics import structural_similarity

from gafmodel import losses
from gafmodel.losses import GafLoss, load_lpips
from gafmodel.metrics import image_metrics, lpips_distance, mean_metrics, pair_metrics, psnr, ssim


def test_psnr_known_values() -> None:
    a = torch.full((2, 3, 8, 8), 0.5)
    assert psnr(a, a + 0.1).tolist() == pytest.approx([20.0, 20.0], abs=1e-4)  # MSE 0.01
    assert psnr(a, a + 0.01)[0].item() == pytest.approx(40.0, abs=1e-3)
    # Clipped to [0, 1] first: 1.5 vs 1.0 is a perfect match (capped at 100 dB by eps 1e-10).
    assert psnr(torch.full((3, 4, 4), 1.5), torch.ones(3, 4, 4)).item() == pytest.approx(100.0)
    # 0 vs 1 everywhere: MSE 1, 0 dB; half the pixels off by 1: MSE 0.5, 3.0103 dB.
    assert psnr(torch.zeros(3, 4, 4), torch.ones(3, 4, 4)).item() == pytest.approx(0.0)
    half = torch.zeros(3, 4, 4)
    half[:, :2] = 1
    assert psnr(half, torch.zeros(3, 4, 4)).item() == pytest.approx(10 * math.log10(2), abs=1e-5)


@pytest.mark.parametrize("shape", [(32, 32), (40, 57), (11, 23)])
def test_ssim_matches_scikit_image(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    for noise in (0.02, 0.2, 1.0):
        a = rng.random((*shape, 3))
        b = np.clip(a + rng.normal(0, noise, a.shape), 0, 1) if noise < 1 else rng.random((*shape, 3))
        ref = structural_similarity(
            a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1, channel_axis=-1
        )
        ours = ssim(
            torch.from_numpy(a).permute(2, 0, 1).float(), torch.from_numpy(b).permute(2, 0, 1).float()
        )
        assert abs(ours.item() - ref) < 1e-4, (noise, ours.item(), ref)
    x = torch.rand(2, 5, 3, *shape)
    assert ssim(x, x).shape == (2, 5) and torch.allclose(ssim(x, x), torch.ones(2, 5))
    with pytest.raises(ValueError, match="at least 11x11"):
        ssim(torch.rand(3, 8, 8), torch.rand(3, 8, 8))


def test_pair_metrics_layout() -> None:
    gen = torch.Generator().manual_seed(0)
    t = torch.rand(2, 2, 3, 3, 16, 16, generator=gen)
    r = t.clone()
    r[:, 1] = (r[:, 1] + 0.1).clamp(0, 1)  # only the future is off
    m = pair_metrics(r, t)
    assert m["psnr_now"] == pytest.approx(100.0) and m["ssim_now"] == pytest.approx(1.0)
    assert m["psnr_future"] < 30 and m["lpips_now"] is None and m["lpips_future"] is None
    avg = mean_metrics([m, {**m, "psnr_future": m["psnr_future"] + 2}])
    assert avg["psnr_future"] == pytest.approx(m["psnr_future"] + 1)
    assert image_metrics(r[0, 0], t[0, 0])["psnr"].shape == (3,)


def test_lpips_absent_warns_once_and_loss_is_mse_only(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "empty"))
    monkeypatch.setattr(losses, "_WARNED", set())
    with pytest.warns(
        RuntimeWarning, match=r"LPIPS disabled: VGG16 weights not found at .*vgg16-397923af\.pth"
    ):
        assert load_lpips() is None
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a second call stays quiet
        assert load_lpips() is None
        loss = GafLoss(lpips_weight=0.05)
    assert not loss.uses_lpips
    assert lpips_distance(None, torch.rand(3, 8, 8), torch.rand(3, 8, 8)) is None


def test_lpips_loads_local_vgg_weights_without_download(tmp_path, monkeypatch) -> None:
    """A VGG16 file with the real key names (random values) in the torch cache enables LPIPS."""
    import torchvision

    def no_download(*args, **kwargs):
        raise AssertionError("tried to download weights")

    monkeypatch.setattr(torch.hub, "load_state_dict_from_url", no_download)
    monkeypatch.setattr(torch.hub, "download_url_to_file", no_download)
    torch.manual_seed(0)
    feats = torchvision.models.vgg.make_layers(torchvision.models.vgg.cfgs["D"])
    ckpt = tmp_path / "hub" / "checkpoints"
    ckpt.mkdir(parents=True)
    torch.save({f"features.{k}": v for k, v in feats.state_dict().items()}, ckpt / "vgg16-397923af.pth")
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    net = load_lpips()
    assert net is not None
    loaded = dict(net.net.named_parameters())
    torch.testing.assert_close(loaded["slice1.0.weight"], feats[0].weight)
    torch.testing.assert_close(loaded["slice5.28.weight"], feats[28].weight)
    a = torch.rand(2, 3, 32, 32)
    d = lpips_distance(net, a, a)
    assert d is not None and d.shape == (2,) and d.abs().max() < 1e-6
    assert lpips_distance(net, a, torch.rand(2, 3, 32, 32)).min() > 0  # type: ignore[union-attr]
    loss = GafLoss(lpips=net)
    r = torch.rand(1, 2, 1, 3, 32, 32, requires_grad=True)
    out = loss(r, torch.rand(1, 2, 1, 3, 32, 32), torch.zeros(1, 4, 3))
    assert "lpips_now" in out and "lpips_future" in out
    out["loss"].backward()
    assert r.grad is not None and torch.isfinite(r.grad).all()
