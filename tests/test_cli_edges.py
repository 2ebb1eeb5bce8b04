"""CLI rough edges: bad counts are one-line usage errors, a closed pipe is quiet, and a valid dataset
without frame pairs is flagged with the Δt that would give pairs."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from gaf_testing import write_tiny

from gaf.cli import main
from gafdata.errors import GafDataError


def _usage_error(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and "internal error" not in err and "Traceback" not in err, err
    return err.strip().splitlines()[-1]


def test_fps_zero_is_a_usage_error(capsys, tmp_path):
    rec = tmp_path / "r.mcap"
    rec.write_bytes(b"")
    line = _usage_error(["convert", str(rec), "--out", str(tmp_path / "o"), "--fps", "0"], capsys)
    assert "argument --fps: 0: must be at least 1" in line
    line = _usage_error(["sim", "--task", "push_button", "--out", str(tmp_path / "s"), "--fps", "0"], capsys)
    assert "argument --fps: 0: must be at least 1" in line


def test_convert_dt_frames_zero_is_a_usage_error(capsys, tmp_path):
    rec = tmp_path / "r.mcap"
    rec.write_bytes(b"")
    line = _usage_error(["convert", str(rec), "--out", str(tmp_path / "o"), "--dt-frames", "0"], capsys)
    assert "argument --dt-frames: 0: must be at least 1" in line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("value", ["0", "-1", "two"])
def test_view_and_info_dt_frames_must_be_positive(capsys, tiny_png_dataset, tmp_path, value):
    line = _usage_error(["view", str(tiny_png_dataset), "--out", str(tmp_path / "s.png"), "--dt-frames", value], capsys)
    assert "argument --dt-frames" in line and value in line
    line = _usage_error(["info", str(tiny_png_dataset), "--dt-frames", value], capsys)
    assert "argument --dt-frames" in line


def test_view_library_rejects_dt_frames_zero(tiny_png_dataset, tmp_path):
    from gafdata.view import contact_sheet

    with pytest.raises(GafDataError, match="dt_frames 0: must be at least 1"):
        contact_sheet(tiny_png_dataset, tmp_path / "s.png", dt_frames=0)


def _with_closed_stdout(args: list[str]) -> subprocess.CompletedProcess:
    """Run ``gafdata ARGS`` with stdout a pipe whose reader is already gone (``... | head`` after head quit)."""
    r, w = os.pipe()
    os.close(r)
    try:
        return subprocess.run(
            [sys.executable, "-m", "gaf.cli", *args],
            stdout=w,
            stderr=subprocess.PIPE,
            text=True,
            timeout=120,
            env={**os.environ, "OMP_NUM_THREADS": "1"},
        )
    finally:
        os.close(w)


def test_closed_pipe_is_quiet(tiny_png_dataset, tmp_path):
    from ros_recordings import Scene, write_rosbag2

    rec = write_rosbag2(Scene(n_frames=4), tmp_path / "bag")
    for args in (["info", str(tiny_png_dataset), "--json"], ["info", str(tiny_png_dataset)], ["inspect", str(rec)]):
        p = _with_closed_stdout(args)
        assert p.stderr == "" and p.returncode == 141, (args, p.returncode, p.stderr)


def test_validate_warns_when_no_pair_exists(capsys, tmp_path):
    ds = write_tiny(tmp_path / "short", lengths=(5, 4), masks=False)  # dt_frames 8 > every episode
    assert main(["validate", str(ds)]) == 0
    out = capsys.readouterr()
    assert "0 frame pairs at dt_frames=8" in out.err and "dt_frames 1..4 gives pairs" in out.err
    assert "no frame pair" in out.out
