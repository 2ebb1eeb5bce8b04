"""GAF PyBullet env plugin for LeRobot: ``--env.type=gaf_pybullet --env.task=<task>``.

Importing the package registers the env config with LeRobot and every task with gymnasium as
``gaf_pybullet/<task>`` (LeRobot imports it through its plugin discovery; vector-env workers re-import
it).
"""

from __future__ import annotations

from lerobot_env_gaf.env import GafPybulletEnv, make_env, register_envs

register_envs()

from lerobot_env_gaf.configuration_gaf_pybullet import GafPybulletEnvConfig  # noqa: E402

__all__ = ["GafPybulletEnv", "GafPybulletEnvConfig", "make_env", "register_envs"]
