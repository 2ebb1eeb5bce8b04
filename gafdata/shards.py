"""Shard datasets, one per recording (or episode group), merged into one published gaf dataset.

The fan-out engines (:mod:`gaf.ray_engine`) convert each :class:`Shard` into a dataset of its own with
the converter of its kind, then :func:`merge_shards` joins them:

1. :func:`check_shards` compares what each shard's ``meta/gaf.json`` and ``meta/info.json`` say against
   the first shard: the cameras (names, roles, sizes, distortion), Δt, frames, masks, the calibration
   layout (``observation.calibration``'s element names), fps, robot type, the feature keys and how each
   camera's video is stored. A mismatch is one line naming the shard's recording and what to do.
2. Static calibration recorded in a camera feature's ``info`` (``gaf.K``, ``gaf.T_cam_from_world``) is
   kept only when every shard agrees, as the serial PyBullet conversion keeps it only for one camera
   rig; the per-frame calibration holds it either way.
3. LeRobot's own ``lerobot.datasets.aggregate.aggregate_datasets`` joins data, videos, episodes, tasks
   and stats into the hidden partial folder beside ``out``, each shard's data and video files copied as
   they are (one file per shard and camera: each shard costs the same to merge, however many there are);
   :func:`merge_gaf_meta` writes the joined ``meta/gaf.json``; :func:`gafdata.writer.publish` renames
   it into place (atomically, as the writer does).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gafdata.errors import ConversionError, one_line
from gafdata.profile import CALIBRATION_KEY, GAF_META_FILE, IMAGE_KEY_PREFIX, GafMeta

log = logging.getLogger(__name__)

#: Keys of a camera feature's ``info`` that hold static calibration (see :func:`gafdata.writer.build_features`).
STATIC_CALIBRATION_INFO = ("gaf.K", "gaf.T_cam_from_world")
#: Keys of a video feature's ``info`` that say how its frames are stored; shards must agree on them,
#: since LeRobot appends each shard's video files to the others'.
VIDEO_STORAGE_INFO = ("video.codec", "video.pix_fmt", "gaf.video")


@dataclass
class Shard:
    """One unit of a fan-out conversion: ``inputs`` of one converter, converted into their own dataset.

    ``label`` names the unit in messages (a recording's path, or ``DATASET episodes 0-9``); ``options``
    are ``gafdata convert`` options set for this unit only (``{"lerobot_episodes": "0-9"}``).
    """

    label: str
    inputs: list[str]
    options: dict[str, Any] = field(default_factory=dict)


@dataclass
class ShardDataset:
    """A converted shard: its ``label`` and ``inputs`` (see :class:`Shard`) and its dataset folder ``root``."""

    label: str
    root: Path
    inputs: list[str] = field(default_factory=list)

    def info(self) -> dict[str, Any]:
        return _read_json(self.root / "meta" / "info.json", self.label)

    def meta(self) -> GafMeta:
        path = self.root / GAF_META_FILE
        return GafMeta.from_json(_read_json(path, self.label), where=f"{self.label} ({path})")


def _read_json(path: Path, label: str) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ConversionError(
            f"{label}: its shard dataset has no readable {path.name} ({type(e).__name__}); convert it again"
        ) from e


def _camera_text(meta: GafMeta) -> str:
    return ", ".join(f"{c.name} ({c.role} {c.width}x{c.height})" for c in meta.cameras)


def check_shards(shards: Sequence[ShardDataset]) -> None:
    """Refuse shards that cannot form one dataset: one line naming the first shard that differs from the
    first one (see the module docstring), never LeRobot's multi-line dump of both feature sets."""
    if not shards:
        raise ConversionError("no shard to merge: no recording was converted")
    first = shards[0]
    meta0, info0 = first.meta(), first.info()
    feats0 = info0.get("features", {})
    for shard in shards[1:]:
        meta, info = shard.meta(), shard.info()
        feats = info.get("features", {})
        where = f"{shard.label}: "
        than = f"{first.label}'s"
        if meta.cameras != meta0.cameras:
            raise ConversionError(
                f"{where}its cameras [{_camera_text(meta)}] differ from {than} [{_camera_text(meta0)}]; "
                "convert recordings with the same cameras (names, sizes, distortion) together"
            )
        for name in ("dt_frames", "world_frame", "ee_frame", "has_masks", "has_robot_masks", "profile_version"):
            a, b = getattr(meta, name), getattr(meta0, name)
            if a != b:
                raise ConversionError(
                    f"{where}its {name} {a!r} differs from {than} {b!r}; convert them separately"
                )
        names, names0 = (f.get(CALIBRATION_KEY, {}).get("names") for f in (feats, feats0))
        if names != names0:
            raise ConversionError(
                f"{where}its calibration layout ({CALIBRATION_KEY}: {len(names or [])} elements) differs from "
                f"{than} ({len(names0 or [])}); convert them separately"
            )
        for key in ("fps", "robot_type"):
            if info.get(key) != info0.get(key):
                raise ConversionError(
                    f"{where}its {key} {info.get(key)!r} differs from {than} {info0.get(key)!r}; "
                    "convert them separately" + (" or pass --fps" if key == "fps" else "")
                )
        if set(feats) != set(feats0):
            extra = sorted(set(feats) ^ set(feats0))
            raise ConversionError(
                f"{where}its features differ from {than} in {', '.join(extra)}; convert recordings "
                "with the same streams (cameras, depth, masks) together"
            )
        for key, ft in feats.items():
            ft0 = feats0[key]
            if ft.get("dtype") != ft0.get("dtype") or list(ft.get("shape", [])) != list(ft0.get("shape", [])):
                raise ConversionError(
                    f"{where}feature {key} is {ft.get('dtype')} {ft.get('shape')}, {than} is "
                    f"{ft0.get('dtype')} {ft0.get('shape')}; convert them separately"
                )
            if ft.get("dtype") == "video":
                a, b = ((f.get("info") or {}) for f in (ft, ft0))
                diff = [k for k in VIDEO_STORAGE_INFO if a.get(k) != b.get(k)]
                if diff:
                    raise ConversionError(
                        f"{where}camera {key.removeprefix(IMAGE_KEY_PREFIX)} is stored as "
                        f"{_storage_text(a)}, in {first.label} as {_storage_text(b)}; their videos cannot be "
                        "joined: convert with --vcodec h264 (re-encode every camera) or convert them separately"
                    )


def _storage_text(info: dict[str, Any]) -> str:
    what = "recorded JPEG frames copied" if info.get("gaf.video") else "encoded video"
    return f"{what} ({info.get('video.codec')}, {info.get('video.pix_fmt')})"


def harmonise_static_calibration(shards: Sequence[ShardDataset]) -> list[str]:
    """Drop ``gaf.K`` / ``gaf.T_cam_from_world`` from every shard's camera features where the shards
    disagree (cameras placed differently per recording); returns the cameras it was dropped for.

    LeRobot's merge needs equal features; a static calibration that differs between recordings is no
    longer static, and the per-frame ``observation.calibration`` still holds every camera's K and T.
    """
    infos = [s.info() for s in shards]
    dropped: list[str] = []
    for key in infos[0].get("features", {}):
        if not key.startswith(IMAGE_KEY_PREFIX):
            continue
        values = [tuple(json.dumps((i["features"][key].get("info") or {}).get(k)) for k in STATIC_CALIBRATION_INFO)
                  for i in infos]  # fmt: skip
        if len(set(values)) > 1:
            dropped.append(key.removeprefix(IMAGE_KEY_PREFIX))
            for info in infos:
                for k in STATIC_CALIBRATION_INFO:
                    (info["features"][key].get("info") or {}).pop(k, None)
    if dropped:
        for shard, info in zip(shards, infos, strict=True):
            (shard.root / "meta" / "info.json").write_text(json.dumps(info, indent=4, ensure_ascii=False))
    return dropped


def merge_source(sources: Sequence[dict[str, Any]], inputs: Sequence[str]) -> dict[str, Any]:
    """``meta/gaf.json``'s ``source`` of the joined dataset, from its shards' (in order).

    ``episodes`` add up (a count) or follow one another (LeRobot's source episode indices); ``tasks``
    are the sorted union; ``inputs`` are kept when every shard read the same (episode groups of one
    LeRobot dataset), else the conversion's ``inputs`` as :func:`gafdata.writer.source_inputs` records
    them; any other key keeps the first shard's value, as a serial conversion records its first
    input's (a ROS mapping).
    """
    from gafdata.writer import source_inputs

    merged = dict(sources[0])
    values = {k: [s.get(k) for s in sources] for k in ("inputs", "episodes", "tasks")}
    if any(v != values["inputs"][0] for v in values["inputs"]):
        merged["inputs"] = source_inputs(inputs)
    if all(isinstance(v, int) for v in values["episodes"]):
        merged["episodes"] = sum(values["episodes"])
    elif all(isinstance(v, list) for v in values["episodes"]):
        merged["episodes"] = [e for v in values["episodes"] for e in v]
    if all(isinstance(v, list) for v in values["tasks"]):
        merged["tasks"] = sorted({t for v in values["tasks"] for t in v})
    return merged


def merge_gaf_meta(shards: Sequence[ShardDataset], inputs: Sequence[str]) -> GafMeta:
    """The ``meta/gaf.json`` of the joined dataset: the first shard's, with the merged ``source``
    (call :func:`check_shards` first)."""
    metas = [s.meta() for s in shards]
    merged = metas[0]
    merged.source = merge_source([m.source for m in metas], inputs)
    return merged


def prepare_merge(shards: Sequence[ShardDataset], inputs: Sequence[str]) -> GafMeta:
    """Check the shards, harmonise their static calibration and return the joined ``meta/gaf.json``
    (steps 1 and 2 of the module docstring; only JSON is read and written)."""
    check_shards(shards)
    dropped = harmonise_static_calibration(shards)
    if dropped:
        log.info("cameras %s: placed differently per recording; static calibration left out", dropped)
    return merge_gaf_meta(shards, inputs)


def merge_shards(shards: Sequence[ShardDataset], out: Path, inputs: Sequence[str], overwrite: bool) -> Path:
    """Check, join and publish ``shards`` (in order: their episodes follow one another) at ``out``."""
    meta = prepare_merge(shards, inputs)
    return publish_merged([s.root for s in shards], meta, out, overwrite)


def publish_merged(roots: Sequence[Path], meta: GafMeta, out: Path, overwrite: bool) -> Path:
    """Join the datasets at ``roots`` (shards, or groups of them already joined) with ``meta`` as their
    ``meta/gaf.json`` and publish them at ``out``. Nothing appears at ``out`` unless every step
    succeeds; the partial folder is removed on failure."""
    from gafdata.writer import _remove, partial_path, publish

    out = Path(out)
    partial = partial_path(out)
    _remove(partial)
    try:
        aggregate_into(roots, partial, f"gaf/{out.name}", str(out))
        meta.write(partial)
        publish(partial, out, overwrite)
    except BaseException:
        _remove(partial)
        raise
    return out


def aggregate_into(roots: Sequence[Path], dst: Path, repo_id: str, what: str) -> None:
    """LeRobot's ``aggregate_datasets`` of the datasets at ``roots`` into the new folder ``dst``; its errors
    become one line naming ``what`` is being written."""
    from lerobot.datasets.aggregate import aggregate_datasets

    from gafdata.writer import _disk_full

    try:
        aggregate_datasets(
            repo_ids=[f"gaf/shard_{i}" for i in range(len(roots))],
            aggr_repo_id=repo_id,
            roots=[Path(r) for r in roots],
            aggr_root=Path(dst),
            # Each shard's files are copied as they are: appending to one file per camera would rewrite
            # the growing file for every shard (LeRobot rereads and rewrites it), quadratic in the shards.
            concatenate_videos=False,
            concatenate_data=False,
        )
    except (OSError, ValueError, KeyError, RuntimeError) as e:
        full = _disk_full(Path(dst).parent, e)
        raise ConversionError(
            f"{what}: merging {len(roots)} shard datasets failed: "
            f"{full or f'{type(e).__name__}: {one_line(str(e))[:300]}'}; nothing was published"
        ) from e


def shard_groups(indices: Sequence[int], parts: int) -> list[list[int]]:
    """Split ``indices`` into at most ``parts`` runs that follow one another, as even as can be."""
    n = len(indices)
    k = max(1, min(parts, n))
    size = math.ceil(n / k) if n else 0
    return [list(indices[i : i + size]) for i in range(0, n, size)] if n else []


def ranges_text(indices: Sequence[int]) -> str:
    """``[0, 1, 2, 5, 7, 8]`` -> ``0-2,5,7-8`` (the ``--lerobot-episodes`` syntax)."""
    parts: list[str] = []
    for i in sorted(indices):
        if parts and int(parts[-1].split("-")[-1]) == i - 1:
            parts[-1] = f"{parts[-1].split('-')[0]}-{i}"
        else:
            parts.append(str(i))
    return ",".join(parts)
