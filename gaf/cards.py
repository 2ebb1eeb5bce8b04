"""The dataset card (the Hub's ``README.md`` of a dataset) rendered from ``cards/dataset_card.md``.

The YAML header follows the Hub's conventions (``license``, ``task_categories: robotics``, tags
``lerobot`` and ``gaf``); the body carries the dataset's own numbers (episodes, frames, pairs, fps, Δt,
cameras and roles, source recordings). Cards never contain tokens or local secrets: only what ``meta/``
of the dataset holds. The model card lives in the policy plugin (:mod:`lerobot_policy_gaf.model_card`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from gafdata.errors import GafDataError
from gafdata.profile import image_key

#: Where the templates live: the repository's ``cards/`` in a checkout, ``gaf/_cards`` in a wheel. The
#: policy plugin's model card finds the same folder through the ``gaf`` distribution (importing the
#: plugin here would load torch and LeRobot for every dataset push).
_REPO_CARDS = Path(__file__).resolve().parents[1] / "cards"
CARDS_DIR = _REPO_CARDS if _REPO_CARDS.is_dir() else Path(__file__).resolve().parent / "_cards"
DATASET_TEMPLATE = "dataset_card.md"
DEFAULT_LICENSE = "apache-2.0"
#: Where a pushed card's contact sheet lives inside the repo.
CONTACT_SHEET_PATH = "media/contact_sheet.png"


def _size_category(n: int) -> str:
    """The Hub's ``size_categories`` bucket for ``n`` rows (frames)."""
    for limit, label in (
        (1_000, "n<1K"),
        (10_000, "1K<n<10K"),
        (100_000, "10K<n<100K"),
        (1_000_000, "100K<n<1M"),
    ):
        if n < limit:
            return label
    return "1M<n<10M" if n < 10_000_000 else "n>10M"


_CODEC_NAMES = {"av1": "AV1", "h264": "H.264", "hevc": "HEVC", "mjpeg": "MJPEG (the recorded JPEG frames)"}


def _storage_text(features: dict[str, Any]) -> str:
    """``"H.264 video"``, ``"AV1 video"``, ...: the codecs LeRobot recorded in the video features' info."""
    codecs = sorted(
        {
            str((ft.get("info") or {})["video.codec"])
            for ft in features.values()
            if ft.get("dtype") == "video" and (ft.get("info") or {}).get("video.codec")
        }
    )
    return " and ".join(_CODEC_NAMES.get(c, c) for c in codecs) + " video" if codecs else "video"


def _human_bytes(n: int) -> str:
    size = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{n} B"


def _dataset_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file() and not _ignored(p.relative_to(root)))


def _ignored(rel: Path) -> bool:
    """Files of a dataset folder that are not part of the published dataset."""
    parts = rel.parts
    return bool(parts) and (parts[0].startswith(".") or parts[0] in ("images", "README.md"))


def _source_text(source: Mapping[str, Any]) -> str:
    """A markdown description of ``meta/gaf.json``'s ``source`` record."""
    if not source:
        return "Not recorded."
    kind = source.get("kind", "unknown")
    lines = [f"Converted from **{kind}** recordings with `gafdata convert`."]
    for key, value in source.items():
        if key == "kind":
            continue
        if isinstance(value, (list, tuple)):
            shown = ", ".join(f"`{v}`" for v in list(value)[:20])
            more = f" and {len(value) - 20} more" if len(value) > 20 else ""
            lines.append(f"- {key}: {shown}{more}")
        elif isinstance(value, dict):
            lines.append(f"- {key}: `{json.dumps(value, sort_keys=True)}`")
        else:
            lines.append(f"- {key}: `{value}`")
    return "\n".join(lines)


def _tasks(root: Path) -> list[str]:
    path = root / "meta" / "tasks.parquet"
    if not path.is_file():
        return []
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    if "task" in table.column_names:
        return [str(t) for t in table.column("task").to_pylist()]
    # LeRobot v3 keeps the task strings as the pandas index.
    index_cols = [c for c in table.column_names if c.startswith("__index_level")]
    return [str(t) for t in table.column(index_cols[0]).to_pylist()] if index_cols else []


def dataset_card_context(root: str | Path, repo_id: str) -> dict[str, Any]:
    """The numbers and descriptions a dataset card shows, read from the dataset at ``root``."""
    from gafdata.reader import GafDataset
    from gafdata.summary import dataset_summary, depth_text

    root = Path(root)
    ds = GafDataset(root)
    s = dataset_summary(ds)
    info = ds.info if hasattr(ds, "info") else json.loads((root / "meta" / "info.json").read_text())
    cameras = []
    for cam in ds.meta.cameras:
        ft = ds.features.get(image_key(cam.name), {})
        static = "gaf.K" in (ft.get("info") or {})
        calib = "fixed (also in the feature's info)" if static else "per frame"
        if cam.role == "wrist":
            calib = "per frame (moves with the end effector)"
        cameras.append(
            {
                "name": cam.name,
                "role": cam.role,
                "width": cam.width,
                "height": cam.height,
                "calibration": calib,
            }
        )
    length = s["episode_length"]
    dt_s = s["dt_seconds"]
    # FramePairs stacks cameras of one image size: name them when the dataset mixes sizes.
    first = ds.meta.cameras[0]
    same = [c.name for c in ds.meta.cameras if (c.width, c.height) == (first.width, first.height)]
    pairs_args = "" if len(same) == len(ds.meta.cameras) else f", cameras={same!r}"
    return {
        "repo_id": repo_id,
        "local_name": repo_id.split("/")[-1],
        "pretty_name": repo_id.split("/")[-1],
        "codebase_version": info.get("codebase_version", "?"),
        "profile_version": ds.meta.profile_version,
        "episodes": s["episodes"],
        "frames": s["frames"],
        "pairs": s["pairs"],
        "fps": s["fps"],
        "dt_frames": s["dt_frames"],
        "dt_seconds": f"{dt_s:.4g}" if dt_s is not None else "?",
        "episode_length": f"{length['min']} to {length['max']}" if length else "-",
        "storage": _storage_text(ds.features) if s["storage"] == "video" else "lossless PNG images",
        "masks": "gripper and robot" if s["has_robot_masks"] else "gripper" if s["has_masks"] else "no",
        "depth": depth_text(s["depth_cameras"], len(s["cameras"])),
        "robot_type": info.get("robot_type") or "not recorded",
        "size": _human_bytes(_dataset_bytes(root)),
        "cameras": cameras,
        "world_frame": s["world_frame"],
        "ee_frame": s["ee_frame"],
        "source_text": _source_text(s["source"]),
        "tasks": _tasks(root),
        "pairs_args": pairs_args,
    }


def render_dataset_card(
    root: str | Path,
    repo_id: str,
    image_path: str | None = None,
    license: str = DEFAULT_LICENSE,
    extra_tags: list[str] | None = None,
) -> str:
    """The ``README.md`` of the dataset at ``root`` pushed as ``repo_id``.

    ``image_path`` is the contact sheet's path inside the repo (shown in the body when given).
    """
    from huggingface_hub import DatasetCard, DatasetCardData

    ctx = dataset_card_context(root, repo_id)
    tags = ["lerobot", "gaf", "frame-pairs", "robotics", *(extra_tags or [])]
    card_data = DatasetCardData(
        license=license,
        task_categories=["robotics"],
        tags=list(dict.fromkeys(tags)),
        size_categories=[_size_category(int(ctx["frames"]))],
        pretty_name=ctx["pretty_name"],
        configs=[{"config_name": "default", "data_files": "data/*/*.parquet"}],
    )
    template = CARDS_DIR / DATASET_TEMPLATE
    if not template.is_file():
        raise GafDataError(f"{template}: card template missing; reinstall gaf from its repository (cards/ is needed)")
    card = DatasetCard.from_template(card_data, template_path=str(template), image_path=image_path, **ctx)
    return str(card)
