"""The GAF backbone in the MASt3R / CroCo layout: ViT encoder and a two-stack cross-view decoder.

Module and parameter names follow MASt3R's checkpoint (``patch_embed.proj``, ``enc_blocks.i``,
``enc_norm``, ``decoder_embed``, ``dec_blocks.i`` for view 1, ``dec_blocks2.i`` for the other views,
``dec_norm``) so :func:`gafmodel.mast3r.load_mast3r` maps keys one to one.

Shapes: images ``(B, V, 3, H, W)`` in [0, 1] (normalised here to [-1, 1] as MASt3R expects), K
``(B, V, 3, 3)`` pixels. Each view is a sequence of ``P = (H/p) * (W/p)`` patch tokens (row-major),
followed by one intrinsics token when enabled. The encoder runs per view with shared weights; every
decoder block does self-attention, cross-attention to the concatenated tokens of ALL other views,
then an MLP. Positions: 2D RoPE on q and k (first half of each head's channels rotated by the patch
row, second half by the column). The intrinsics token sits at position ``(H/p, 0)``, the row below the
grid, and is dropped from every output the heads see.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gafmodel.config import GafModelConfig


class RoPE2D(nn.Module):
    """2D rotary position embedding with base ``freq`` (no parameters).

    Applied to ``x (B, heads, N, D)`` with integer positions ``pos (B, N, 2)`` as (row, col): channels
    ``[:D/2]`` rotate with the row, ``[D/2:]`` with the column, each half in rotate-half form with
    inverse frequencies ``freq ** (-2i / (D/2))``.
    """

    def __init__(self, freq: float = 100.0) -> None:
        super().__init__()
        self.freq = freq

    def _rope1d(self, x: Tensor, pos: Tensor) -> Tensor:
        d = x.shape[-1]
        inv = 1.0 / (self.freq ** (torch.arange(0, d, 2, device=x.device, dtype=torch.float32) / d))
        ang = pos.to(torch.float32)[..., None] * inv  # (B, N, d/2)
        ang = torch.cat([ang, ang], dim=-1)[:, None]  # (B, 1, N, d)
        cos, sin = ang.cos().to(x.dtype), ang.sin().to(x.dtype)
        x1, x2 = x[..., : d // 2], x[..., d // 2 :]
        return x * cos + torch.cat([-x2, x1], dim=-1) * sin

    def forward(self, x: Tensor, pos: Tensor) -> Tensor:
        half = x.shape[-1] // 2
        return torch.cat(
            [self._rope1d(x[..., :half], pos[..., 0]), self._rope1d(x[..., half:], pos[..., 1])], -1
        )


class Mlp(nn.Module):
    """``fc1 -> GELU -> fc2``."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class Attention(nn.Module):
    """Multi-head self-attention with a fused ``qkv`` projection and RoPE on q and k."""

    def __init__(self, dim: int, heads: int, rope: RoPE2D) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.rope = rope

    def forward(self, x: Tensor, pos: Tensor) -> Tensor:
        B, N, C = x.shape
        q, k, v = self.qkv(x).reshape(B, N, 3, self.heads, C // self.heads).permute(2, 0, 3, 1, 4)
        q, k = self.rope(q, pos), self.rope(k, pos)
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(B, N, C))


class CrossAttention(nn.Module):
    """Multi-head cross-attention (``projq``, ``projk``, ``projv``, ``proj``) with RoPE on q and k."""

    def __init__(self, dim: int, heads: int, rope: RoPE2D) -> None:
        super().__init__()
        self.heads = heads
        self.projq = nn.Linear(dim, dim)
        self.projk = nn.Linear(dim, dim)
        self.projv = nn.Linear(dim, dim)
        self.proj = nn.Linear(dim, dim)
        self.rope = rope

    def forward(self, x: Tensor, y: Tensor, xpos: Tensor, ypos: Tensor) -> Tensor:
        B, N, C = x.shape
        M = y.shape[1]
        h, d = self.heads, C // self.heads
        q = self.projq(x).reshape(B, N, h, d).transpose(1, 2)
        k = self.projk(y).reshape(B, M, h, d).transpose(1, 2)
        v = self.projv(y).reshape(B, M, h, d).transpose(1, 2)
        q, k = self.rope(q, xpos), self.rope(k, ypos)
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(B, N, C))


class EncoderBlock(nn.Module):
    """Pre-norm ViT block: ``x + attn(norm1(x))``, ``x + mlp(norm2(x))``."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float, rope: RoPE2D) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = Attention(dim, heads, rope)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))

    def forward(self, x: Tensor, pos: Tensor) -> Tensor:
        x = x + self.attn(self.norm1(x), pos)
        return x + self.mlp(self.norm2(x))


class DecoderBlock(nn.Module):
    """CroCo decoder block: self-attention, cross-attention to ``y`` (normalised by ``norm_y``), MLP."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float, rope: RoPE2D) -> None:
        super().__init__()
        # Same first layers as EncoderBlock on purpose: CroCo's names; this creation order fixes the init.
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = Attention(dim, heads, rope)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.norm_y = nn.LayerNorm(dim, eps=1e-6)
        self.cross_attn = CrossAttention(dim, heads, rope)
        self.norm3 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))

    def forward(self, x: Tensor, y: Tensor, xpos: Tensor, ypos: Tensor) -> Tensor:
        x = x + self.attn(self.norm1(x), xpos)
        y_ = self.norm_y(y)
        x = x + self.cross_attn(self.norm2(x), y_, xpos, ypos)
        return x + self.mlp(self.norm3(x))


class PatchEmbed(nn.Module):
    """``p x p`` stride-``p`` convolution: ``(B, 3, H, W) -> (B, (H/p)(W/p), dim)`` row-major."""

    def __init__(self, patch_size: int, dim: int) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.proj = nn.Conv2d(3, dim, patch_size, stride=patch_size)

    def forward(self, x: Tensor) -> Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)


def normalize_K(K: Tensor, height: int, width: int) -> Tensor:
    """K ``(..., 3, 3)`` with row 0 divided by W and row 1 by H (resolution-free intrinsics)."""
    scale = torch.tensor([1.0 / width, 1.0 / height, 1.0], dtype=K.dtype, device=K.device)
    return K * scale[:, None]


class Backbone(nn.Module):
    """ViT encoder + cross-view decoder; returns the hook features of every view.

    ``forward(images (B, V, 3, H, W), K (B, V, 3, 3)) -> list`` of 4 tensors ``(B, V, P, C_i)``: the
    features at ``config.hooks`` (0 = encoder output, C = enc_dim; i >= 1 = decoder block i output,
    C = dec_dim; the last one after ``dec_norm``), intrinsics token dropped.
    """

    def __init__(self, config: GafModelConfig) -> None:
        super().__init__()
        c = config
        self.config = c
        self.rope = RoPE2D(c.rope_freq)
        self.patch_embed = PatchEmbed(c.patch_size, c.enc_dim)
        self.intrinsics_embed = nn.Linear(9, c.enc_dim) if c.intrinsics_token else None
        self.enc_blocks = nn.ModuleList(
            [EncoderBlock(c.enc_dim, c.enc_heads, c.mlp_ratio, self.rope) for _ in range(c.enc_depth)]
        )
        self.enc_norm = nn.LayerNorm(c.enc_dim, eps=1e-6)
        self.decoder_embed = nn.Linear(c.enc_dim, c.dec_dim)
        self.dec_blocks = nn.ModuleList(
            [DecoderBlock(c.dec_dim, c.dec_heads, c.mlp_ratio, self.rope) for _ in range(c.dec_depth)]
        )
        self.dec_blocks2 = nn.ModuleList(
            [DecoderBlock(c.dec_dim, c.dec_heads, c.mlp_ratio, self.rope) for _ in range(c.dec_depth)]
        )
        self.dec_norm = nn.LayerNorm(c.dec_dim, eps=1e-6)
        self.apply(_init_weights)

    def positions(self, hp: int, wp: int, batch: int, device: torch.device) -> Tensor:
        """Token positions ``(batch, P [+1], 2)`` (row, col); the intrinsics token at ``(hp, 0)``."""
        rows = torch.arange(hp, device=device).repeat_interleave(wp)
        cols = torch.arange(wp, device=device).repeat(hp)
        pos = torch.stack([rows, cols], dim=-1)
        if self.intrinsics_embed is not None:
            pos = torch.cat([pos, torch.tensor([[hp, 0]], device=device)], dim=0)
        return pos[None].expand(batch, -1, -1)

    def encode(self, images: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
        """Encoder tokens ``(B, V, T, enc_dim)`` (after ``enc_norm``) and positions ``(B*V, T, 2)``."""
        B, V, _, H, W = images.shape
        p = self.config.patch_size
        if H % p or W % p:
            raise ValueError(f"image size {H}x{W} is not a multiple of the patch size {p}")
        x = self.patch_embed(images.reshape(B * V, 3, H, W) * 2.0 - 1.0)
        if self.intrinsics_embed is not None:
            k_tok = self.intrinsics_embed(normalize_K(K, H, W).reshape(B * V, 9).to(x.dtype))
            x = torch.cat([x, k_tok[:, None]], dim=1)
        pos = self.positions(H // p, W // p, B * V, images.device)
        for blk in self.enc_blocks:
            x = blk(x, pos)
        x = self.enc_norm(x)
        return x.reshape(B, V, *x.shape[1:]), pos

    def decode(self, enc: Tensor, pos: Tensor) -> list[Tensor]:
        """All decoder outputs: ``[enc, block 1, ..., block L (dec_norm'ed)]``, each ``(B, V, T, C)``."""
        B, V, T, _ = enc.shape
        if V < 2:
            raise ValueError(f"the decoder needs at least 2 views, got {V}")
        pos_v = pos.reshape(B, V, T, 2)
        # others[v] lists the views that view v cross-attends to (all but itself), in order.
        others = torch.tensor([[u for u in range(V) if u != v] for v in range(V)], device=enc.device)
        ypos_all = pos_v[:, others].reshape(B, V, (V - 1) * T, 2)
        outs: list[Tensor] = [enc]
        x = self.decoder_embed(enc)  # (B, V, T, D)
        D = x.shape[-1]
        for blk1, blk2 in zip(self.dec_blocks, self.dec_blocks2, strict=True):
            y_all = x[:, others].reshape(B, V, (V - 1) * T, D)  # (B, V, (V-1) T, D)
            x1 = blk1(x[:, 0], y_all[:, 0], pos_v[:, 0], ypos_all[:, 0])
            # Views 2..V share dec_blocks2: run them as one batch of B * (V - 1) sequences.
            x2 = blk2(
                x[:, 1:].reshape(B * (V - 1), T, D),
                y_all[:, 1:].reshape(B * (V - 1), (V - 1) * T, D),
                pos_v[:, 1:].reshape(B * (V - 1), T, 2),
                ypos_all[:, 1:].reshape(B * (V - 1), (V - 1) * T, 2),
            ).reshape(B, V - 1, T, D)
            x = torch.cat([x1[:, None], x2], dim=1)
            outs.append(x)
        outs[-1] = self.dec_norm(outs[-1])
        return outs

    def forward(self, images: Tensor, K: Tensor) -> list[Tensor]:
        enc, pos = self.encode(images, K)
        outs = self.decode(enc, pos)
        n_patches = (images.shape[-2] // self.config.patch_size) * (
            images.shape[-1] // self.config.patch_size
        )
        return [outs[h][:, :, :n_patches] for h in self.config.hooks]


def _init_weights(m: nn.Module) -> None:
    if isinstance(m, nn.Linear):
        nn.init.trunc_normal_(m.weight, std=0.02)
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    elif isinstance(m, nn.LayerNorm):
        nn.init.ones_(m.weight)
        nn.init.zeros_(m.bias)
