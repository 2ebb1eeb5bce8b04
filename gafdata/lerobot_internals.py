"""The one place gaf reaches into LeRobot's private API, each use named with the version it was
checked against (:data:`CHECKED_LEROBOT_VERSION`).

Every wrapper here uses a private symbol only where LeRobot offers no public way to do the same
thing; :data:`PRIVATE_SYMBOLS` lists them, and ``tests/test_lerobot_internals.py`` fails when an
installed LeRobot no longer has one (check the wrapper against the new version, then update the
version here). LeRobot is imported inside each function: importing this module costs nothing.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

#: The LeRobot release every wrapper below was read against.
CHECKED_LEROBOT_VERSION = "0.6.1"

#: The private LeRobot symbols the wrappers use: ``(module, attribute path)``.
PRIVATE_SYMBOLS: tuple[tuple[str, str], ...] = (
    ("lerobot.datasets.lerobot_dataset", "LeRobotDataset._build_streaming_encoder"),
    ("lerobot.datasets.dataset_writer", "embed_images"),
)


def dataset_class_with_encoder(make_encoder: Callable[[int, Any, int | None], Any]) -> type:
    """A ``LeRobotDataset`` subclass whose streaming video encoder is ``make_encoder(fps, rgb_encoder,
    encoder_threads)``; its ``create`` and ``resume`` are LeRobot's own.

    Private symbol: the static method ``LeRobotDataset._build_streaming_encoder(fps, rgb_encoder,
    depth_encoder, encoder_queue_maxsize, encoder_threads)``, which ``__init__``, ``create`` and
    ``resume`` call to build the ``StreamingVideoEncoder``. No public way exists: the
    encoder class is not a parameter of ``create`` or ``resume``, only its settings are. Checked
    against lerobot 0.6.1.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    class GafLeRobotDataset(LeRobotDataset):
        @staticmethod
        def _build_streaming_encoder(
            fps: int,
            rgb_encoder: Any,
            depth_encoder: Any,
            encoder_queue_maxsize: int,
            encoder_threads: int | None,
        ) -> Any:
            return make_encoder(fps, rgb_encoder, encoder_threads)

    return GafLeRobotDataset


@contextlib.contextmanager
def skip_embed_images() -> Iterator[None]:
    """Skip LeRobot's per-row embedding pass when no feature holds embeddable data.

    LeRobot's ``DatasetWriter`` runs ``embed_images`` on every episode before writing its parquet rows:
    a ``datasets`` map over the rows, one at a time, that embeds image bytes. With no image feature
    (video cameras, no masks, no depth) every row comes back unchanged, and the pass still costs about
    0.4 ms per frame (measured: saving a 600-frame, 3-camera video episode took 0.42 s with it and
    0.17 s without). Inside this context, LeRobot's ``embed_images`` returns such an episode as it is,
    and does its usual work whenever a feature needs embedding.

    Private symbol: ``lerobot.datasets.dataset_writer.embed_images``, the module global that
    ``DatasetWriter._save_episode_data`` calls, replaced for the duration of the context (the whole
    process sees the replacement). No public way exists: the writer offers no switch for the pass.
    Checked against lerobot 0.6.1.
    """
    from datasets.features.features import require_storage_embed
    from lerobot.datasets import dataset_writer

    original = dataset_writer.embed_images

    def embed_images(dataset: Any) -> Any:
        if any(require_storage_embed(ft) for ft in dataset.features.values()):
            return original(dataset)
        return dataset

    dataset_writer.embed_images = embed_images
    try:
        yield
    finally:
        dataset_writer.embed_images = original


def save_config_files(config: Any, folder: Path) -> None:
    """Write a LeRobot config (a policy's ``PreTrainedConfig`` -> ``config.json``, a
    ``TrainPipelineConfig`` -> ``train_config.json``) into ``folder`` exactly as a checkpoint's
    ``save_pretrained`` writes it.

    Public API, no private symbol: LeRobot's ``HubMixin.save_pretrained(folder)`` (without
    ``push_to_hub``) creates the folder and calls the config's ``_save_pretrained``, nothing more, so
    it replaces a direct call to the private ``config._save_pretrained``. Checked against lerobot 0.6.1.
    """
    config.save_pretrained(Path(folder))
