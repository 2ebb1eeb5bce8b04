"""Actionable multiview RGB guidance: the gripper drawn at each candidate pose over the current images.

For camera c and horizon step s the transform chain is
``T_cam_from_candidate = T_cam_from_world[c] @ T_world_from_ee @ T_ee_from_candidate[s]`` (notes §3): the
candidate poses are relative to the current end-effector frame. Every (camera, step) pair gets its own
image: the current image of camera c (optionally GAF's render) resized to the refiner's resolution, with
the gripper mesh (:func:`gafmodel.gripper.render_gripper`, fingers coloured apart) painted over it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from gafdata.profile import resize_K  # the profile owns K under resizing (re-exported here)
from gafmodel.gripper import render_gripper


@dataclass
class Guidance:
    """Guidance for ``B`` samples, ``C`` cameras, ``S`` horizon steps at ``h x w`` pixels.

    Attributes:
        rgb: ``(B, C, S, 3, h, w)`` in [0, 1], gripper painted over the (resized) camera image.
        mask: ``(B, C, S, h, w)`` bool, the gripper's pixels.
        points_ee: ``(B, C, S, h, w, 3)`` gripper surface point under each pixel, in the candidate's EE
            frame (m); 0 off the gripper.
        background: ``(B, C, K, h, w)`` the resized images under the gripper (K = 3, or 6 with GAF renders).
    """

    rgb: Tensor
    mask: Tensor
    points_ee: Tensor
    background: Tensor

    def network_input(self) -> Tensor:
        """``(B, C, S, 4 + K - 3, h, w)``: guidance RGB, the mask, and any extra background channels."""
        extra = self.background[:, :, None, 3:].expand(-1, -1, self.rgb.shape[2], -1, -1, -1)
        return torch.cat([self.rgb, self.mask[:, :, :, None].to(self.rgb.dtype), extra], dim=3)


def render_guidance(
    images: Tensor,
    K: Tensor,
    T_cam_from_world: Tensor,
    T_world_from_ee: Tensor,
    T_ee_from_candidate: Tensor,
    opening: Tensor,
    size: tuple[int, int],
    gaf_renders: Tensor | None = None,
    mesh: str = "collision",
) -> Guidance:
    """Render the guidance images.

    Args:
        images: ``(B, C, 3, H, W)`` current camera images in [0, 1].
        K: ``(B, C, 3, 3)`` intrinsics of ``images`` (px).
        T_cam_from_world: ``(B, C, 4, 4)`` extrinsics.
        T_world_from_ee: ``(B, 4, 4)`` current end-effector pose.
        T_ee_from_candidate: ``(B, S, 4, 4)`` candidate poses relative to the current EE frame.
        opening: ``(B, S)`` finger opening in [0, 1] drawn at each candidate.
        size: ``(h, w)`` output resolution.
        gaf_renders: optional ``(B, C, 3, H, W)`` GAF renders appended as extra background channels.
        mesh: gripper mesh kind (``collision`` or ``visual``).
    """
    B, C, _, H, W = images.shape
    S = T_ee_from_candidate.shape[1]
    h, w = size
    bg = images if gaf_renders is None else torch.cat([images, gaf_renders.to(images.dtype)], dim=2)
    if (h, w) != (H, W):
        bg = F.interpolate(
            bg.flatten(0, 1), size=(h, w), mode="bilinear", align_corners=False, antialias=True
        ).reshape(B, C, -1, h, w)
    Ks = resize_K(K.float(), (H, W), (h, w))
    T_cam_from_ee = T_cam_from_world.float() @ T_world_from_ee.float()[:, None]  # (B, C, 4, 4)
    T = T_cam_from_ee[:, None] @ T_ee_from_candidate.float()[:, :, None]  # (B, S, C, 4, 4)
    r = render_gripper(
        T.reshape(B * S, C, 4, 4),
        Ks[:, None].expand(B, S, C, 3, 3).reshape(B * S, C, 3, 3),
        w,
        h,
        opening.float().reshape(B * S),
        mesh=mesh,
    )
    mask = r.mask.reshape(B, S, C, h, w).transpose(1, 2)
    grgb = r.rgb.reshape(B, S, C, h, w, 3).transpose(1, 2).permute(0, 1, 2, 5, 3, 4)
    pts = r.points_ee.reshape(B, S, C, h, w, 3).transpose(1, 2)
    base = bg[:, :, None, :3].expand(B, C, S, 3, h, w)
    rgb = torch.where(mask[:, :, :, None], grgb.to(base.dtype), base)
    return Guidance(rgb=rgb, mask=mask, points_ee=pts.to(images.dtype), background=bg)
