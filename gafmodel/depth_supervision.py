"""Depth supervision from a dataset's depth maps: put the Gaussians where the surfaces are.

Not in the paper, whose world-model loss is photometric only. Measured on held-out push_button pairs:
with two front cameras that see the arm and the table's far edge from one side, the photometric loss
leaves their depth free, and the renders show the arm as a blur and the table painted over the
background. Depth maps are what a dataset may hold beside its images (``depth.<cam>``: PyBullet's depth
buffer, a ROS depth stream; :meth:`gafdata.reader.GafDataset.depth`). Nothing here is needed at rollout.

Three terms, each 0 by default (:class:`gafmodel.losses.GafLoss`):

- **depth** (:func:`point_map_loss`): on every Gaussian whose source pixel has a depth at t, the L1
  norm (m) of ``mu - p``, ``p`` the pixel's surface point from the input view's depth, back-projected
  through its ``K`` and ``T_cam_from_world`` into the Gaussians' frame (the first input camera's).
- **depth render** (:func:`rendered_depth_loss`): in the target views at t and at t + dt, the L1 error
  (m) of the rendered expected depth (``depth / alpha``) against the target view's depth, over pixels
  with a depth and ``alpha`` above one half. At t + dt it is what asks the arm's Gaussians to move.
- **silhouette** (:func:`silhouette_loss`): in the target views at t and at t + dt, the mean L1 error of
  the renders' alpha against the target's surface mask (1 where its depth map has a return, else 0).
  The photometric loss cannot tell a white arm from the white background behind it, nor a transparent
  Gaussian from an opaque one of the background's colour; this term asks for the arm's outline and
  against floaters over the background (measured on push_button at weight 1: novel views at t +0.1 to
  +0.5 dB, at t + dt -0.5 to -0.8 dB, the background's covered share unchanged). It reads a missing
  return as empty space, so it suits complete depth (a simulator's); a sensor's holes (reflective, out
  of range) would be read as sky.

Units: depth is the OpenCV camera z (m); 0 marks a pixel without a return (sky, out of range).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from gafmodel.geometry import invert_transform, transform_points
from gafmodel.heads import pixel_rays
from gafmodel.motion_supervision import masked_mean


@dataclass
class DepthSupervision:
    """What the depth terms compare (``B`` samples, ``V`` input and ``M`` target views).

    Attributes:
        inputs: ``(B, V, H, W)`` the input views' depth maps at t (m, 0 without a return), or None.
        K_inputs: ``(B, V, 3, 3)`` and T_cam_from_world_inputs: ``(B, V, 4, 4)`` the input views at t.
        targets: ``(B, 2, M, H', W')`` the target views' depth maps at t and t + dt, or None.
        rendered: ``(B, 2, M, H', W')`` the renders' alpha-composited camera z (m), and alpha: their
            opacity, both from :func:`gafmodel.world_model.render_targets_with_depth`.
    """

    inputs: Tensor | None
    K_inputs: Tensor
    T_cam_from_world_inputs: Tensor
    targets: Tensor | None
    rendered: Tensor
    alpha: Tensor


def depth_points(
    depth: Tensor, K: Tensor, T_cam_from_world: Tensor, T_ref_from_world: Tensor | None = None
) -> Tensor:
    """Surface points ``(B, V * H * W, 3)`` in the first view's camera frame (m; or in the frame of
    ``T_ref_from_world (B, 4, 4)`` when given) of depth maps ``depth (B, V, H, W)`` (camera z, m) seen by
    views ``K (B, V, 3, 3)``, ``T_cam_from_world (B, V, 4, 4)``; flat index ``v * H * W + y * W + x``, as
    :class:`gafmodel.world_model.Gaussians`. Pixel centres sit at integer coordinates. Points of pixels
    without depth are at their camera."""
    B, V, H, W = depth.shape
    rays = pixel_rays(K.to(depth.dtype), H, W)  # (B, V, 3, H, W), unit length
    p_cam = (rays / rays[:, :, 2:3] * depth[:, :, None]).flatten(3).transpose(-1, -2)  # (B, V, H * W, 3)
    T = T_cam_from_world.to(depth.dtype)
    T_ref = T[:, :1] if T_ref_from_world is None else T_ref_from_world.to(depth.dtype)[:, None]
    p0 = transform_points(T_ref @ invert_transform(T), p_cam)  # into the reference (first) view's frame
    return p0.reshape(B, V * H * W, 3)


def point_map_loss(means: Tensor, depth: Tensor, K: Tensor, T_cam_from_world: Tensor) -> Tensor:
    """Mean over Gaussians with a depth of ``|mu - p|_1`` (m): ``means (B, N, 3)`` in the first input
    view's frame, ``depth (B, V, H, W)`` of the input views at t with ``N = V * H * W``; 0 (still in
    the graph) where no pixel has a depth."""
    B, V, H, W = depth.shape
    if means.shape[:2] != (B, V * H * W):
        raise ValueError(
            f"depth (B, V, H, W) = {tuple(depth.shape)} does not match the Gaussians' {tuple(means.shape[:2])}: "
            "the input views' depth maps must be at the Gaussians' resolution"
        )
    points = depth_points(depth.to(means.dtype), K, T_cam_from_world)
    valid = depth.reshape(B, V * H * W) > 0
    return masked_mean((means - points).abs().sum(-1), valid)


def rendered_depth_loss(depth: Tensor, alpha: Tensor, target: Tensor, min_alpha: float = 0.5) -> Tensor:
    """Mean L1 error (m) of the expected depth ``depth / alpha`` against ``target``, all ``(B, ..., H,
    W)`` (``depth`` the renderer's alpha-composited camera z, not normalised), over pixels where the
    target has a depth and ``alpha > min_alpha`` (the mask carries no gradient)."""
    if depth.shape != target.shape or alpha.shape != target.shape:
        raise ValueError(
            f"depth, alpha and target must have one shape, got {tuple(depth.shape)}, {tuple(alpha.shape)}, "
            f"{tuple(target.shape)}"
        )
    valid = (target > 0) & (alpha.detach() > min_alpha)
    return masked_mean((expected_depth(depth, alpha, min_alpha) - target.to(depth.dtype)).abs(), valid)


def silhouette_loss(alpha: Tensor, target: Tensor) -> Tensor:
    """Mean of ``|alpha - [target > 0]|`` over the images of ``alpha`` and the depth maps ``target``,
    both ``(B, ..., H, W)``, that have at least one return: a depth map without any (a padded future
    past the episode's end, a dropped frame) carries no silhouette. 0 (still in the graph) when none
    has. Pooled depth maps (:func:`pool_depth`) mark a box as surface when any of its pixels is."""
    if alpha.shape != target.shape:
        raise ValueError(f"alpha and target must have one shape, got {tuple(alpha.shape)}, {tuple(target.shape)}")
    surface = target > 0
    has_any = surface.flatten(-2).any(-1)[..., None, None]  # (B, ..., 1, 1): images with a return
    return masked_mean((alpha - surface.to(alpha.dtype)).abs(), has_any.expand_as(surface))


def expected_depth(depth: Tensor, alpha: Tensor, min_alpha: float = 0.5) -> Tensor:
    """The renders' expected depth ``depth / alpha`` (m) where ``alpha > min_alpha``, 0 elsewhere
    (``depth``, ``alpha`` from :func:`gafmodel.world_model.render_targets_with_depth`)."""
    return torch.where(alpha > min_alpha, depth / alpha.clamp_min(min_alpha), torch.zeros_like(depth))


def pool_depth(depth: Tensor, s: int) -> Tensor:
    """Depth maps ``(..., H, W)`` at ``1 / s`` resolution: the mean of each s x s box's pixels that have
    a depth, 0 where none has."""
    if s == 1:
        return depth
    *lead, H, W = depth.shape
    d = depth.reshape(-1, 1, H, W)
    total = torch.nn.functional.avg_pool2d(d, s)
    count = torch.nn.functional.avg_pool2d((d > 0).to(d.dtype), s)
    out = torch.where(count > 0, total / count.clamp_min(1e-12), torch.zeros_like(total))
    return out.reshape(*lead, H // s, W // s)
