"""DPT heads of GAF: Gaussian centres, Gaussian parameters and motion ``delta_mu``.

Every head is a :class:`DPTHead` over the four backbone hook maps (``config.hooks``), in the CroCo /
MASt3R module layout (``act_postprocess.i``, ``scratch.layer{1..4}_rn``, ``scratch.refinenet{1..4}``,
``head.{0,2,4}``) so MASt3R's ``downstream_head{1,2}.dpt.*`` weights map one to one.

Reassembly: hook i is projected by a 1x1 conv then resampled by ``p/4, p/8, p/16, p/32`` (p = patch
size; a transposed conv up, nothing at 1, a strided conv down). Four fusion blocks each upsample by 2,
the head upsamples by 2 more, which lands exactly at the input resolution.

Outputs per pixel (all in the first input camera's frame, OpenCV axes):

- centre head: 3 channels ``v``, ``xyz = v / |v| * expm1(|v|)`` (m).
- motion head: 3 channels, ``delta_mu`` (m), no activation.
- parameter head: ``1 + 7 + 3 (sh + 1)^2`` channels in the order opacity (1), scale (3), quaternion (4,
  **x, y, z, w**, our API's order), colour (3 per SH coefficient); it adds a 7x7 conv of the input RGB
  after its last upsampling. Adapter: ``opacity = sigmoid``, ``scale = min(0.001 softplus, 0.3)``,
  normalised quaternion (with ``config.scale_max_px`` the scales are then kept under that many pixels
  of the source view, :func:`pixel_capped_scales`), colour = sigmoid of (logit of the source pixel's colour when
  ``color_from_pixel``) + the DC coefficient.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gafmodel.config import GafModelConfig
from gafmodel.geometry import invert_transform, matrix_to_quat, quat_multiply


class ResidualConvUnit(nn.Module):
    """``x + conv2(relu(conv1(relu(x))))`` with 3x3 convs."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(dim, dim, 3, padding=1)
        self.conv2 = nn.Conv2d(dim, dim, 3, padding=1)

    def forward(self, x: Tensor) -> Tensor:
        return x + self.conv2(F.relu(self.conv1(F.relu(x))))


class FusionBlock(nn.Module):
    """DPT fusion: ``out_conv(up(rcu2(x + rcu1(skip))))``; upsamples to ``size`` (or by 2)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.resConfUnit1 = ResidualConvUnit(dim)
        self.resConfUnit2 = ResidualConvUnit(dim)
        self.out_conv = nn.Conv2d(dim, dim, 1)

    def forward(self, x: Tensor, skip: Tensor | None = None, size: tuple[int, int] | None = None) -> Tensor:
        if skip is not None:
            x = x + self.resConfUnit1(skip)
        x = self.resConfUnit2(x)
        if size is None:
            size = (x.shape[-2] * 2, x.shape[-1] * 2)
        x = F.interpolate(x, size=size, mode="bilinear", align_corners=True)
        return self.out_conv(x)


class Interpolate(nn.Module):
    """Bilinear upsampling by ``scale`` (no parameters; keeps ``head`` indices as in MASt3R)."""

    def __init__(self, scale: float) -> None:
        super().__init__()
        self.scale = scale

    def forward(self, x: Tensor, size: tuple[int, int] | None = None) -> Tensor:
        if size is None:
            return F.interpolate(x, scale_factor=self.scale, mode="bilinear", align_corners=True)
        return F.interpolate(x, size=size, mode="bilinear", align_corners=True)


def _resample(dim: int, scale: float) -> list[nn.Module]:
    if scale > 1:
        s = int(scale)
        return [nn.ConvTranspose2d(dim, dim, kernel_size=s, stride=s)]
    if scale == 1:
        return []
    stride = round(1 / scale)
    k = 3 if stride == 2 else stride
    return [nn.Conv2d(dim, dim, kernel_size=k, stride=stride, padding=1 if stride == 2 else 0)]


class _Scratch(nn.Module):
    def __init__(self, layer_dims: tuple[int, ...], feature_dim: int) -> None:
        super().__init__()
        for i, d in enumerate(layer_dims, start=1):
            setattr(self, f"layer{i}_rn", nn.Conv2d(d, feature_dim, 3, padding=1, bias=False))
        for i in range(1, 5):
            setattr(self, f"refinenet{i}", FusionBlock(feature_dim))


class DPTHead(nn.Module):
    """Dense prediction head over 4 token maps.

    ``forward(hooks, image_size, extra=None) -> (B', out_channels, H, W)`` where ``hooks`` is a list of
    4 tensors ``(B', P, C_i)`` (``P = (H/p)(W/p)``, row-major) and ``extra`` an optional
    ``(B', extra_dim, H, W)`` image-resolution feature map added after the last upsampling.
    """

    def __init__(
        self,
        config: GafModelConfig,
        out_channels: int,
        extra_channels: int = 0,
        extra_kernel: int = 7,
    ) -> None:
        super().__init__()
        c = config
        f = c.dpt_feature_dim
        self.patch_size = c.patch_size
        self.act_postprocess = nn.ModuleList(
            [
                nn.Sequential(nn.Conv2d(hd, ld, 1), *_resample(ld, s))
                for hd, ld, s in zip(c.hook_dims, c.dpt_layer_dims, c.dpt_scales, strict=True)
            ]
        )
        self.scratch = _Scratch(c.dpt_layer_dims, f)
        self.head = nn.Sequential(
            nn.Conv2d(f, f // 2, 3, padding=1),
            Interpolate(2.0),
            nn.Conv2d(f // 2, c.dpt_last_dim, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(c.dpt_last_dim, out_channels, 1),
        )
        self.extra_conv = (
            nn.Sequential(nn.Conv2d(extra_channels, f // 2, extra_kernel, padding=extra_kernel // 2), nn.ReLU())
            if extra_channels
            else None
        )

    def forward(self, hooks: list[Tensor], image_size: tuple[int, int], extra: Tensor | None = None) -> Tensor:
        H, W = image_size
        gh, gw = H // self.patch_size, W // self.patch_size
        maps = []
        for i, tokens in enumerate(hooks):
            x = tokens.transpose(1, 2).reshape(tokens.shape[0], tokens.shape[2], gh, gw)
            maps.append(self.act_postprocess[i](x))
        s = self.scratch
        l1, l2, l3, l4 = (
            s.layer1_rn(maps[0]),
            s.layer2_rn(maps[1]),
            s.layer3_rn(maps[2]),
            s.layer4_rn(maps[3]),
        )
        path = s.refinenet4(l4, size=l3.shape[-2:])
        path = s.refinenet3(path, l3, size=l2.shape[-2:])
        path = s.refinenet2(path, l2, size=l1.shape[-2:])
        path = s.refinenet1(path, l1)
        x = self.head[0](path)
        x = self.head[1](x, size=(H, W))
        if self.extra_conv is not None and extra is not None:
            x = x + self.extra_conv(extra)
        x = self.head[3](self.head[2](x))
        return self.head[4](x)


def pixel_rays(K: Tensor, height: int, width: int) -> Tensor:
    """Unit ray directions ``(..., 3, H, W)`` of every pixel centre, ``K^-1 [u, v, 1]`` normalised."""
    v, u = torch.meshgrid(
        torch.arange(height, dtype=K.dtype, device=K.device),
        torch.arange(width, dtype=K.dtype, device=K.device),
        indexing="ij",
    )
    pix = torch.stack([u, v, torch.ones_like(u)], dim=0).reshape(3, -1)
    rays = torch.linalg.solve(K, pix.expand(*K.shape[:-2], 3, height * width))
    rays = rays / rays.norm(dim=-2, keepdim=True)
    return rays.reshape(*K.shape[:-2], 3, height, width)


def centres_from_raw(v: Tensor, dim: int = 1) -> Tensor:
    """``xyz = v / |v| * expm1(|v|)`` along ``dim`` (MASt3R's 'exp' depth mode)."""
    d = v.norm(dim=dim, keepdim=True).clamp_min(1e-8)
    return v / d * torch.expm1(d)


@dataclass
class HeadOutputs:
    """Per-pixel Gaussian parameters, ``(B, V, H, W, C)`` each, camera-1 frame (m)."""

    means: Tensor
    delta_means: Tensor
    quats: Tensor
    scales: Tensor
    opacities: Tensor
    colors: Tensor
    sh: Tensor | None
    gripper_weight: Tensor | None = None  # (B, V, H, W) in [0, 1], with a gripper token only


def pixel_capped_scales(scales: Tensor, depth: Tensor, K: Tensor, max_px: float) -> Tensor:
    """``cap * tanh(scales / cap)`` with ``cap = max_px * depth / f_x``: Gaussian std devs (m) kept under
    ``max_px`` pixels of their source view (smoothly, the gradient never vanishes below the cap).

    ``scales (B, V, 3, H, W)`` m, ``depth (B, V, 1, H, W)`` the centres' z (m) in the frame the centre
    head predicts them in (each view's own camera with ``view_pose_head``, else camera 1's, which is
    then an approximation for views 2..V), ``K (B, V, 3, 3)``.
    """
    f = K[:, :, 0, 0].to(scales.dtype)[:, :, None, None, None]
    cap = max_px * depth.clamp_min(0.01) / f
    return cap * torch.tanh(scales / cap)


#: Input views that can carry a plane prior (:meth:`GaussianHeads.set_plane_prior`).
MAX_PRIOR_VIEWS = 8
#: Starting logit of the gripper weight (sigmoid 0.05): the dense motion dominates until it is learnt.
GRIPPER_WEIGHT_INIT_LOGIT = -3.0


def plane_depth(rays: Tensor, planes: Tensor, far: float) -> Tensor:
    """Distance (m) along unit ``rays (..., V, 3, H, W)`` to ``planes (V, 4)`` (``n . X = d``, own frames).

    Rays that miss their plane (parallel, or the plane behind the camera) and views without a plane
    (all-zero row) get ``far``; hits are capped at ``far`` too. Returns ``(..., V, 1, H, W)``.
    """
    n, d = planes[:, :3, None, None], planes[:, 3, None, None]
    cos = (rays * n).sum(-3)  # (..., V, H, W)
    t = d / torch.where(cos.abs() > 1e-6, cos, torch.ones_like(cos))
    ok = (cos.abs() > 1e-6) & (t > 0) & (planes[:, :3].abs().sum(1) > 0)[:, None, None]
    return torch.where(ok, t.clamp(max=far), torch.full_like(t, far)).unsqueeze(-3)


class GaussianHeads(nn.Module):
    """Centre, motion and parameter heads (one set, or one for view 1 and one for the others).

    ``forward(hooks (list of (B, V, P, C_i)), images (B, V, 3, H, W), K (B, V, 3, 3)) -> HeadOutputs``.

    With ``config.center_ray_skip`` the centre head's raw output gets ``A @ ray`` added (``A`` a learned
    3x3, :attr:`ray_skip`, initialised to ``log1p(init_depth) I``), so that at initialisation every
    view's Gaussians sit ``init_depth`` metres along its own pixel rays; the network learns the rest.
    With a plane prior (:meth:`set_plane_prior`, e.g. the table top) that term is scaled per pixel so
    that the start is the plane instead: ``log1p(t) / log1p(init_depth) * A @ ray``, ``t`` the ray's
    distance to the plane.
    """

    def __init__(self, config: GafModelConfig) -> None:
        super().__init__()
        self.config = c = config
        n_sets = 2 if c.separate_view_heads else 1

        def heads(name: str, out_channels: int) -> nn.ModuleList:
            extra = 3 if name in c.image_skip_heads else 0
            return nn.ModuleList(
                [DPTHead(c, out_channels, extra_channels=extra, extra_kernel=7) for _ in range(n_sets)]
            )

        self.center_heads = heads("centres", 3)
        # With a gripper token, a fourth channel: the logit of each pixel's gripper weight.
        self.motion_heads = heads("motion", 3 if c.gripper_token == "off" else 4)
        self.param_heads = heads("params", c.gaussian_param_channels)
        self.ray_skip = nn.Parameter(torch.eye(3) * math.log1p(c.init_depth)) if c.center_ray_skip else None
        if c.center_ray_skip:
            # Per input view: a plane ``n . X = d`` in that view's own camera frame (n unit, d in m), or
            # zeros for none. Set by :meth:`set_plane_prior`; saved with the weights.
            self.register_buffer("plane_prior", torch.zeros(MAX_PRIOR_VIEWS, 4))
            # The depth (m) that ray_skip was started at (log1p(depth) I), and whether scene priors
            # were set (:meth:`gafmodel.world_model.GaussianActionField.set_scene_priors`).
            self.register_buffer("prior_depth", torch.tensor(float(c.init_depth)))
            self.register_buffer("priors_set", torch.tensor(0.0))
        self.view_pose = (
            nn.Sequential(nn.Linear(c.dec_dim, c.dec_dim), nn.GELU(), nn.Linear(c.dec_dim, 9))
            if c.view_pose_head
            else None
        )
        self._init_last_layers()

    def _init_last_layers(self) -> None:
        c = self.config
        for h in self.center_heads:
            last: nn.Conv2d = h.head[4]
            last.weight.data.mul_(0.1)
            last.bias.data.zero_()
            if self.ray_skip is None:
                last.bias.data[2] = math.log1p(c.init_depth)
        if self.view_pose is not None:
            last_lin: nn.Linear = self.view_pose[2]
            nn.init.zeros_(last_lin.weight)
            nn.init.zeros_(last_lin.bias)
        for h in self.motion_heads:
            last = h.head[4]
            nn.init.normal_(last.weight, std=c.motion_init_std)
            last.bias.data.zero_()
            if c.gripper_token != "off":
                last.bias.data[3] = GRIPPER_WEIGHT_INIT_LOGIT
        for h in self.param_heads:
            last = h.head[4]
            last.weight.data.mul_(0.1)
            b = last.bias.data
            b.zero_()
            b[0] = math.log(c.init_opacity / (1 - c.init_opacity))
            b[1:4] = c.scale_bias()
            b[7] = 1.0  # quaternion w: start at identity

    def _run(self, heads: nn.ModuleList, hooks: list[Tensor], size: tuple[int, int], extra: Tensor | None) -> Tensor:
        """Apply ``heads[0]`` to view 1 and ``heads[-1]`` to the others; returns ``(B, V, C, H, W)``."""
        B, V = hooks[0].shape[:2]
        if len(heads) == 1:
            flat = [h.reshape(B * V, *h.shape[2:]) for h in hooks]
            ex = None if extra is None else extra.reshape(B * V, *extra.shape[2:])
            out = heads[0](flat, size, ex)
            return out.reshape(B, V, *out.shape[1:])
        first = heads[0]([h[:, 0] for h in hooks], size, None if extra is None else extra[:, 0])
        rest = heads[1](
            [h[:, 1:].reshape(B * (V - 1), *h.shape[2:]) for h in hooks],
            size,
            None if extra is None else extra[:, 1:].reshape(B * (V - 1), *extra.shape[2:]),
        )
        return torch.cat([first[:, None], rest.reshape(B, V - 1, *rest.shape[1:])], dim=1)

    def forward(self, hooks: list[Tensor], images: Tensor, K: Tensor) -> HeadOutputs:
        c = self.config
        B, V, _, H, W = images.shape
        rgb = images * 2.0 - 1.0
        with_rgb = c.image_skip_heads
        v = self._run(self.center_heads, hooks, (H, W), rgb if "centres" in with_rgb else None)  # (B, V, 3, H, W)
        if self.ray_skip is not None:
            rays = pixel_rays(K.to(v.dtype), H, W)  # (B, V, 3, H, W)
            along = torch.einsum("ij,bvjhw->bvihw", self.ray_skip, rays)
            planes = self.plane_prior[:V].to(v.dtype)
            if bool(planes.any()):
                d0 = float(self.prior_depth)
                t = plane_depth(rays, planes, 3.0 * d0)  # (B, V, 1, H, W)
                along = along * (torch.log1p(t) / math.log1p(d0))
            v = v + along
        means = centres_from_raw(v, dim=2)
        delta = self._run(self.motion_heads, hooks, (H, W), rgb if "motion" in with_rgb else None)
        gripper_weight = None
        if delta.shape[2] == 4:
            gripper_weight = torch.sigmoid(delta[:, :, 3])  # (B, V, H, W)
            delta = delta[:, :, :3]
        raw = self._run(self.param_heads, hooks, (H, W), rgb if "params" in with_rgb else None)

        def last(x: Tensor) -> Tensor:  # (B, V, C, H, W) -> (B, V, H, W, C)
            return x.permute(0, 1, 3, 4, 2)

        opacities = torch.sigmoid(raw[:, :, 0])
        scales = (c.scale_factor * F.softplus(raw[:, :, 1:4])).clamp(max=c.scale_max)
        if c.scale_max_px > 0:
            scales = pixel_capped_scales(scales, means[:, :, 2:3], K, c.scale_max_px)
        quats = F.normalize(raw[:, :, 4:8], dim=2, eps=1e-8)
        if self.view_pose is not None and V > 1:
            means, delta, quats = self._apply_view_poses(hooks[-1], means, delta, quats)
        n_coef = (c.sh_degree + 1) ** 2
        col = raw[:, :, 8:].reshape(B, V, 3, n_coef, H, W)
        dc = col[:, :, :, 0]
        if c.color_from_pixel:
            dc = dc + torch.logit(images.clamp(0.01, 0.99))
        colors = torch.sigmoid(dc)
        sh = None
        if c.sh_degree > 0:
            sh = torch.cat([dc[:, :, :, None], col[:, :, :, 1:]], dim=3).permute(0, 1, 4, 5, 2, 3)
        return HeadOutputs(
            means=last(means),
            delta_means=last(delta),
            quats=last(quats),
            scales=last(scales),
            opacities=opacities,
            colors=last(colors),
            sh=sh,  # (B, V, H, W, 3, (sh+1)^2) colour logits per SH coefficient
            gripper_weight=gripper_weight,
        )

    @torch.no_grad()
    def set_view_pose_prior(self, T_cam1_from_cam2: Tensor) -> None:
        """Start the pose head at a known rig pose ``T_cam1_from_cam2 (4, 4)`` (its output bias).

        For training from scratch on a fixed rig (the role MASt3R's weights play in the paper): the
        head still predicts the pose from the images; only its starting point is the rig's.
        """
        if self.view_pose is None:
            raise ValueError("the model has no view pose head (config.view_pose_head=False)")
        T = T_cam1_from_cam2.to(torch.float32)
        bias = self.view_pose[2].bias
        bias[0:3] = T[:3, 0] - torch.tensor([1.0, 0.0, 0.0])
        bias[3:6] = T[:3, 1] - torch.tensor([0.0, 1.0, 0.0])
        bias[6:9] = T[:3, 3]

    @torch.no_grad()
    def set_depth_prior(self, depth: float) -> None:
        """Start every view's centres ``depth`` m along its rays (``ray_skip = log1p(depth) I``)."""
        if self.ray_skip is None:
            raise ValueError("the model has no ray skip (config.center_ray_skip=False): no depth prior")
        if not 0 < depth < 100:
            raise ValueError(f"depth prior must be in (0, 100) m, got {depth}")
        self.ray_skip.copy_(torch.eye(3) * math.log1p(depth))
        self.prior_depth.fill_(depth)

    @torch.no_grad()
    def set_plane_prior(
        self, T_cam_from_world: Tensor, normal: tuple[float, float, float] = (0.0, 0.0, 1.0), height: float = 0.0
    ) -> None:
        """Start every input view's centres on the world plane ``normal . X = height`` (e.g. a table top).

        ``T_cam_from_world (V, 4, 4)`` are the input cameras' extrinsics (a fixed rig). Like the rig prior,
        this only sets the starting point for training from scratch: the network still predicts depth.
        """
        if self.ray_skip is None:
            raise ValueError("the model has no ray skip (config.center_ray_skip=False): no plane prior")
        T = T_cam_from_world.detach().double().cpu()
        if T.dim() != 3 or T.shape[1:] != (4, 4) or not 1 <= T.shape[0] <= MAX_PRIOR_VIEWS:
            raise ValueError(f"T_cam_from_world must be (V, 4, 4) with V <= {MAX_PRIOR_VIEWS}, got {tuple(T.shape)}")
        n_w = torch.tensor(normal, dtype=torch.float64)
        n_w = n_w / n_w.norm()
        centres = invert_transform(T)[:, :3, 3]  # camera centres in the world
        n_c = T[:, :3, :3] @ n_w  # (V, 3)
        d_c = height - centres @ n_w  # (V,)
        self.plane_prior.zero_()
        self.plane_prior[: T.shape[0]] = torch.cat([n_c, d_c[:, None]], 1).to(self.plane_prior)

    def view_poses(self, last_tokens: Tensor) -> Tensor:
        """``T_cam1_from_camv (B, V, 4, 4)`` from the last decoder tokens ``(B, V, P, D)``; view 1: I."""
        assert self.view_pose is not None
        B, V = last_tokens.shape[:2]
        raw = self.view_pose(last_tokens[:, 1:].mean(2))  # (B, V-1, 9)
        eye = torch.eye(3, dtype=raw.dtype, device=raw.device)
        a = F.normalize(eye[:, 0] + raw[..., 0:3], dim=-1)
        b = eye[:, 1] + raw[..., 3:6]
        b = F.normalize(b - (a * b).sum(-1, keepdim=True) * a, dim=-1)
        R = torch.stack([a, b, torch.linalg.cross(a, b)], dim=-1)  # columns
        top = torch.cat([R, raw[..., 6:9, None]], dim=-1)
        bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=raw.dtype, device=raw.device).expand(B, V - 1, 1, 4)
        T = torch.cat([top, bottom], dim=-2)
        return torch.cat([torch.eye(4, dtype=raw.dtype, device=raw.device).expand(B, 1, 4, 4), T], dim=1)

    def _apply_view_poses(
        self, last_tokens: Tensor, means: Tensor, delta: Tensor, quats: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Move views 2..V from their own frames into camera 1's (tensors ``(B, V, C, H, W)``)."""
        T = self.view_poses(last_tokens)  # (B, V, 4, 4)
        R, t = T[..., :3, :3], T[..., :3, 3]
        means = torch.einsum("bvij,bvjhw->bvihw", R, means) + t[..., None, None]
        delta = torch.einsum("bvij,bvjhw->bvihw", R, delta)
        q = matrix_to_quat(R)[..., None, None].expand(*quats.shape[:2], 4, *quats.shape[3:])
        quats = quat_multiply(q.movedim(2, -1), quats.movedim(2, -1)).movedim(-1, 2)
        return means, delta, quats
