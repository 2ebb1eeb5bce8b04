"""Shared fixtures: tiny gaf datasets written through the real writer."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("SVT_LOG", "1")

from gaf_testing import write_tiny


@pytest.fixture(scope="session")
def tiny_png_dataset(tmp_path_factory) -> Path:
    """A 3-episode (12, 5, 10 frames), 2-camera dataset with lossless images and masks. Do not modify."""
    return write_tiny(tmp_path_factory.mktemp("tiny") / "png")


@pytest.fixture(scope="session")
def tiny_video_dataset(tmp_path_factory) -> Path:
    """The same frames stored as AV1 video. Do not modify."""
    return write_tiny(tmp_path_factory.mktemp("tiny") / "video", video=True)


@pytest.fixture
def tiny_copy(tiny_png_dataset, tmp_path) -> Path:
    """A private copy of the lossless tiny dataset, free to break."""
    dst = tmp_path / "copy"
    shutil.copytree(tiny_png_dataset, dst)
    return dst
