"""Shared fixtures: tiny gaf datasets written through the real writer."""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("SVT_LOG", "1")


def _share_cores() -> None:
    """Under pytest-xdist (``-n N``), give each worker ``cores // N`` torch/OpenMP threads (at least 1).

    Two workers that each start a 2-thread torch on 2 cores slow each other 5-10x; with one thread each
    they use the machine fully. Set through the environment, so the subprocesses a test starts
    (``lerobot-train``, ``gafdata``, ``scripts/*.py``) inherit it; a value the caller set is kept.
    """
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers <= 1:
        return
    threads = str(max(1, (os.cpu_count() or 1) // workers))
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, threads)


_share_cores()


def _cache_bytecode() -> None:
    """Keep compiled bytecode in a cache outside the tree when the environment forbids writing it.

    With ``PYTHONDONTWRITEBYTECODE`` set and no ``PYTHONPYCACHEPREFIX``, every subprocess a test starts
    (``lerobot-train``, ``lerobot-eval``, ``gafdata``, ``scripts/*.py``) compiles torch, transformers,
    diffusers and LeRobot from source again: about two thirds of the ~13 s it takes to import LeRobot.
    This test process and its subprocesses (through the environment) then write and reuse bytecode under
    ``GAF_TEST_PYCACHE`` (default ``~/.cache/gaf/pycache``); nothing is written beside the sources, and
    stale entries are recompiled as usual. ``GAF_TEST_PYCACHE=off`` leaves the environment as it is.
    """
    where = os.environ.get("GAF_TEST_PYCACHE", "")
    if where == "off" or not sys.dont_write_bytecode or sys.pycache_prefix:
        return
    cache_home = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    prefix = Path(where) if where else cache_home / "gaf" / "pycache"
    prefix.mkdir(parents=True, exist_ok=True)
    os.environ["PYTHONPYCACHEPREFIX"] = sys.pycache_prefix = str(prefix)
    os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
    sys.dont_write_bytecode = False


_cache_bytecode()

from gaf_testing import write_tiny  # noqa: E402  (after _cache_bytecode: its imports are cached too)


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
