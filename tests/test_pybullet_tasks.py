"""The nine PyBullet tasks: placement from seeds, expert success, and no success without the expert."""

from __future__ import annotations

import numpy as np
import pytest
from gaf_testing import expert_outcome

from gafdata.errors import GafDataError
from gafsim.sim import TaskSim
from gafsim.tasks import TASKS, Waypoint, make_task, waypoints_to_commands

ALL = list(TASKS)


def test_nine_tasks_with_instructions():
    assert ALL == [
        "push_button",
        "close_microwave",
        "lift_lid",
        "close_laptop",
        "toilet_seat_down",
        "open_grill",
        "close_grill",
        "close_fridge",
        "phone_on_base",
    ]
    for name in ALL:
        t = make_task(name)
        assert t.instruction and t.summary and t.max_steps > 0
    with pytest.raises(GafDataError, match="unknown task"):
        make_task("open_door")


@pytest.mark.parametrize("task", ALL)
def test_expert_succeeds_on_two_seeds_and_idle_robot_fails(task):
    for seed in (0, 1):
        ok, frames = expert_outcome(task, seed)
        assert ok, f"{task} seed {seed}: expert failed"
        assert frames <= make_task(task).max_steps
    # Holding still never solves a task: the success test reads the object state.
    with TaskSim(task, seed=0) as sim:
        hold = sim.state()
        for _ in range(15):
            sim.step(hold)
        assert not sim.success()


def test_placement_is_seeded():
    a = make_task("phone_on_base").sample(np.random.default_rng(3))
    b = make_task("phone_on_base").sample(np.random.default_rng(3))
    c = make_task("phone_on_base").sample(np.random.default_rng(4))
    assert a == b and a != c


def test_waypoints_respect_speed_and_end_on_target():
    start = np.array([0.4, 0.0, 0.4, 1.0, 0.0, 0.0, 0.0, 1.0])
    wp = Waypoint(np.array([0.5, 0.0, 0.4]), np.array([1.0, 0.0, 0.0, 0.0]), 0.0, speed=0.2, hold=2)
    cmds = waypoints_to_commands(start, [wp], fps=10)
    steps = np.linalg.norm(np.diff(np.vstack([start[:3], cmds[:, :3]]), axis=0), axis=1)
    assert steps.max() <= 0.2 / 10 + 1e-9
    np.testing.assert_allclose(cmds[-1, :3], wp.pos)
    assert len(cmds) == 5 + 2 and np.all(cmds[:, 7] == 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("task", ALL)
def test_expert_succeeds_in_19_of_20_seeds(task):
    wins = sum(expert_outcome(task, seed)[0] for seed in range(20))
    assert wins >= 19, f"{task}: expert solved {wins}/20"
