"""The refiner's diffusion: action parameterisation, training loss and the DDIM sampling loop.

Action parameterisation (notes §1): per horizon step s the relative pose
``T_ee_from_target[s] = inv(T_world_from_ee(t)) @ T_world_from_target[s]`` in the current end-effector
frame, as translation (m) and rotation vector (rad), min/max normalised to [-1, 1] with symmetric ranges
``[-translation_range, translation_range]`` and ``[-rotation_range, rotation_range]``: a 6-d vector.
With ``action_low``/``action_high`` (per dimension, e.g. from the dataset's own chunks:
:func:`relative_action_bounds`) each dimension is instead mapped from its own ``[low, high]`` to
[-1, 1], so the sampling noise is sized to how far each axis really moves.
Gripper open/close is a separate per-step Bernoulli (BCE on the commanded opening in [0, 1]).

Training (:meth:`ActionRefiner.loss`): noise the ground-truth action at a random timestep of diffusers'
``DDIMScheduler`` (``squaredcos_cap_v2``, ``num_train_timesteps``), render the gripper at the noisy poses
(:func:`render_guidance`), and regress ``L1(D) + L1(eps) + BCE(g)``, where ``D`` is, per rendered gripper
pixel, the 3D displacement (current EE frame, divided by ``translation_range``) that moves the gripper
point from its noisy pose to its true pose.

Sampling (:meth:`ActionRefiner.sample`): from an init action noised to an intermediate level
(``init_noise_level``), or from pure noise when there is none, run ``num_inference_steps`` DDIM steps; each
step moves the rendered points by the predicted ``D``, recovers each step's pose by a rigid fit
(:func:`gafmodel.init_action.rigid_transform`) and hands it to the scheduler as the predicted clean
sample. Steps whose gripper is seen by no camera fall back to the ``eps`` prediction
``(x - sqrt(1 - a) eps) / sqrt(a)``, but only where ``a = alpha_bar(t)`` is at least
:data:`MIN_ALPHA_BAR_EPS` (it amplifies the network's error by ``1 / sqrt(a)``: about 1000x at t = 49);
below that they keep the previous step's estimate (the init action at the first step, or 0, i.e. hold
still, from pure noise).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gafmodel.distributed import rank_rows, shared_denominator
from gafmodel.geometry import invert_transform, make_transform, matrix_to_rotvec, rotvec_to_matrix
from gafmodel.init_action import rigid_transform
from gafmodel.refiner.guidance import Guidance, render_guidance
from gafmodel.refiner.network import RefinerTransformer

MIN_ALPHA_BAR_EPS = 0.2
"""Smallest ``alpha_bar(t)`` at which the eps prediction is turned into a clean sample (<= 2.2x gain)."""

X0_SOURCES = ("points", "eps")
"""Choices of :attr:`RefinerConfig.x0_source`."""

REFINER_PRESETS: dict[str, dict[str, Any]] = {
    "tiny": dict(dim=128, depth=2, heads=4, image_size=(64, 64), patch=16),
    "base": dict(dim=512, depth=8, heads=8, image_size=(128, 128), patch=16),
    "large": dict(dim=1024, depth=8, heads=16, image_size=(128, 128), patch=16),  # the paper's refiner
}


@dataclass
class RefinerConfig:
    """Hyper-parameters of :class:`ActionRefiner`.

    Attributes:
        n_cameras: guidance cameras C. horizon: steps S per chunk (paper 8).
        dim, depth, heads, patch, image_size ``(h, w)``: transformer width, blocks, heads, patch edge (px)
            and the guidance resolution (px).
        gaf_channels: add GAF's renders (3 channels) to each guidance image.
        translation_range (m), rotation_range (rad): the symmetric min/max bounds that map the relative
            action to [-1, 1].
        num_train_timesteps, num_inference_steps: DDIM schedule lengths (paper 50 and 3).
        init_noise_level: fraction of the schedule at which sampling starts from the init action (0, 1];
            0.1 was measured best on training episodes (the policy's default too).
        loss_weights: weights of the ``D``, ``eps`` and ``g`` terms.
        mesh: gripper mesh for the guidance (``collision`` or ``visual``).
        x0_source: what each DDIM step takes as the clean sample: ``points`` (the paper: rigid fit of the
            points moved by ``D``) or ``eps`` (from the predicted noise; an ablation).
        action_low, action_high: per-dimension bounds (translation m x 3, rotation vector rad x 3) of the
            relative action mapped to [-1, 1]; None uses the symmetric ranges above.
    """

    # Plain config fields: same-shape rows as the other config dataclasses, not copied logic.
    n_cameras: int = 3
    horizon: int = 8
    dim: int = 128
    depth: int = 2
    heads: int = 4
    patch: int = 16
    image_size: tuple[int, int] = (64, 64)
    gaf_channels: bool = False
    translation_range: float = 0.15
    rotation_range: float = 0.8
    num_train_timesteps: int = 50
    num_inference_steps: int = 3
    init_noise_level: float = 0.1
    loss_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    mesh: str = "collision"
    x0_source: str = "points"
    action_low: tuple[float, ...] | None = None
    action_high: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        self.image_size = tuple(self.image_size)  # type: ignore[assignment]
        self.loss_weights = tuple(self.loss_weights)  # type: ignore[assignment]
        if not 0 < self.init_noise_level <= 1:
            raise ValueError(f"init_noise_level must be in (0, 1], got {self.init_noise_level}")
        if not 1 <= self.num_inference_steps <= self.num_train_timesteps:
            raise ValueError("num_inference_steps must be in [1, num_train_timesteps]")
        lowest = self.num_inference_steps / self.num_train_timesteps
        if self.init_noise_level < lowest - 1e-9:
            # DDIM spaces num_inference_steps over at most num_train_timesteps: no finer start exists.
            raise ValueError(
                f"init_noise_level {self.init_noise_level} is below the lowest start of {self.num_inference_steps} "
                f"DDIM steps over a {self.num_train_timesteps}-step schedule ({lowest:.3g}): raise it or use fewer "
                "num_inference_steps"
            )
        if self.x0_source not in X0_SOURCES:
            raise ValueError(f"x0_source must be 'points' or 'eps', got {self.x0_source!r}")
        if (self.action_low is None) != (self.action_high is None):
            raise ValueError("action_low and action_high go together")
        if self.action_low is not None and self.action_high is not None:
            self.action_low = tuple(float(v) for v in self.action_low)
            self.action_high = tuple(float(v) for v in self.action_high)
            if len(self.action_low) != 6 or len(self.action_high) != 6:
                raise ValueError("action_low and action_high need 6 values (translation m, rotation vector rad)")
            if any(not h > lo for lo, h in zip(self.action_low, self.action_high, strict=True)):
                raise ValueError(f"action_high must exceed action_low per dimension, got {self.action_low} "
                                 f"and {self.action_high}")  # fmt: skip

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> RefinerConfig:
        """A size preset (``tiny``, ``base``, ``large``) with overrides."""
        if name not in REFINER_PRESETS:
            raise ValueError(f"unknown refiner size {name!r}; choose one of {sorted(REFINER_PRESETS)}")
        return cls(**{**REFINER_PRESETS[name], **overrides})

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict form (:func:`dataclasses.asdict`)."""
        return asdict(self)


def _affine(
    translation_range: float,
    rotation_range: float,
    low: Sequence[float] | None,
    high: Sequence[float] | None,
    like: Tensor,
) -> tuple[Tensor, Tensor]:
    """Centre and half-range ``(6,)`` of the map ``x = (v - centre) / half``."""
    if low is None or high is None:
        half = like.new_tensor([translation_range] * 3 + [rotation_range] * 3)
        return torch.zeros_like(half), half
    lo, hi = like.new_tensor(list(low)), like.new_tensor(list(high))
    return (lo + hi) / 2, (hi - lo) / 2


def encode_relative(
    T_ee_from_target: Tensor,
    translation_range: float,
    rotation_range: float,
    low: Sequence[float] | None = None,
    high: Sequence[float] | None = None,
) -> Tensor:
    """Normalised 6-d actions ``(..., 6)`` from relative poses ``(..., 4, 4)``."""
    v = torch.cat([T_ee_from_target[..., :3, 3], matrix_to_rotvec(T_ee_from_target[..., :3, :3])], dim=-1)
    c, h = _affine(translation_range, rotation_range, low, high, v)
    return (v - c) / h


# Same signature as encode_relative on purpose (its inverse).
def decode_relative(
    x: Tensor,
    translation_range: float,
    rotation_range: float,
    low: Sequence[float] | None = None,
    high: Sequence[float] | None = None,
) -> Tensor:
    """Relative poses ``(..., 4, 4)`` from normalised 6-d actions ``(..., 6)``."""
    c, h = _affine(translation_range, rotation_range, low, high, x)
    v = x * h + c
    return make_transform(rotvec_to_matrix(v[..., 3:]), v[..., :3])


def relative_action_bounds(
    T_ee_from_target: Tensor, quantile: float = 0.01, margin: float = 1.2, min_half: tuple[float, float] = (0.01, 0.05)
) -> tuple[list[float], list[float]]:
    """Per-dimension ``(low, high)`` of relative actions ``(N, 4, 4)`` for ``action_low``/``action_high``.

    The ``quantile`` and ``1 - quantile`` quantiles of translation (m) and rotation vector (rad) per
    axis, widened by ``margin`` about their centre, with half-ranges of at least ``min_half`` (m, rad)
    so an axis that never moves still gets room.
    """
    v = torch.cat([T_ee_from_target[..., :3, 3], matrix_to_rotvec(T_ee_from_target[..., :3, :3])], dim=-1)
    v = v.reshape(-1, 6).double()
    lo = torch.quantile(v, quantile, dim=0)
    hi = torch.quantile(v, 1 - quantile, dim=0)
    c = (lo + hi) / 2
    floor = torch.tensor([min_half[0]] * 3 + [min_half[1]] * 3, dtype=v.dtype)
    half = torch.maximum((hi - lo) / 2 * margin, floor)
    return (c - half).tolist(), (c + half).tolist()


def make_scheduler(config: RefinerConfig) -> Any:
    """diffusers' ``DDIMScheduler`` with the cosine (``squaredcos_cap_v2``) schedule, clean-sample output."""
    from diffusers import DDIMScheduler

    return DDIMScheduler(
        num_train_timesteps=config.num_train_timesteps,
        beta_schedule="squaredcos_cap_v2",
        prediction_type="sample",
        clip_sample=False,
        timestep_spacing="trailing",
        set_alpha_to_one=True,
    )


@dataclass
class RefinerInputs:
    """What the refiner sees for ``B`` samples and ``C`` cameras.

    ``images (B, C, 3, H, W)`` in [0, 1], ``K (B, C, 3, 3)``, ``T_cam_from_world (B, C, 4, 4)``,
    ``T_world_from_ee (B, 4, 4)`` (now), ``opening (B,)`` in [0, 1] (now), ``gaf_renders (B, C, 3, H, W)``
    or None.
    """

    images: Tensor
    K: Tensor
    T_cam_from_world: Tensor
    T_world_from_ee: Tensor
    opening: Tensor
    gaf_renders: Tensor | None = None


class ActionRefiner(nn.Module):
    """The action-vision-aligned denoiser (see the module docstring)."""

    def __init__(self, config: RefinerConfig) -> None:
        super().__init__()
        self.config = config
        in_ch = 4 + 3 + (3 if config.gaf_channels else 0)  # RGB, mask, candidate points, GAF render
        self.net = RefinerTransformer(
            in_ch,
            config.n_cameras,
            config.horizon,
            config.image_size,
            config.patch,
            config.dim,
            config.depth,
            config.heads,
        )
        self.scheduler = make_scheduler(config)

    # -- parameterisation -------------------------------------------------------------------------
    def encode(self, T_ee_from_target: Tensor) -> Tensor:
        """``(B, S, 4, 4)`` relative poses -> ``(B, S, 6)`` normalised actions."""
        c = self.config
        return encode_relative(T_ee_from_target, c.translation_range, c.rotation_range, c.action_low, c.action_high)

    def decode(self, x: Tensor) -> Tensor:
        """``(B, S, 6)`` normalised actions -> ``(B, S, 4, 4)`` relative poses."""
        c = self.config
        return decode_relative(x, c.translation_range, c.rotation_range, c.action_low, c.action_high)

    def guidance(self, inp: RefinerInputs, T_ee_from_candidate: Tensor, opening: Tensor) -> Guidance:
        return render_guidance(
            inp.images,
            inp.K,
            inp.T_cam_from_world,
            inp.T_world_from_ee,
            T_ee_from_candidate,
            opening,
            self.config.image_size,
            inp.gaf_renders if self.config.gaf_channels else None,
            self.config.mesh,
        )

    def _net(self, g: Guidance, x_t: Tensor, opening: Tensor, t: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """The network on the guidance plus, per gripper pixel, its candidate point in the current EE frame
        (divided by ``translation_range``; 0 off the gripper), from which ``D`` is an affine map."""
        T_n = self.decode(x_t)  # (B, S, 4, 4)
        p = g.points_ee
        x_c = torch.einsum("bsij,bcshwj->bcshwi", T_n[..., :3, :3], p) + T_n[:, None, :, None, None, :3, 3]
        x_c = torch.where(g.mask[..., None], x_c / self.config.translation_range, torch.zeros_like(x_c))
        x = torch.cat([g.network_input(), x_c.permute(0, 1, 2, 5, 3, 4).to(p.dtype)], dim=3)
        return self.net(x, x_t, opening, t)

    # -- training ----------------------------------------------------------------------------------
    def loss(
        self,
        inp: RefinerInputs,
        T_ee_from_target: Tensor,
        target_opening: Tensor,
        valid: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> dict[str, Tensor]:
        """Training loss for ground-truth relative poses ``(B, S, 4, 4)`` and openings ``(B, S)`` in [0, 1].

        ``valid (B, S)`` bool masks padded steps out of every term. Returns ``loss`` and its detached
        parts ``loss_D``, ``loss_eps``, ``loss_g``. Under DDP the noise, timesteps and masked means are
        those of the global batch (:mod:`gafmodel.distributed`).
        """
        B, S = T_ee_from_target.shape[:2]
        dev = inp.images.device
        valid = torch.ones(B, S, dtype=torch.bool, device=dev) if valid is None else valid.bool()
        x0 = self.encode(T_ee_from_target.float())
        shape, n_steps = x0.shape[1:], self.config.num_train_timesteps
        eps = rank_rows(lambda n: torch.randn((n, *shape), generator=generator, device=dev, dtype=x0.dtype), B)
        t = rank_rows(lambda n: torch.randint(0, n_steps, (n,), generator=generator, device=dev), B)
        x_t = self.scheduler.add_noise(x0, eps, t)
        T_noisy = self.decode(x_t)
        with torch.no_grad():
            g = self.guidance(inp, T_noisy, inp.opening[:, None].expand(B, S))
        D_hat, eps_hat, g_logit = self._net(g, x_t, inp.opening, t)
        # Ground-truth denoising direction on every rendered gripper pixel (current EE frame, normalised).
        p = g.points_ee  # (B, C, S, h, w, 3)
        R_n, t_n = T_noisy[..., :3, :3], T_noisy[..., :3, 3]
        R_g, t_g = T_ee_from_target[..., :3, :3].float(), T_ee_from_target[..., :3, 3].float()
        x_noisy = torch.einsum("bsij,bcshwj->bcshwi", R_n, p) + t_n[:, None, :, None, None]
        x_true = torch.einsum("bsij,bcshwj->bcshwi", R_g, p) + t_g[:, None, :, None, None]
        D_gt = (x_true - x_noisy) / self.config.translation_range
        m = g.mask & valid[:, None, :, None, None]
        n_px = shared_denominator(m.sum())
        loss_D = ((D_hat - D_gt).abs().sum(-1) * m).sum() / (3 * n_px)
        vs = valid.to(x0.dtype)
        n_valid = shared_denominator(vs.sum())
        loss_eps = ((eps_hat - eps).abs().mean(-1) * vs).sum() / n_valid
        bce = F.binary_cross_entropy_with_logits(
            g_logit, target_opening.float().clamp(0, 1), reduction="none"
        )
        loss_g = (bce * vs).sum() / n_valid
        wD, we, wg = self.config.loss_weights
        total = wD * loss_D + we * loss_eps + wg * loss_g
        return {
            "loss": total,
            "loss_D": loss_D.detach(),
            "loss_eps": loss_eps.detach(),
            "loss_g": loss_g.detach(),
        }

    # -- inference ---------------------------------------------------------------------------------
    def timesteps(self, from_init: bool) -> list[int]:
        """The DDIM timesteps of one sampling run: the last ``num_inference_steps`` of a schedule whose
        spacing puts its start at ``init_noise_level`` (from an init action) or the full schedule."""
        n = self.config.num_inference_steps
        n_full = max(n, math.ceil(n / self.config.init_noise_level)) if from_init else n
        self.scheduler.set_timesteps(n_full)
        return [int(x) for x in self.scheduler.timesteps[-n:]]

    def denoised_from_points(self, g: Guidance, T_noisy: Tensor, D_hat: Tensor) -> tuple[Tensor, Tensor]:
        """Rigid fit of each step's pose to the moved points.

        Returns ``T_ee_from_target (B, S, 4, 4)`` and ``ok (B, S)`` (at least 3 gripper pixels seen).
        """
        B, C, S, h, w, _ = g.points_ee.shape
        p = g.points_ee.permute(0, 2, 1, 3, 4, 5).reshape(B, S, C * h * w, 3)
        m = g.mask.permute(0, 2, 1, 3, 4).reshape(B, S, C * h * w)
        D = D_hat.permute(0, 2, 1, 3, 4, 5).reshape(B, S, C * h * w, 3) * self.config.translation_range
        x_noisy = p @ T_noisy[..., :3, :3].transpose(-1, -2) + T_noisy[..., None, :3, 3]
        dst = x_noisy + D
        ok = m.sum(-1) >= 3
        w_ = torch.where(ok[..., None], m.to(p.dtype), torch.ones_like(p[..., 0]))
        pts_src = torch.where(ok[..., None, None], p, p + torch.randn_like(p) * 1e-3)
        dst = torch.where(ok[..., None, None], dst, pts_src)
        T_fit = rigid_transform(pts_src, dst, w_)
        assert isinstance(T_fit, Tensor)
        return T_fit.to(T_noisy.dtype), ok

    @torch.no_grad()
    def sample(
        self,
        inp: RefinerInputs,
        T_ee_from_init: Tensor | None = None,
        generator: torch.Generator | None = None,
        timings: dict[str, float] | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Denoise one chunk.

        Args:
            inp: the observation.
            T_ee_from_init: ``(B, S, 4, 4)`` init action relative to the current EE frame, or None to start
                from pure noise (the "without GAF" ablation).
            generator: CPU generator of the sampling noise.
            timings: optional dict that accumulates seconds in ``guidance`` (rendering) and ``denoise``.

        Returns:
            ``T_ee_from_target (B, S, 4, 4)`` and gripper-open probabilities ``(B, S)``.
        """
        B, S = inp.images.shape[0], self.config.horizon
        dev = inp.images.device
        steps = self.timesteps(from_init=T_ee_from_init is not None)
        tm = timings if timings is not None else {}
        noise = torch.randn((B, S, 6), generator=generator).to(dev)
        if T_ee_from_init is None:
            x = noise
        else:
            x0 = self.encode(T_ee_from_init.float())
            x = self.scheduler.add_noise(x0, noise, torch.full((B,), steps[0], dtype=torch.long, device=dev))
        p_open = inp.opening[:, None].expand(B, S).float()
        # The clean estimate before the first step: the init action, or hold still (0) from pure noise.
        x0_hat = torch.zeros_like(x) if T_ee_from_init is None else self.encode(T_ee_from_init.float())
        for t in steps:
            t0 = time.perf_counter()
            T_noisy = self.decode(x)
            g = self.guidance(inp, T_noisy, (p_open > 0.5).float())
            t1 = time.perf_counter()
            tm["guidance"] = tm.get("guidance", 0.0) + t1 - t0
            tt = torch.full((B,), t, dtype=torch.long, device=dev)
            D_hat, eps_hat, g_logit = self._net(g, x, inp.opening, tt)
            if self.config.x0_source == "points":
                T_fit, ok = self.denoised_from_points(g, T_noisy, D_hat)
            else:
                T_fit, ok = T_noisy, torch.zeros(B, S, dtype=torch.bool, device=dev)
            ab = self.scheduler.alphas_cumprod[t].to(x.dtype)
            if float(ab) >= MIN_ALPHA_BAR_EPS:
                fallback = (x - (1 - ab).sqrt() * eps_hat) / ab.sqrt()
            else:  # 1/sqrt(ab) would amplify the eps error: keep the previous estimate
                fallback = x0_hat
            x0_hat = torch.where(ok[..., None], self.encode(T_fit), fallback)
            x = self.scheduler.step(x0_hat, t, x).prev_sample
            p_open = torch.sigmoid(g_logit)
            tm["denoise"] = tm.get("denoise", 0.0) + time.perf_counter() - t1
        # The last clean estimate (the scheduler's own last sample keeps alpha_bar(0) < 1 worth of noise).
        return self.decode(x0_hat), p_open


def absolute_from_relative(T_world_from_ee: Tensor, T_ee_from_target: Tensor) -> Tensor:
    """World-frame targets ``(B, S, 4, 4)`` from the current pose ``(B, 4, 4)`` and relative ones."""
    return T_world_from_ee[:, None] @ T_ee_from_target


def relative_from_absolute(T_world_from_ee: Tensor, T_world_from_target: Tensor) -> Tensor:
    """Relative poses ``(B, S, 4, 4)`` in the current EE frame from world-frame targets."""
    return invert_transform(T_world_from_ee)[:, None] @ T_world_from_target
