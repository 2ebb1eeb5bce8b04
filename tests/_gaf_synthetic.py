"""Synthetic scenes and batches for the GAF policy tests (no dataset, no simulator)."""

from __future__ import annotations

import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from gafdata.profile import calibration_names
from gafmodel.geometry import invert_transform, make_transform, matrix_to_quat, rotvec_to_matrix

CAMERAS = ["front_left", "front_right", "wrist", "novel_0"]


def look_at(eye: list[float], target: list[float]) -> torch.Tensor:
    """``T_cam_from_world`` of an OpenCV camera at ``eye`` looking at ``target`` (world z up)."""
    e, t = torch.tensor(eye), torch.tensor(target)
    z = (t - e) / (t - e).norm()
    x = torch.linalg.cross(z, torch.tensor([0.0, 0.0, 1.0]))
    if x.norm() < 1e-6:
        x = torch.tensor([0.0, -1.0, 0.0])
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    return invert_transform(make_transform(torch.stack([x, y, z], 1), e))


def scene(size: int = 64) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``K (C, 3, 3)``, ``T_cam_from_world (C, 4, 4)`` of :data:`CAMERAS` and the EE pose ``(8,)``."""
    f = size * 0.9
    K = torch.tensor([[f, 0.0, (size - 1) / 2], [0.0, f, (size - 1) / 2], [0.0, 0.0, 1.0]]).expand(
        len(CAMERAS), 3, 3
    )
    R_ee = rotvec_to_matrix(torch.tensor([3.14159265, 0.0, 0.0]))  # fingers pointing down
    p_ee = torch.tensor([0.5, 0.0, 0.25])
    T_world_from_ee = make_transform(R_ee, p_ee)
    T_wrist = invert_transform(T_world_from_ee @ make_transform(None, torch.tensor([0.0, 0.0, -0.25])))
    T = torch.stack(
        [
            look_at([1.1, 0.45, 0.55], [0.5, 0.0, 0.15]),
            look_at([1.1, -0.45, 0.55], [0.5, 0.0, 0.15]),
            T_wrist,
            look_at([0.5, 0.7, 0.5], [0.5, 0.0, 0.15]),
        ]
    )
    state = torch.cat([p_ee, matrix_to_quat(R_ee), torch.tensor([1.0])])
    return K.clone(), T, state


def features(size: int = 64) -> tuple[dict[str, PolicyFeature], dict[str, PolicyFeature], list[str]]:
    """Input features, output features and calibration names of the synthetic dataset."""
    inp = {f"observation.images.{c}": PolicyFeature(FeatureType.VISUAL, (3, size, size)) for c in CAMERAS}
    inp["observation.state"] = PolicyFeature(FeatureType.STATE, (8,))
    inp["observation.calibration"] = PolicyFeature(FeatureType.STATE, (25 * len(CAMERAS),))
    inp["masks.front_left"] = PolicyFeature(FeatureType.VISUAL, (3, size, size))
    out = {"action": PolicyFeature(FeatureType.ACTION, (8,))}
    return inp, out, calibration_names(CAMERAS)


def calibration(K: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
    return torch.cat([torch.cat([K[c].reshape(9), T[c].reshape(16)]) for c in range(K.shape[0])])


def batch(
    B: int = 2, size: int = 64, time_steps: int | None = None, chunk: int | None = None, seed: int = 0
) -> dict[str, torch.Tensor]:
    """A policy batch: observations ``(B, T, ...)`` with ``time_steps``, else ``(B, ...)``.

    With ``chunk``: ``action (B, chunk, 8)`` and ``action_is_pad`` (the last 2 steps of sample 0 padded).
    """
    g = torch.Generator().manual_seed(seed)
    K, T, state = scene(size)
    lead = (B,) if time_steps is None else (B, time_steps)
    out: dict[str, torch.Tensor] = {}
    for c in CAMERAS:
        out[f"observation.images.{c}"] = torch.rand(*lead, 3, size, size, generator=g)
        if time_steps is not None:
            out[f"observation.images.{c}_is_pad"] = torch.zeros(B, time_steps, dtype=torch.bool)
    out["observation.state"] = state.expand(*lead, 8).clone()
    out["observation.calibration"] = calibration(K, T).expand(*lead, -1).clone()
    if chunk is not None:
        a = state.expand(B, chunk, 8).clone()
        a[..., 0] += torch.linspace(0.0, 0.05, chunk)
        a[..., 7] = 0.0
        out["action"] = a
        out["action_is_pad"] = torch.zeros(B, chunk, dtype=torch.bool)
        out["action_is_pad"][0, -2:] = True
    return out
