"""Dataset and model cards (the Hub's ``README.md``) rendered from the templates in ``cards/``.

The YAML header follows the Hub's conventions (``license``, ``task_categories: robotics``, tags
``lerobot`` and ``gaf``); the body carries the dataset's own numbers (episodes, frames, pairs, fps, Δt,
cameras and roles, source recordings) or the checkpoint's (architecture, training data, steps, measured
PSNR/SSIM/LPIPS and success rates when known). Cards never contain tokens or local secrets: only what
``meta/`` of the dataset or the checkpoint's ``config.json``/``train_config.json`` hold.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from gafdata.errors import GafDataError

#: Where the templates live (a folder of the repository, beside the packages).
_REPO_CARDS = Path(__file__).resolve().parents[1] / "cards"
#: In a wheel the templates are shipped inside the package as ``gafdata/_cards``.
CARDS_DIR = _REPO_CARDS if _REPO_CARDS.is_dir() else Path(__file__).resolve().parent / "_cards"
DATASET_TEMPLATE = "dataset_card.md"
MODEL_TEMPLATE = "model_card.md"
DEFAULT_LICENSE = "apache-2.0"
#: Where a pushed card's contact sheet lives inside the repo.
CONTACT_SHEET_PATH = "media/contact_sheet.png"

#: Keys of a metrics file recognised as world-model image quality, in display order.
IMAGE_METRICS = (("psnr", "PSNR (dB)"), ("ssim", "SSIM"), ("lpips", "LPIPS"))


def _template(name: str) -> Path:
    path = CARDS_DIR / name
    if not path.is_file():
        raise GafDataError(f"{path}: card template missing; reinstall gaf from its repository (cards/ is needed)")
    return path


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
    from gafdata.summary import dataset_summary

    root = Path(root)
    ds = GafDataset(root)
    s = dataset_summary(ds)
    info = ds.info if hasattr(ds, "info") else json.loads((root / "meta" / "info.json").read_text())
    cameras = []
    for cam in ds.meta.cameras:
        ft = ds.features.get(f"observation.images.{cam.name}", {})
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
        "masks": "yes" if s["has_masks"] else "no",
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
    card = DatasetCard.from_template(
        card_data, template_path=str(_template(DATASET_TEMPLATE)), image_path=image_path, **ctx
    )
    return str(card)


# ── model cards ──────────────────────────────────────────────────────────
def _fmt(value: Any, digits: int = 4) -> str:
    if isinstance(value, float):
        if math.isnan(value):
            return "n/a"
        return f"{value:.{digits}g}"
    return str(value)


def normalise_metrics(metrics: Mapping[str, Any] | None) -> list[dict[str, str]]:
    """Rows ``{"name", "value"}`` for a card from a metrics mapping.

    Accepted: flat keys ``psnr``, ``ssim``, ``lpips``, ``success_rate`` (fraction) or ``pc_success`` (%),
    optionally per task under ``tasks: {name: {...}}``; and the ``eval_info.json`` that ``lerobot-eval``
    writes (``overall`` and ``per_group`` with ``pc_success`` and ``n_episodes``).
    """
    if not metrics:
        return []
    rows: list[dict[str, str]] = []

    def success_rows(prefix: str, m: Mapping[str, Any]) -> None:
        if "pc_success" in m:
            pc = float(m["pc_success"])
        elif "success_rate" in m:
            pc = 100.0 * float(m["success_rate"])
        else:
            return
        n = m.get("n_episodes")
        rows.append({"name": f"{prefix}success rate", "value": f"{_fmt(pc, 3)} %" + (f" ({n} episodes)" if n else "")})

    for key, label in IMAGE_METRICS:
        if key in metrics and metrics[key] is not None:
            rows.append({"name": label, "value": _fmt(float(metrics[key]))})
    if "overall" in metrics and isinstance(metrics["overall"], Mapping):  # lerobot-eval eval_info.json
        success_rows("", metrics["overall"])
        for group, m in (metrics.get("per_group") or {}).items():
            if isinstance(m, Mapping):
                success_rows(f"{group}: ", m)
    else:
        success_rows("", metrics)
    for task, m in (metrics.get("tasks") or {}).items():
        if isinstance(m, Mapping):
            for key, label in IMAGE_METRICS:
                if key in m:
                    rows.append({"name": f"{task}: {label}", "value": _fmt(float(m[key]))})
            success_rows(f"{task}: ", m)
    return rows


#: Config keys that never describe the network (run settings, Hub settings, feature specs).
_NOT_ARCHITECTURE = {
    "type", "input_features", "output_features", "normalization_mapping", "device", "repo_id", "push_to_hub",
    "private", "tags", "license", "pretrained_path", "use_amp",
}  # fmt: skip
#: Substrings of config keys that do describe it.
_ARCHITECTURE_WORDS = (
    "dim", "layer", "head", "backbone", "size", "step", "horizon", "chunk", "gaussian", "render", "refiner",
    "diffusion", "vit", "patch", "image",
)  # fmt: skip


def _architecture_rows(config: Mapping[str, Any]) -> list[dict[str, str]]:
    """The config entries that describe the network (sizes, layers, steps), skipping long values."""
    rows = []
    for key, value in config.items():
        short = isinstance(value, (bool, int, float, str)) and len(str(value)) <= 60
        if key not in _NOT_ARCHITECTURE and short and any(w in key for w in _ARCHITECTURE_WORDS):
            rows.append({"name": f"`{key}`", "value": f"`{value}`"})
    return rows[:24]


def model_card_context(
    config: Mapping[str, Any],
    train_config: Mapping[str, Any] | None,
    repo_id: str,
    metrics: Mapping[str, Any] | None = None,
    num_parameters: int | None = None,
) -> dict[str, Any]:
    """The template variables of a model card."""
    train = dict(train_config or {})
    dataset = dict(train.get("dataset") or {})
    dataset_repo = dataset.get("repo_id")
    if isinstance(dataset_repo, list):
        dataset_text = ", ".join(f"[{r}](https://huggingface.co/datasets/{r})" for r in dataset_repo)
    elif dataset_repo:
        dataset_text = f"[{dataset_repo}](https://huggingface.co/datasets/{dataset_repo})"
    else:
        dataset_text = "not recorded"
    policy_type = str(config.get("type", "unknown"))
    return {
        "repo_id": repo_id,
        "model_name": repo_id.split("/")[-1],
        "policy_type": policy_type,
        "parameters": f"{num_parameters:,}" if num_parameters else "not recorded",
        "architecture": _architecture_rows(config),
        "dataset_text": dataset_text,
        "steps": train.get("steps", "not recorded"),
        "batch_size": train.get("batch_size", "not recorded"),
        "seed": train.get("seed", "not recorded"),
        "metrics_rows": normalise_metrics(metrics),
        "dataset_repo": dataset_repo,
    }


def render_model_card(
    config: Mapping[str, Any],
    train_config: Mapping[str, Any] | None,
    repo_id: str,
    metrics: Mapping[str, Any] | None = None,
    num_parameters: int | None = None,
    license: str = DEFAULT_LICENSE,
    extra_tags: list[str] | None = None,
) -> str:
    """The ``README.md`` of a policy checkpoint (``config.json``, ``train_config.json`` contents)."""
    from huggingface_hub import ModelCard, ModelCardData

    ctx = model_card_context(config, train_config, repo_id, metrics, num_parameters)
    tags = ["robotics", "lerobot", "gaf", ctx["policy_type"], *(extra_tags or [])]
    datasets = ctx["dataset_repo"]
    card_data = ModelCardData(
        license=config.get("license") or license,
        library_name="lerobot",
        pipeline_tag="robotics",
        tags=list(dict.fromkeys(tags)),
        datasets=[datasets] if isinstance(datasets, str) else datasets,
        model_name=ctx["model_name"],
    )
    card = ModelCard.from_template(card_data, template_path=str(_template(MODEL_TEMPLATE)), **ctx)
    return str(card)


def model_card_from_checkpoint(
    pretrained_dir: str | Path, repo_id: str, metrics: Mapping[str, Any] | None = None
) -> str:
    """:func:`render_model_card` for a ``pretrained_model`` folder written by ``save_pretrained``."""
    d = Path(pretrained_dir)
    config = json.loads((d / "config.json").read_text())
    train_path = d / "train_config.json"
    train = json.loads(train_path.read_text()) if train_path.is_file() else None
    n_params = None
    weights = d / "model.safetensors"
    if weights.is_file():
        from safetensors import safe_open

        n_params = 0
        with safe_open(str(weights), framework="numpy") as f:
            for key in f.keys():  # noqa: SIM118 (safe_open is not a dict)
                shape = f.get_slice(key).get_shape()
                n_params += math.prod(shape)
    return render_model_card(config, train, repo_id, metrics, n_params)


def policy_model_card(
    policy: Any,
    train_config: Any | None = None,
    repo_id: str | None = None,
    metrics: Mapping[str, Any] | None = None,
) -> Any:
    """A ``huggingface_hub.ModelCard`` for a live LeRobot policy (any type), e.g. from an override of
    ``PreTrainedPolicy.generate_model_card`` so that ``lerobot-train --policy.push_to_hub`` uploads our card.

    ``train_config`` is LeRobot's ``TrainPipelineConfig`` (or None); both configs are serialised the way
    ``save_pretrained`` writes them (``config.json``, ``train_config.json``).
    """
    import tempfile

    from huggingface_hub import ModelCard

    with tempfile.TemporaryDirectory(prefix="gaf-card-") as tmp:
        policy.config._save_pretrained(Path(tmp))
        config = json.loads((Path(tmp) / "config.json").read_text())
        train = None
        if train_config is not None:
            train_config._save_pretrained(Path(tmp))
            train = json.loads((Path(tmp) / "train_config.json").read_text())
    n_params = sum(int(p.numel()) for p in policy.parameters())
    repo = repo_id or getattr(policy.config, "repo_id", None) or f"user/{config.get('type', 'policy')}"
    return ModelCard(render_model_card(config, train, repo, metrics, n_params))
