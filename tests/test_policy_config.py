"""The policy config hands its flags to the model configs: every ``RefinerConfig`` field is reachable from
``GafConfig``, the shared defaults agree (they are read, not re-declared), and flat ``--policy.*`` flags parse."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import draccus
import pytest
from lerobot.configs.policies import PreTrainedConfig

sys.path.insert(0, str(Path(__file__).parent))
import _gaf_synthetic as syn
from lerobot_policy_gaf import GafConfig
from lerobot_policy_gaf.configuration_gaf import REFINER_FLAGS

from gafmodel.config import GafModelConfig
from gafmodel.refiner.diffusion import REFINER_PRESETS, RefinerConfig

SIZE = 32
DERIVED = {"n_cameras", "horizon", "image_size", "gaf_channels", "action_low", "action_high"}
"""RefinerConfig fields that ``GafConfig.refiner_config`` computes from other policy fields."""
NOT_EXPOSED = {"loss_weights"}
"""RefinerConfig fields the policy leaves at their default (no ``--policy.*`` flag)."""


def _config(**kw) -> GafConfig:
    inp, out, names = syn.features(SIZE)
    base = dict(input_features=inp, output_features=out, calibration_names=names, device="cpu")
    return GafConfig(**{**base, "n_action_steps": 4, "dt_frames": 4, **kw})


def _defaults(cls: type) -> dict[str, object]:
    return {f.name: f.default for f in dataclasses.fields(cls)}


def test_every_refiner_field_is_reachable_and_the_defaults_agree():
    fields = {f.name for f in dataclasses.fields(RefinerConfig)}
    presets = set().union(*(p.keys() for p in REFINER_PRESETS.values()))
    mapped = set(REFINER_FLAGS.values())
    assert mapped | DERIVED | presets | NOT_EXPOSED == fields, "a RefinerConfig field has no policy route"
    assert not mapped & (DERIVED | presets | NOT_EXPOSED), "a RefinerConfig field has two routes"
    policy, refiner = _defaults(GafConfig), _defaults(RefinerConfig)
    for src, dst in REFINER_FLAGS.items():
        assert policy[src] == refiner[dst], f"--policy.{src} default differs from RefinerConfig.{dst}"
    assert policy["guidance_gaf_render"] == refiner["gaf_channels"]
    assert policy["gripper_token"] == _defaults(GafModelConfig)["gripper_token"]


def _copied_field_by_field(config: GafConfig) -> RefinerConfig:
    """The build ``GafPolicy`` used before the config was handed over: a deliberate copy of the old
    ``GafPolicy.__init__`` code, kept as the reference that ``GafConfig.refiner_config`` must equal."""
    norm = config.action_norm == "dataset" and config.action_low is not None
    _, H, W = config.image_shape
    side = config.refiner_image_size or REFINER_PRESETS[config.model_size]["image_size"][0]
    return RefinerConfig.preset(
        config.model_size,
        image_size=(min(side, H), min(side, W)),
        n_cameras=len(config.input_cameras),
        horizon=config.n_action_steps,
        gaf_channels=config.guidance_gaf_render and config.use_world_model,
        translation_range=config.translation_range,
        rotation_range=config.rotation_range,
        num_train_timesteps=config.num_train_timesteps,
        num_inference_steps=config.num_inference_steps,
        init_noise_level=config.init_noise_level,
        mesh=config.guidance_mesh,
        x0_source=config.refiner_x0_source,
        action_low=tuple(config.action_low) if norm and config.action_low else None,
        action_high=tuple(config.action_high) if norm and config.action_high else None,
    )


BOUNDS = dict(action_low=[-0.1, -0.1, -0.1, -0.5, -0.5, -0.5], action_high=[0.1, 0.2, 0.1, 0.5, 0.5, 0.6])


@pytest.mark.parametrize(
    "kw",
    [
        {},
        dict(stage="refiner", translation_range=0.2, rotation_range=0.5, num_train_timesteps=40,
             num_inference_steps=4, init_noise_level=0.3, guidance_mesh="visual", refiner_x0_source="eps",
             guidance_gaf_render=True, refiner_image_size=16, input_cameras=["wrist"], **BOUNDS),
        dict(stage="refiner", use_world_model=False, guidance_gaf_render=True, action_norm="fixed", **BOUNDS),
        dict(model_size="base", refiner_image_size=64, gripper_token="images+state"),
    ],
)  # fmt: skip
def test_refiner_config_is_the_field_by_field_build(kw):
    config = _config(**kw)
    assert config.refiner_config() == _copied_field_by_field(config)
    assert config.world_model_config() == GafModelConfig.preset(config.model_size, gripper_token=config.gripper_token)
    for src, dst in REFINER_FLAGS.items():
        assert getattr(config.refiner_config(), dst) == getattr(config, src)


def test_flat_policy_flags_still_parse():
    @dataclasses.dataclass
    class Cli:
        policy: PreTrainedConfig | None = None

    flags = ["type=gaf", "device=cpu", "init_noise_level=0.2", "guidance_mesh=visual", "refiner_x0_source=eps"]
    args = [f"--policy.{f}" for f in [*flags, "gripper_token=images"]]
    cfg = draccus.parse(Cli, args=args).policy
    assert isinstance(cfg, GafConfig)
    assert (cfg.init_noise_level, cfg.guidance_mesh, cfg.refiner_x0_source) == (0.2, "visual", "eps")
    assert cfg.gripper_token == "images" and cfg.translation_range == RefinerConfig().translation_range


def test_saved_config_loads_with_the_same_model_configs(tmp_path):
    config = _config(stage="refiner", use_world_model=False, init_noise_level=0.3, refiner_x0_source="eps", **BOUNDS)
    config.save_pretrained(tmp_path)
    loaded = PreTrainedConfig.from_pretrained(tmp_path)
    assert isinstance(loaded, GafConfig)
    assert loaded.refiner_config() == config.refiner_config()
    assert loaded.world_model_config() == config.world_model_config()
