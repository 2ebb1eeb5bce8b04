"""Robot motion supervision from depth and robot masks at t + dt: teach the motion head to move the arm.

Not in the paper, whose world-model loss is photometric only. Measured on held-out push_button pairs:
only the gripper token moves anything rigidly, so at t + dt the arm's Gaussians stay where the arm was
at t, and the photometric future loss, which cannot move them into place (no basin: the arm moves more
pixels over dt than its Gaussians are wide), can only blur and thin them. The gripper has its own
supervision from proprioception (:mod:`gafmodel.motion_supervision`); the arm's links have no pose in a
dataset, but a PyBullet dataset holds what shows where the arm is at t + dt: each camera's depth map
and robot mask.

**robot motion** (:func:`robot_motion_loss`): the symmetric chamfer distance (m) between the robot's
Gaussians moved to t + dt (``mu + delta_mu``, ``mu`` detached so that only the motion learns) and the
robot's surface at t + dt (the input cameras' robot pixels at t + dt back-projected through their
depth). The robot's Gaussians are those whose source pixel the input view's robot mask marks at t.
The surface is the input cameras' own: it is the side of the arm their Gaussians come from, so each
direction has a counterpart (a camera that sees the arm's back would pull front Gaussians into the
link). Each direction's
nearest-neighbour distance is capped at ``max_distance``, so that a Gaussian misplaced at t (or a
surface no input view sees) pulls nothing far away. The nearest neighbour gives every Gaussian a
target however far it has to go, which the photometric loss does not. It does not say which surface
point a Gaussian's own pixel is at t + dt (links are smooth), so it asks for the arm's shape at
t + dt, not for its exact flow.

Frames: the Gaussians' frame, the first input camera's at t (``cam0``, OpenCV axes, m). Depth is the
OpenCV camera z (m); 0 marks a pixel without a return.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from torch import Tensor

from gafmodel.depth_supervision import depth_points
from gafmodel.distributed import shared_denominator


@dataclass
class RobotMotionTargets:
    """The robot's pixels at t and its surface at t + dt (``B`` samples, ``V`` input views at the model's
    ``H x W``, ``C`` cameras at t + dt at any ``H' x W'``: the input cameras, see the module docstring).

    Attributes:
        source: ``(B, V, H, W)`` bool, the input views' robot pixels at t (the robot's Gaussians).
        depth_future: ``(B, C, H', W')`` the cameras' depth maps at t + dt (m; 0 without a return, and
            everywhere in a sample whose future is padded).
        masks_future: ``(B, C, H', W')`` bool, their robot pixels at t + dt.
        K_future: ``(B, C, 3, 3)`` their intrinsics (px, at ``H' x W'``).
        T_cam_from_world_future: ``(B, C, 4, 4)`` their extrinsics at t + dt.
        T_cam0_from_world: ``(B, 4, 4)`` the first input camera's extrinsics at t (the Gaussians' frame).
    """

    source: Tensor
    depth_future: Tensor
    masks_future: Tensor
    K_future: Tensor
    T_cam_from_world_future: Tensor
    T_cam0_from_world: Tensor

    def surface(self) -> tuple[Tensor, Tensor]:
        """The robot's surface points at t + dt in cam0 ``(B, C * H' * W', 3)`` (m) and which are real
        ``(B, C * H' * W')`` bool (a robot pixel with a return)."""
        points = depth_points(
            self.depth_future.float(), self.K_future.float(), self.T_cam_from_world_future.float(),
            T_ref_from_world=self.T_cam0_from_world.float(),
        )  # fmt: skip
        valid = (self.masks_future.bool() & (self.depth_future > 0)).flatten(1)
        return points, valid

    def to(self, device: torch.device | str) -> RobotMotionTargets:
        return RobotMotionTargets(*(getattr(self, f.name).to(device) for f in fields(self)))

    def without_future(self, future_ok: Tensor) -> RobotMotionTargets:
        """A copy with no surface at t + dt where ``future_ok (B,)`` is False (a padded future)."""
        keep = future_ok.to(self.masks_future.device)[:, None, None, None]
        return RobotMotionTargets(
            self.source, self.depth_future * keep, self.masks_future.bool() & keep, self.K_future,
            self.T_cam_from_world_future, self.T_cam0_from_world,
        )  # fmt: skip


def even_subset(n: int, k: int, device: torch.device) -> Tensor:
    """``min(n, k)`` indices spread evenly over ``range(n)`` (all of them when ``n <= k``)."""
    if n <= k:
        return torch.arange(n, device=device)
    return torch.linspace(0, n - 1, k, device=device).round().long()


def chamfer_distance(a: Tensor, b: Tensor, max_distance: float) -> Tensor:
    """Symmetric chamfer distance (m) of point sets ``a (n, 3)`` and ``b (m, 3)``: the mean over both
    directions of each point's distance to the other set's nearest, capped at ``max_distance``."""
    d = torch.cdist(a, b)  # (n, m)
    ab = d.min(1).values.clamp(max=max_distance).mean()
    ba = d.min(0).values.clamp(max=max_distance).mean()
    return 0.5 * (ab + ba)


def robot_motion_loss(
    means: Tensor, delta_means: Tensor, targets: RobotMotionTargets, max_points: int = 2048, max_distance: float = 0.1
) -> Tensor:
    """Mean over samples of the chamfer distance (m) between the robot's Gaussians at t + dt
    (``means + delta_means``, both ``(B, N, 3)`` in cam0 with ``N = V * H * W``; ``means`` detached)
    and the robot's surface at t + dt (:meth:`RobotMotionTargets.surface`). Each side keeps at most
    ``max_points`` points spread evenly over its flat index (the distance matrix stays small). Samples
    with no robot Gaussian or no surface point are left out; 0 (still in the graph) when none is left."""
    B, N = means.shape[:2]
    if targets.source.shape[0] != B or targets.source[0].numel() != N:
        raise ValueError(
            f"robot motion targets' source must be (B, V, H, W) with B = {B} and V * H * W = {N}, "
            f"got {tuple(targets.source.shape)}"
        )
    moved = means.detach() + delta_means
    source = targets.source.reshape(B, N).to(moved.device)
    points, valid = targets.surface()
    points, valid = points.to(moved), valid.to(moved.device)
    total = delta_means.sum() * 0.0
    count = moved.new_zeros(())
    for b in range(B):
        g = moved[b][source[b]]
        p = points[b][valid[b]]
        if g.shape[0] == 0 or p.shape[0] == 0:
            continue
        g = g[even_subset(g.shape[0], max_points, g.device)]
        p = p[even_subset(p.shape[0], max_points, p.device)]
        total = total + chamfer_distance(g, p, max_distance)
        count = count + 1
    return total / shared_denominator(count)
