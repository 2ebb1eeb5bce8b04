"""Where a recorded demo ends (gafsim.record ``end``): at the task's success, or after the whole plan.

The env ends a rollout at success, so the default demo does too. The test that matters is the last one:
push_button's plan goes back up after the press through the states of its own approach, so a frame's
end-effector pose has two opposite futures one Δt later; ending at success removes that.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from gafdata.errors import GafDataError
from gafdata.profile import DEFAULT_DT_FRAMES
from gafsim.record import AFTER_SUCCESS_FRAMES, SETTLE_FRAMES, record_demos, run_expert
from gafsim.sim import TaskSim


def _expert(end: str, seed: int = 3) -> tuple[np.ndarray, int | None, int]:
    with TaskSim("push_button", seed, 10) as sim:
        n_plan = len(sim.expert_commands())
        cmds, at = run_expert(sim, end)
        assert sim.success() == (at is not None)
    return np.stack(cmds), at, n_plan


def test_end_at_success_stops_at_the_first_success_and_holds_one_dt():
    cmds, at, n_plan = _expert("success")
    assert at is not None and len(cmds) == at + 1 + AFTER_SUCCESS_FRAMES < n_plan
    np.testing.assert_array_equal(cmds[at + 1 :], np.broadcast_to(cmds[at], (AFTER_SUCCESS_FRAMES, 8)))
    assert AFTER_SUCCESS_FRAMES == DEFAULT_DT_FRAMES


def test_end_after_the_plan_keeps_every_command_and_settles():
    cmds, at, n_plan = _expert("plan")
    success_cmds, success_at, _ = _expert("success")
    assert at == success_at and len(cmds) == n_plan + SETTLE_FRAMES
    np.testing.assert_array_equal(cmds[: at + 1], success_cmds[: at + 1])


def test_an_unknown_end_is_refused_before_any_simulation(tmp_path):
    with pytest.raises(GafDataError, match="--end later: must be one of success, plan"):
        record_demos("push_button", 1, tmp_path / "demos", end="later", progress=False)
    assert not (tmp_path / "demos").exists()


def test_the_manifest_says_where_the_demo_ended(tmp_path):
    index = record_demos("push_button", 1, tmp_path / "demos", width=32, height=32, n_novel=0, progress=False)
    man = json.loads((tmp_path / "demos" / "episode_000000" / "scene.json").read_text())
    assert man["end"] == "success" and man["success"] and index[0]["num_frames"] == man["num_frames"]
    assert man["num_frames"] == man["success_frame"] + 1 + AFTER_SUCCESS_FRAMES == len(man["commands"])


def _opposite_futures(cmds: np.ndarray, dt: int, near_m: float = 0.005, move_m: float = 0.01) -> int:
    """Frame pairs whose commanded positions lie within ``near_m`` of each other while their vertical
    motions over ``dt`` frames point opposite ways, each by more than ``move_m``."""
    p = cmds[:, :3]
    dz = p[dt:, 2] - p[:-dt, 2]
    n = len(dz)
    close = np.linalg.norm(p[:n, None] - p[None, :n], axis=-1) < near_m
    opposite = (dz[:, None] * dz[None, :] < 0) & (np.minimum(abs(dz)[:, None], abs(dz)[None, :]) > move_m)
    return int((close & opposite).sum())


@pytest.mark.parametrize("seed", [0, 7])
def test_ending_at_success_removes_the_states_with_two_opposite_futures(seed):
    dt = DEFAULT_DT_FRAMES
    assert _opposite_futures(_expert("plan", seed)[0], dt) > 0  # the retract aliases the approach
    assert _opposite_futures(_expert("success", seed)[0], dt) == 0
