"""gafdata info / validate / view, and one-line errors on bad input (never a traceback)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gaf.cli import main


def run_cli(capsys, *argv):
    code = main(list(map(str, argv)))
    out, err = capsys.readouterr()
    return code, out, err


def test_help_on_every_command(capsys):
    from gaf.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert {"info", "validate", "view", "convert"} <= set(sub.choices)
    for name in sub.choices:
        with pytest.raises(SystemExit) as e:
            main([name, "--help"])
        assert e.value.code == 0
        assert "usage: gafdata" in capsys.readouterr().out


def test_info_json(capsys, tiny_png_dataset):
    code, out, _ = run_cli(capsys, "info", tiny_png_dataset, "--json")
    assert code == 0
    d = json.loads(out)
    assert {"episodes", "frames", "pairs", "fps", "dt_frames", "cameras"} <= set(d)
    assert (d["episodes"], d["frames"], d["pairs"], d["fps"], d["dt_frames"]) == (3, 27, 6, 10, 8)
    lens = {"distortion_model": "none", "distortion_coeffs": [], "undistorted": False}
    lens["distortion"] = {"model": "none", "coeffs": [], "undistorted": False}
    assert d["cameras"] == [
        {"name": "left", "role": "static", "width": 32, "height": 24, **lens},
        {"name": "wrist", "role": "wrist", "width": 32, "height": 24, **lens},
    ]
    code, out, _ = run_cli(capsys, "info", tiny_png_dataset)
    assert code == 0 and "pairs 6" in out


def test_validate_ok(capsys, tiny_png_dataset):
    code, out, _ = run_cli(capsys, "validate", tiny_png_dataset)
    assert code == 0 and "valid" in out


def test_view_draws_end_effector(capsys, tiny_png_dataset, tmp_path):
    import cv2

    out_png = tmp_path / "sheet.png"
    code, _, _ = run_cli(capsys, "view", tiny_png_dataset, "--out", out_png, "--episode", 2, "--frame", 1)
    assert code == 0
    sheet = cv2.imread(str(out_png))
    assert sheet is not None and sheet.shape[1] > 2 * 32 * 2  # two cameras side by side, upscaled
    code, _, err = run_cli(capsys, "view", tiny_png_dataset, "--out", out_png, "--episode", 1)
    assert code == 1 and "has no partner" in err and "Traceback" not in err


def one_line_error(capsys, *argv):
    code, _, err = run_cli(capsys, *argv)
    assert code != 0
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_not_a_dataset(capsys, tmp_path):
    for cmd in ("info", "validate"):
        line = one_line_error(capsys, cmd, tmp_path)
        assert str(tmp_path) in line and "not a LeRobot dataset" in line
    line = one_line_error(capsys, "info", tmp_path / "missing")
    assert "no such file or folder" in line


def test_lerobot_without_profile(capsys, tiny_copy):
    (tiny_copy / "meta" / "gaf.json").unlink()
    line = one_line_error(capsys, "info", tiny_copy)
    assert "meta/gaf.json: missing" in line and "gafdata convert" in line
    line = one_line_error(capsys, "validate", tiny_copy)
    assert "does not follow the gaf profile" in line


def test_corrupt_parquet(capsys, tiny_copy):
    f = next((tiny_copy / "data").glob("chunk-*/file-*.parquet"))
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 3])
    for cmd in ("info", "validate"):
        line = one_line_error(capsys, cmd, tiny_copy)
        assert "unreadable parquet" in line and f.name in line


def test_subprocess_has_no_traceback(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "gaf.cli", "validate", str(tmp_path)], capture_output=True, text=True
    )
    assert r.returncode == 1 and "Traceback" not in r.stderr and r.stderr.count("\n") == 1


def test_gripper_mask_round_trip(tiny_png_dataset):
    from gafdata.reader import GafDataset

    ds = GafDataset(tiny_png_dataset)
    m = ds.masks("wrist", [3])[0]
    assert m.dtype == bool and m.shape == (24, 32) and np.array_equal(np.flatnonzero(m.any(1)), [3])
    # Without robot masks their channel repeats the gripper's, and the meta says so.
    assert not ds.meta.has_robot_masks and np.array_equal(ds.robot_masks("wrist", [3])[0], m)
    from gafdata.summary import dataset_summary, format_summary

    assert "masks gripper   depth no\n" in format_summary(dataset_summary(tiny_png_dataset)) + "\n"


def test_robot_masks_ride_in_channel_1_and_are_required_per_frame(tmp_path):
    from gaf_testing import tiny_frames

    from gafdata.errors import ConversionError
    from gafdata.pairs import FramePairs
    from gafdata.reader import GafDataset
    from gafdata.validate import validate_dataset
    from gafdata.writer import CameraSpec, FramePairWriter

    cams = [CameraSpec("left", "static", 32, 24), CameraSpec("wrist", "wrist", 32, 24)]
    frames = list(tiny_frames(0, 10))
    robots = []
    for fr in frames:
        robot = {c: m.copy() for c, m in fr["masks"].items()}
        for m in robot.values():
            m[:, :5] = True  # an arm beside the gripper's row
        robots.append(robot)
    out = tmp_path / "ds"
    with FramePairWriter.create(
        out, fps=10, cameras=cams, source={"kind": "test"}, video=False, masks=True, robot_masks=True
    ) as w:
        with pytest.raises(ConversionError, match="pass robot_masks= for every frame"):
            w.add_frame(task="t", **frames[0])
        wrong = {"left": np.zeros((3, 3), bool), "wrist": robots[0]["wrist"]}
        with pytest.raises(ConversionError, match=r"camera 'left': robot mask is \(3, 3\), expected \(24, 32\)"):
            w.add_frame(task="t", robot_masks=wrong, **frames[0])
        for fr, robot in zip(frames, robots, strict=True):
            w.add_frame(task="t", robot_masks=robot, **fr)
        w.save_episode()
    assert validate_dataset(out) == []
    ds = GafDataset(out)
    assert ds.meta.has_masks and ds.meta.has_robot_masks
    from gafdata.summary import dataset_summary, format_summary

    assert "masks gripper and robot" in format_summary(dataset_summary(out))
    np.testing.assert_array_equal(ds.masks("wrist", [3])[0], frames[3]["masks"]["wrist"])
    np.testing.assert_array_equal(ds.robot_masks("wrist", [3])[0], robots[3]["wrist"])
    pair = FramePairs(out, dt_frames=2)[1]
    np.testing.assert_array_equal(pair["robot_masks"][1, 0].numpy(), robots[3]["left"])
    np.testing.assert_array_equal(pair["masks"][1, 0].numpy(), frames[3]["masks"]["left"])
