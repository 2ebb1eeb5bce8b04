"""The model card (the Hub's ``README.md`` of a policy checkpoint), rendered from ``cards/model_card.md``.

The YAML header follows the Hub's conventions (``license``, ``library_name: lerobot``, ``pipeline_tag:
robotics``, tags ``lerobot`` and ``gaf``); the body carries the checkpoint's numbers (architecture,
training data, steps, measured PSNR/SSIM/LPIPS and success rates when known), read only from what its
``config.json`` / ``train_config.json`` hold: never tokens or local secrets.

The card templates live in the repository's ``cards/`` folder; an installed wheel of the ``gaf``
distribution ships them as ``gaf/_cards``, found here through the distribution's metadata (the plugin
never imports the application). The app's ``gafdata push-model`` renders its card with
:func:`model_card_from_checkpoint`; the dataset card is the app's (``gaf/cards.py``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from gafdata.errors import GafDataError

#: The templates' folder in a checkout (the repository root is three levels above this file's folder).
_REPO_CARDS = Path(__file__).resolve().parents[3] / "cards"
MODEL_TEMPLATE = "model_card.md"
DEFAULT_LICENSE = "apache-2.0"
#: Keys of a metrics file recognised as world-model image quality, in display order.
IMAGE_METRICS = (("psnr", "PSNR (dB)"), ("ssim", "SSIM"), ("lpips", "LPIPS"))


def _cards_dir() -> Path:
    """The templates' folder: the checkout's ``cards/``, else the installed ``gaf/_cards``."""
    if _REPO_CARDS.is_dir():
        return _REPO_CARDS
    from importlib.metadata import PackageNotFoundError, distribution

    try:
        return Path(str(distribution("gaf").locate_file("gaf/_cards")))
    except PackageNotFoundError:
        return _REPO_CARDS


CARDS_DIR = _cards_dir()


def card_template(name: str) -> Path:
    """The path of the card template ``name`` (``model_card.md``); a missing one is a one-line
    :class:`GafDataError`."""
    path = CARDS_DIR / name
    if not path.is_file():
        raise GafDataError(f"{path}: card template missing; reinstall gaf from its repository (cards/ is needed)")
    return path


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


# Same leading parameters as model_card_context on purpose: it renders that context.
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
    card = ModelCard.from_template(card_data, template_path=str(card_template(MODEL_TEMPLATE)), **ctx)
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

    from gafdata.lerobot_internals import save_config_files

    with tempfile.TemporaryDirectory(prefix="gaf-card-") as tmp:
        save_config_files(policy.config, Path(tmp))
        config = json.loads((Path(tmp) / "config.json").read_text())
        train = None
        if train_config is not None:
            save_config_files(train_config, Path(tmp))
            train = json.loads((Path(tmp) / "train_config.json").read_text())
    n_params = sum(int(p.numel()) for p in policy.parameters())
    repo = repo_id or getattr(policy.config, "repo_id", None) or f"user/{config.get('type', 'policy')}"
    return ModelCard(render_model_card(config, train, repo, metrics, n_params))
