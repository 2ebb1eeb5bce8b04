"""Pre/post-processing of the GAF policy, built from LeRobot's default steps (standard step names kept).

GAF reads images in [0, 1], the 8-d EE state and the calibration vector as they are (it builds its own
relative, normalised action representation inside), so the normaliser is configured with every feature
on ``IDENTITY`` and without ``observation.calibration`` and ``masks.*``: those pass through untouched.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import NormalizerProcessorStep, PolicyAction, PolicyProcessorPipeline
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines

from gafdata.profile import CALIBRATION_KEY, MASK_KEY_PREFIX

from .configuration_gaf import GafConfig

PASS_THROUGH_PREFIXES = (CALIBRATION_KEY, MASK_KEY_PREFIX)


def make_gaf_pre_post_processors(
    config: GafConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Rename -> add batch dim -> device -> normalise (identity) and unnormalise (identity) -> cpu."""
    s = make_default_policy_processor_steps(config, dataset_stats)
    features = {
        k: v
        for k, v in {**config.input_features, **config.output_features}.items()
        if not k.startswith(PASS_THROUGH_PREFIXES)
    }
    normalize = NormalizerProcessorStep(features=features, norm_map=config.normalization_mapping, stats=dataset_stats)
    return make_policy_processor_pipelines(
        input_steps=[s.rename_observations, s.add_batch_dim, s.to_device, normalize],
        output_steps=[s.unnormalize, s.to_cpu],
    )
