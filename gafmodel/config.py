"""Configuration of the GAF world model (:class:`GafModelConfig`) and its size presets.

Presets (``GafModelConfig.preset(name)``):

- ``tiny``: encoder 4 x 192 (3 heads), decoder 4 x 128 (4 heads), DPT features 48. Trains on 2 CPU
  cores; used by the tests and the CPU overfit/eval scripts.
- ``base``: encoder ViT-B 12 x 768 (12 heads), decoder 8 x 512 (8 heads), DPT features 128.
- ``large``: the paper's (MASt3R layout): encoder ViT-L 24 x 1024 (16 heads), decoder ViT-B 12 x 768
  (12 heads), DPT features 256, separate heads for view 1 and the other views. Loads MASt3R weights
  with :func:`gafmodel.mast3r.load_mast3r`.

All presets use patch 16, 2D RoPE (frequency 100) and an intrinsics token.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

GRIPPER_TOKENS = ("off", "images", "images+state")
"""Choices of :attr:`GafModelConfig.gripper_token`."""


@dataclass
class GafModelConfig:
    """Hyper-parameters of :class:`gafmodel.world_model.GaussianActionField`.

    Sizes:
        patch_size: patch edge in pixels; a power of two in [4, 32]. Input H and W must be multiples.
        enc_depth, enc_dim, enc_heads: ViT encoder blocks, width and heads (shared across views).
        dec_depth, dec_dim, dec_heads: decoder blocks per stack (``dec_blocks`` for view 1,
            ``dec_blocks2`` for the others), width and heads.
        mlp_ratio: hidden width of every MLP relative to its block width.
        rope_freq: base frequency of the 2D rotary position embedding on q and k.
        intrinsics_token: append ``Linear(9 -> enc_dim)`` of K (row 0 / W, row 1 / H) as an extra token.

    Heads (DPT):
        dpt_feature_dim: fusion width of every DPT head.
        dpt_layer_dims: widths of the four reassembled hook maps.
        dpt_last_dim: hidden width of the last 3x3 conv of each head.
        dpt_hooks: decoder outputs fed to the DPT (0 is the encoder output, L the last decoder block);
            ``None`` derives ``[0, L/2, 3L/4, L]``.
        separate_view_heads: one set of heads for view 1 and another for the other views (MASt3R's
            ``downstream_head1``/``downstream_head2``); False shares one set across views.
        sh_degree: spherical-harmonics degree of the colours (0: view-independent RGB).

    Gaussian adapter:
        scale_factor, scale_max: ``scale = min(scale_factor * softplus(raw), scale_max)`` (m, std dev).
        scale_max_px: keep every scale under this many pixels of the Gaussian's source view
            (``cap = scale_max_px * z / f_x``, applied smoothly as ``cap * tanh(scale / cap)``); 0 turns it
            off. Not in the paper: from scratch, without a cap, the Gaussians of a half-learnt geometry
            grow into blurry semi-transparent blobs (28 mm median, 3 px, after 150 steps on one pair)
            that hide the error instead of fixing it; on one pair a 1 px cap added 0.4 dB at 200 steps
            (22.0 against 21.6 dB). Off in ``large`` (the paper's, with MASt3R's geometry).
        init_scale: the scale (m) the parameter head outputs at initialisation (sets a bias).
        init_opacity: the opacity the parameter head outputs at initialisation (sets a bias).
        init_depth: distance (m) along +z of camera 1 at which the centre head starts (sets a bias).
        color_from_pixel: colours are a residual (in logit space) on the source pixel's colour. Not in
            the paper; it only speeds up training from scratch and does not change what can be learned.
        center_ray_skip: add ``A @ ray`` (ray = the pixel's unit direction ``K^-1 [u, v, 1]``, ``A`` a
            learned 3x3 initialised to ``log1p(init_depth) I``) to the centre head's raw output, so that
            training from scratch starts from every view's pixels ``init_depth`` m along its own rays.
            Not in the paper (MASt3R weights give that start); off in ``large``, which loads them.
        view_pose_head: views 2..V predict their point maps in their own camera frame plus one rigid
            ``T_cam1_from_camv`` (a small MLP on the view's mean decoder token: 6D rotation and
            translation, initialised to the identity), applied to their centres, motions and
            rotations. The result is still every Gaussian in camera 1's frame, but the relative pose is
            6 numbers per view instead of something every pixel must learn. Not in the paper; off in
            ``large``, whose MASt3R head 2 predicts view 2's points in camera 1's frame directly.
        motion_init_std: weight scale of the motion head's last conv (small: the future starts at now).
        image_skip_heads: heads that add a 7x7 conv of the input RGB after their last upsampling (a
            full-resolution skip), any of ``"centres"``, ``"motion"``, ``"params"``. The paper's
            parameter head has it; on the centre and motion heads it lets depth and motion edges follow
            image edges, which the 8x8 token grid of a 128 px input cannot resolve alone. Not in MASt3R's
            centre heads (``large`` keeps ``("params",)``).

    Gripper token (:mod:`gafmodel.gripper_motion`, not in the paper):
        gripper_token: ``off`` (the paper: every motion from the dense head), ``images`` (one rigid
            motion of the gripper over dt read off the decoder tokens, applied to the Gaussians that
            the motion head's extra channel marks as gripper) or ``images+state`` (the same, with the
            current end-effector pose in camera 1's frame and the opening as extra inputs; then
            :meth:`~gafmodel.world_model.GaussianActionField.forward` needs ``T_cam0_from_ee`` and
            ``opening``).
        token_cameras: cameras whose images the gripper token reads besides the input views, e.g.
            ``("wrist",)``; they are not views of the Gaussians. Each is encoded by a small trainable conv
            net on the token's patch grid (:class:`gafmodel.gripper_motion.CameraTokenEncoder`) and
            given its own view embedding among the token's keys. Then
            :meth:`~gafmodel.world_model.GaussianActionField.forward` needs ``token_images``. The paper
            feeds its policy the wrist camera too; there the world model's own views, the two static
            cameras, did not tell the token where the target is (``docs/benchmarks.md``).
    """

    # Plain config fields: same-shape rows as the other config dataclasses, not copied logic.
    patch_size: int = 16
    enc_depth: int = 4
    enc_dim: int = 192
    enc_heads: int = 3
    dec_depth: int = 4
    dec_dim: int = 128
    dec_heads: int = 4
    mlp_ratio: float = 4.0
    rope_freq: float = 100.0
    intrinsics_token: bool = True
    dpt_feature_dim: int = 48
    dpt_layer_dims: tuple[int, int, int, int] = (24, 48, 96, 192)
    dpt_last_dim: int = 32
    dpt_hooks: tuple[int, int, int, int] | None = None
    separate_view_heads: bool = False
    sh_degree: int = 0
    scale_factor: float = 0.001
    scale_max: float = 0.3
    scale_max_px: float = 1.0
    init_scale: float = 0.004
    init_opacity: float = 0.9
    init_depth: float = 1.0
    color_from_pixel: bool = True
    center_ray_skip: bool = True
    view_pose_head: bool = True
    motion_init_std: float = 1e-4
    image_skip_heads: tuple[str, ...] = ("params",)
    gripper_token: str = "off"
    token_cameras: tuple[str, ...] = ()
    name: str = field(default="custom", compare=False)

    def __post_init__(self) -> None:
        p = self.patch_size
        if p < 4 or p > 32 or p & (p - 1):
            raise ValueError(f"patch_size must be a power of two in [4, 32], got {p}")
        for what, dim, heads in (
            ("enc", self.enc_dim, self.enc_heads),
            ("dec", self.dec_dim, self.dec_heads),
        ):
            if dim % heads:
                raise ValueError(f"{what}_dim {dim} is not divisible by {what}_heads {heads}")
            if (dim // heads) % 4:
                raise ValueError(f"{what} head width {dim // heads} must be a multiple of 4 for 2D RoPE")
        if self.enc_depth < 1 or self.dec_depth < 1:
            raise ValueError("enc_depth and dec_depth must be >= 1")
        if self.dpt_hooks is not None:
            hooks = tuple(self.dpt_hooks)
            if len(hooks) != 4 or any(h < 0 or h > self.dec_depth for h in hooks):
                raise ValueError(f"dpt_hooks must be 4 indices in [0, dec_depth={self.dec_depth}], got {hooks}")
            self.dpt_hooks = hooks  # type: ignore[assignment]
        if not 0 <= self.sh_degree <= 3:
            raise ValueError(f"sh_degree must be in 0..3, got {self.sh_degree}")
        if not 0 < self.init_opacity < 1:
            raise ValueError("init_opacity must be in (0, 1)")
        if self.scale_max_px < 0:
            raise ValueError(f"scale_max_px must be >= 0 (0: no cap), got {self.scale_max_px}")
        if not 0 < self.init_scale < self.scale_max:
            raise ValueError("init_scale must be in (0, scale_max)")
        self.dpt_layer_dims = tuple(self.dpt_layer_dims)  # type: ignore[assignment]
        self.image_skip_heads = tuple(self.image_skip_heads)
        unknown = sorted(set(self.image_skip_heads) - {"centres", "motion", "params"})
        if unknown:
            raise ValueError(f"image_skip_heads: unknown heads {unknown}; use centres, motion, params")
        if self.gripper_token not in GRIPPER_TOKENS:
            raise ValueError(f"gripper_token must be 'off', 'images' or 'images+state', got {self.gripper_token!r}")
        self.token_cameras = tuple(self.token_cameras)
        if self.token_cameras and self.gripper_token == "off":
            raise ValueError(f"token_cameras {list(self.token_cameras)} need a gripper token (gripper_token='off')")
        if len(set(self.token_cameras)) != len(self.token_cameras):
            raise ValueError(f"token_cameras has a camera twice: {list(self.token_cameras)}")

    @property
    def hooks(self) -> tuple[int, int, int, int]:
        """Decoder-output indices tapped by the DPT heads (0 = encoder output, L = last block)."""
        if self.dpt_hooks is not None:
            return self.dpt_hooks
        L = self.dec_depth
        return (0, max(1, L // 2), max(1, (3 * L) // 4), L)

    @property
    def hook_dims(self) -> tuple[int, int, int, int]:
        """Token width at each hook: the encoder's for hook 0, the decoder's otherwise."""
        return tuple(self.enc_dim if h == 0 else self.dec_dim for h in self.hooks)  # type: ignore[return-value]

    @property
    def dpt_scales(self) -> tuple[float, float, float, float]:
        """Resampling factor of each hook map relative to the patch grid: ``p/4, p/8, p/16, p/32``."""
        p = self.patch_size
        return (p / 4, p / 8, p / 16, p / 32)

    @property
    def gaussian_param_channels(self) -> int:
        """Raw channels of the parameter head: opacity 1 + scale 3 + quaternion 4 + colour 3 (sh+1)^2."""
        return 1 + 7 + 3 * (self.sh_degree + 1) ** 2

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (tuples become lists)."""
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GafModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise a ValueError naming them."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown GafModelConfig keys: {unknown}")
        return cls(**d)

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> GafModelConfig:
        """A size preset (``tiny``, ``base``, ``large``) with optional field overrides."""
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
        return cls(**{**PRESETS[name], **overrides, "name": name})

    def scale_bias(self) -> float:
        """Raw value whose adapter output is ``init_scale`` (inverse softplus)."""
        y = self.init_scale / self.scale_factor
        return y + math.log(-math.expm1(-y))


PRESETS: dict[str, dict[str, Any]] = {
    "tiny": dict(
        enc_depth=4, enc_dim=192, enc_heads=3, dec_depth=4, dec_dim=128, dec_heads=4,
        dpt_feature_dim=48, dpt_layer_dims=(24, 48, 96, 192), dpt_last_dim=32, separate_view_heads=False,
    ),
    "base": dict(
        enc_depth=12, enc_dim=768, enc_heads=12, dec_depth=8, dec_dim=512, dec_heads=8,
        dpt_feature_dim=128, dpt_layer_dims=(48, 96, 192, 384), dpt_last_dim=64, separate_view_heads=True,
    ),
    "large": dict(
        enc_depth=24, enc_dim=1024, enc_heads=16, dec_depth=12, dec_dim=768, dec_heads=12,
        dpt_feature_dim=256, dpt_layer_dims=(96, 192, 384, 768), dpt_last_dim=128, separate_view_heads=True,
        center_ray_skip=False, view_pose_head=False, scale_max_px=0.0,
    ),
}  # fmt: skip
