"""The private LeRobot symbols gaf wraps (gafdata.lerobot_internals) still exist in the installed LeRobot.

A failure here means LeRobot changed under a wrapper: read the wrapper against the new version, fix it,
and update ``CHECKED_LEROBOT_VERSION``. (The installed version itself is not pinned by a test.)
"""

from __future__ import annotations

import importlib
import inspect
import json

import pytest

from gafdata import lerobot_internals, profile


@pytest.mark.parametrize(("module", "attribute"), lerobot_internals.PRIVATE_SYMBOLS)
def test_wrapped_private_symbol_exists(module: str, attribute: str):
    obj = importlib.import_module(module)
    for part in attribute.split("."):
        assert hasattr(obj, part), f"{module}.{attribute}: gone from the installed lerobot"
        obj = getattr(obj, part)
    assert callable(obj)


def test_streaming_encoder_hook_signature():
    """``dataset_class_with_encoder`` overrides the hook with LeRobot's parameters, in LeRobot's order."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ours = lerobot_internals.dataset_class_with_encoder(lambda fps, rgb, threads: (fps, rgb, threads))
    assert issubclass(ours, LeRobotDataset)
    theirs = list(inspect.signature(LeRobotDataset._build_streaming_encoder).parameters)
    assert list(inspect.signature(ours._build_streaming_encoder).parameters) == theirs
    assert ours._build_streaming_encoder(10, "rgb", None, 30, 2) == (10, "rgb", 2)


def test_skip_embed_images_restores_lerobot():
    from lerobot.datasets import dataset_writer

    original = dataset_writer.embed_images
    with lerobot_internals.skip_embed_images():
        assert dataset_writer.embed_images is not original
    assert dataset_writer.embed_images is original


def test_save_config_files_writes_what_save_pretrained_writes(tmp_path):
    from lerobot_policy_gaf import GafConfig

    config = GafConfig()
    lerobot_internals.save_config_files(config, tmp_path / "ours")
    config._save_pretrained(tmp_path)  # the private call it replaces
    assert json.loads((tmp_path / "ours" / "config.json").read_text()) == json.loads(
        (tmp_path / "config.json").read_text()
    )


def test_profile_keys_are_lerobot_keys():
    """The profile's state, action and image keys are LeRobot's own (``lerobot.utils.constants``)."""
    from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

    assert profile.STATE_KEY == OBS_STATE
    assert profile.ACTION_KEY == ACTION
    assert profile.IMAGE_KEY_PREFIX == OBS_IMAGES + "."
