"""One training library for the GAF world model: the loss, the model, the optimiser, one step, the loops.

- :class:`WorldModelLossConfig` states the world-model loss's defaults once (those of the policy's
  ``--policy.stage=world_model``); the policy's config (``lerobot_policy_gaf.GafConfig``) and the scripts
  take them from here. The scripts differ on purpose in two settings, by explicit arguments:
  :data:`SCRIPT_PYRAMID` (they sum the MSE over 1, 2, 4 and 8 px box filters, which trains a model from
  scratch faster; the policy keeps the paper's plain MSE) and :data:`OVERFIT_LOSS` (one pair, no LPIPS,
  no motion supervision unless asked).
- :func:`make_model` and :func:`make_optimizer` build a fresh model started at the rig's geometry and Adam
  with the scripts' schedule; :func:`render_pair` and :func:`pair_loss` are the forward and the loss that
  the policy's world-model stage and :func:`world_model_step` (forward, loss, backward, step) share.
- :func:`overfit` (one pair) and :func:`train_on_pairs` (random pairs of a dataset) are the scripts' loops.

Frames and shapes are those of :mod:`gafmodel.world_model`: targets ``(B, 2, M, 3, H, W)`` at t and t + dt,
Gaussians in the first input camera's frame (OpenCV axes, metres).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from gafmodel.config import GafModelConfig
from gafmodel.depth_supervision import DepthSupervision, pool_depth
from gafmodel.evaluation import WHITE, as_float
from gafmodel.losses import GafLoss
from gafmodel.metrics import pair_metrics, psnr
from gafmodel.motion_supervision import pair_gripper_targets
from gafmodel.world_model import (
    DEFAULT_INPUT_CAMERAS,
    GaussianActionField,
    Gaussians,
    PairBatch,
    render_targets,
    render_targets_with_depth,
    split_pair,
)

#: Box sizes (px) at which the scripts sum the MSE (the policy's default is the paper's ``(1,)``).
SCRIPT_PYRAMID = (1, 2, 4, 8)


@dataclasses.dataclass(frozen=True)
class WorldModelLossConfig:
    """The world-model loss (:class:`gafmodel.losses.GafLoss`) and its defaults, stated once.

    Attributes:
        lpips_weight: LPIPS (VGG) weight (paper 0.05; skipped when the weights are not on disk).
        pyramid: box sizes (px) at which the MSE is summed; ``(1,)`` is the paper's plain MSE.
        motion_supervision: whether the gripper terms below are on (all 0 otherwise: the paper's loss).
        gripper_flow, gripper_depth, gripper_future, gripper_now: weights of the motion supervision
            (:mod:`gafmodel.motion_supervision`: gripper flow and depth L1 in m, gripper-masked future and
            current MSE).
        gripper_token, gripper_mask: weights of the gripper token's terms (:mod:`gafmodel.gripper_motion`).
        robot_now: weight of the robot-masked current MSE (:class:`gafmodel.losses.GafLoss`; needs a
            dataset with robot masks). Independent of ``motion_supervision``.
        depth, depth_render: weights of the depth terms (:mod:`gafmodel.depth_supervision`: the input
            views' Gaussians against their depth maps at t, and the targets' rendered depth at t and
            t + dt; L1 in m; need a dataset with depth maps). Independent of ``motion_supervision``.
        silhouette: weight of the targets' alpha against their surface masks at t and t + dt
            (:func:`gafmodel.depth_supervision.silhouette_loss`, L1; needs a dataset with depth maps).
        silhouette_future: whether the silhouette term also takes the targets at t + dt (else t only).
        robot_motion: weight of the robot's chamfer distance at t + dt
            (:func:`gafmodel.robot_motion.robot_motion_loss`, m; needs a dataset with robot masks and
            depth maps). Independent of ``motion_supervision``.
        robot_motion_anchor: the points it moves: ``"gaussians"`` (the robot's Gaussians) or
            ``"surface"`` (the robot's surface at t from the inputs' depth; :mod:`gafmodel.robot_motion`).
    """

    # Plain config fields: same-shape rows as the other config dataclasses, not copied logic.
    lpips_weight: float = 0.05
    pyramid: tuple[int, ...] = (1,)
    motion_supervision: bool = True
    gripper_flow: float = 1.0
    gripper_depth: float = 0.1
    gripper_future: float = 1.0
    gripper_now: float = 0.0
    gripper_token: float = 1.0
    gripper_mask: float = 0.1
    robot_now: float = 0.0
    depth: float = 0.0
    depth_render: float = 0.0
    silhouette: float = 0.0
    silhouette_future: bool = True
    robot_motion: float = 0.0
    robot_motion_anchor: str = "gaussians"

    def gripper_weights(self) -> dict[str, float]:
        """``GafLoss`` keyword arguments of the motion supervision (all 0 without ``motion_supervision``)."""
        on = self.motion_supervision
        weights = {
            "gripper_flow_weight": self.gripper_flow,
            "gripper_depth_weight": self.gripper_depth,
            "gripper_future_weight": self.gripper_future,
            "gripper_now_weight": self.gripper_now,
            "gripper_token_weight": self.gripper_token,
            "gripper_mask_weight": self.gripper_mask,
        }
        return {k: float(v) if on else 0.0 for k, v in weights.items()}

    def build(self) -> GafLoss:
        """The loss module (LPIPS loaded from the local cache when ``lpips_weight`` > 0, else none)."""
        return GafLoss(
            lpips_weight=self.lpips_weight, lpips="auto", pyramid=tuple(self.pyramid),
            robot_now_weight=self.robot_now, depth_weight=self.depth, depth_render_weight=self.depth_render,
            silhouette_weight=self.silhouette, silhouette_future=self.silhouette_future,
            robot_motion_weight=self.robot_motion, robot_motion_anchor=self.robot_motion_anchor,
            **self.gripper_weights(),
        )  # fmt: skip


#: :func:`overfit`'s loss: on one pair MSE is the target (no LPIPS), the scripts' pyramid, no motion
#: supervision (``scripts/overfit_world_model.py`` turns it on from its options when the pair has states).
OVERFIT_LOSS = WorldModelLossConfig(lpips_weight=0.0, pyramid=SCRIPT_PYRAMID, motion_supervision=False)


# --------------------------------------------------------------------------------------------------
# Model and optimiser


def make_model(
    preset: str,
    seed: int,
    T_inputs: torch.Tensor | None = None,
    plane_height: float | None = None,
    init_scale: float | None = None,
    scale_max_px: float | None = None,
    **config: Any,
) -> GaussianActionField:
    """A fresh model (torch's global seed set to ``seed`` first), started at the input rig's geometry
    when ``T_inputs (V, 4, 4)`` (``T_cam_from_world`` of the input cameras) is given.

    :meth:`GaussianActionField.set_scene_priors` stands in for MASt3R's weights when training from
    scratch: depth of the workspace, the rig's relative pose and (``plane_height``, m, world z) the table
    plane as the starting surface; the network still predicts depth and pose itself. ``config``: further
    :class:`GafModelConfig` fields.
    """
    torch.manual_seed(seed)
    kw: dict[str, Any] = dict(config)
    if init_scale is not None:
        kw["init_scale"] = init_scale
    if scale_max_px is not None:
        kw["scale_max_px"] = scale_max_px
    model = GaussianActionField(GafModelConfig.preset(preset, **kw))
    if T_inputs is not None:
        model.set_scene_priors(T_inputs, plane_height)
    return model


#: Share of the steps at the end over which the learning rate decays linearly to 0.
DECAY_FRACTION = 0.25


def make_optimizer(
    model: GaussianActionField, lr: float, backbone_lr_scale: float, steps: int
) -> tuple[torch.optim.Optimizer, torch.optim.lr_scheduler.LambdaLR]:
    """Adam at ``lr`` (the backbone at ``lr * backbone_lr_scale``): a 5% linear warm-up, constant, then a
    linear decay to 0 over the last :data:`DECAY_FRACTION` of ``steps``.

    (On one pair: 24.9 dB novel-view PSNR after 400 steps, against 24.7 after 500 with a cosine decay;
    a higher rate than 1e-3 is unstable from scratch.) The policy trains with LeRobot's AdamW preset.
    """
    optimizer = torch.optim.Adam(model.param_groups(lr, backbone_lr_scale), lr=lr)
    warm = max(1, steps // 20)
    decay_start = (1.0 - DECAY_FRACTION) * steps

    def schedule(s: int) -> float:
        tail = 1.0 if s < decay_start else max(0.0, (steps - s) / (steps - decay_start))
        return min(1.0, (s + 1) / warm) * tail

    return optimizer, torch.optim.lr_scheduler.LambdaLR(optimizer, schedule)


# --------------------------------------------------------------------------------------------------
# One step


def subset_targets(batch: PairBatch, idx: torch.Tensor, render_scale: int = 1) -> PairBatch:
    """The targets ``idx (k,)`` only; with ``render_scale`` s > 1 the targets are s x s area-averaged and
    their K scaled to match (pixel centres stay at integer coordinates), so rendering costs ~s^2 less."""
    targets = batch.targets[:, :, idx]
    K = batch.K_targets[:, :, idx]
    if render_scale > 1:
        s = render_scale
        B, two, M, C, H, W = targets.shape
        pooled = torch.nn.functional.avg_pool2d(targets.reshape(-1, C, H, W), s)
        targets = pooled.reshape(B, two, M, C, H // s, W // s)
        K = K.clone()
        K[..., :2, :2] /= s
        K[..., :2, 2] = (K[..., :2, 2] + 0.5) / s - 0.5
    return dataclasses.replace(
        batch,
        targets=targets,
        K_targets=K,
        T_cam_from_world_targets=batch.T_cam_from_world_targets[:, :, idx],
        target_names=[batch.target_names[i] for i in idx.tolist()],
        robot_masks_targets=_subset_masks(batch.robot_masks_targets, idx, render_scale),
        depth_targets=None if batch.depth_targets is None else pool_depth(batch.depth_targets[:, :, idx], render_scale),
    )


def _subset_masks(masks: torch.Tensor | None, idx: torch.Tensor, render_scale: int) -> torch.Tensor | None:
    """Target masks ``(B, T, M, H, W)`` of the targets ``idx``, at ``1 / render_scale`` resolution (a
    pixel is in where any of its s x s pixels is)."""
    if masks is None:
        return None
    m = masks[:, :, idx]
    if render_scale > 1:
        B, T, k, H, W = m.shape
        pooled = torch.nn.functional.max_pool2d(m.reshape(-1, 1, H, W).float(), render_scale)
        m = pooled.reshape(B, T, k, H // render_scale, W // render_scale) > 0
    return m


class PairRender(NamedTuple):
    """:func:`render_pair`'s output: the model's Gaussians and their renders into the targets at t and
    t + dt, ``rgb (B, 2, M, 3, H, W)``, ``alpha`` and ``depth (B, 2, M, H, W)`` (alpha-composited
    camera z, m)."""

    gaussians: Gaussians
    rgb: torch.Tensor
    alpha: torch.Tensor
    depth: torch.Tensor


def render_pair(
    model: GaussianActionField,
    batch: PairBatch,
    background: torch.Tensor | None = WHITE,
    backend: str = "auto",
    future_ok: torch.Tensor | None = None,
) -> PairRender:
    """The model's Gaussians of ``batch`` and their renders into its targets (:class:`PairRender`).

    ``future_ok (B,)`` bool: where False (a future past the episode's end) the render at t + dt is
    replaced by its target, so that it contributes nothing to the loss.
    """
    g = model.predict(batch)
    rendered, alpha, depth = render_targets_with_depth(g, batch, background=background, backend=backend)
    if future_ok is not None:
        fut = torch.where(future_ok[:, None, None, None, None], rendered[:, 1], batch.targets[:, 1])
        rendered = torch.stack([rendered[:, 0], fut], dim=1)
    return PairRender(g, rendered, alpha, depth)


def pair_loss(
    loss_fn: GafLoss,
    out: PairRender,
    batch: PairBatch,
    future_ok: torch.Tensor | None = None,
    mesh: str = "collision",
) -> dict[str, torch.Tensor]:
    """``loss_fn``'s terms of the renders of :func:`render_pair`; the motion supervision's targets come
    from the states at t and t + dt (gripper ``mesh``), none where ``future_ok (B,)`` is False; the depth
    terms' from ``batch.depth_inputs`` and ``batch.depth_targets``, the robot motion's from
    ``batch.robot_motion``."""
    gripper = None
    if loss_fn.uses_gripper:
        w = loss_fn.gripper_weights
        gripper = pair_gripper_targets(
            batch, future_masks=w["gripper_future"] > 0, mesh=mesh, current_masks=w["gripper_now"] > 0
        )
        if future_ok is not None:  # a padded future (past the episode's end) carries no motion to learn
            gripper.mask &= future_ok[:, None]
            if gripper.future_masks is not None:
                gripper.future_masks &= future_ok[:, None, None, None]
    depth = None
    if loss_fn.uses_depth:
        targets = batch.depth_targets
        if targets is not None and future_ok is not None:  # nothing to match past the episode's end
            targets = torch.stack([targets[:, 0], targets[:, 1] * future_ok[:, None, None, None]], 1)
        depth = DepthSupervision(
            batch.depth_inputs, batch.K_inputs, batch.T_cam_from_world_inputs, targets, out.depth, out.alpha
        )
    robot_motion = batch.robot_motion
    if robot_motion is not None and future_ok is not None:  # no surface to reach past the episode's end
        robot_motion = robot_motion.without_future(future_ok)
    return loss_fn(out.rgb, batch.targets, out.gaussians.means, out.gaussians.delta_means, gripper,
                   gaussians=out.gaussians, robot_masks=batch.robot_masks_targets, depth=depth,
                   robot_motion=robot_motion)  # fmt: skip


def world_model_step(
    model: GaussianActionField,
    loss_fn: GafLoss,
    optimizer: torch.optim.Optimizer,
    batch: PairBatch,
    views_per_step: int,
    gen: torch.Generator,
    background: torch.Tensor | None = WHITE,
    render_scale: int = 1,
) -> dict[str, float]:
    """One optimisation step on ``batch`` with ``views_per_step`` random targets (drawn from ``gen``) per
    time step, rendered at ``1 / render_scale`` of the target resolution: forward, loss, backward, the
    gradient norm clipped to 1, ``optimizer.step()``. Returns the loss terms as floats."""
    model.train()
    M = batch.targets.shape[2]
    idx = torch.randperm(M, generator=gen)[: min(views_per_step, M)]
    sub = subset_targets(batch, idx, render_scale)
    out = pair_loss(loss_fn, render_pair(model, sub, background), sub)
    optimizer.zero_grad(set_to_none=True)
    out["loss"].backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
    optimizer.step()
    return {k: float(v.detach()) for k, v in out.items()}


@torch.no_grad()
def evaluate_pair(
    model: GaussianActionField,
    batch: PairBatch,
    lpips_net: torch.nn.Module | None = None,
    background: torch.Tensor | None = WHITE,
) -> tuple[dict[str, Any], torch.Tensor]:
    """Metrics and the renders ``(B, 2, M, 3, H, W)`` (clamped to [0, 1]) of every target camera.

    ``psnr_now``, ``ssim_now``, ... average the targets that are NOT input cameras (the novel views);
    ``inputs_psnr_now``/``inputs_psnr_future`` the input cameras when they are targets too;
    ``psnr_per_camera`` has every camera (dB).
    """
    model.eval()
    g = model.predict(batch)
    rendered, _ = render_targets(g, batch, background=background)
    rendered = rendered.clamp(0, 1)
    novel = [i for i, n in enumerate(batch.target_names) if n not in batch.input_names]
    inputs = [i for i, n in enumerate(batch.target_names) if n in batch.input_names]
    m: dict[str, Any] = dict(pair_metrics(rendered[:, :, novel], batch.targets[:, :, novel], lpips_net))
    per = psnr(rendered, batch.targets).mean(0)  # (2, M)
    if inputs:
        m["inputs_psnr_now"] = float(per[0, inputs].mean())
        m["inputs_psnr_future"] = float(per[1, inputs].mean())
    m["psnr_per_camera"] = {
        name: {"now": float(per[0, i]), "future": float(per[1, i])} for i, name in enumerate(batch.target_names)
    }
    return m, rendered


# --------------------------------------------------------------------------------------------------
# The loops


def _overfit_row(step: int, elapsed: float, loss: float | None, m: dict[str, Any]) -> str:
    """One line of :func:`overfit`'s table: step, seconds, loss, PSNR now / future / inputs now (dB)."""
    shown = f"{'':>9}" if loss is None else f"{loss:9.5f}"
    return (f"{step:5d} {elapsed:7.1f} {shown} {m['psnr_now']:9.2f} {m['psnr_future']:11.2f} "
            f"{m.get('inputs_psnr_now', float('nan')):10.2f}")  # fmt: skip


def overfit(
    sample: dict[str, torch.Tensor],
    camera_names: Sequence[str],
    steps: int = 500,
    lr: float = 1e-3,
    preset: str = "tiny",
    views_per_step: int = 99,
    eval_every: int = 50,
    seed: int = 0,
    time_budget: float | None = None,
    input_cameras: Sequence[str] = DEFAULT_INPUT_CAMERAS,
    loss: WorldModelLossConfig = OVERFIT_LOSS,
    coarse_fraction: float = 0.0,
    supervise_inputs: bool = False,
    backbone_lr_scale: float = 1.0,
    scene_priors: bool = True,
    plane_height: float | None = 0.0,
    init_scale: float | None = 0.005,
    scale_max_px: float | None = None,
    gripper_token: str = "off",
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Overfit one pair; returns ``{"history": [...], "final": metrics, "rendered", "batch", "model"}``.

    Adam at ``lr`` (the backbone at ``lr * backbone_lr_scale``; the paper's 0.1 is for a pretrained
    backbone, from scratch 1 learns faster), schedule of :func:`make_optimizer`; the loss is ``loss``
    (default :data:`OVERFIT_LOSS`: the MSE summed over the :data:`SCRIPT_PYRAMID` box sizes); the first
    ``coarse_fraction`` of the steps render at half resolution (4x cheaper), the rest at full resolution.
    Stops early when ``time_budget`` seconds have passed (then evaluates once more). ``supervise_inputs``
    adds the input cameras (at t and t + dt) to the targets; the reported ``psnr_now``/``psnr_future`` are
    over the other (novel) cameras only. ``scene_priors`` / ``plane_height``: the starting geometry (see
    :func:`make_model`); ``gripper_token``: the model's (:mod:`gafmodel.gripper_motion`). Evaluation
    always renders every target at full resolution.
    """
    targets = list(camera_names) if supervise_inputs else None
    batch = split_pair(sample, camera_names, input_cameras, targets)
    T_inputs = batch.T_cam_from_world_inputs[0] if scene_priors else None
    model = make_model(preset, seed, T_inputs, plane_height, init_scale=init_scale, scale_max_px=scale_max_px,
                       gripper_token=gripper_token)  # fmt: skip
    loss_fn = loss.build()
    optimizer, sched = make_optimizer(model, lr, backbone_lr_scale, steps)
    gen = torch.Generator().manual_seed(seed)
    per_step = min(views_per_step, len(batch.target_names))
    log(f"overfit: {preset} model (start depth {float(model.heads.prior_depth):.2f} m, plane z={plane_height}), "
        f"inputs {batch.input_names}, targets {batch.target_names}, {steps} steps, {per_step} views/step")  # fmt: skip
    log(f"{'step':>5} {'time_s':>7} {'loss':>9} {'psnr_now':>9} {'psnr_future':>11} {'inputs_now':>10}")
    m0, _ = evaluate_pair(model, batch)  # the untrained model, for the curve's start
    history: list[dict[str, Any]] = [{"step": 0, "time_s": 0.0, **m0}]
    log(_overfit_row(0, 0.0, None, m0))
    t0 = time.perf_counter()
    last_eval = step = 0
    for step in range(1, steps + 1):
        scale = 2 if step <= coarse_fraction * steps else 1
        out = world_model_step(model, loss_fn, optimizer, batch, views_per_step, gen, render_scale=scale)
        sched.step()
        elapsed = time.perf_counter() - t0
        over = time_budget is not None and elapsed > time_budget
        if step % eval_every == 0 or step == steps or over:
            m, _ = evaluate_pair(model, batch)
            history.append({"step": step, "time_s": round(elapsed, 1), "loss": out["loss"], **m})
            log(_overfit_row(step, elapsed, out["loss"], m))
            last_eval = step
        if over:
            log(f"time budget of {time_budget:.0f} s reached at step {step}")
            break
    if last_eval != step:
        m, _ = evaluate_pair(model, batch)
        history.append({"step": step, "time_s": round(time.perf_counter() - t0, 1), **m})
    final, rendered = evaluate_pair(model, batch)
    return {"history": history, "final": final, "rendered": rendered, "batch": batch, "model": model}


def collate(samples: Sequence[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Stack the tensors of pair samples into a batch (uint8 images become float in [0, 1])."""
    return {
        k: torch.stack([as_float(s)[k] for s in samples]) for k in samples[0] if isinstance(samples[0][k], torch.Tensor)
    }


_LOSS_TERMS = (
    "gripper_flow", "gripper_depth", "gripper_future", "gripper_now", "gripper_token", "gripper_mask", "robot_now",
    "depth", "depth_render", "silhouette",
)  # fmt: skip


def train_on_pairs(
    model: GaussianActionField,
    samples: Sequence[dict[str, torch.Tensor]],
    camera_names: Sequence[str],
    steps: int,
    lr: float,
    batch_size: int,
    views_per_step: int,
    loss: WorldModelLossConfig,
    time_budget: float | None,
    seed: int,
    log_every: int = 50,
    coarse_fraction: float = 0.0,
    supervise_inputs: bool = False,
    backbone_lr_scale: float = 1.0,
    log: Callable[[str], None] = print,
) -> list[dict[str, float]]:
    """Train on ``batch_size`` random pairs of ``samples`` per step; returns the logged curve.

    Adam (backbone at ``backbone_lr_scale`` x lr; schedule of :func:`make_optimizer`), the loss ``loss``.
    The first ``coarse_fraction`` of the steps render at half resolution; ``supervise_inputs`` adds the
    input cameras to the targets. Stops after ``time_budget`` seconds when given.
    """
    loss_fn = loss.build()
    opt, sched = make_optimizer(model, lr, backbone_lr_scale, steps)
    gen = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    curve = []
    log(f"{'step':>6} {'time_s':>7} {'loss':>9} {'mse_now':>9} {'mse_future':>10}")
    for step in range(1, steps + 1):
        idx = torch.randint(0, len(samples), (batch_size,), generator=gen).tolist()
        targets = list(camera_names) if supervise_inputs else None
        batch = split_pair(
            collate([samples[i] for i in idx]), camera_names, target_cameras=targets,
            token_cameras=model.config.token_cameras,
        )
        scale = 2 if step <= coarse_fraction * steps else 1
        out = world_model_step(model, loss_fn, opt, batch, views_per_step, gen, render_scale=scale)
        sched.step()
        elapsed = time.perf_counter() - t0
        if step % log_every == 0 or step == steps:
            extra = " ".join(f"{k}={out[k]:.4f}" for k in _LOSS_TERMS if k in out)
            log(f"{step:6d} {elapsed:7.1f} {out['loss']:9.5f} {out['mse_now']:9.5f} "
                f"{out['mse_future']:10.5f} {extra}")  # fmt: skip
            curve.append({"step": step, "time_s": round(elapsed, 1), **out})
        if time_budget is not None and elapsed > time_budget:
            log(f"time budget of {time_budget:.0f} s reached at step {step}")
            break
    return curve


# --------------------------------------------------------------------------------------------------
# Data


def load_pair(dataset: str | Path, index: int) -> tuple[dict[str, torch.Tensor], list[str]]:
    """Pair ``index`` of a gaf dataset (negative counts from the end) and its camera names."""
    from gafdata.pairs import FramePairs

    pairs = FramePairs(dataset)
    if len(pairs) == 0:
        raise ValueError(f"{dataset}: has no frame pairs")
    return pairs[index % len(pairs)], list(pairs.cameras)


def split_by_episode(pairs: Any, val_episodes: int, held_out_only: bool = False) -> tuple[list[int], list[int]]:
    """Pair indices of the training and the held-out episodes (the last ``val_episodes`` episodes) of a
    :class:`gafdata.pairs.FramePairs`; ValueError when it has no more episodes than that (with
    ``held_out_only``, a dataset only held out from, when it has fewer)."""
    ep_of_pair = np.asarray(pairs.data.episode_index)[pairs.starts]
    episodes = sorted(set(ep_of_pair.tolist()))
    if len(episodes) < val_episodes + (0 if held_out_only else 1):
        need = "at least" if held_out_only else "more than"
        raise ValueError(f"dataset has {len(episodes)} episodes; need {need} --val-episodes {val_episodes}")
    val = set(episodes[-val_episodes:])
    train_idx = [i for i, e in enumerate(ep_of_pair) if e not in val]
    val_idx = [i for i, e in enumerate(ep_of_pair) if e in val]
    return train_idx, val_idx


def cache_pairs(pairs: Any, indices: Sequence[int]) -> list[dict[str, torch.Tensor]]:
    """Decode the pairs ``indices`` of ``pairs`` once; images kept as uint8 to save memory."""
    out = []
    for i in indices:
        s = pairs[i]
        s["images"] = (s["images"] * 255).round().to(torch.uint8)
        out.append(s)
    return out
