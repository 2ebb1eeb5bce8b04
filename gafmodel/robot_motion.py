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

**Anchors.** With ``anchor="gaussians"`` (the default, measured first) the moved points are the
Gaussians' own ``mu + delta_mu``, so the distance also counts where the Gaussians are at t: measured on
held-out pairs, that placement error (the arm's depth is 120-170 mm off) is most of it. With
``anchor="surface"`` they are the robot's surface at t (the input views' robot pixels back-projected
through their depth at t) moved by those pixels' ``delta_mu``: the distance then asks only for the
motion, and is 0 for the true flow whatever the Gaussians' placement (it needs the inputs' depth at t,
:attr:`RobotMotionTargets.depth_now`).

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
        depth_now: ``(B, V, H, W)`` the input views' depth maps at t (m; 0 without a return), or None;
            needed by ``anchor="surface"`` and the flow metric.
        K_now: ``(B, V, 3, 3)`` the input views' intrinsics at t (px, at ``H x W``), with ``depth_now``.
        T_cam_from_world_now: ``(B, V, 4, 4)`` their extrinsics at t, with ``depth_now``.
    """

    source: Tensor
    depth_future: Tensor
    masks_future: Tensor
    K_future: Tensor
    T_cam_from_world_future: Tensor
    T_cam0_from_world: Tensor
    depth_now: Tensor | None = None
    K_now: Tensor | None = None
    T_cam_from_world_now: Tensor | None = None

    def surface_now(self) -> tuple[Tensor, Tensor]:
        """The robot's surface at t seen by the input views, in cam0 ``(B, V * H * W, 3)`` (m, one point
        per input pixel, the Gaussians' order) and which are real ``(B, V * H * W)`` bool (a robot pixel
        with a return); needs :attr:`depth_now`."""
        if self.depth_now is None or self.K_now is None or self.T_cam_from_world_now is None:
            raise ValueError(
                "the robot's surface at t needs the input views' depth maps at t (RobotMotionTargets.depth_now, "
                "K_now, T_cam_from_world_now): a dataset with depth maps of the input cameras"
            )
        if self.depth_now.shape != self.source.shape:
            raise ValueError(
                f"depth_now must match the robot pixels at t {tuple(self.source.shape)}, "
                f"got {tuple(self.depth_now.shape)}"
            )
        return self._in_cam0(self.depth_now, self.source, self.K_now, self.T_cam_from_world_now)

    def surface(self) -> tuple[Tensor, Tensor]:
        """The robot's surface points at t + dt in cam0 ``(B, C * H' * W', 3)`` (m) and which are real
        ``(B, C * H' * W')`` bool (a robot pixel with a return)."""
        return self._in_cam0(self.depth_future, self.masks_future, self.K_future, self.T_cam_from_world_future)

    def _in_cam0(self, depth: Tensor, mask: Tensor, K: Tensor, T_cam_from_world: Tensor) -> tuple[Tensor, Tensor]:
        """Every pixel of ``depth (B, C, H, W)`` back-projected into cam0 ``(B, C * H * W, 3)`` and which
        are the robot's with a return ``(B, C * H * W)`` (``mask`` and depth > 0)."""
        T0 = self.T_cam0_from_world.float()
        points = depth_points(depth.float(), K.float(), T_cam_from_world.float(), T_ref_from_world=T0)
        return points, (mask.bool() & (depth > 0)).flatten(1)

    def to(self, device: torch.device | str) -> RobotMotionTargets:
        moved = (getattr(self, f.name) for f in fields(self))
        return RobotMotionTargets(*(None if v is None else v.to(device) for v in moved))

    def without_future(self, future_ok: Tensor) -> RobotMotionTargets:
        """A copy with no surface at t + dt where ``future_ok (B,)`` is False (a padded future)."""
        keep = future_ok.to(self.masks_future.device)[:, None, None, None]
        return RobotMotionTargets(
            self.source, self.depth_future * keep, self.masks_future.bool() & keep, self.K_future,
            self.T_cam_from_world_future, self.T_cam0_from_world, self.depth_now, self.K_now,
            self.T_cam_from_world_now,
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


#: The points that ``delta_mu`` moves (module docstring, "Anchors").
ROBOT_MOTION_ANCHORS = ("gaussians", "surface")


def robot_motion_loss(
    means: Tensor,
    delta_means: Tensor,
    targets: RobotMotionTargets,
    max_points: int = 2048,
    max_distance: float = 0.1,
    anchor: str = "gaussians",
) -> Tensor:
    """Mean over samples of the chamfer distance (m) between the robot's points at t + dt and the
    robot's surface at t + dt (:meth:`RobotMotionTargets.surface`). The points are the robot's
    Gaussians moved (``means + delta_means``, both ``(B, N, 3)`` in cam0 with ``N = V * H * W``;
    ``means`` detached) with ``anchor="gaussians"``, or the robot's surface at t moved by its pixels'
    ``delta_means`` (:meth:`RobotMotionTargets.surface_now`) with ``anchor="surface"``. Each side keeps
    at most ``max_points`` points spread evenly over its flat index (the distance matrix stays small).
    Samples with no robot point or no surface point are left out; 0 (still in the graph) when none is
    left."""
    if anchor not in ROBOT_MOTION_ANCHORS:
        raise ValueError(f"anchor must be one of {ROBOT_MOTION_ANCHORS}, got {anchor!r}")
    B, N = means.shape[:2]
    if targets.source.shape[0] != B or targets.source[0].numel() != N:
        raise ValueError(
            f"robot motion targets' source must be (B, V, H, W) with B = {B} and V * H * W = {N}, "
            f"got {tuple(targets.source.shape)}"
        )
    if anchor == "surface":
        start, source = targets.surface_now()
        moved = start.to(delta_means) + delta_means
        source = source.to(moved.device)
    else:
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
