"""PyBullet converter: demos recorded by ``gafdata sim`` (or anyone following docs/pybullet.md).

A demo folder holds one sub-folder per episode with a ``scene.json`` manifest, a generic-robot state
log and the URDFs it names. ``convert`` replays each log headless, renders the camera rig and writes the
frame-pair format through :class:`gafdata.writer.FramePairWriter`.
"""

from __future__ import annotations

from pathlib import Path

from converters.pybullet.options import PyBulletOptions

__all__ = ["DESCRIPTION", "KIND", "PyBulletOptions", "convert", "detect", "shards"]

KIND = "pybullet"
DESCRIPTION = "PyBullet demos: folders of episodes with scene.json + a generic-robot state log"


def detect(inputs: list[str]) -> bool:
    """True when every input is a PyBullet demo folder (or an episode folder) with our manifest."""
    from converters.pybullet.replay import is_demo_folder

    return bool(inputs) and all(Path(i).is_dir() and is_demo_folder(i) for i in inputs)


def shards(inputs: list[str], options: PyBulletOptions, parts: int) -> list:
    """One shard per episode folder under the inputs (``--engine ray``); ``options`` and ``parts`` do not
    change them."""
    from converters.pybullet.replay import require_manifests
    from gafdata.shards import Shard

    return [Shard(str(m.parent), [str(m.parent)]) for m in require_manifests([str(i) for i in inputs])]


def convert(inputs: list[str], out: Path, options: PyBulletOptions) -> Path:
    """Replay and render every demo under ``inputs`` into the frame-pair dataset ``out`` (see
    :func:`converters.pybullet.replay.convert_demos`)."""
    from converters.pybullet.replay import convert_demos

    common = options.common
    return convert_demos(
        [str(i) for i in inputs],
        Path(out),
        dt_frames=common.dt_frames,
        video=common.video,
        overwrite=common.overwrite,
        workers=common.workers,
        cameras=list(options.cameras) if options.cameras else None,
        size=options.size,
        masks=options.masks,
        resume=common.resume,
    )
