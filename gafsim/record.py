"""``gafdata sim``: run the scripted expert and record PyBullet demos as a PyBullet user would.

Each episode becomes a folder::

    DIR/episode_000000/
        scene.json    the scene manifest (docs/pybullet.md): bodies, cameras, fps, task, seed, success
        state.log     p.startStateLogging(STATE_LOGGING_GENERIC_ROBOT) of every body, every physics step
        urdf/*.urdf   the fixture URDFs the task wrote (the Panda comes from pybullet_data)

``DIR/demos.json`` lists the episodes. Nothing is rendered while recording: the converter replays the
log and renders the cameras.

Where a demo ends (``end``): ``"success"`` (the default) stops the expert at the first frame where the
task's success test holds and then holds that frame's command for ``AFTER_SUCCESS_FRAMES`` frames, as
the env ends a rollout at success (so a policy never needs what the expert's plan does afterwards).
``"plan"`` records the whole plan plus ``SETTLE_FRAMES``. Why it matters: a plan that retracts after
the goal (push_button goes back up from the press) passes through the states of its own approach with
the opposite motion; with the end-effector state as input, the same state then has two futures, and a
regressor (the init action) averages them into hovering.
"""

from __future__ import annotations

import json
import shutil
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as p

from gafdata.disk import check_writable
from gafdata.errors import GafDataError
from gafdata.profile import DEFAULT_DT_FRAMES
from gafsim.cameras import DEFAULT_NOVEL, DEFAULT_SIZE, default_rig
from gafsim.scene import EE_LINK_NAME, FINGER_JOINTS, FINGER_MAX, PHYSICS_HZ
from gafsim.sim import TaskSim

MANIFEST_NAME = "scene.json"
MANIFEST_FORMAT = "gaf-pybullet-demo"
MANIFEST_VERSION = 1
LOG_NAME = "state.log"
INDEX_NAME = "demos.json"
MAX_LOG_DOF = 12
SETTLE_FRAMES = 3
#: Frames the command of the success frame is held after it (``end="success"``): one Δt, so every
#: frame up to the success starts a pair whose future lies in the successful state.
AFTER_SUCCESS_FRAMES = DEFAULT_DT_FRAMES
#: Where a demo may end (see the module docstring).
ENDS = ("success", "plan")


def check_end(end: str) -> None:
    """:class:`GafDataError` unless ``end`` is one of :data:`ENDS`."""
    if end not in ENDS:
        raise GafDataError(f"--end {end}: must be one of {', '.join(ENDS)}")


def run_expert(sim: TaskSim, end: str = "success") -> tuple[list[np.ndarray], int | None]:
    """Step ``sim`` through its expert's commands; returns the commands executed ``(8,)`` per frame and
    the first frame (0-based) after which the task succeeded (``None`` if it never did)."""
    check_end(end)
    plan = list(sim.expert_commands())
    done: list[np.ndarray] = []
    success_at: int | None = None
    for c in plan:
        sim.step(c)
        done.append(c)
        if success_at is None and sim.success():
            success_at = len(done) - 1
            if end == "success":
                break
    tail = AFTER_SUCCESS_FRAMES if (end == "success" and success_at is not None) else SETTLE_FRAMES
    for c in [done[-1]] * tail:
        sim.step(c)
        done.append(c)
    return done, success_at


def record_episode(
    task: str,
    seed: int,
    ep_dir: Path,
    fps: int = 10,
    width: int = DEFAULT_SIZE,
    height: int = DEFAULT_SIZE,
    n_novel: int = DEFAULT_NOVEL,
    end: str = "success",
) -> dict[str, Any]:
    """Record one expert episode into ``ep_dir``, ending where ``end`` says (module docstring); returns
    its manifest (also written as scene.json)."""
    ep_dir = Path(ep_dir)
    ep_dir.mkdir(parents=True, exist_ok=True)
    with TaskSim(task, seed, fps, urdf_dir=ep_dir / "urdf") as sim:
        log_id = sim.bc.startStateLogging(p.STATE_LOGGING_GENERIC_ROBOT, str(ep_dir / LOG_NAME), maxLogDof=MAX_LOG_DOF)
        cmds, success_at = run_expert(sim, end)
        sim.bc.stopStateLogging(log_id)
        success = sim.success()
        manifest = {
            "format": MANIFEST_FORMAT,
            "version": MANIFEST_VERSION,
            "task": sim.task.name,
            "instruction": sim.task.instruction,
            "seed": int(seed),
            "success": bool(success),
            "fps": int(fps),
            "physics_hz": PHYSICS_HZ,
            "num_frames": len(cmds),
            "end": end,
            "success_frame": success_at,
            "log": {"file": LOG_NAME, "type": "generic_robot", "max_log_dof": MAX_LOG_DOF},
            "bodies": [dict(s.to_json(), log_object_id=int(sim.uids[s.name])) for s in sim.specs],
            "robot": {
                "body": "panda",
                "ee_link": EE_LINK_NAME,
                "finger_joints": list(FINGER_JOINTS),
                "finger_max": FINGER_MAX,
                "gripper_links": ["panda_hand", "panda_leftfinger", "panda_rightfinger"],
            },
            "cameras": [c.to_json() for c in default_rig(width, height, n_novel)],
            "params": {k: float(v) for k, v in sim.params.items()},
            "commands": [[float(v) for v in c] for c in cmds],
        }
    (ep_dir / MANIFEST_NAME).write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def _record_one(job: tuple[str, int, str, int, int, int, int, str]) -> dict[str, Any]:
    task, seed, ep_dir, fps, w, h, m, end = job
    man = record_episode(task, seed, Path(ep_dir), fps, w, h, m, end)
    return {
        "episode": Path(ep_dir).name,
        "task": task,
        "seed": seed,
        "success": man["success"],
        "num_frames": man["num_frames"],
    }


def record_demos(
    task: str,
    episodes: int,
    out: Path,
    seed: int = 0,
    fps: int = 10,
    workers: int = 1,
    width: int = DEFAULT_SIZE,
    height: int = DEFAULT_SIZE,
    n_novel: int = DEFAULT_NOVEL,
    overwrite: bool = False,
    progress: bool = True,
    end: str = "success",
) -> list[dict[str, Any]]:
    """Record ``episodes`` demos with seeds ``seed, seed + 1, ...`` into ``out``, each ending where
    ``end`` says (module docstring); returns the index."""
    from gafsim.tasks import make_task

    make_task(task)
    check_end(end)
    out = Path(out)
    check_writable(out, inside=True)  # before any simulation
    if episodes < 1:
        raise GafDataError(f"--episodes {episodes}: record at least one episode")
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise GafDataError(f"{out}: exists and is not empty; choose another --out or pass --overwrite")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(task, seed + i, str(out / f"episode_{i:06d}"), fps, width, height, n_novel, end) for i in range(episodes)]
    from tqdm import tqdm

    bar = tqdm(total=len(jobs), desc=f"sim {task}", unit="ep", disable=not progress or len(jobs) < 2)
    index: list[dict[str, Any]] = []
    try:
        if workers > 1 and len(jobs) > 1:
            import multiprocessing as mp

            with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=mp.get_context("spawn")) as ex:
                for row in ex.map(_record_one, jobs):
                    index.append(row)
                    bar.update()
        else:
            for job in jobs:
                index.append(_record_one(job))
                bar.update()
    finally:
        bar.close()
    (out / INDEX_NAME).write_text(json.dumps({"format": MANIFEST_FORMAT, "episodes": index}, indent=1) + "\n")
    return index
