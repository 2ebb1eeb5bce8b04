"""The Gaussian Action Field world model: images at t -> current and future 3D Gaussians.

``GaussianActionField(config)(images (B, V, 3, H, W) in [0, 1], K (B, V, 3, 3)) -> Gaussians``, one
Gaussian per input pixel, flattened as ``n = v * H * W + y * W + x``, everything in the first input
camera's frame (OpenCV axes, metres). The network never sees extrinsics (pose-free, as in the paper).

Translation scale: predictions are metric (no normalisation by the context baseline, unlike the
paper's NoPoSplat-based release). Our datasets carry metric extrinsics, MASt3R's metric checkpoint
predicts metric point maps, and the init action needs metres. Training places the targets with the
dataset's true extrinsics: Gaussians go from camera 1's frame to the world with
``T_world_from_cam = inv(T_cam_from_world[camera 1])`` (see :func:`render_targets`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from gafmodel.backbone import Backbone
from gafmodel.config import GafModelConfig
from gafmodel.geometry import (
    invert_transform,
    matrix_to_quat,
    quat_multiply,
    rotate_vectors,
    transform_points,
)
from gafmodel.gripper_motion import GripperMotionHead, blend_gripper_motion, rigid_motion
from gafmodel.heads import MAX_PRIOR_VIEWS, GaussianHeads
from gafmodel.robot_motion import RobotMotionTargets

# Real spherical-harmonics basis constants, degrees 1..3 (degree 0 is the DC logit itself).
_SH_C1 = 0.4886025119029199
_SH_C2 = (
    1.0925484305920792,
    -1.0925484305920792,
    0.31539156525252005,
    -1.0925484305920792,
    0.5462742152960396,
)
_SH_C3 = (
    -0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
    -0.4570457994644658, 1.445305721320277, -0.5900435899266435,
)  # fmt: skip


def sh_basis(degree: int, dirs: Tensor) -> Tensor:
    """Real SH basis ``(..., (degree+1)^2)`` at unit directions ``(..., 3)``; entry 0 is 1 (DC logit)."""
    x, y, z = dirs.unbind(-1)
    out = [torch.ones_like(x)]
    if degree >= 1:
        out += [-_SH_C1 * y, _SH_C1 * z, -_SH_C1 * x]
    if degree >= 2:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        out += [
            _SH_C2[0] * xy, _SH_C2[1] * yz, _SH_C2[2] * (2 * zz - xx - yy), _SH_C2[3] * xz,
            _SH_C2[4] * (xx - yy),
        ]  # fmt: skip
    if degree >= 3:
        out += [
            _SH_C3[0] * y * (3 * xx - yy), _SH_C3[1] * xy * z, _SH_C3[2] * y * (4 * zz - xx - yy),
            _SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy), _SH_C3[4] * x * (4 * zz - xx - yy),
            _SH_C3[5] * z * (xx - yy), _SH_C3[6] * x * (xx - 3 * yy),
        ]  # fmt: skip
    return torch.stack(out, dim=-1)


@dataclass
class Gaussians:
    """A batch of 3D Gaussians in one frame (by default the first input camera's).

    Attributes (B batch, N = V * H * W Gaussians, index ``n = v * H * W + y * W + x``):
        means: ``(B, N, 3)`` centres (m). delta_means: ``(B, N, 3)`` motion to t + dt (m).
        quats: ``(B, N, 4)`` unit rotations, x, y, z, w. scales: ``(B, N, 3)`` std devs (m).
        opacities: ``(B, N)`` in [0, 1]. colors: ``(B, N, 3)`` RGB in [0, 1] (the DC colour).
        sh: ``(B, N, 3, (d+1)^2)`` colour logits per SH coefficient, or None for view-independent colour.
        n_views, height, width: the input layout behind the flat index.
        gripper_motion: ``(B, 4, 4)`` the gripper token's rigid motion over dt in this frame, or None
            (:mod:`gafmodel.gripper_motion`). opening_change: ``(B,)`` its opening change over dt (its
            predicted opening at t + dt minus the current one; None without the current opening).
        gripper_weight: ``(B, N)`` in [0, 1], how much each Gaussian follows ``gripper_motion``.
    """

    # Same fields as gafmodel.heads.HeadOutputs on purpose: their flat (B, N, ...) form.
    means: Tensor
    delta_means: Tensor
    quats: Tensor
    scales: Tensor
    opacities: Tensor
    colors: Tensor
    sh: Tensor | None = None
    n_views: int = 1
    height: int = 0
    width: int = 0
    gripper_motion: Tensor | None = None
    opening_change: Tensor | None = None
    gripper_weight: Tensor | None = None

    @property
    def batch_size(self) -> int:
        return self.means.shape[0]

    @property
    def num_gaussians(self) -> int:
        return self.means.shape[1]

    def future(self) -> Gaussians:
        """The future Gaussians ``{mu + delta_mu, f}`` (same appearance; their own motion is zero)."""
        return dataclasses.replace(
            self,
            means=self.means + self.delta_means,
            delta_means=torch.zeros_like(self.delta_means),
            gripper_motion=None,
            opening_change=None,
        )

    def transform(self, T_new_from_old: Tensor) -> Gaussians:
        """The same Gaussians expressed in another frame, ``T_new_from_old (B, 4, 4)``.

        Means are mapped as points, motions as vectors, orientations are pre-multiplied by the rotation.
        """
        T = T_new_from_old.to(self.means.dtype)
        q = matrix_to_quat(T[:, :3, :3])[:, None]  # (B, 1, 4)
        motion = self.gripper_motion
        return dataclasses.replace(
            self,
            means=transform_points(T, self.means),
            delta_means=rotate_vectors(T, self.delta_means),
            quats=quat_multiply(q.expand_as(self.quats), self.quats),
            gripper_motion=None if motion is None else T @ motion.to(T.dtype) @ invert_transform(T),
        )

    def to_world(self, T_cam_from_world_first: Tensor) -> Gaussians:
        """From the first input camera's frame to the world, given its ``T_cam_from_world (B, 4, 4)``."""
        return self.transform(invert_transform(T_cam_from_world_first.to(self.means.dtype)))

    def view_colors(self, cam_centres: Tensor) -> Tensor:
        """Colours ``(B, C, N, 3)`` seen from camera centres ``(B, C, 3)`` in this frame (SH evaluated)."""
        if self.sh is None:
            return self.colors[:, None].expand(-1, cam_centres.shape[1], -1, -1)
        d = self.means[:, None] - cam_centres[:, :, None]  # (B, C, N, 3)
        d = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-8)
        degree = round(self.sh.shape[-1] ** 0.5) - 1
        basis = sh_basis(degree, d)  # (B, C, N, K)
        return torch.sigmoid(torch.einsum("bnck,bmnk->bmnc", self.sh, basis))

    # Same keyword tail as gafmodel.render.rasterize on purpose (background, backend passed straight on).
    def render(
        self,
        K: Tensor,
        T_cam_from_frame: Tensor,
        height: int,
        width: int,
        background: Tensor | None = None,
        backend: str = "auto",
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Render into cameras ``K (B, C, 3, 3)``, ``T_cam_from_frame (B, C, 4, 4)`` (from this frame).

        Returns ``rgb (B, C, H, W, 3)``, ``alpha (B, C, H, W)``, ``depth (B, C, H, W)``.
        """
        from gafmodel.render import rasterize

        T = T_cam_from_frame.to(self.means.dtype)
        if self.sh is None:
            return rasterize(
                self.means, self.quats, self.scales, self.opacities, self.colors,
                K.to(self.means.dtype), T, width, height, background=background, backend=backend,
            )  # fmt: skip
        centres = invert_transform(T)[..., :3, 3]  # (B, C, 3)
        colors = self.view_colors(centres)
        outs = [
            rasterize(
                self.means, self.quats, self.scales, self.opacities, colors[:, c],
                K[:, c : c + 1].to(self.means.dtype), T[:, c : c + 1], width, height,
                background=background, backend=backend,
            )
            for c in range(T.shape[1])
        ]  # fmt: skip
        return tuple(torch.cat([o[i] for o in outs], dim=1) for i in range(3))  # type: ignore[return-value]

    def select(self, index: Tensor) -> Gaussians:
        """Gaussians at ``index (B, M)`` (long) of every batch element, e.g. a fixed-size subset."""

        def g(x: Tensor | None) -> Tensor | None:
            if x is None:
                return None
            idx = index.reshape(*index.shape, *([1] * (x.dim() - 2))).expand(*index.shape, *x.shape[2:])
            return torch.gather(x, 1, idx)

        return dataclasses.replace(
            self,
            means=g(self.means), delta_means=g(self.delta_means), quats=g(self.quats), scales=g(self.scales),
            opacities=g(self.opacities), colors=g(self.colors), sh=g(self.sh),
            gripper_weight=g(self.gripper_weight),
        )  # fmt: skip

    def detach(self) -> Gaussians:
        """A copy cut from the autograd graph."""
        return dataclasses.replace(
            self,
            **{
                f.name: getattr(self, f.name).detach()
                for f in dataclasses.fields(self)
                if isinstance(getattr(self, f.name), Tensor)
            },
        )


class GaussianActionField(nn.Module):
    """GAF: ``forward(images (B, V, 3, H, W) in [0, 1], K (B, V, 3, 3)) -> Gaussians`` (V >= 2).

    Backbone (:class:`gafmodel.backbone.Backbone`) + heads (:class:`gafmodel.heads.GaussianHeads`)
    [+ the gripper token, :class:`gafmodel.gripper_motion.GripperMotionHead`, when configured];
    all outputs in the first input camera's frame. With ``gripper_token="images+state"`` the forward
    also takes ``T_cam0_from_ee (B, 4, 4)`` (the current end-effector pose in that frame) and
    ``opening (B,)`` in [0, 1]; :meth:`predict` reads both from a :class:`PairBatch`. With
    ``"images"`` they are optional: the head does not read them, the pose only places the pivot of its
    motion and the opening turns its predicted opening into a change.
    """

    def __init__(self, config: GafModelConfig | None = None) -> None:
        super().__init__()
        self.config = config or GafModelConfig.preset("tiny")
        self.backbone = Backbone(self.config)
        self.heads = GaussianHeads(self.config)
        self.gripper_head = GripperMotionHead(self.config) if self.config.gripper_token != "off" else None

    @property
    def needs_state(self) -> bool:
        """Whether :meth:`forward` needs the end-effector pose and opening (``gripper_token=images+state``)."""
        return self.config.gripper_token == "images+state"

    def predict(self, batch: PairBatch) -> Gaussians:
        """The Gaussians of a :class:`PairBatch`'s inputs, with the end-effector inputs (and, with
        ``images+state``, the gripper's mesh mask) from its state at t and its calibration."""
        tok = {"token_images": batch.token_inputs}
        if self.gripper_head is None or batch.state is None:
            return self(batch.inputs, batch.K_inputs, **tok)
        T_cam0_from_ee, opening = ee_in_cam0(batch.T_cam_from_world_inputs[:, 0], batch.state[:, 0])
        if not self.needs_state:  # images only: the head reads no state; the pose pivots its motion
            return self(batch.inputs, batch.K_inputs, T_cam0_from_ee, opening, **tok)
        H, W = batch.inputs.shape[-2:]
        mask = gripper_input_mask(batch.K_inputs, batch.T_cam_from_world_inputs, batch.state[:, 0], H, W)
        return self(batch.inputs, batch.K_inputs, T_cam0_from_ee, opening, mask, **tok)

    def forward(
        self,
        images: Tensor,
        K: Tensor,
        T_cam0_from_ee: Tensor | None = None,
        opening: Tensor | None = None,
        gripper_mask: Tensor | None = None,
        token_images: Tensor | None = None,
    ) -> Gaussians:
        """``gripper_mask (B, V, H, W)`` bool, with a gripper token only: the gripper's pixels (the mesh at
        the current pose, :func:`gripper_input_mask`) replace the learned gripper weight.
        ``token_images (B, Vt, 3, H, W)`` in [0, 1]: the images of ``config.token_cameras``, read by the
        gripper token only (:class:`gafmodel.gripper_motion.CameraTokenEncoder`)."""
        if images.dim() != 5 or images.shape[2] != 3:
            raise ValueError(f"images must be (B, V, 3, H, W), got {tuple(images.shape)}")
        B, V, _, H, W = images.shape
        if V < 2:
            raise ValueError(f"GaussianActionField needs at least 2 input views, got {V}")
        if tuple(K.shape) != (B, V, 3, 3):
            raise ValueError(f"K must be (B, V, 3, 3) = {(B, V, 3, 3)}, got {tuple(K.shape)}")
        hooks = self.backbone(images, K)
        out = self.heads(hooks, images, K)

        def flat(x: Tensor) -> Tensor:  # (B, V, H, W, ...) -> (B, V*H*W, ...)
            return x.reshape(B, V * H * W, *x.shape[4:])

        means, delta = flat(out.means), flat(out.delta_means)
        motion = opening_change = weight = None
        if self.gripper_head is not None and out.gripper_weight is not None:
            p = self.config.patch_size
            grid = (H // p, W // p)
            translation, rotvec, opening_next = self.gripper_head(
                hooks[-1], grid, T_cam0_from_ee, opening, token_images
            )
            if opening is not None:
                opening_change = opening_next - opening.to(opening_next.dtype)
            origin = None if T_cam0_from_ee is None else T_cam0_from_ee[:, :3, 3]
            motion = rigid_motion(translation, rotvec, origin)
            weight = flat(out.gripper_weight)
            if gripper_mask is not None:
                if tuple(gripper_mask.shape) != (B, V, H, W):
                    shape = tuple(gripper_mask.shape)
                    raise ValueError(f"gripper_mask must be (B, V, H, W) = {(B, V, H, W)}, got {shape}")
                weight = flat(gripper_mask.to(means.dtype))
            delta = blend_gripper_motion(means, delta, weight, motion)
        return Gaussians(
            means=means, delta_means=delta, quats=flat(out.quats),
            scales=flat(out.scales), opacities=flat(out.opacities), colors=flat(out.colors),
            sh=None if out.sh is None else flat(out.sh), n_views=V, height=H, width=W,
            gripper_motion=motion, opening_change=opening_change, gripper_weight=weight,
        )  # fmt: skip

    @property
    def has_scene_priors(self) -> bool:
        """Whether :meth:`set_scene_priors` has been applied (saved with the weights)."""
        flag = getattr(self.heads, "priors_set", None)
        return flag is not None and bool(flag > 0)

    @torch.no_grad()
    def set_scene_priors(self, T_cam_from_world: Tensor, plane_height: float | None = None) -> dict[str, Any]:
        """Start training from scratch at the input rig's geometry instead of MASt3R's weights.

        ``T_cam_from_world (V, 4, 4)``: the input cameras' extrinsics (a fixed rig, e.g. from the first
        training sample). Sets (1) the starting depth: the world origin's depth in camera 1 (the robot
        base, i.e. the workspace; 1 m when it is behind or outside 0.2-10 m); (2) the pose head's
        starting ``T_cam1_from_cam2``; (3) with ``plane_height`` (m, world z), the plane ``z =
        plane_height`` (a table top) as every view's starting surface. The network still predicts depth
        and pose from the images: only its starting point changes. Models without a ray skip (``large``,
        which loads MASt3R) are left as they are. Returns what was set.
        """
        h = self.heads
        if h.ray_skip is None:
            return {}
        T = T_cam_from_world.detach().double().cpu()
        if T.dim() != 3 or T.shape[1:] != (4, 4) or T.shape[0] < 1:
            raise ValueError(f"T_cam_from_world must be (V, 4, 4), got {tuple(T.shape)}")
        z = float(T[0, 2, 3])
        depth = z if 0.2 < z < 10.0 else 1.0
        h.set_depth_prior(depth)
        out: dict[str, Any] = {"depth": depth}
        if h.view_pose is not None and T.shape[0] > 1:
            rig = T[0] @ invert_transform(T[1])
            h.set_view_pose_prior(rig.float())
            out["rig_baseline_m"] = float(rig[:3, 3].norm())
        if plane_height is not None:
            h.set_plane_prior(T[:MAX_PRIOR_VIEWS], height=float(plane_height))
            out["plane_height"] = float(plane_height)
        h.priors_set.fill_(1.0)
        return out

    def param_groups(self, lr: float, backbone_lr_scale: float = 0.1) -> list[dict[str, Any]]:
        """Optimizer groups: the backbone at ``lr * backbone_lr_scale``, the heads (and the gripper token)
        at ``lr`` (paper: 0.1)."""
        heads = list(self.heads.parameters())
        if self.gripper_head is not None:
            heads += list(self.gripper_head.parameters())
        return [
            {"params": list(self.backbone.parameters()), "lr": lr * backbone_lr_scale},
            {"params": heads, "lr": lr},
        ]


# --------------------------------------------------------------------------------------------------
# Training glue: split a FramePairs sample into inputs and targets, render the targets.


@dataclass
class PairBatch:
    """A frame pair split into network inputs (at t) and supervision targets (at t and t + dt).

    Shapes (B batch, V input views, M target views): ``inputs (B, V, 3, H, W)``, ``K_inputs (B, V, 3, 3)``,
    ``T_cam_from_world_inputs (B, V, 4, 4)`` (at t), ``masks_inputs (B, V, H, W)`` or None (gripper);
    ``targets (B, 2, M, 3, H, W)`` at t and t + dt, ``K_targets (B, 2, M, 3, 3)``,
    ``T_cam_from_world_targets (B, 2, M, 4, 4)``; ``input_names``, ``target_names``; ``state (B, 2, 8)``
    (end-effector position m, quaternion x, y, z, w, opening, at t and t + dt) or None;
    ``token_inputs (B, Vt, 3, H, W)`` at t: the images of the gripper token's extra cameras
    (``GafModelConfig.token_cameras``), or None; ``robot_masks_targets (B, T, M, H, W)`` bool, the whole
    robot's pixels (arm, hand, fingers) in the target views at t (``T = 1``) or at t and t + dt
    (``T = 2``), or None (a dataset without robot masks); ``depth_inputs (B, V, H, W)`` the input views'
    depth maps at t and ``depth_targets (B, 2, M, H, W)`` the targets' at t and t + dt (camera z, m; 0
    without a return), or None (a dataset without depth maps, :mod:`gafmodel.depth_supervision`);
    ``robot_motion``: the input views' robot pixels at t and their robot masks and depth at t + dt
    (:class:`gafmodel.robot_motion.RobotMotionTargets`), or None (a dataset without both).
    """

    inputs: Tensor
    K_inputs: Tensor
    T_cam_from_world_inputs: Tensor
    targets: Tensor
    K_targets: Tensor
    T_cam_from_world_targets: Tensor
    masks_inputs: Tensor | None
    input_names: list[str]
    target_names: list[str]
    state: Tensor | None = None
    token_inputs: Tensor | None = None
    robot_masks_targets: Tensor | None = None
    depth_inputs: Tensor | None = None
    depth_targets: Tensor | None = None
    robot_motion: RobotMotionTargets | None = None

    def to(self, device: torch.device | str) -> PairBatch:
        return dataclasses.replace(
            self,
            **{
                f.name: getattr(self, f.name).to(device)
                for f in dataclasses.fields(self)
                if isinstance(getattr(self, f.name), Tensor | RobotMotionTargets)
            },
        )


def ee_in_cam0(T_cam0_from_world: Tensor, state: Tensor) -> tuple[Tensor, Tensor]:
    """``T_cam0_from_ee (B, 4, 4)`` and opening ``(B,)`` from 8-d states ``(B, 8)`` (position m,
    quaternion x, y, z, w, opening) and the first input camera's ``T_cam_from_world (B, 4, 4)``."""
    from gafmodel.motion_supervision import ee_from_state

    T_world_from_ee, opening = ee_from_state(state)
    return T_cam0_from_world.float() @ T_world_from_ee, opening


def gripper_input_mask(
    K: Tensor, T_cam_from_world: Tensor, state: Tensor, height: int, width: int, mesh: str = "collision"
) -> Tensor:
    """The gripper's pixels ``(B, V, height, width)`` bool in the input views ``K (B, V, 3, 3)``,
    ``T_cam_from_world (B, V, 4, 4)``: the gripper mesh rendered at the states ``(B, 8)`` at t
    (end-effector pose and opening)."""
    from gafmodel.gripper import render_gripper_in_views
    from gafmodel.motion_supervision import ee_from_state

    T_world_from_ee, opening = ee_from_state(state)
    return render_gripper_in_views(K, T_cam_from_world, T_world_from_ee, opening, width, height, mesh).mask


DEFAULT_INPUT_CAMERAS = ("front_left", "front_right")


def split_pair(
    sample: dict[str, Any],
    camera_names: Sequence[str],
    input_cameras: Sequence[str] = DEFAULT_INPUT_CAMERAS,
    target_cameras: Sequence[str] | None = None,
    token_cameras: Sequence[str] = (),
) -> PairBatch:
    """Split a :class:`gafdata.FramePairs` sample (or a collated batch of them) into a :class:`PairBatch`.

    ``camera_names`` is the order of the sample's camera axis C. Inputs are ``input_cameras`` at t;
    targets default to every other camera (e.g. ``novel_*`` and ``wrist``), at t and at t + dt;
    ``token_cameras`` (at t) feed the gripper token only and may also be targets. The sample's
    ``robot_masks`` (``(T, C, H, W)``, T = 1 or 2 times from t), where present, become the targets'
    ``robot_masks_targets``; its ``depth`` (``(2, C, H, W)``, m) the inputs' ``depth_inputs`` (at t) and
    the targets' ``depth_targets``; both together (robot masks at t and t + dt) the ``robot_motion``
    targets (the inputs' robot pixels and depth at t and their robot surface at t + dt).
    """
    images = sample["images"]
    batched = images.dim() == 6
    names = list(camera_names)

    def b(x: Tensor) -> Tensor:
        return x if batched else x[None]

    missing = [c for c in input_cameras if c not in names]
    if missing:
        raise ValueError(f"input cameras {missing} are not in the sample's cameras {names}")
    if target_cameras is None:
        target_cameras = [c for c in names if c not in input_cameras]
    missing = [c for c in [*target_cameras, *token_cameras] if c not in names]
    if missing:
        raise ValueError(f"target or token cameras {missing} are not in the sample's cameras {names}")
    if not target_cameras:
        raise ValueError(f"no target cameras left besides the inputs {list(input_cameras)}")
    ii = [names.index(c) for c in input_cameras]
    ti = [names.index(c) for c in target_cameras]
    ki = [names.index(c) for c in token_cameras]
    images, K, T = b(images).float(), b(sample["K"]).float(), b(sample["T_cam_from_world"]).float()
    masks = sample.get("masks")
    state = sample.get("state")
    robot = sample.get("robot_masks")
    depth = sample.get("depth")
    depth = None if depth is None else b(depth).float()
    robot_motion = None
    if robot is not None and depth is not None and b(robot).shape[1] == 2:
        r = b(robot).bool()
        robot_motion = RobotMotionTargets(
            source=r[:, 0, ii], depth_future=depth[:, 1, ii], masks_future=r[:, 1, ii], K_future=K[:, 1, ii],
            T_cam_from_world_future=T[:, 1, ii], T_cam0_from_world=T[:, 0, ii[0]],
            depth_now=depth[:, 0, ii], K_now=K[:, 0, ii], T_cam_from_world_now=T[:, 0, ii],
        )  # fmt: skip
    return PairBatch(
        inputs=images[:, 0, ii],
        K_inputs=K[:, 0, ii],
        T_cam_from_world_inputs=T[:, 0, ii],
        targets=images[:, :, ti],
        K_targets=K[:, :, ti],
        T_cam_from_world_targets=T[:, :, ti],
        masks_inputs=None if masks is None else b(masks)[:, 0, ii].bool(),
        input_names=list(input_cameras),
        target_names=list(target_cameras),
        state=None if state is None else b(state).float(),
        token_inputs=images[:, 0, ki] if ki else None,
        robot_masks_targets=None if robot is None else b(robot)[:, :, ti].bool(),
        depth_inputs=None if depth is None else depth[:, 0, ii],
        depth_targets=None if depth is None else depth[:, :, ti],
        robot_motion=robot_motion,
    )


def render_targets(
    gaussians: Gaussians, batch: PairBatch, background: Tensor | None = None, backend: str = "auto"
) -> tuple[Tensor, Tensor]:
    """Render the current Gaussians into the targets at t and the future ones into the targets at t + dt.

    Gaussians are in the first input camera's frame; each target camera gets
    ``T_cam_from_cam1 = T_cam_from_world @ inv(T_cam_from_world[input 1])`` from the dataset's
    extrinsics. Returns ``rgb (B, 2, M, 3, H, W)`` and ``alpha (B, 2, M, H, W)``.
    """
    rgb, alpha, _ = render_targets_with_depth(gaussians, batch, background, backend)
    return rgb, alpha


def render_targets_with_depth(
    gaussians: Gaussians, batch: PairBatch, background: Tensor | None = None, backend: str = "auto"
) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`render_targets` and the renders' alpha-composited camera z ``depth (B, 2, M, H, W)`` (m, not
    normalised: ``depth / alpha`` is the expected depth of covered pixels)."""
    H, W = batch.targets.shape[-2:]
    T_world_from_cam1 = invert_transform(batch.T_cam_from_world_inputs[:, 0])
    outs_rgb, outs_alpha, outs_depth = [], [], []
    for i, g in enumerate((gaussians, gaussians.future())):
        T = batch.T_cam_from_world_targets[:, i] @ T_world_from_cam1[:, None]
        rgb, alpha, depth = g.render(batch.K_targets[:, i], T, H, W, background=background, backend=backend)
        outs_rgb.append(rgb.permute(0, 1, 4, 2, 3))
        outs_alpha.append(alpha)
        outs_depth.append(depth)
    return torch.stack(outs_rgb, dim=1), torch.stack(outs_alpha, dim=1), torch.stack(outs_depth, dim=1)
