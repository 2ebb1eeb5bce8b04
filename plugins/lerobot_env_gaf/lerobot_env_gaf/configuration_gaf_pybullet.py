"""``--env.type=gaf_pybullet``: the LeRobot env config of the gaf PyBullet suite.

``lerobot-eval --policy.path=... --env.type=gaf_pybullet --env.task=push_button --eval.n_episodes=10``
rolls a policy trained on a converted dataset out in the task it came from. The observation keys after
LeRobot's preprocessing equal the dataset's: ``observation.images.<camera>``, ``observation.state``
(8-d EE pose) and ``observation.calibration`` (25 floats per camera, in the dataset's camera order);
the action is the dataset's 8-d EE command.

Fields a user will most likely change:

- ``task``: one of ``gafdata tasks``.
- ``cameras``: ``"all"`` (default: the dataset's cameras incl. the novel views, so calibration has the
  dataset's width), ``"inputs"`` (front_left, front_right, wrist only: faster, calibration 75 floats)
  or a comma-separated list.
- ``episode_length``: step limit at 10 fps (default: the task's own limit).
- ``clip_log``: a JSON-lines file that receives, per finished episode, how many of its actions were
  clipped to the workspace box (``lerobot-eval`` itself keeps only ``is_success`` of the env's info).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from gafdata.profile import CALIB_PER_CAMERA, CALIBRATION_KEY, POSE_DIM


@EnvConfig.register_subclass("gaf_pybullet")
@dataclass
class GafPybulletEnvConfig(EnvConfig):
    """Config of ``gaf_pybullet`` (see the module docstring).

    task: task name. fps: control rate (Hz, must divide 240). episode_length: step limit (None: the
    task's). cameras: "all" | "inputs" | "cam1,cam2". observation_width/height: image size (px).
    n_novel: number of novel-view cameras in the rig. privileged: also return the task's placement
    parameters as ``environment_state``. terminate_on_success: end an episode when it succeeds.
    placement: fixed placement parameters "x,y,yaw" (m, m, rad, world frame; ``nan`` keeps one seeded)
    instead of the seeded random placement, for spatial-generalisation grids. clip_log: JSON-lines
    file for per-episode clipped-action counts (``{"task", "seed", "steps", "clipped_steps"}``), or None.
    """

    task: str | None = "push_button"
    fps: int = 10
    episode_length: int | None = None
    cameras: str = "all"
    observation_width: int = 128
    observation_height: int = 128
    n_novel: int = 4
    privileged: bool = False
    terminate_on_success: bool = True
    placement: str | None = None
    clip_log: str | None = None
    render_mode: str = "rgb_array"
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from gafsim.tasks import TASKS
        from lerobot_env_gaf.env import select_cameras

        if self.task not in TASKS:
            raise ValueError(f"--env.task={self.task!r}: choose one of {', '.join(TASKS)}")
        if self.fps <= 0 or 240 % self.fps:
            raise ValueError(f"--env.fps={self.fps}: must divide the 240 Hz physics rate (e.g. 10)")
        cams = select_cameras(self.cameras, self.observation_width, self.observation_height, self.n_novel)
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(POSE_DIM,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(POSE_DIM,)),
            "calibration": PolicyFeature(type=FeatureType.STATE, shape=(CALIB_PER_CAMERA * len(cams),)),
        }
        self.features_map = {ACTION: ACTION, "agent_pos": OBS_STATE, "calibration": CALIBRATION_KEY}
        for c in cams:
            self.features[f"pixels/{c.name}"] = PolicyFeature(
                type=FeatureType.VISUAL, shape=(c.height, c.width, 3)
            )
            self.features_map[f"pixels/{c.name}"] = f"{OBS_IMAGES}.{c.name}"
        if self.privileged:
            n = len(TASKS[self.task].param_names)
            self.features["environment_state"] = PolicyFeature(type=FeatureType.ENV, shape=(n,))
            self.features_map["environment_state"] = OBS_ENV_STATE

    @property
    def package_name(self) -> str:
        return "lerobot_env_gaf"

    @property
    def gym_id(self) -> str:
        return f"gaf_pybullet/{self.task}"

    @property
    def gym_kwargs(self) -> dict:
        return {
            "cameras": self.cameras,
            "observation_width": self.observation_width,
            "observation_height": self.observation_height,
            "n_novel": self.n_novel,
            "privileged": self.privileged,
            "terminate_on_success": self.terminate_on_success,
            "render_mode": self.render_mode,
            "fps": self.fps,
            "placement": self.placement,
            "clip_log": self.clip_log,
        }

    def create_envs(
        self, n_envs: int, use_async_envs: bool = False
    ) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """``{"gaf_pybullet": {0: VectorEnv}}``; async workers re-import this plugin to register the ids."""
        from lerobot_env_gaf.env import make_env

        factory = functools.partial(make_env, self.task, self.episode_length, **self.gym_kwargs)
        env_cls = gym.vector.AsyncVectorEnv if (use_async_envs and n_envs > 1) else gym.vector.SyncVectorEnv
        kwargs: dict = {"context": "forkserver"} if env_cls is gym.vector.AsyncVectorEnv else {}
        try:
            from gymnasium.vector import AutoresetMode

            vec = env_cls([factory] * n_envs, autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)
        except ImportError:
            vec = env_cls([factory] * n_envs, **kwargs)
        return {self.type: {0: vec}}
