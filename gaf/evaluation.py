"""Evaluate the world model of a GAF policy checkpoint (a ``pretrained_model`` folder written by
``lerobot-train --policy.type=gaf``, or a Hub repo id) on a frame-pair dataset.

Loading the policy needs the plugin, so it happens here, in the application; the metrics and pictures
themselves are :mod:`gafmodel.evaluation`'s, given the model. Used by ``gafdata demo`` and
``scripts/reproduce.py``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from gafmodel.evaluation import evaluate_model, save_model_renders
from gafmodel.world_model import GaussianActionField


def load_policy_world_model(checkpoint: str | Path) -> tuple[GaussianActionField, Any]:
    """The world model and config of a GAF policy checkpoint (a ``pretrained_model`` folder or repo id)."""
    from lerobot_policy_gaf.modeling_gaf import GafPolicy

    policy = GafPolicy.from_pretrained(str(checkpoint))
    if policy.gaf is None:
        from gafdata.errors import GafDataError

        raise GafDataError(f"{checkpoint}: this GAF checkpoint has no world model (use_world_model=false)")
    policy.eval()
    return policy.gaf, policy.config


@torch.no_grad()
def evaluate_checkpoint(
    checkpoint: str | Path, dataset: str | Path, max_pairs: int | None = 64, lpips: bool = True
) -> dict[str, Any]:
    """PSNR / SSIM / LPIPS of current and future views of a GAF checkpoint on the pairs of ``dataset``
    (at the checkpoint's Δt, inputs its ``world_model_cameras``): see :func:`gafmodel.evaluation.evaluate_model`."""
    from gafdata.pairs import FramePairs

    model, cfg = load_policy_world_model(checkpoint)
    pairs = FramePairs(dataset, dt_frames=cfg.dt_frames)
    return evaluate_model(model, pairs, cfg.world_model_cameras, max_pairs=max_pairs, lpips=lpips)


@torch.no_grad()
def save_prediction_renders(
    checkpoint: str | Path, dataset: str | Path, out_dir: str | Path, n_pictures: int = 2
) -> tuple[list[Path], dict[str, Any]]:
    """Pictures of rendered vs target views (current and future) for a few pairs of ``dataset``, and their
    metrics: see :func:`gafmodel.evaluation.save_model_renders`."""
    from gafdata.pairs import FramePairs

    model, cfg = load_policy_world_model(checkpoint)
    pairs = FramePairs(dataset, dt_frames=cfg.dt_frames)
    return save_model_renders(model, pairs, cfg.world_model_cameras, out_dir, n_pictures)
