"""The gripper token: the gripper's motion over dt as one rigid transform (an extension of GAF).

Not in the paper, where every Gaussian's motion ``delta_mu`` comes from the dense motion head. Measured
on held-out push_button episodes (``docs/benchmarks.md``), dense ``delta_mu`` trained with the gripper
flow term still predicted almost no motion: the motion of about 2 % of the pixels must be read off an
8 x 8 token grid per view. Issue 13 names the alternative tried here, one SE(3) per sample:

- :class:`GripperMotionHead`: one learned query attends over every input view's last decoder tokens
  (keys carry a fixed 2D sin-cos embedding of the token's patch and a learned view embedding). With
  ``gripper_token="images+state"`` the query also embeds the current end-effector pose in camera 1's
  frame (``T_cam0_from_ee``: position, first two rotation columns) and the opening: the robot's own
  proprioception, which every LeRobot policy reads. ``"images"`` uses the images only (an ablation).
  Outputs: the end effector's translation (m) and rotation vector (rad, about its own origin) over dt,
  in camera 1's frame, and the opening at t + dt in [0, 1] (a sigmoid; the world model turns it into
  the change from the current opening). The opening is predicted, not its change: a gripper command
  changes in a few pairs per episode (push_button closes its gripper in 1 pair of 26), and a regression
  on the change learnt "no change" there (-0.016 where the demos close by -1, so the init action never
  closed the gripper); the future opening itself is nearly constant and learnt at once.
- :class:`CameraTokenEncoder`: with ``GafModelConfig.token_cameras`` (e.g. the wrist camera), a small
  trainable conv net turns each of those images into keys on the same patch grid, with their own view
  embedding. First tried as the frozen ViT encoder's tokens of that view: the fitted head's frame-0
  prediction was then the same on every push_button demo (std below 0.1 mm against 78 mm true), as it
  was with the static views alone (``docs/benchmarks.md``).
- :func:`rigid_motion`: those outputs as ``T_motion (B, 4, 4)``, the motion of any point rigidly
  attached to the hand, ``x -> R (x - p) + p + d``, ``p`` the end-effector origin in cam0.
- :func:`blend_gripper_motion`: each Gaussian's motion becomes ``(1 - w) delta_mu + w (M mu - mu)``,
  ``w`` in [0, 1] a per-pixel gripper weight from the motion head's fourth channel (supervised by the
  gripper mask, :func:`gafmodel.motion_supervision.gripper_token_losses`). The init action's Kabsch fit
  on the hand's Gaussians then returns ``M`` where ``w`` = 1.

Frames: camera 1's (cam0, OpenCV axes, m), the frame of every Gaussian.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gafmodel.config import GafModelConfig
from gafmodel.geometry import make_transform, rotvec_to_matrix

#: Output scales: a raw unit is this much translation (m) and rotation (rad); the push_button motion
#: over dt = 8 frames is about 0.1 m and 0.05 rad.
TRANSLATION_SCALE = 0.1
ROTATION_SCALE = 0.1
#: The future opening is ``sigmoid(OPENING_LOGIT_SCALE * raw)``: a raw unit is a logit of 4 (98 %).
OPENING_LOGIT_SCALE = 4.0
GRIPPER_TOKEN_MODES = ("off", "images", "images+state")
#: Width of the state features: position (3), the first two rotation columns (6), opening (1).
STATE_DIM = 10


def state_features(T_cam0_from_ee: Tensor, opening: Tensor) -> Tensor:
    """``(B, 10)``: end-effector position in cam0 (m), its first two rotation columns, opening [0, 1]."""
    R, p = T_cam0_from_ee[:, :3, :3], T_cam0_from_ee[:, :3, 3]
    return torch.cat([p, R[:, :, 0], R[:, :, 1], opening[:, None].to(p.dtype)], dim=-1)


def patch_embedding_2d(hp: int, wp: int, dim: int, device: torch.device, dtype: torch.dtype) -> Tensor:
    """Fixed sin-cos embedding ``(hp * wp, dim)`` of a patch grid (row-major); half the channels per axis."""
    quarter = dim // 4
    freqs = torch.exp(-math.log(100.0) * torch.arange(quarter, device=device, dtype=dtype) / max(quarter, 1))
    rows = torch.arange(hp, device=device, dtype=dtype)[:, None].expand(hp, wp).reshape(-1, 1) * freqs
    cols = torch.arange(wp, device=device, dtype=dtype)[None, :].expand(hp, wp).reshape(-1, 1) * freqs
    emb = torch.cat([rows.sin(), rows.cos(), cols.sin(), cols.cos()], dim=-1)
    return F.pad(emb, (0, dim - emb.shape[-1]))


class CameraTokenEncoder(nn.Module):
    """``forward(images (B, Vt, 3, H, W) in [0, 1], grid (hp, wp)) -> (B, Vt, hp * wp, dim)``: each image
    area-resampled to ``(8 hp, 8 wp)`` and three stride-2 convs (GELU) down to the patch grid."""

    def __init__(self, dim: int, width: int = 32) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(3, width, 5, stride=2, padding=2), nn.GELU(),
            nn.Conv2d(width, 2 * width, 3, stride=2, padding=1), nn.GELU(),
            nn.Conv2d(2 * width, 2 * width, 3, stride=2, padding=1), nn.GELU(),
            nn.Conv2d(2 * width, dim, 1),
        )  # fmt: skip

    def forward(self, images: Tensor, grid: tuple[int, int]) -> Tensor:
        B, Vt, _, H, W = images.shape
        x = images.reshape(B * Vt, 3, H, W).to(self.net[0].weight.dtype) * 2.0 - 1.0
        x = self.net(F.interpolate(x, size=(8 * grid[0], 8 * grid[1]), mode="area"))
        return x.flatten(2).transpose(1, 2).reshape(B, Vt, grid[0] * grid[1], -1)


class GripperMotionHead(nn.Module):
    """``forward(tokens (B, V, P, D), grid (hp, wp), T_cam0_from_ee (B, 4, 4) | None, opening (B,) | None,
    token_images (B, Vt, 3, H, W) | None) -> (translation (B, 3) m, rotvec (B, 3) rad, opening_next (B,)
    in [0, 1])``, all in cam0; ``token_images`` are the ``config.token_cameras``' images, in [0, 1]."""

    def __init__(self, config: GafModelConfig, max_views: int = 8) -> None:
        super().__init__()
        if config.gripper_token not in GRIPPER_TOKEN_MODES[1:]:
            raise ValueError(f"gripper_token must be one of {GRIPPER_TOKEN_MODES[1:]}, got {config.gripper_token!r}")
        D = config.dec_dim
        self.use_state = config.gripper_token == "images+state"
        self.query = nn.Parameter(torch.zeros(D))
        self.view_embed = nn.Parameter(torch.zeros(max_views, D))
        self.state_embed = (
            nn.Sequential(nn.Linear(STATE_DIM, D), nn.GELU(), nn.Linear(D, D)) if self.use_state else None
        )
        self.n_token_cameras = len(config.token_cameras)
        self.camera_encoder = CameraTokenEncoder(D) if self.n_token_cameras else None
        self.norm = nn.LayerNorm(D)
        self.attn = nn.MultiheadAttention(D, config.dec_heads, batch_first=True)
        hidden = 2 * D
        in_dim = D + (STATE_DIM if self.use_state else 0)
        self.mlp = nn.Sequential(nn.Linear(in_dim, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU(),
                                 nn.Linear(hidden, 7))  # fmt: skip
        nn.init.zeros_(self.mlp[-1].weight)  # starts at "no motion"
        nn.init.zeros_(self.mlp[-1].bias)

    def forward(
        self,
        tokens: Tensor,
        grid: tuple[int, int],
        T_cam0_from_ee: Tensor | None = None,
        opening: Tensor | None = None,
        token_images: Tensor | None = None,
    ) -> tuple[Tensor, Tensor, Tensor]:
        B, V, P, D = tokens.shape
        if self.camera_encoder is not None:
            Vt = self.n_token_cameras
            if token_images is None or token_images.dim() != 5 or tuple(token_images.shape[:3]) != (B, Vt, 3):
                got = None if token_images is None else tuple(token_images.shape)
                raise ValueError(f"this gripper token reads {Vt} token camera(s): pass token_images "
                                 f"(B, {Vt}, 3, H, W), got {got}")  # fmt: skip
            tokens = torch.cat([tokens, self.camera_encoder(token_images, grid).to(tokens.dtype)], dim=1)
            V = V + Vt
        n_max = self.view_embed.shape[0]
        if n_max < V:
            raise ValueError(f"the gripper token supports at most {n_max} views, got {V}")
        pos = patch_embedding_2d(grid[0], grid[1], D, tokens.device, tokens.dtype)
        if pos.shape[0] != P:
            raise ValueError(f"token grid {grid} does not match {P} tokens per view")
        keys = self.norm(tokens) + pos[None, None] + self.view_embed[:V, None].to(tokens.dtype)
        keys = keys.reshape(B, V * P, D)
        q = self.query.to(tokens.dtype).expand(B, 1, D)
        feats = None
        if self.use_state:
            if T_cam0_from_ee is None or opening is None:
                raise ValueError(
                    "gripper_token='images+state' needs T_cam0_from_ee (B, 4, 4) and opening (B,): pass the "
                    "current end-effector pose in camera 1's frame"
                )
            feats = state_features(T_cam0_from_ee.to(tokens.dtype), opening.to(tokens.dtype))
            assert self.state_embed is not None
            q = q + self.state_embed(feats)[:, None]
        pooled, _ = self.attn(q, keys, keys, need_weights=False)
        x = pooled[:, 0] if feats is None else torch.cat([pooled[:, 0], feats], dim=-1)
        raw = self.mlp(x)
        opening_next = torch.sigmoid(raw[:, 6] * OPENING_LOGIT_SCALE)
        return raw[:, 0:3] * TRANSLATION_SCALE, raw[:, 3:6] * ROTATION_SCALE, opening_next


def rigid_motion(translation: Tensor, rotvec: Tensor, origin: Tensor | None) -> Tensor:
    """``T_motion (B, 4, 4)``: ``x -> R (x - p) + p + d`` for ``d = translation (B, 3)``, ``R`` from
    ``rotvec (B, 3)``, ``p = origin (B, 3)`` (the end-effector origin in the same frame; None: 0)."""
    R = rotvec_to_matrix(rotvec)
    p = torch.zeros_like(translation) if origin is None else origin.to(translation.dtype)
    t = p + translation - (R @ p[..., None])[..., 0]
    return make_transform(R, t)


def blend_gripper_motion(means: Tensor, delta_means: Tensor, weight: Tensor, T_motion: Tensor) -> Tensor:
    """``(1 - w) delta_mu + w (M mu - mu)`` ``(B, N, 3)``; ``weight (B, N)`` in [0, 1], ``mu`` detached."""
    mu = means.detach()
    T = T_motion.to(mu.dtype)
    rigid = mu @ T[:, :3, :3].transpose(-1, -2) + T[:, None, :3, 3] - mu
    w = weight[..., None].to(mu.dtype)
    return (1 - w) * delta_means + w * rigid
