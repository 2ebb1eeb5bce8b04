"""``gafdata validate`` checks what a training run touches: each corruption of a dataset's files or
metadata is reported on a line that names it, and a reader never opens a file outside the dataset."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from gaf.cli import main
from gafdata.errors import NotADatasetError, ProfileError
from gafdata.validate import validate_dataset

VIDEO = "videos/observation.images.left/chunk-000/file-000.mp4"


@pytest.fixture
def video_copy(tiny_video_dataset: Path, tmp_path: Path) -> Path:
    """A private copy of the tiny AV1 dataset (3 episodes of 12, 5 and 10 frames in one file per camera)."""
    return Path(shutil.copytree(tiny_video_dataset, tmp_path / "ds"))


def _edit_json(path: Path, fn: Callable[[dict], object]) -> None:
    d = json.loads(path.read_text())
    fn(d)
    path.write_text(json.dumps(d))


def _edit_data(root: Path, column: str, fn: Callable[[np.ndarray], np.ndarray]) -> None:
    path = next((root / "data").glob("chunk-*/file-*.parquet"))
    table = pq.read_table(path)
    col = table.column(column)
    new = pa.array(fn(col.to_numpy().copy()), col.type)
    pq.write_table(table.set_column(table.column_names.index(column), column, new), path)


def _truncate(root: Path) -> None:
    f = root / VIDEO
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])


def _garbage(root: Path) -> None:
    f = root / VIDEO
    f.write_bytes(np.random.default_rng(0).integers(0, 256, f.stat().st_size, dtype=np.uint8).tobytes())


def _duplicate_index(a: np.ndarray) -> np.ndarray:
    a[5] = a[4]
    return a


def _second_episode_as_third(a: np.ndarray) -> np.ndarray:
    a[12:17] = 2
    return a


INFO, GAF = "meta/info.json", "meta/gaf.json"
CORRUPTIONS: dict[str, tuple[Callable[[Path], object], str]] = {
    "zero-byte video": (lambda r: (r / VIDEO).write_bytes(b""), f"{VIDEO}: video file is empty (0 bytes"),
    "truncated video": (_truncate, f"{VIDEO}: the last referenced frame (2.600 s, observation.images.left"),
    "garbage video": (_garbage, f"{VIDEO}: not a readable video"),
    "deleted video": (lambda r: (r / VIDEO).unlink(), f"{VIDEO}: video file missing (named by meta/episodes"),
    "video_path outside": (
        lambda r: _edit_json(r / INFO, lambda d: d.update(video_path="../../etc/{video_key}.mp4")),
        "video_path '../../etc/{video_key}.mp4' names '../../etc/observation.images.cam.mp4', outside the dataset",
    ),
    "data_path absolute": (
        lambda r: _edit_json(r / INFO, lambda d: d.update(data_path="/etc/passwd")),
        "data_path '/etc/passwd' names '/etc/passwd', outside the dataset folder; refusing to read it",
    ),
    "data_path odd field": (
        lambda r: _edit_json(r / INFO, lambda d: d.update(data_path="data/{chunk_index.__class__}.parquet")),
        "data_path 'data/{chunk_index.__class__}.parquet' is not a LeRobot path template",
    ),
    "deleted tasks": (lambda r: (r / "meta/tasks.parquet").unlink(), "meta/tasks.parquet: missing"),
    "deleted stats": (lambda r: (r / "meta/stats.json").unlink(), "meta/stats.json: missing"),
    "v2.1": (
        lambda r: _edit_json(r / INFO, lambda d: d.update(codebase_version="v2.1")),
        "meta/info.json: codebase_version 'v2.1', expected 'v3.0'",
    ),
    "duplicated index": (
        lambda r: _edit_data(r, "index", _duplicate_index),
        "index: 1 value(s) on more than one frame, first 4",
    ),
    "wrong episode_index": (
        lambda r: _edit_data(r, "episode_index", _second_episode_as_third),
        "episode_index: 5 frame(s) disagree with meta/episodes, first at index 12 (episode_index 2, "
        "meta/episodes: episode 1)",
    ),
    "wrong total_frames": (
        lambda r: _edit_json(r / INFO, lambda d: d.update(total_frames=28)),
        "meta/info.json: total_frames is 28, but the dataset has 27 frames",
    ),
    "wrong total_episodes": (
        lambda r: _edit_json(r / INFO, lambda d: d.update(total_episodes=4)),
        "meta/info.json: total_episodes is 4, but the dataset has 3 episodes",
    ),
    "unknown profile version": (
        lambda r: _edit_json(r / GAF, lambda d: d.update(profile_version="9.9")),
        "meta/gaf.json: profile_version '9.9' is not one of",
    ),
}


def test_the_tiny_video_dataset_is_valid_fast_and_deep(tiny_video_dataset: Path) -> None:
    assert validate_dataset(tiny_video_dataset) == []
    assert validate_dataset(tiny_video_dataset, deep=True) == []


@pytest.mark.parametrize("name", list(CORRUPTIONS))
def test_each_corruption_is_reported_on_a_line_naming_it(video_copy: Path, name: str, capsys) -> None:
    corrupt, needle = CORRUPTIONS[name]
    corrupt(video_copy)
    problems = validate_dataset(video_copy)
    assert any(needle in p for p in problems), problems
    assert all("\n" not in p for p in problems)
    capsys.readouterr()
    assert main(["validate", str(video_copy)]) == 1
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err, err


def test_deep_decodes_every_frame(video_copy: Path, capsys) -> None:
    """A video that lost its last frames fails the fast check and the deep one, naming the frame count."""
    _truncate(video_copy)
    problems = validate_dataset(video_copy, deep=True)
    assert any(p.startswith(f"{VIDEO}: ") for p in problems), problems
    capsys.readouterr()
    assert main(["validate", "--deep", str(video_copy)]) == 1
    assert VIDEO in capsys.readouterr().err


def test_a_reader_never_opens_a_file_outside_the_dataset(video_copy: Path, tmp_path: Path) -> None:
    """An info.json whose video_path leads out of the dataset is refused when the dataset is opened."""
    from gafdata.reader import GafDataset

    outside = tmp_path / "secret" / "observation.images.left.mp4"
    outside.parent.mkdir()
    shutil.copy(video_copy / VIDEO, outside)  # a readable file where the template points
    _edit_json(video_copy / INFO, lambda d: d.update(video_path="../secret/{video_key}.mp4"))
    with pytest.raises(ProfileError, match="outside the dataset folder; refusing to read it"):
        GafDataset(video_copy)
    # A video key that climbs out through the default template is refused the same way.
    key, bad = "observation.images.left", "../../../secret/observation.images.left"
    _edit_json(video_copy / INFO, lambda d: d.pop("video_path"))
    _edit_json(
        video_copy / INFO, lambda d: d.update(features={bad if k == key else k: v for k, v in d["features"].items()})
    )
    episodes = next((video_copy / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    table = pq.read_table(episodes)
    pq.write_table(
        table.rename_columns([c.replace(f"videos/{key}/", f"videos/{bad}/") for c in table.column_names]), episodes
    )
    with pytest.raises(ProfileError, match=r"names 'videos/\.\./\.\./\.\./secret/.*', outside the dataset folder"):
        GafDataset(video_copy)


def test_a_partial_conversion_says_how_to_resume_or_remove_it(tiny_png_dataset: Path, tmp_path: Path, capsys):
    partial = tmp_path / ".ds.partial"
    shutil.copytree(tiny_png_dataset, partial)
    (partial / "meta" / "gaf.json").unlink()  # as after a SIGKILL: no gaf.json yet
    (partial / "meta" / "gaf_progress.json").write_text('{"completed_sources": ["a"]}')
    for cmd in ("info", "validate"):
        capsys.readouterr()
        assert main([cmd, str(partial)]) == 1
        lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(lines) == 1, lines
        assert "a partial conversion" in lines[0] and "meta/gaf.json" not in lines[0]
        assert f"gafdata convert INPUT... --out {tmp_path / 'ds'} --resume" in lines[0]
        assert f"rm -r {partial}" in lines[0]
    with pytest.raises(NotADatasetError, match="a partial conversion"):
        validate_dataset(partial)
