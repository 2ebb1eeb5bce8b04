"""scripts/state_baseline.py: the proprioception-only nearest-neighbour reference on a state-only dataset."""

from __future__ import annotations

import runpy
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

#: The script's functions, run by runpy (scripts are not a package).
state_baseline = SimpleNamespace(
    **runpy.run_path(str(Path(__file__).resolve().parents[1] / "scripts" / "state_baseline.py"))
)


def _dataset(root: Path, episodes: int = 6, frames: int = 20) -> None:
    """Every episode moves along +x at 1 cm per frame from its own start: the motion is a function of
    nothing, so the nearest training pairs predict it exactly."""
    rows = []
    for e in range(episodes):
        for f in range(frames):
            state = [0.3 + 0.01 * f + 0.001 * e, 0.0, 0.4, 0.0, 0.0, 0.0, 1.0, 1.0]
            rows.append({"observation.state": state, "episode_index": e, "frame_index": f})
    (root / "data" / "chunk-000").mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(rows), root / "data" / "chunk-000" / "file-000.parquet")


def test_state_knn_predicts_a_motion_that_depends_on_the_state(tmp_path: Path) -> None:
    _dataset(tmp_path)
    out = state_baseline.main(["--dataset", str(tmp_path), "--val-episodes", "2", "--dt", "4", "--k", "3",
                               "--bootstrap", "50"])  # fmt: skip
    assert out["val_pairs"] == 2 * 16 and out["hold_still_mm"] == pytest.approx(40.0, abs=1e-3)
    assert out["state_knn_mm"] < 1.0 and out["ratio"] < 0.03


def test_state_baseline_refuses_a_folder_without_data(tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match="no data"):
        state_baseline.main(["--dataset", str(tmp_path)])
    assert np.isfinite(state_baseline.bootstrap_ratio(np.ones(4), np.ones(4), np.array([0, 0, 1, 1]), 10)).all()


def test_a_separate_held_out_dataset_holds_out_its_last_episodes_only(tmp_path: Path) -> None:
    """``--val-dataset``: every pair of ``--dataset`` trains, the last episodes of the other are held out."""
    _dataset(tmp_path / "train", episodes=3)
    _dataset(tmp_path / "held", episodes=4)
    out = state_baseline.main(["--dataset", str(tmp_path / "train"), "--val-dataset", str(tmp_path / "held"),
                               "--val-episodes", "1", "--dt", "4", "--k", "3", "--bootstrap", "50"])  # fmt: skip
    assert out["train_pairs"] == 3 * 16 and out["val_pairs"] == 16
    assert out["state_knn_mm"] < 1.0
