"""Opening the LeRobot source: a local v3.0 dataset folder or a Hub repo id (with its revision).

The cheap part reads ``meta/info.json`` alone (no LeRobot, no torch): :func:`is_lerobot_folder`,
:func:`looks_like_repo_id`, :func:`source_episodes`. :func:`open_source` opens the dataset with LeRobot
(a Hub repo id is downloaded into LeRobot's cache, only the selected episodes) and returns a
:class:`Source`. Hub failures become one-line :class:`~gafdata.hub_errors.HubError` messages.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from converters.ros.sources import RECORDING_SUFFIXES
from gafdata.errors import ConversionError, GafDataError, NotADatasetError, parse_problem

REPO_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*/[A-Za-z0-9][A-Za-z0-9._-]*$")
#: Suffixes of files other converters (or gaf itself) read: a ``USER/NAME`` ending in one is no repo id.
NOT_REPO_SUFFIXES = (*RECORDING_SUFFIXES, ".yaml", ".yml", ".json", ".urdf", ".pkl", ".npz", ".h5")
#: What to do when the Hub cannot give a source (the end of a :class:`~gafdata.hub_errors.HubError` line).
HUB_HINT = (
    "check the repo id, pass --source-revision for another branch, tag or commit, or convert a local "
    "LeRobot dataset folder (its root, with meta/info.json) instead"
)


@dataclass
class SourceEpisode:
    """One source episode: its index and its global row range ``[start, stop)`` in the source."""

    index: int
    start: int
    stop: int


@dataclass
class Source:
    """An opened LeRobot dataset and what the conversion reads from it."""

    name: str
    root: Path
    dataset: Any  # LeRobotDataset
    info: dict[str, Any]
    features: dict[str, dict[str, Any]]
    fps: int
    episodes: list[SourceEpisode]
    tasks: dict[int, str]
    camera_keys: list[str]
    repo_id: str | None = None
    revision: str | None = None


def is_lerobot_folder(path: str | Path) -> bool:
    """A folder with ``meta/info.json`` that gaf did not write (no ``meta/gaf.json``)."""
    p = Path(path)
    return p.is_dir() and (p / "meta" / "info.json").is_file() and not (p / "meta" / "gaf.json").is_file()


def looks_like_repo_id(text: str) -> bool:
    """``USER/NAME`` that is no existing path and no file of another kind (``.mcap``, ``.yaml``, ...)."""
    path = Path(text)
    return bool(REPO_ID_RE.match(text)) and not path.exists() and path.suffix.lower() not in NOT_REPO_SUFFIXES


def read_info(root: Path) -> dict[str, Any]:
    """``meta/info.json`` of a local dataset folder (one-line errors for a missing or broken file)."""
    path = root / "meta" / "info.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError as e:
        raise NotADatasetError(f"{root}: not a LeRobot dataset (no meta/info.json)") from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ConversionError(f"{path}: not valid JSON ({parse_problem(e)})") from e


def check_version(info: dict[str, Any], where: str) -> None:
    """Refuse anything but a LeRobot v3.0 dataset (a v2.x one with the command that converts it)."""
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        hint = (
            "convert it first with `python -m lerobot.scripts.convert_dataset_v21_to_v30 --repo-id=<id> "
            "--root=<folder>` (LeRobot 0.6 reads v3.0 only)"
            if version.startswith("v2")
            else "this converter reads LeRobot v3.0 datasets"
        )
        raise ConversionError(f"{where}: LeRobot dataset version {version or 'unknown'}; {hint}")


def check_not_gaf(path: Path) -> None:
    """Refuse a folder that already is a gaf frame-pair dataset."""
    if (path / "meta" / "gaf.json").is_file():
        raise ConversionError(f"{path}: already a gaf frame-pair dataset (meta/gaf.json); use it as it is")


def parse_episode_list(text: str | None, total: int, where: str) -> list[int] | None:
    """``--lerobot-episodes`` (``0,2,5-7``) as sorted indices below ``total``; None when not given."""
    if not text:
        return None
    out: list[int] = []
    for part in str(text).split(","):
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part.strip())
        if not m:
            raise ConversionError(f"--lerobot-episodes {text!r}: use indices and ranges like 0,2,5-7")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        out += list(range(lo, hi + 1))
    bad = [e for e in out if e >= total]
    if bad:
        raise ConversionError(f"{where}: episodes {bad} do not exist (it has {total}, 0..{total - 1})")
    return sorted(set(out))


def single_input(inputs: list[str]) -> str:
    """The one dataset of a LeRobot conversion, or a one-line error for several."""
    if len(inputs) != 1:
        raise ConversionError(f"lerobot: convert one dataset at a time (got {len(inputs)} inputs)")
    return inputs[0]


def _hub_info(repo_id: str, revision: str | None) -> dict[str, Any]:
    """``meta/info.json`` of a Hub dataset (its version checked); Hub errors are the caller's to word."""
    from huggingface_hub import hf_hub_download

    path = hf_hub_download(repo_id, "meta/info.json", repo_type="dataset", revision=revision)
    info = json.loads(Path(path).read_text())
    check_version(info, repo_id)
    return info


def source_episodes(inp: str, revision: str | None = None, episodes: str | None = None) -> list[int]:
    """The source episode indices a conversion of ``inp`` reads (``--lerobot-episodes``, else all), from
    ``meta/info.json`` alone (downloaded for a Hub repo id)."""
    path = Path(inp)
    if path.is_dir():
        info = read_info(path)
        check_version(info, str(path))
    else:
        from gafdata.hub_errors import hub_errors

        with hub_errors("download of", inp, "check the repo id or convert a local LeRobot dataset folder"):
            info = _hub_info(inp, revision)
    total = int(info.get("total_episodes", 0))
    return parse_episode_list(episodes, total, inp) or list(range(total))


def _local_id(path: Path) -> str:
    """The repo id LeRobot is given for a local folder (``local/<folder name>``)."""
    return "local/" + (re.sub(r"[^A-Za-z0-9._-]+", "_", path.resolve().name).strip("._-") or "dataset")


def _open_local(path: Path, episodes: str | None) -> Any:
    """``LeRobotDataset`` of a local v3.0 folder (the selected episodes), or the one-line error."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    check_not_gaf(path)
    info = read_info(path)
    check_version(info, str(path))
    if not sorted((path / "data").glob("*/*.parquet")):
        raise ConversionError(f"{path / 'data'}: no parquet data files; the LeRobot dataset is empty or incomplete")
    selected = parse_episode_list(episodes, int(info.get("total_episodes", 0)), str(path))
    try:
        return LeRobotDataset(_local_id(path), root=path, episodes=selected, return_uint8=True)
    except GafDataError:
        raise
    except Exception as e:
        raise ConversionError(f"{path}: LeRobot cannot open this dataset ({type(e).__name__}: {e})") from e


def _check_hub_not_gaf(repo_id: str, revision: str | None) -> None:
    """Refuse a Hub repo that already is a gaf frame-pair dataset (it has ``meta/gaf.json``)."""
    from huggingface_hub import hf_hub_download
    from huggingface_hub.errors import EntryNotFoundError, LocalEntryNotFoundError

    try:
        hf_hub_download(repo_id, "meta/gaf.json", repo_type="dataset", revision=revision)
    except LocalEntryNotFoundError:
        raise  # no answer from the Hub: not a sign that the file is absent
    except EntryNotFoundError:
        return
    raise ConversionError(
        f"{repo_id}: already a gaf frame-pair dataset; get it with `gafdata pull {repo_id} --out DIR`"
    )


def _open_hub(repo_id: str, revision: str | None, episodes: str | None) -> Any:
    """``LeRobotDataset`` of a Hub repo at ``revision`` (the selected episodes, downloaded into LeRobot's
    cache); the Hub's failures as one :class:`~gafdata.hub_errors.HubError` line."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from gafdata.hub_errors import hub_errors

    with hub_errors("download of", repo_id, HUB_HINT):
        try:
            info = _hub_info(repo_id, revision)
            _check_hub_not_gaf(repo_id, revision)
            selected = parse_episode_list(episodes, int(info.get("total_episodes", 0)), repo_id)
            return LeRobotDataset(repo_id, revision=revision, episodes=selected, return_uint8=True)
        except GafDataError:
            raise
        except Exception as e:
            import httpx

            if type(e).__module__.startswith(("huggingface_hub", "httpx")) or isinstance(e, httpx.TransportError):
                raise  # the Hub's answer (or gaf's timeout): hub_errors names the endpoint
            raise ConversionError(f"{repo_id}: LeRobot cannot open this dataset ({type(e).__name__}: {e})") from e


def _episodes(ds: Any) -> list[SourceEpisode]:
    """The opened dataset's (selected) episodes with their global row ranges."""
    wanted = set(ds.episodes) if ds.episodes is not None else None
    return [
        SourceEpisode(int(row["episode_index"]), int(row["dataset_from_index"]), int(row["dataset_to_index"]))
        for row in ds.meta.episodes
        if wanted is None or int(row["episode_index"]) in wanted
    ]


def open_source(inp: str, revision: str | None = None, episodes: str | None = None) -> Source:
    """Open a local LeRobot dataset folder or download a Hub repo id into LeRobot's cache."""
    path = Path(inp)
    repo_id: str | None = None
    if path.is_dir():
        ds, root = _open_local(path, episodes), path
    elif looks_like_repo_id(inp):
        repo_id = inp
        ds = _open_hub(repo_id, revision, episodes)
        root = Path(ds.root)
    else:
        raise NotADatasetError(
            f"{inp}: neither a LeRobot dataset folder (with meta/info.json) nor a Hub repo id USER/NAME"
        )
    meta = ds.meta
    fps_value = float(meta.fps)
    if fps_value != int(fps_value) or fps_value <= 0:
        raise ConversionError(f"{inp}: fps {fps_value} is not a positive whole number; resample the dataset first")
    eps = _episodes(ds)
    if not eps:
        raise ConversionError(f"{inp}: the dataset has no episodes")
    tasks: dict[int, str] = {}
    if meta.tasks is not None:
        tasks = {int(row["task_index"]): str(task) for task, row in meta.tasks.iterrows()}
    depth = set(getattr(meta, "depth_keys", []) or [])
    return Source(
        name=inp,
        root=root,
        dataset=ds,
        info=read_info(root),
        features={k: dict(v) for k, v in meta.features.items()},
        fps=int(fps_value),
        episodes=eps,
        tasks=tasks,
        camera_keys=[k for k in meta.camera_keys if k not in depth],
        repo_id=repo_id,
        revision=revision,
    )


def check_video_files(root: Path, info: dict[str, Any], episodes: list[int] | None) -> None:
    """Name the first video file that the (selected) episodes need and ``root`` lacks."""
    template = info.get("video_path")
    keys = [k for k, f in (info.get("features") or {}).items() if isinstance(f, dict) and f.get("dtype") == "video"]
    files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not template or not keys or not files:
        return
    import pyarrow.parquet as pq

    wanted = None if episodes is None else set(episodes)
    cols = ["episode_index"] + [f"videos/{k}/{c}" for k in keys for c in ("chunk_index", "file_index")]
    for f in files:
        try:
            table = pq.read_table(f, columns=cols).to_pydict()
        except Exception:  # an unusual layout: LeRobot itself reports it when it opens the dataset
            return
        for row, ep in enumerate(table["episode_index"]):
            if wanted is not None and int(ep) not in wanted:
                continue
            for k in keys:
                rel = template.format(
                    video_key=k,
                    chunk_index=int(table[f"videos/{k}/chunk_index"][row]),
                    file_index=int(table[f"videos/{k}/file_index"][row]),
                )
                if not (root / rel).is_file():
                    raise ConversionError(
                        f"{root / rel}: video of {k} (episode {ep}) is missing; the source dataset is "
                        "incomplete: copy the whole folder, or leave the episode out with --lerobot-episodes"
                    )


def rows(src: Source, start: int, stop: int, columns: list[str]) -> dict[str, list[Any]]:
    """The source's rows ``[start, stop)`` (global indices) of ``columns``, as lists."""
    hf = src.dataset.hf_dataset
    abs_to_rel = getattr(src.dataset, "absolute_to_relative_idx", None)
    rel = [abs_to_rel[i] for i in range(start, stop)] if abs_to_rel else list(range(start, stop))
    sub = hf.with_format(None).select_columns(columns)
    if rel == list(range(rel[0], rel[0] + len(rel))):
        return sub[rel[0] : rel[0] + len(rel)]
    return sub[rel]
