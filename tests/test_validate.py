"""One test per validate rule: a dataset broken in exactly that way fails with exactly that message."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from gafdata.validate import validate_dataset


def data_file(root: Path) -> Path:
    return next((root / "data").glob("chunk-*/file-*.parquet"))


def edit_column(root: Path, column: str, fn) -> None:
    """Rewrite one fixed-size-list column of the data parquet through ``fn(array (F, D)) -> array``."""
    path = data_file(root)
    table = pq.read_table(path)
    col = table.column(column).combine_chunks()
    width = col.type.list_size
    arr = np.asarray(col.flatten(), dtype=np.float32).reshape(-1, width).copy()
    arr = fn(arr).astype(np.float32)
    new = pa.FixedSizeListArray.from_arrays(pa.array(arr.reshape(-1)), width)
    table = table.set_column(table.column_names.index(column), column, new)
    pq.write_table(table, path)


def edit_json(path: Path, fn) -> None:
    d = json.loads(path.read_text())
    fn(d)
    path.write_text(json.dumps(d))


def only_problem(root: Path, needle: str) -> None:
    problems = validate_dataset(root)
    assert len(problems) == 1, problems
    assert needle in problems[0], problems


def test_valid(tiny_png_dataset):
    assert validate_dataset(tiny_png_dataset) == []


def test_missing_gaf_json(tiny_copy):
    (tiny_copy / "meta" / "gaf.json").unlink()
    only_problem(tiny_copy, "meta/gaf.json: missing")


def test_inconsistent_gaf_json(tiny_copy):
    edit_json(tiny_copy / "meta" / "gaf.json", lambda d: d["cameras"][0].update(width=64))
    only_problem(tiny_copy, "disagrees with meta/gaf.json size")


def test_missing_calibration(tiny_copy):
    edit_json(tiny_copy / "meta" / "info.json", lambda d: d["features"].pop("observation.calibration"))
    only_problem(tiny_copy, "missing calibration")


def test_non_finite(tiny_copy):
    def f(a):
        a[4, 2] = np.nan
        return a

    edit_column(tiny_copy, "observation.state", f)
    only_problem(tiny_copy, "observation.state: non-finite values in 1 frame(s), first at index 4")


def test_k_not_upper_triangular(tiny_copy):
    def f(a):
        a[7, 25 + 3] = 5.0  # wrist K10
        return a

    edit_column(tiny_copy, "observation.calibration", f)
    only_problem(tiny_copy, "camera 'wrist' K is not upper triangular")


def test_negative_focal_length(tiny_copy):
    def f(a):
        a[:, 0] = -40.0  # left K00
        return a

    edit_column(tiny_copy, "observation.calibration", f)
    only_problem(tiny_copy, "camera 'left' K is not upper triangular with positive focal lengths")


def test_extrinsics_not_rigid(tiny_copy):
    def f(a):
        a[3:6, 9] *= 1.5  # left T00: scaled rotation
        return a

    edit_column(tiny_copy, "observation.calibration", f)
    only_problem(
        tiny_copy,
        "camera 'left' T_cam_from_world is not rigid "
        "(rotation not orthonormal, det != 1 or last row != 0 0 0 1) "
        "in 3 frame(s), first at index 3",
    )


def test_quaternion_not_unit(tiny_copy):
    def f(a):
        a[10, 3:7] = [0.5, 0.5, 0.5, 0.9]
        return a

    edit_column(tiny_copy, "action", f)
    only_problem(tiny_copy, "action: quaternions (qx qy qz qw) not unit in 1 frame(s), first at index 10")


def test_timestamps(tiny_copy):
    path = data_file(tiny_copy)
    table = pq.read_table(path)
    ts = table.column("timestamp").to_numpy().copy()
    ts[13] += 0.05
    table = table.set_column(table.column_names.index("timestamp"), "timestamp", pa.array(ts, pa.float32()))
    pq.write_table(table, path)
    only_problem(tiny_copy, "timestamp: not frame_index / fps (10) in 1 frame(s), first at index 13")


def test_masks_wrong_size(tiny_copy):
    edit_json(
        tiny_copy / "meta" / "info.json", lambda d: d["features"]["masks.wrist"].update(shape=[12, 16, 3])
    )
    only_problem(tiny_copy, "masks.wrist: masks of the wrong size")


def test_masks_missing_feature(tiny_copy):
    edit_json(tiny_copy / "meta" / "info.json", lambda d: d["features"].pop("masks.left"))
    only_problem(tiny_copy, "masks.left: missing although meta/gaf.json has_masks is true")


def test_calibration_names(tiny_copy):
    def f(d):
        d["features"]["observation.calibration"]["names"][0] = "K00"

    edit_json(tiny_copy / "meta" / "info.json", f)
    only_problem(tiny_copy, "element names do not spell")


@pytest.mark.parametrize("field", ["dt_frames"])
def test_bad_dt(tiny_copy, field):
    edit_json(tiny_copy / "meta" / "gaf.json", lambda d: d.update({field: 0}))
    only_problem(tiny_copy, "dt_frames is 0")
