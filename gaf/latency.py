"""Chunk latency of the GAF policy: a refiner-stage policy with untrained weights and one real observation.

Shared by ``scripts/bench_latency.py`` and ``scripts/gpu_check.py`` (its ``chunk_latency`` section):
latency does not depend on the weights, so :func:`make_policy` builds one from a freshly saved world-model
stage; :func:`observation` is one preprocessed ``push_button`` observation of the ``gaf_pybullet`` env;
:data:`PARTS` names the parts that ``GafPolicy.predict_action_chunk(..., timings=)`` times.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

#: The timed parts of one chunk (seconds each in ``predict_action_chunk``'s ``timings``).
PARTS = ("gaf", "init_action", "guidance", "denoise")


def observation(size: int) -> tuple[dict[str, torch.Tensor], list[str]]:
    """One preprocessed ``(1, ...)`` observation of push_button and its camera names."""
    from lerobot_env_gaf.env import make_env

    from gafdata.profile import CALIBRATION_KEY, STATE_KEY, image_key

    env = make_env("push_button", cameras="inputs", observation_width=size, observation_height=size)
    obs, _ = env.reset(seed=0)
    cams = list(obs["pixels"])
    batch = {
        image_key(c): torch.from_numpy(np.ascontiguousarray(obs["pixels"][c])).permute(2, 0, 1)[None].float() / 255.0
        for c in cams
    }
    batch[STATE_KEY] = torch.from_numpy(obs["agent_pos"])[None]
    batch[CALIBRATION_KEY] = torch.from_numpy(obs["calibration"])[None]
    env.close()
    return batch, cams


def make_policy(model_size: str, size: int, cams: list[str], workdir: Path):
    """A refiner-stage GafPolicy of ``model_size`` whose frozen GAF comes from a saved world-model stage."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot_policy_gaf import GafConfig, GafPolicy

    from gafdata.profile import (
        ACTION_KEY,
        CALIB_PER_CAMERA,
        CALIBRATION_KEY,
        POSE_DIM,
        STATE_KEY,
        calibration_names,
        image_key,
    )

    feats = {image_key(c): PolicyFeature(FeatureType.VISUAL, (3, size, size)) for c in cams}
    feats[STATE_KEY] = PolicyFeature(FeatureType.STATE, (POSE_DIM,))
    feats[CALIBRATION_KEY] = PolicyFeature(FeatureType.STATE, (CALIB_PER_CAMERA * len(cams),))
    out = {ACTION_KEY: PolicyFeature(FeatureType.ACTION, (POSE_DIM,))}
    common = dict(
        input_features=feats,
        output_features=out,
        calibration_names=calibration_names(cams),
        device="cpu",
        model_size=model_size,
        lpips_weight=0.0,
    )
    wm = GafPolicy(GafConfig(stage="world_model", **common))
    wm.save_pretrained(workdir / model_size)
    del wm
    policy = GafPolicy(GafConfig(stage="refiner", world_model_path=str(workdir / model_size), **common))
    return policy.eval()
