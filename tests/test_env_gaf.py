"""The gaf_pybullet LeRobot env: keys and shapes as in the dataset, seeding, limits, and lerobot-eval.

The slow test drives LeRobot's own ``lerobot-eval`` entry point (``lerobot.scripts.lerobot_eval.main``,
in-process, because a test-only policy cannot be registered for a subprocess without installing a
plugin distribution) with a scripted-expert policy registered the LeRobot way below
(``--policy.type=gafexpert``): config, policy and processor factory found by LeRobot's naming
convention. It must reach the expert's own success rate on the same seeds.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import lerobot_env_gaf
import numpy as np
import pytest
import torch
from gaf_testing import expert_outcome
from lerobot.configs.policies import PreTrainedConfig
from lerobot.optim.optimizers import AdamConfig
from lerobot.policies.pretrained import PreTrainedPolicy

from gafdata.profile import CALIBRATION_KEY, STATE_KEY, CameraSpec, image_key
from gafdata.writer import build_features
from gafsim.cameras import default_rig
from gafsim.tasks import make_task

# ── a scripted expert as a LeRobot policy (test only) ────────────────────


@PreTrainedConfig.register_subclass("gafexpert")
@dataclass
class GafexpertConfig(PreTrainedConfig):
    """The task's scripted expert, planned from ``observation.environment_state`` and the start state."""

    task: str = "push_button"
    fps: int = 10

    @property
    def observation_delta_indices(self):
        return None

    @property
    def action_delta_indices(self):
        return None

    @property
    def reward_delta_indices(self):
        return None

    def get_optimizer_preset(self):
        return AdamConfig(lr=1e-4)

    def get_scheduler_preset(self):
        return None

    def validate_features(self) -> None:
        for key in (STATE_KEY, CALIBRATION_KEY, "observation.environment_state"):
            if key not in self.input_features:
                raise ValueError(f"gafexpert needs {key} (run the env with --env.privileged=true)")


class GafexpertPolicy(PreTrainedPolicy):
    config_class = GafexpertConfig
    name = "gafexpert"

    def __init__(self, config: GafexpertConfig, **kwargs):
        super().__init__(config)
        self._unused = torch.nn.Parameter(torch.zeros(1))
        self.task = make_task(config.task)
        self.reset()

    def reset(self):
        self._plans: list[np.ndarray] | None = None
        self._k = 0

    def get_optim_params(self):
        return self.parameters()

    def forward(self, batch):
        raise NotImplementedError("the scripted expert is not trained")

    def predict_action_chunk(self, batch, **kwargs):
        return self.select_action(batch)[:, None]

    def select_action(self, batch, **kwargs):
        state = batch[STATE_KEY].detach().cpu().double().numpy()
        if self._plans is None:
            params = batch["observation.environment_state"].detach().cpu().double().numpy()
            self._plans = [
                self.task.expert_commands(self.task.params_from_vector(p), s, self.config.fps)
                for p, s in zip(params, state, strict=True)
            ]
        k = self._k
        self._k += 1
        act = np.stack([pl[min(k, len(pl) - 1)] for pl in self._plans])
        return torch.as_tensor(act, dtype=torch.float32)


def make_gafexpert_pre_post_processors(config, dataset_stats=None):
    from lerobot.processor import DeviceProcessorStep, PolicyProcessorPipeline
    from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action

    pre = PolicyProcessorPipeline(steps=[DeviceProcessorStep(device="cpu")], name="policy_preprocessor")
    post = PolicyProcessorPipeline(
        steps=[DeviceProcessorStep(device="cpu")],
        name="policy_postprocessor",
        to_transition=policy_action_to_transition,
        to_output=transition_to_policy_action,
    )
    return pre, post


# ── fast tests ───────────────────────────────────────────────────────────


def test_env_features_map_to_the_dataset_keys():
    from lerobot.envs.utils import env_to_policy_features

    cfg = lerobot_env_gaf.GafPybulletEnvConfig(task="close_laptop")
    feats = env_to_policy_features(cfg)
    specs = [CameraSpec(c.name, c.role, c.width, c.height) for c in default_rig()]
    ds = build_features(specs, video=True, masks=False)
    for key, ft in ds.items():
        assert key in feats, key
        if ft["dtype"] == "video":
            assert tuple(feats[key].shape) == (3, ft["shape"][0], ft["shape"][1])
        else:
            assert tuple(feats[key].shape) == tuple(ft["shape"]), key
    inputs = lerobot_env_gaf.GafPybulletEnvConfig(task="close_laptop", cameras="inputs")
    f2 = env_to_policy_features(inputs)
    assert sorted(k for k in f2 if k.startswith("observation.images.")) == [
        image_key("front_left"),
        image_key("front_right"),
        image_key("wrist"),
    ]
    assert f2[CALIBRATION_KEY].shape == (75,)
    with pytest.raises(ValueError, match="task"):
        lerobot_env_gaf.GafPybulletEnvConfig(task="no_such_task")


def test_env_reset_step_seeding_and_calibration():
    from lerobot.envs.utils import preprocess_observation

    cfg = lerobot_env_gaf.GafPybulletEnvConfig(
        task="push_button", cameras="front_left,wrist", privileged=True
    )
    vec = cfg.create_envs(1)["gaf_pybullet"][0]
    try:
        obs, _ = vec.reset(seed=[7])
        obs2, _ = vec.reset(seed=[7])
        np.testing.assert_array_equal(obs["environment_state"], obs2["environment_state"])
        np.testing.assert_array_equal(obs["pixels"]["front_left"], obs2["pixels"]["front_left"])
        obs3, _ = vec.reset(seed=[8])
        assert not np.allclose(obs3["environment_state"], obs["environment_state"])
        assert obs["pixels"]["wrist"].shape == (1, 128, 128, 3) and obs["pixels"]["wrist"].dtype == np.uint8
        # Calibration: per camera K then T_cam_from_world, row-major, in the configured order.
        rig = {c.name: c for c in default_rig()}
        cal = obs["calibration"][0].reshape(2, 25)
        np.testing.assert_allclose(cal[0, :9].reshape(3, 3), rig["front_left"].K(), rtol=1e-6)
        np.testing.assert_allclose(cal[0, 9:].reshape(4, 4), rig["front_left"].T_cam_from_world(), atol=1e-6)
        lerobot_obs = preprocess_observation(obs)
        assert set(lerobot_obs) >= {image_key("front_left"), image_key("wrist"), STATE_KEY, CALIBRATION_KEY}
        assert lerobot_obs[CALIBRATION_KEY].shape == (1, 50)
        # A step moves the TCP towards the commanded pose and reports is_success.
        target = obs["agent_pos"][0].copy()
        target[2] -= 0.03
        obs, _rew, _term, _trunc, info = vec.step(target[None])
        assert abs(obs["agent_pos"][0, 2] - target[2]) < 0.01
        assert "is_success" in info and not info["is_success"][0]
        assert vec.call("_max_episode_steps")[0] == make_task("push_button").max_steps
        assert vec.call("render")[0].shape == (128, 128, 3)
    finally:
        vec.close()


def test_env_truncates_at_the_step_limit():
    env = lerobot_env_gaf.make_env("close_fridge", max_episode_steps=3, cameras="wrist")
    try:
        obs, _ = env.reset(seed=0)
        hold = obs["agent_pos"]
        for _k in range(3):
            obs, _, term, trunc, info = env.step(hold)
        assert trunc and not term and info["is_success"] is False
    finally:
        env.close()


def _in_box(p_world: np.ndarray, slack_m: float) -> bool:
    from lerobot_env_gaf.env import WORKSPACE_HIGH_M, WORKSPACE_LOW_M

    low, high = np.array(WORKSPACE_LOW_M) - slack_m, np.array(WORKSPACE_HIGH_M) + slack_m
    return bool(np.all(p_world >= low) and np.all(p_world <= high))


@pytest.mark.parametrize("far", [(10.0, 0.0, 0.3), (0.4, -10.0, 0.3), (0.4, 0.0, 10.0), (0.4, 0.0, -10.0)])
def test_an_action_far_outside_the_workspace_is_clipped_and_counted(tmp_path, far):
    log = tmp_path / "clipped.jsonl"
    env = lerobot_env_gaf.make_env(
        "push_button", max_episode_steps=20, cameras="wrist", observation_width=32, observation_height=32,
        n_novel=0, clip_log=str(log),
    )  # fmt: skip
    try:
        obs, info = env.reset(seed=3)
        assert info["clipped_steps"] == 0
        act = obs["agent_pos"].copy()
        act[:3] = far  # 10 m outside the box along one axis
        for k in range(12):
            obs, _, _, _, info = env.step(act)
            assert info["clipped"] and info["clipped_steps"] == k + 1
        # 12 steps (1.2 s) towards the clipped target: the TCP stays in the box (1 cm slack for tracking).
        assert _in_box(obs["agent_pos"][:3].astype(np.float64), 0.01), obs["agent_pos"][:3]
        obs, _, _, _, info = env.step(obs["agent_pos"])  # inside the box: not clipped, count kept
        assert not info["clipped"] and info["clipped_steps"] == 12
        hold = obs["agent_pos"].copy()
        hold[7] = 1.5  # a gripper opening above 1 is clipped too
        _, _, _, _, info = env.step(hold)
        assert info["clipped"] and info["clipped_steps"] == 13
        _, info = env.reset(seed=4)
        assert info["clipped_steps"] == 0
    finally:
        env.close()
    recs = [json.loads(line) for line in log.read_text().splitlines()]
    assert recs == [{"task": "push_button", "seed": 3, "steps": 14, "clipped_steps": 13}]


def test_clip_action_keeps_in_box_actions_and_normalises_the_quaternion():
    env = lerobot_env_gaf.make_env("push_button", max_episode_steps=2, cameras="wrist",
                                   observation_width=32, observation_height=32, n_novel=0)  # fmt: skip
    try:
        obs, _ = env.reset(seed=0)
        inner = env.unwrapped
        a = obs["agent_pos"].astype(np.float64)
        a[3:7] *= 3.0
        out, clipped = inner.clip_action(a)
        assert not clipped
        np.testing.assert_allclose(out[:3], a[:3])
        np.testing.assert_allclose(np.linalg.norm(out[3:7]), 1.0)
        low, high = inner.action_space.low, inner.action_space.high
        out, clipped = inner.clip_action(np.array([-5, 5, 5, 0, 0, 0, 0, -1.0]))
        assert clipped and np.all(out[[0, 1, 2, 7]] == np.array([low[0], high[1], high[2], 0.0], np.float32))
        np.testing.assert_allclose(out[3:7], obs["agent_pos"][3:7], atol=1e-6)  # zero quaternion: current one
    finally:
        env.close()


def test_the_workspace_box_holds_every_expert_command_and_the_home_pose():
    from lerobot_env_gaf.env import WORKSPACE_HIGH_M, WORKSPACE_LOW_M

    from gafsim.sim import TaskSim
    from gafsim.tasks import TASKS

    for task in TASKS:
        for seed in (0, 1, 2, 100_000):
            with TaskSim(task, seed) as sim:
                cmds = sim.expert_commands()
                assert _in_box(sim.state()[:3], 0.0), (task, sim.state()[:3])
            # Every commanded TCP position lies at least 1 cm inside every face of the box.
            margin = np.minimum(cmds[:, :3] - np.array(WORKSPACE_LOW_M), np.array(WORKSPACE_HIGH_M) - cmds[:, :3])
            assert margin.min() >= 0.01, (task, seed, margin.min(axis=0))
            assert np.all((cmds[:, 7] >= 0) & (cmds[:, 7] <= 1)), task


# ── lerobot-eval with the scripted expert ────────────────────────────────


def _lerobot_eval(tmp_path: Path, task: str, n: int, seed: int) -> dict:
    from lerobot.scripts import lerobot_eval

    out = tmp_path / f"eval_{task}"
    argv = [
        "lerobot-eval",
        "--policy.type=gafexpert",
        f"--policy.task={task}",
        "--policy.device=cpu",
        "--env.type=gaf_pybullet",
        f"--env.task={task}",
        "--env.privileged=true",
        "--env.cameras=inputs",
        f"--eval.n_episodes={n}",
        f"--eval.batch_size={n}",
        "--eval.use_async_envs=false",
        f"--seed={seed}",
        f"--output_dir={out}",
        f"--env.clip_log={out}/clipped.jsonl",
    ]
    old = sys.argv
    sys.argv = argv
    try:
        lerobot_eval.main()
    finally:
        sys.argv = old
    return json.loads((out / "eval_info.json").read_text())


@pytest.mark.slow
@pytest.mark.parametrize("task", ["push_button", "phone_on_base"])
def test_lerobot_eval_with_the_scripted_expert_matches_the_expert(tmp_path, task):
    n, seed = 2, 1000
    expert = [expert_outcome(task, seed + i)[0] for i in range(n)]
    info = _lerobot_eval(tmp_path, task, n, seed)
    overall = info["overall"]
    assert overall["n_episodes"] == n
    assert overall["pc_success"] == pytest.approx(100.0 * sum(expert) / n)
    assert overall["pc_success"] == 100.0
    # The env's clip log reaches through lerobot-eval: one line per evaluated seed, the expert never
    # clipped. (An env that finished first auto-resets and is stepped on, masked, until the batch ends:
    # that extra episode has a random seed and is logged too.)
    log = tmp_path / f"eval_{task}" / "clipped.jsonl"
    recs = {r["seed"]: r for r in map(json.loads, log.read_text().splitlines())}
    assert set(range(seed, seed + n)) <= set(recs)
    assert all(recs[s]["clipped_steps"] == 0 and recs[s]["steps"] > 0 for s in range(seed, seed + n))
