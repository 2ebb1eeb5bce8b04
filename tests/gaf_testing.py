"""Test helpers shared by the gaf tests (import as `from gaf_testing import ...`).

Not a package: `tests` is taken in site-packages by draccus, so helpers live in this flat module.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


def tiny_frames(episode: int, length: int, width: int = 32, height: int = 24):
    """Deterministic synthetic frames: per-frame images, calibration and poses with known values."""
    from gafdata.geometry import intrinsics, make_transform, quat_to_matrix

    rng = np.random.default_rng(1000 + episode)
    for f in range(length):
        images, K, T, masks = {}, {}, {}, {}
        for c, cam in enumerate(("left", "wrist")):
            img = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
            images[cam] = img
            K[cam] = intrinsics(40.0 + c, 41.0 + c, width / 2 - 0.5, height / 2 - 0.5)
            R = quat_to_matrix(np.array([0.0, 0.0, np.sin(0.01 * f), np.cos(0.01 * f)]))
            T[cam] = make_transform(R, [0.1 * c, 0.0, 1.0 + 0.01 * f + episode])
            m = np.zeros((height, width), bool)
            m[f % height, :] = True
            masks[cam] = m
        angle = 0.02 * f
        state = np.array([0.3 + 0.01 * f, 0.0, 0.2 + episode, 0.0, 0.0, np.sin(angle), np.cos(angle), 0.5])
        action = state.copy()
        action[0] += 0.01
        yield dict(images=images, K=K, T_cam_from_world=T, state=state, action=action, masks=masks)


def write_tiny(out: Path, lengths=(12, 5, 10), video: bool = False, masks: bool = True) -> Path:
    from gafdata.writer import CameraSpec, FramePairWriter

    cams = [CameraSpec("left", "static", 32, 24), CameraSpec("wrist", "wrist", 32, 24)]
    with FramePairWriter.create(
        out, fps=10, cameras=cams, source={"kind": "test"}, video=video, masks=masks
    ) as w:
        for ep, n in enumerate(lengths):
            for fr in tiny_frames(ep, n):
                w.add_frame(
                    task="test task", **(fr if masks else {k: v for k, v in fr.items() if k != "masks"})
                )
            w.save_episode()
    return out


def pybullet_eval_args(policy: str, out: Path) -> list[str]:
    """``lerobot-eval`` arguments: one 8-step ``push_button`` rollout of ``policy`` (a checkpoint folder or
    Hub repo id) in the gaf PyBullet env at 32x32 with 1 novel view (the tiny simulated datasets' rig),
    on CPU, results in ``out``."""
    return [
        f"--policy.path={policy}",
        "--env.type=gaf_pybullet",
        "--env.task=push_button",
        "--env.observation_width=32",
        "--env.observation_height=32",
        "--env.n_novel=1",
        "--env.episode_length=8",
        "--eval.n_episodes=1",
        "--eval.batch_size=1",
        "--policy.device=cpu",
        f"--output_dir={out}",
    ]


# ── helpers only the tests use (the inverses of gafsim.opengl's conversions, the expert's outcome without cameras) ──


def opengl_view_from_T_cam_from_world(T_cam_from_world):
    """The inverse of :func:`gafsim.opengl.T_cam_from_world_from_opengl_view`: a 4x4 OpenGL view matrix."""
    from gafsim.opengl import T_CV_FROM_GL

    return T_CV_FROM_GL @ np.asarray(T_cam_from_world, dtype=np.float64)


def opengl_projection_from_K(K, width: int, height: int, near: float, far: float, renderer: str = "opengl"):
    """A 4x4 OpenGL projection matrix that renders with pixel intrinsics ``K`` (no skew); the inverse of
    :func:`gafsim.opengl.K_from_opengl_projection` (``renderer`` as there)."""
    from gafsim.opengl import TINY_RENDERER_PIXEL_SHIFT

    K = np.asarray(K, dtype=np.float64)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if renderer == "tiny":
        cx -= TINY_RENDERER_PIXEL_SHIFT[0]
        cy -= TINY_RENDERER_PIXEL_SHIFT[1]
    elif renderer != "opengl":
        raise ValueError(f"renderer {renderer!r}: use 'opengl' or 'tiny'")
    P = np.zeros((4, 4))
    P[0, 0] = 2 * fx / width
    P[1, 1] = 2 * fy / height
    P[0, 2] = 1.0 - 2 * (cx + 0.5) / width
    P[1, 2] = 2 * (cy + 0.5) / height - 1.0
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2 * far * near / (far - near)
    P[3, 2] = -1.0
    return P


def expert_outcome(task: str, seed: int, fps: int = 10) -> tuple[bool, int]:
    """Roll the task's scripted expert out without cameras, the whole plan (``gafsim.record.run_expert``
    with ``end="plan"``); returns (success at the end, number of frames)."""
    from gafsim.record import run_expert
    from gafsim.sim import TaskSim

    with TaskSim(task, seed, fps) as sim:
        cmds, _ = run_expert(sim, "plan")
        return sim.success(), len(cmds)
