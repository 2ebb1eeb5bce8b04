"""scripts/probe_target_response.py: the response of commands to the object's placement, and its inputs."""

from __future__ import annotations

import json
import runpy
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "probe_target_response.py"
probe = runpy.run_path(str(SCRIPT))


def test_a_command_that_follows_the_object_has_slope_one_and_a_fixed_one_slope_zero() -> None:
    rng = np.random.default_rng(0)
    placements = np.stack([rng.uniform(0.45, 0.62, 12), rng.uniform(-0.2, 0.2, 12)], axis=1)
    follows = probe["target_response"](placements + 0.01, placements)
    fixed = probe["target_response"](np.tile([[0.62, 0.02]], (12, 1)), placements)
    for axis in "xy":
        assert follows[axis]["slope"] == pytest.approx(1.0) and follows[axis]["corr"] == pytest.approx(1.0)
        assert follows[axis]["command_std_m"] == pytest.approx(follows[axis]["placement_std_m"])
        assert fixed[axis]["slope"] == pytest.approx(0.0) and fixed[axis]["command_std_m"] < 1e-12
        assert np.isnan(fixed[axis]["corr"])
    half = probe["target_response"](0.5 * placements, placements)
    assert half["y"]["slope"] == pytest.approx(0.5)


def test_shapes_are_checked() -> None:
    with pytest.raises(ValueError, match=r"\(N >= 2, 2\)"):
        probe["target_response"](np.zeros((1, 2)), np.zeros((1, 2)))


def test_last_commands_reads_the_last_step_of_each_episode(tmp_path) -> None:
    log = tmp_path / "actions.jsonl"
    lengths = (4, 2, 4)  # the second episode succeeded after 2 steps
    lines = []
    for ep, n in enumerate(lengths):
        lines += [{"reset": ep}] + [{"a": [ep + 0.1 * step, -ep, 0.2, 0, 0, 0, 1, 0]} for step in range(n)]
    lines.append({"reset": None})  # the env's reset after the last episode: no episode
    log.write_text("".join(json.dumps(r) + "\n" for r in lines))
    got = probe["last_commands"](log, 3, 4)
    np.testing.assert_allclose(got, [[0.3, 0.0], [1.1, -1.0], [2.3, -2.0]])
    with pytest.raises(ValueError, match=r"3 logged episodes of \[2, 4\] steps, expected 3 episodes of at most 3"):
        probe["last_commands"](log, 3, 3)
    with pytest.raises(ValueError, match="expected 4 episodes"):
        probe["last_commands"](log, 4, 4)


def test_a_folder_without_a_policy_is_refused_in_one_line(tmp_path) -> None:
    with pytest.raises(SystemExit, match=r"no config\.json there"):
        probe["main"](["--policy", str(tmp_path), "--out", str(tmp_path / "out")])
    assert not (tmp_path / "out").exists()
