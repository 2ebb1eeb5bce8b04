"""The gym env of the gaf PyBullet suite: the dataset's cameras, calibration and 8-d EE commands.

Observations (one dict per step):

- ``pixels``: camera name -> ``uint8 (H, W, 3)`` RGB, cameras in the dataset's order;
- ``agent_pos``: ``float32 (8,)``, the EE state of the dataset (TCP position m, quaternion x, y, z, w,
  gripper opening in [0, 1]) in the PyBullet world frame;
- ``calibration``: ``float32 (25 * C,)``, per camera K (9, row-major) then ``T_cam_from_world``
  (16, row-major), exactly as ``observation.calibration`` of a converted dataset;
- ``environment_state`` (only with ``privileged=True``): the task's placement parameters
  (``Task.param_names``), for scripted policies and debugging.

Actions: ``float32 (8,)`` TCP target pose + gripper opening, as the dataset's ``action``; executed with
the same IK controller and 1/10 s of physics as the demo recorder. Before IK the action is clipped to
``action_space``: the TCP position to the workspace box ``WORKSPACE_LOW_M`` .. ``WORKSPACE_HIGH_M`` (m,
world frame), the gripper opening to [0, 1]; the quaternion is normalised (the current orientation is
kept for a near-zero one). Reward 1 on success, else 0. ``info`` holds ``is_success``, ``clipped``
(this step's action left the box) and ``clipped_steps`` (clipped steps so far in this episode); the
episode terminates on success and is truncated at the step limit.

LeRobot's ``lerobot-eval`` keeps only ``is_success`` of the info, so with ``clip_log=PATH`` the env also
appends one JSON line per finished episode to ``PATH``: ``{"task", "seed", "steps", "clipped_steps"}``
(written at the next reset or at close; in a vector env of several envs an env that finished early
auto-resets and is stepped on, masked, until the batch ends: that episode is logged under its own seed).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from gafdata.errors import GafDataError
from gafdata.profile import CALIB_PER_CAMERA, POSE_DIM, pack_calibration
from gafsim.cameras import DEFAULT_NOVEL, DEFAULT_SIZE, default_rig, render
from gafsim.sim import TaskSim
from gafsim.tasks import TASKS, make_task

ENV_NAMESPACE = "gaf_pybullet"

#: The box the TCP position of an action is clipped to (m, world frame: table top z = 0, Panda base at
#: the origin facing +x): nothing below the table top, nothing beyond the Panda's reach along x. The
#: scripted experts of the nine tasks command x 0.13-0.83, y -0.31-0.29, z 0.015-0.49 m
#: (``tests/test_env_gaf.py`` keeps them at least 1 cm inside every face).
WORKSPACE_LOW_M = (0.0, -0.5, 0.0)
WORKSPACE_HIGH_M = (0.9, 0.5, 0.75)
#: Slack (action units) below which an out-of-box value counts as float noise, not a clipped step.
CLIP_TOLERANCE = 1e-6


def select_cameras(cameras: str | list[str] | None, width: int, height: int, n_novel: int):
    """The rig for ``cameras``: ``"all"`` (dataset default), ``"inputs"`` (no novel views) or names."""
    rig = default_rig(width, height, n_novel)
    if cameras in (None, "all"):
        return rig
    if cameras == "inputs":
        return [c for c in rig if c.role != "novel"]
    names = [c.strip() for c in cameras.split(",")] if isinstance(cameras, str) else list(cameras)
    known = {c.name: c for c in rig}
    bad = [n for n in names if n not in known]
    if bad or not names:
        raise GafDataError(f"cameras {bad or names}: choose from {list(known)}, 'all' or 'inputs'")
    return [known[n] for n in names]


def parse_placement(placement: str | list[float] | None, names: tuple[str, ...]) -> dict[str, float] | None:
    """Fixed placement parameters from ``"x,y,yaw"`` (``nan`` keeps a parameter seeded), or None."""
    if placement is None or placement == "":
        return None
    values = [float(v) for v in placement.split(",")] if isinstance(placement, str) else list(placement)
    if len(values) != len(names):
        raise GafDataError(f"placement {placement!r}: give {len(names)} values ({', '.join(names)})")
    return dict(zip(names, values, strict=True))


class GafPybulletEnv(gym.Env):
    """One task of the suite as a gymnasium env (see the module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        task: str = "push_button",
        cameras: str | list[str] | None = "all",
        observation_width: int = DEFAULT_SIZE,
        observation_height: int = DEFAULT_SIZE,
        n_novel: int = DEFAULT_NOVEL,
        privileged: bool = False,
        terminate_on_success: bool = True,
        render_mode: str | None = "rgb_array",
        fps: int = 10,
        placement: str | list[float] | None = None,
        clip_log: str | Path | None = None,
    ):
        super().__init__()
        self.task_name = task
        self._task_cls = TASKS[make_task(task).name]
        self.placement = parse_placement(placement, self._task_cls.param_names)
        self.task_description = self._task_cls.instruction
        self.cams = select_cameras(cameras, observation_width, observation_height, n_novel)
        self.privileged = privileged
        self.terminate_on_success = terminate_on_success
        self.render_mode = render_mode
        self.fps = fps
        self.metadata = dict(self.metadata, render_fps=fps)
        obs: dict[str, spaces.Space] = {
            "pixels": spaces.Dict(
                {c.name: spaces.Box(0, 255, (c.height, c.width, 3), np.uint8) for c in self.cams}
            ),
            "agent_pos": spaces.Box(-np.inf, np.inf, (POSE_DIM,), np.float32),
            "calibration": spaces.Box(-np.inf, np.inf, (CALIB_PER_CAMERA * len(self.cams),), np.float32),
        }
        if privileged:
            n = len(self._task_cls.param_names)
            obs["environment_state"] = spaces.Box(-np.inf, np.inf, (n,), np.float32)
        self.observation_space = spaces.Dict(obs)
        low = np.array([*WORKSPACE_LOW_M, -1, -1, -1, -1, 0.0], np.float32)
        high = np.array([*WORKSPACE_HIGH_M, 1, 1, 1, 1, 1.0], np.float32)
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        self.clip_log = Path(clip_log) if clip_log else None
        self.sim: TaskSim | None = None
        self._last: dict[str, Any] | None = None
        self.episode_seed: int | None = None
        self.episode_steps = 0
        self.clipped_steps = 0

    @property
    def task(self) -> str:
        """The language instruction (LeRobot reads ``task`` or ``task_description``)."""
        return self.task_description

    # gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        self._log_episode()
        if self.sim is not None:
            self.sim.close()
        params = None
        if self.placement is not None:
            # Seeded placement for any parameter the fixed placement leaves as NaN.
            sampled = make_task(self.task_name).sample(np.random.default_rng(episode_seed))
            params = {k: (sampled[k] if np.isnan(v) else v) for k, v in self.placement.items()}
        self.sim = TaskSim(self.task_name, seed=episode_seed, fps=self.fps, params=params)
        self.episode_seed = episode_seed
        self.episode_steps = 0
        self.clipped_steps = 0
        obs = self._observe()
        return obs, {"is_success": False, "seed": episode_seed, "clipped": False, "clipped_steps": 0}

    def step(self, action):
        if self.sim is None:
            raise RuntimeError("call reset() before step()")
        a, clipped = self.clip_action(action)
        self.sim.step(a)
        self.episode_steps += 1
        self.clipped_steps += int(clipped)
        success = self.sim.success()
        obs = self._observe()
        terminated = bool(success and self.terminate_on_success)
        info = {"is_success": bool(success), "clipped": clipped, "clipped_steps": self.clipped_steps}
        return obs, float(success), terminated, False, info

    def clip_action(self, action) -> tuple[np.ndarray, bool]:
        """The executed command ``(8,)`` float64 for ``action`` and whether it had to be clipped.

        Position (m) and gripper opening are clipped to ``action_space``; the quaternion is normalised
        (the current TCP orientation replaces one of norm < 1e-6). A step counts as clipped when any
        position or gripper value was more than ``CLIP_TOLERANCE`` outside the box.
        """
        assert self.sim is not None
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (POSE_DIM,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 8 finite values (x y z qx qy qz qw gripper), got {a}")
        low = self.action_space.low.astype(np.float64)
        high = self.action_space.high.astype(np.float64)
        out = np.clip(a, low, high)
        boxed = [0, 1, 2, 7]
        clipped = bool(np.any(np.abs(out[boxed] - a[boxed]) > CLIP_TOLERANCE))
        n = np.linalg.norm(a[3:7])
        out[3:7] = a[3:7] / n if n > 1e-6 else self.sim.state()[3:7]
        return out, clipped

    def render(self):
        if self._last is None:
            return np.zeros((self.cams[0].height, self.cams[0].width, 3), np.uint8)
        return self._last["pixels"][self.cams[0].name].copy()

    def close(self):
        self._log_episode()
        if self.sim is not None:
            self.sim.close()
            self.sim = None

    # helpers
    def _log_episode(self) -> None:
        """Append the episode that just ended to ``clip_log`` (nothing without a log or a step)."""
        if self.clip_log is None or self.episode_steps == 0:
            return
        rec = {
            "task": self.task_name,
            "seed": self.episode_seed,
            "steps": self.episode_steps,
            "clipped_steps": self.clipped_steps,
        }
        self.clip_log.parent.mkdir(parents=True, exist_ok=True)
        with self.clip_log.open("a") as f:
            f.write(json.dumps(rec) + "\n")
        self.episode_steps = 0

    def _observe(self) -> dict[str, Any]:
        assert self.sim is not None
        out = render(self.sim.bc, self.cams, self.sim.panda, with_masks=False)
        calib = pack_calibration(
            [out[c.name]["K"] for c in self.cams], [out[c.name]["T_cam_from_world"] for c in self.cams]
        )
        obs: dict[str, Any] = {
            "pixels": {c.name: out[c.name]["image"] for c in self.cams},
            "agent_pos": self.sim.state().astype(np.float32),
            "calibration": calib,
        }
        if self.privileged:
            obs["environment_state"] = self.sim.task.param_vector(self.sim.params).astype(np.float32)
        self._last = obs
        return obs


def make_env(task: str, max_episode_steps: int | None = None, **kwargs: Any) -> gym.Env:
    """``gym.make`` of one task (module-level so that vector-env workers can pickle it)."""
    import lerobot_env_gaf  # noqa: F401 - registers the ids in this process

    steps = max_episode_steps or TASKS[task].max_steps
    return gym.make(f"{ENV_NAMESPACE}/{task}", max_episode_steps=steps, disable_env_checker=True, **kwargs)


def register_envs() -> None:
    """``gym.register`` every task as ``gaf_pybullet/<task>`` (idempotent)."""
    from gymnasium.envs.registration import registry

    for name, cls in TASKS.items():
        gid = f"{ENV_NAMESPACE}/{name}"
        if gid not in registry:
            gym.register(
                id=gid,
                entry_point="lerobot_env_gaf.env:GafPybulletEnv",
                max_episode_steps=cls.max_steps,
                kwargs={"task": name},
            )
