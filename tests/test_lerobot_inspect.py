"""``gafdata inspect`` on a LeRobot dataset folder: features, cameras, calibration and the convert command."""

from __future__ import annotations

import json
import shlex

from lerobot_source import build_joint_space_dataset

from gaf.cli import main


def test_inspect_describes_a_lerobot_dataset(tmp_path, capsys):
    rec = build_joint_space_dataset(tmp_path / "src", lengths=(4,), front_info=True)
    assert main(["inspect", str(rec.root), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert (r["kind"], r["episodes"], r["frames"], r["fps"]) == ("lerobot", 1, 4, 10)
    assert {"observation.state", "action", "observation.images.front"} <= set(r["features"])
    cams = {c["key"]: c["calibration"] for c in r["cameras"]}
    assert cams == {"observation.images.front": "in features info", "observation.images.wrist": "missing"}
    assert r["calibration_present"] is False
    argv = shlex.split(r["convert"]["command"])
    assert argv[:3] == ["gafdata", "convert", str(rec.root)] and "--calibration" in argv and "--out" in argv
    assert any("observation.images.wrist" in n and "T_cam_from_ee" in n for n in r["convert"]["notes"])
    assert main(["inspect", str(rec.root)]) == 0
    text = capsys.readouterr().out
    assert "LeRobot dataset" in text and "calibration missing" in text and "gafdata convert" in text


def test_docs_lerobot_calibration_example_parses(tmp_path):
    from pathlib import Path

    import numpy as np

    from converters.lerobot.calibration import load_calibration_yaml

    text = (Path(__file__).parents[1] / "docs" / "recordings.md").read_text()
    block = text.split("## LeRobot datasets")[1].split("```yaml")[1].split("```")[0]
    (tmp_path / "cams.yaml").write_text(block)
    cams = load_calibration_yaml(tmp_path / "cams.yaml")
    assert (cams["front"].role, cams["wrist"].role) == ("static", "wrist")
    assert cams["front"].T_cam_from_world is not None and cams["wrist"].T_cam_from_ee is not None
    np.testing.assert_allclose(cams["wrist"].T_cam_from_ee[1, 3], -0.05)
    assert cams["front"].K_for(320, 240)[0, 0] == 300.0  # calibrated at 640x480, scaled
