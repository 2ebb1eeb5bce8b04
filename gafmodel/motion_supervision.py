"""Gripper supervision from proprioception: the terms that teach GAF's motion head to move the gripper.

Not in the paper, whose world-model loss is photometric only (:class:`gafmodel.losses.GafLoss` with the
weights below at 0). Measured on held-out push_button pairs: the future MSE does not reward moving the
gripper Gaussians (the gripper moves ~15 px over dt against Gaussians capped at 1 px, and it is ~2 % of
the Gaussians), so the motion head learns a uniform offset and the init action predicts no motion.
These terms use only what a training dataset already holds: the end-effector pose and opening at t and
t + dt (``state``), the cameras' calibration and the gripper mesh (:mod:`gafmodel.gripper`). Nothing
here is needed at rollout.

Frames: everything is in the Gaussians' frame, the first input camera's (``cam0``, OpenCV axes, m).
``M = T_cam0_from_world @ T_world_from_ee(t+dt) @ inv(T_world_from_ee(t)) @ T_world_from_cam0`` is the
gripper's rigid motion over dt in that frame.

- **gripper flow** (:func:`gripper_flow_loss`): on the Gaussians whose source pixel shows the gripper
  (mesh rendered at t), the L1 norm (m) of ``delta_mu - (M mu - mu + s)`` with ``mu`` detached, where
  ``s`` is a finger's own stroke over dt (``+-(opening(t+dt) - opening(t)) * FINGER_MAX_TRAVEL`` along the
  future EE frame's y axis; 0 on the hand). Where it is zero, the init action's Kabsch fit on the hand's
  Gaussians returns ``M`` exactly, and the fingers' spread gives the future opening
  (:func:`gafmodel.init_action.predicted_opening`).
- **gripper depth** (:func:`gripper_depth_loss`): on the same Gaussians, the L1 norm (m) of
  ``mu - p``, ``p`` the mesh surface point seen through the Gaussian's pixel: the gripper stops being
  painted onto the table behind it.
- **gripper future** (:func:`masked_mse`): the future MSE again, over the gripper's pixels at t + dt
  in the target views only (mesh rendered at the t + dt pose).
- **gripper now** (:func:`masked_mse`): the current MSE again, over the gripper's pixels at t in the
  target views (mesh rendered at the t pose): the gripper is a few per cent of every image, so the
  plain MSE lets a blurred table stand in for it, and a gripper not rendered at t cannot be seen to
  move at t + dt.
- With a gripper token (:mod:`gafmodel.gripper_motion`), :func:`gripper_token_losses`: **gripper
  token**, the error of its motion at the end-effector origin (L1, m) plus its rotation error (rad)
  plus its opening-change error; **gripper mask**, the binary cross-entropy of the per-Gaussian gripper
  weight against the gripper mask at t.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from gafmodel.distributed import shared_denominator
from gafmodel.geometry import invert_transform, pose8_to_matrix
from gafmodel.gripper import FINGER_MAX_TRAVEL, PART_LEFT, PART_RIGHT, render_gripper

if TYPE_CHECKING:
    from gafmodel.world_model import PairBatch


@dataclass
class GripperTargets:
    """Supervision targets for ``B`` samples and ``N = V * H * W`` Gaussians (flat index of the model).

    Attributes:
        mask: ``(B, N)`` bool, Gaussians whose source pixel shows the gripper at t.
        points: ``(B, N, 3)`` the mesh surface point behind each of those pixels, in cam0 (m); 0 elsewhere.
        T_motion: ``(B, 4, 4)`` the gripper's rigid motion over dt in cam0 (``M`` above).
        part: ``(B, N)`` int64 part id of each Gaussian's pixel (0 none, 1 hand, 2 left, 3 right finger).
        finger_shift: ``(B, N, 3)`` each finger Gaussian's own stroke over dt in cam0 (m; 0 elsewhere).
        future_masks: ``(B, M, H', W')`` bool, the gripper's pixels in the target views at t + dt, or None.
        current_masks: ``(B, M, H', W')`` bool, the gripper's pixels in the target views at t, or None.
        ee_origin: ``(B, 3)`` the end-effector origin at t in cam0 (m).
        opening_change: ``(B,)`` opening(t + dt) - opening(t).
    """

    mask: Tensor
    points: Tensor
    T_motion: Tensor
    part: Tensor
    finger_shift: Tensor
    future_masks: Tensor | None = None
    current_masks: Tensor | None = None
    ee_origin: Tensor | None = None
    opening_change: Tensor | None = None

    def count(self) -> Tensor:
        """Gripper Gaussians per sample, ``(B,)``."""
        return self.mask.sum(-1)


def ee_from_state(state: Tensor) -> tuple[Tensor, Tensor]:
    """``T_world_from_ee (..., 4, 4)`` and opening ``(...)`` in [0, 1] from 8-d states
    (position m, quaternion x, y, z, w, opening)."""
    T_world_from_ee, opening = pose8_to_matrix(state.float())
    return T_world_from_ee, opening.clamp(0, 1)


def ee_motion_in_cam0(T_cam0_from_world: Tensor, T_world_from_ee: Tensor, T_world_from_ee_future: Tensor) -> Tensor:
    """``T_motion (B, 4, 4)``: the hand's rigid motion over dt in camera 1's frame,
    ``T_c0_w T_w_ee(t+dt) T_w_ee(t)^-1 T_c0_w^-1`` (all ``(B, 4, 4)``): a point on the hand at ``x`` (cam0, m)
    at t is at ``T_motion x`` at t + dt."""
    T_c0_w = T_cam0_from_world.float()
    return T_c0_w @ T_world_from_ee_future @ invert_transform(T_world_from_ee) @ invert_transform(T_c0_w)


def gripper_targets(
    K_inputs: Tensor,
    T_cam_from_world_inputs: Tensor,
    state: Tensor,
    height: int,
    width: int,
    K_future_targets: Tensor | None = None,
    T_cam_from_world_future_targets: Tensor | None = None,
    target_size: tuple[int, int] | None = None,
    mesh: str = "collision",
    K_current_targets: Tensor | None = None,
    T_cam_from_world_current_targets: Tensor | None = None,
) -> GripperTargets:
    """Targets of the gripper terms from the calibration and the states at t and t + dt.

    Args:
        K_inputs: ``(B, V, 3, 3)`` input cameras' intrinsics (px) at the model's ``height x width``.
        T_cam_from_world_inputs: ``(B, V, 4, 4)`` their extrinsics at t.
        state: ``(B, 2, 8)`` end-effector state at t and t + dt.
        K_future_targets, T_cam_from_world_future_targets: ``(B, M, 3, 3)``, ``(B, M, 4, 4)`` the target
            views at t + dt, for ``future_masks`` (rendered at ``target_size = (H', W')``); None skips them.
        mesh: gripper mesh (``collision`` or ``visual``).
        K_current_targets, T_cam_from_world_current_targets: the same of the target views at t, for
            ``current_masks``; None skips them.
    """
    if state.dim() != 3 or state.shape[1] != 2 or state.shape[2] < 8:
        raise ValueError(f"state must be (B, 2, 8) at t and t + dt, got {tuple(state.shape)}")
    T_w_ee, opening = ee_from_state(state)  # (B, 2, 4, 4), (B, 2)
    T_c_w = T_cam_from_world_inputs.float()
    T_c_ee = T_c_w @ T_w_ee[:, 0, None]  # (B, V, 4, 4)
    with torch.no_grad():
        r = render_gripper(T_c_ee, K_inputs.float(), width, height, opening[:, 0], mesh)
    B, V = T_c_ee.shape[:2]
    T_c0_ee = T_c_ee[:, 0]  # the surface points are rigidly attached to the EE: map them to cam0 directly
    p = torch.einsum("bij,bvhwj->bvhwi", T_c0_ee[:, :3, :3], r.points_ee.float()) + T_c0_ee[:, None, None, None, :3, 3]
    mask = r.mask.reshape(B, V * height * width)
    points = torch.where(r.mask[..., None], p, torch.zeros_like(p)).reshape(B, V * height * width, 3)
    T_motion = ee_motion_in_cam0(T_c_w[:, 0], T_w_ee[:, 0], T_w_ee[:, 1])
    part = r.part.reshape(B, V * height * width)
    # Each finger slides along the EE y axis: +y for the left finger, -y for the right one.
    stroke = (opening[:, 1] - opening[:, 0]) * FINGER_MAX_TRAVEL  # (B,) m
    y_future_c0 = (T_c_w[:, 0] @ T_w_ee[:, 1])[:, :3, 1]  # (B, 3) the future EE y axis in cam0
    side = (part == PART_LEFT).float() - (part == PART_RIGHT).float()  # (B, N)
    finger_shift = side[..., None] * (stroke[:, None, None] * y_future_c0[:, None, :])
    Hf, Wf = target_size if target_size is not None else (height, width)

    def target_masks(K: Tensor | None, T_cam_from_world: Tensor | None, when: int) -> Tensor | None:
        if K is None or T_cam_from_world is None:
            return None
        with torch.no_grad():
            T_t_ee = T_cam_from_world.float() @ T_w_ee[:, when, None]
            return render_gripper(T_t_ee, K.float(), Wf, Hf, opening[:, when], mesh).mask

    return GripperTargets(
        mask=mask, points=points, T_motion=T_motion, part=part, finger_shift=finger_shift,
        future_masks=target_masks(K_future_targets, T_cam_from_world_future_targets, 1),
        current_masks=target_masks(K_current_targets, T_cam_from_world_current_targets, 0),
        ee_origin=T_c0_ee[:, :3, 3], opening_change=opening[:, 1] - opening[:, 0],
    )  # fmt: skip


def masked_mean(err: Tensor, mask: Tensor) -> Tensor:
    """Mean of ``err`` over ``mask`` (same shape), 0 (still in the graph) when the mask is empty; under
    DDP over every rank's mask (:func:`gafmodel.distributed.shared_denominator`)."""
    m = mask.to(err.dtype)
    return (err * m).sum() / shared_denominator(m.sum())


def gripper_flow_loss(means: Tensor, delta_means: Tensor, targets: GripperTargets) -> Tensor:
    """Mean over gripper Gaussians of ``|delta_mu - (M mu - mu + s)|_1`` (m); ``means``, ``delta_means``
    ``(B, N, 3)`` (see the module docstring)."""
    mu = means.detach()
    T = targets.T_motion.to(mu.dtype)
    flow = mu @ T[:, :3, :3].transpose(-1, -2) + T[:, None, :3, 3] - mu + targets.finger_shift.to(mu.dtype)
    return masked_mean((delta_means - flow).abs().sum(-1), targets.mask)


def gripper_depth_loss(means: Tensor, targets: GripperTargets) -> Tensor:
    """Mean over gripper Gaussians of ``|mu - p|_1`` (m), ``p`` the mesh point behind the pixel."""
    return masked_mean((means - targets.points.to(means.dtype)).abs().sum(-1), targets.mask)


def masked_mse(rendered: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """MSE of ``rendered`` against ``target`` ``(B, M, 3, H, W)`` over the pixels of ``mask (B, M, H, W)``."""
    if mask.shape != rendered.shape[:2] + rendered.shape[-2:]:
        raise ValueError(f"mask must be {tuple(rendered.shape[:2] + rendered.shape[-2:])}, got {tuple(mask.shape)}")
    return masked_mean((rendered - target).pow(2).mean(2), mask)


def gripper_token_losses(
    gripper_motion: Tensor, opening_change: Tensor, gripper_weight: Tensor, targets: GripperTargets
) -> dict[str, Tensor]:
    """The gripper token's terms: ``gripper_token`` (motion error at the EE origin, L1 m, plus rotation
    error, rad, plus opening-change error) and ``gripper_mask`` (BCE of ``gripper_weight (B, N)``
    against ``targets.mask``). ``gripper_motion (B, 4, 4)`` in cam0, ``opening_change (B,)``. Samples
    whose mask is empty (gripper out of view, or a padded future) are left out of both."""
    if targets.ee_origin is None or targets.opening_change is None:
        raise ValueError("gripper token losses need GripperTargets.ee_origin and .opening_change")
    T_true = targets.T_motion.to(gripper_motion.dtype)
    p = targets.ee_origin.to(gripper_motion.dtype)[..., None]  # (B, 3, 1)
    moved = gripper_motion[:, :3, :3] @ p + gripper_motion[:, :3, 3:]
    moved_true = T_true[:, :3, :3] @ p + T_true[:, :3, 3:]
    translation = (moved - moved_true).abs().sum((1, 2))
    # |R_pred - R_true|_F / sqrt(2) ~ the rotation angle for small errors, smooth at 0.
    rotation = (gripper_motion[:, :3, :3] - T_true[:, :3, :3]).pow(2).sum((1, 2)).add(1e-12).sqrt() / 2**0.5
    opening = (opening_change - targets.opening_change.to(opening_change.dtype)).abs()
    valid = targets.mask.any(-1)  # (B,)
    w = gripper_weight.clamp(1e-6, 1 - 1e-6)
    bce = torch.nn.functional.binary_cross_entropy(w, targets.mask.to(w.dtype), reduction="none").mean(-1)
    return {
        "gripper_token": masked_mean(translation + rotation + opening, valid),
        "gripper_mask": masked_mean(bce, valid),
    }


def pair_gripper_targets(
    batch: PairBatch, future_masks: bool = True, mesh: str = "collision", current_masks: bool = False
) -> GripperTargets:
    """:func:`gripper_targets` for a :class:`~gafmodel.world_model.PairBatch` (needs ``batch.state``);
    ``future_masks`` and ``current_masks`` (the target views at t + dt and at t) at the targets' resolution."""
    if batch.state is None:
        raise ValueError("gripper supervision needs the end-effector state at t and t + dt (sample 'state')")
    H, W = batch.inputs.shape[-2:]
    return gripper_targets(
        batch.K_inputs,
        batch.T_cam_from_world_inputs,
        batch.state,
        H,
        W,
        batch.K_targets[:, 1] if future_masks else None,
        batch.T_cam_from_world_targets[:, 1] if future_masks else None,
        tuple(batch.targets.shape[-2:]),  # type: ignore[arg-type]
        mesh,
        batch.K_targets[:, 0] if current_masks else None,
        batch.T_cam_from_world_targets[:, 0] if current_masks else None,
    )
