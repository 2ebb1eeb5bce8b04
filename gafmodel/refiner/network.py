"""The refiner's denoising transformer over cameras x horizon image tokens.

Tokens (dimension ``dim``):

- image tokens: every guidance image (camera c, horizon step s) cut into ``patch x patch`` patches,
  linearly embedded, plus learned patch-position, camera and step embeddings: ``C * S * P`` tokens;
- action tokens: the noisy normalised action of each step (6-d) embedded, plus a step embedding: ``S``;
- one gripper-state token (current opening in [0, 1]) and one diffusion-timestep token (sinusoidal).

Outputs:

- ``D``: ``(B, C, S, h, w, 3)`` per-pixel denoising direction (normalised units: metres divided by the
  translation range) from each image token, unpatchified;
- ``eps``: ``(B, S, 6)`` the noise of each step's action, from the action tokens;
- ``g``: ``(B, S)`` gripper-open logits, from the action tokens.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


def timestep_embedding(t: Tensor, dim: int, max_period: float = 10000.0) -> Tensor:
    """Sinusoidal embeddings ``(B, dim)`` of integer timesteps ``(B,)``."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t.float()[:, None] * freqs[None]
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
    return emb if dim % 2 == 0 else torch.cat([emb, torch.zeros_like(emb[:, :1])], dim=-1)


class RefinerTransformer(nn.Module):
    """``forward(x (B, C, S, in_ch, h, w), noisy_action (B, S, 6), opening (B,), t (B,)) -> (D, eps, g)``."""

    def __init__(
        self,
        in_channels: int,
        n_cameras: int,
        horizon: int,
        image_size: tuple[int, int],
        patch: int = 16,
        dim: int = 128,
        depth: int = 2,
        heads: int = 4,
        mlp_ratio: float = 4.0,
        action_dim: int = 6,
    ) -> None:
        super().__init__()
        h, w = image_size
        if h % patch or w % patch:
            raise ValueError(f"refiner image size {image_size} must be a multiple of the patch {patch}")
        self.patch, self.n_cameras, self.horizon = patch, n_cameras, horizon
        self.grid = (h // patch, w // patch)
        n_patches = self.grid[0] * self.grid[1]
        self.embed = nn.Conv2d(in_channels, dim, kernel_size=patch, stride=patch)
        self.pos = nn.Parameter(torch.zeros(n_patches, dim))
        self.cam = nn.Parameter(torch.zeros(n_cameras, dim))
        self.step = nn.Parameter(torch.zeros(horizon, dim))
        self.type_emb = nn.Parameter(torch.zeros(4, dim))  # image, action, gripper state, timestep
        self.action_in = nn.Linear(action_dim, dim)
        self.state_in = nn.Linear(1, dim)
        self.time_in = nn.Sequential(nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, dim))
        layer = nn.TransformerEncoderLayer(
            dim,
            heads,
            int(dim * mlp_ratio),
            dropout=0.0,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.blocks = nn.TransformerEncoder(layer, depth, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(dim)
        self.d_head = nn.Linear(dim, patch * patch * 3)
        self.eps_head = nn.Linear(dim, action_dim)
        self.g_head = nn.Linear(dim, 1)
        for p in (self.pos, self.cam, self.step, self.type_emb):
            nn.init.normal_(p, std=0.02)
        nn.init.zeros_(self.d_head.weight)
        nn.init.zeros_(self.d_head.bias)

    def forward(
        self, x: Tensor, noisy_action: Tensor, opening: Tensor, t: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        B, C, S, ch, h, w = x.shape
        if self.n_cameras != C or self.horizon != S:
            raise ValueError(
                f"refiner built for {self.n_cameras} cameras x {self.horizon} steps, got {C} x {S}"
            )
        gh, gw = self.grid
        P = gh * gw
        tok = self.embed(x.reshape(B * C * S, ch, h, w)).flatten(2).transpose(1, 2)  # (BCS, P, dim)
        tok = tok.reshape(B, C, S, P, -1)
        tok = (
            tok + self.pos[None, None, None] + self.cam[None, :, None, None] + self.step[None, None, :, None]
        )
        tok = tok.reshape(B, C * S * P, -1) + self.type_emb[0]
        act = self.action_in(noisy_action) + self.step[None] + self.type_emb[1]  # (B, S, dim)
        st = self.state_in(opening.reshape(B, 1, 1).to(x.dtype)) + self.type_emb[2]
        tt = self.time_in(timestep_embedding(t, tok.shape[-1]).to(x.dtype))[:, None] + self.type_emb[3]
        z = self.norm(self.blocks(torch.cat([tok, act, st, tt], dim=1)))
        zi, za = z[:, : C * S * P], z[:, C * S * P : C * S * P + S]
        p = self.patch
        D = self.d_head(zi).reshape(B, C, S, gh, gw, p, p, 3).permute(0, 1, 2, 3, 5, 4, 6, 7)
        D = D.reshape(B, C, S, h, w, 3)
        return D, self.eps_head(za), self.g_head(za)[..., 0]
