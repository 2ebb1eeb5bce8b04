"""Bad inputs caught early with the message that names them: an --out inside a file, NaN or negative
focal lengths in a CameraInfo, and no absolute input path in what a dataset records."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gafdata.errors import GafDataError


def test_out_inside_a_file_is_refused_before_converting(tmp_path: Path, capsys) -> None:
    from gaf.cli import main

    blocker = tmp_path / "notes.txt"
    blocker.write_text("a file, not a folder")
    capsys.readouterr()
    assert main(["convert", str(tmp_path / "missing.mcap"), "--out", str(blocker / "sub" / "ds")]) == 1
    err = capsys.readouterr().err
    assert f"{blocker} is a file, not a folder" in err and "Traceback" not in err, err


def _info(K: np.ndarray):
    from converters.ros.messages import CameraInfo

    return CameraInfo("cam", 32, 24, np.asarray(K, dtype=np.float64), np.zeros(5), "plumb_bob")


@pytest.mark.parametrize(
    ("fx", "changes", "needle"),
    [
        (np.nan, 7, "has non-finite values (NaN or inf) in K or D"),  # NaN != NaN: every message "differs"
        (-40.0, 0, "has non-positive focal lengths (fx -40, fy 40)"),
        (0.0, 0, "has K all zeros (uncalibrated)"),
    ],
)
def test_camera_info_calibration_errors_name_the_real_problem(fx: float, changes: int, needle: str) -> None:
    from converters.ros.mapping import CameraMap
    from converters.ros.planning import _camera_plan

    K = np.zeros((3, 3)) if fx == 0 else np.array([[fx, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]])
    cam = CameraMap(name="front", topic="/front/image", info="/front/camera_info")
    with pytest.raises(GafDataError, match="CameraInfo on /front/camera_info") as exc:
        _camera_plan(Path("r.mcap"), cam, "raw", (32, 24), _info(K), changes, 0)
    assert needle in str(exc.value) and "changes during the recording" not in str(exc.value)


def test_recorded_inputs_are_relative_to_their_common_folder(tmp_path: Path) -> None:
    from gafdata.writer import source_inputs

    (tmp_path / "run" / "a").mkdir(parents=True)
    (tmp_path / "run" / "b.mcap").write_bytes(b"")
    got = source_inputs([tmp_path / "run" / "a", tmp_path / "run" / "b.mcap"])
    assert got == ["a", "b.mcap"]
    assert source_inputs([tmp_path / "run" / "b.mcap"]) == ["b.mcap"]
    assert not any(str(tmp_path) in g for g in got)
