"""Overfit a GAF world model on ONE frame pair and show that it can: the curve, and a picture.

    .venv/bin/python scripts/overfit_world_model.py --dataset DATASET [--pair 10] [--steps 500]
    .venv/bin/python scripts/overfit_world_model.py --synthetic

Inputs: the static cameras ``front_left``, ``front_right`` at t. Targets: every other camera
(``wrist``, ``novel_*``) at t (current Gaussians) and t + dt (future Gaussians), placed with the
dataset's true extrinsics, as in the paper; ``--input-targets`` supervises the input cameras too (on
one pair that costs 1.2 dB on the novel views: 24.9 against 26.1 dB at 400 steps). ``psnr_now`` /
``psnr_future`` always average the non-input cameras. Each step renders ``--views-per-step`` random
targets per time step (default all), at half resolution for the first ``--coarse-fraction`` of the
steps; evaluations render all of them at full resolution. The loss is the MSE summed over the images
and their 2, 4 and 8 px box-filtered copies (``--pyramid``).

Training from scratch (no MASt3R weights here): the model starts at the input rig's geometry, read from
the pair's extrinsics (:meth:`GaussianActionField.set_scene_priors`): the workspace depth, the rig's
relative pose and the table plane ``z = --plane-height`` (0 in our PyBullet scenes; ``--no-plane``
turns it off); the network still predicts depth and pose itself.

Prints ``step, loss, PSNR now, PSNR future, inputs PSNR`` (inputs: only with ``--input-targets``) and
writes ``--out/overfit.png`` (rows: target
now, rendered now, target future, rendered future; one column per target camera) and
``--out/overfit_curve.json``. ``--synthetic`` uses a made-up Gaussian scene rendered by our own renderer
(no dataset needed).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

from gafmodel import geometry as geo
from gafmodel.config import GafModelConfig
from gafmodel.evaluation import WHITE, save_picture
from gafmodel.losses import GafLoss
from gafmodel.metrics import pair_metrics
from gafmodel.motion_supervision import pair_gripper_targets
from gafmodel.world_model import (
    DEFAULT_INPUT_CAMERAS,
    GaussianActionField,
    PairBatch,
    render_targets,
    split_pair,
)

# --------------------------------------------------------------------------------------------------
# Data


def load_pair(dataset: str | Path, index: int) -> tuple[dict[str, torch.Tensor], list[str]]:
    """Pair ``index`` of a gaf dataset (negative counts from the end) and the camera names."""
    from gafdata.pairs import FramePairs

    pairs = FramePairs(dataset)
    if len(pairs) == 0:
        raise SystemExit(f"{dataset}: has no frame pairs")
    i = index % len(pairs)
    return pairs[i], list(pairs.cameras)


def look_at(eye: Sequence[float], target: Sequence[float] = (0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)) -> torch.Tensor:
    """``T_cam_from_world (4, 4)`` of an OpenCV camera at ``eye`` looking at ``target`` (world z up)."""
    e, t, u = (torch.tensor(x, dtype=torch.float64) for x in (eye, target, up))
    z = (t - e) / (t - e).norm()
    x = torch.linalg.cross(z, u)
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    R_world_from_cam = torch.stack([x, y, z], dim=1)
    return geo.invert_transform(geo.make_transform(R_world_from_cam, e))


def synthetic_pair(size: int = 128, seed: int = 0) -> tuple[dict[str, torch.Tensor], list[str]]:
    """A frame pair of a made-up scene, rendered by :func:`gafmodel.render.rasterize`.

    A checkered table (z = 0), a red box, and a grey 'gripper' (a cluster above the box) that moves
    6 cm down and 2 cm sideways between t and t + dt. Cameras: front_left, front_right (inputs) and
    novel_0..2 (targets), all 1.2-1.5 m from the scene centre, looking at it. White background.
    """
    from gafmodel.render import rasterize

    gen = torch.Generator().manual_seed(seed)
    pts, cols = [], []
    g = torch.linspace(-0.5, 0.5, 90)
    xx, yy = torch.meshgrid(g, g, indexing="ij")
    table = torch.stack([xx.flatten(), yy.flatten(), torch.zeros(xx.numel())], -1)
    checker = ((xx * 8).floor() + (yy * 8).floor()).flatten() % 2
    table_col = torch.stack([0.55 + 0.15 * checker, 0.35 + 0.1 * checker, 0.2 + 0.0 * checker], -1)
    pts.append(table)
    cols.append(table_col)
    box = (torch.rand(2500, 3, generator=gen) - 0.5) * torch.tensor([0.12, 0.12, 0.06]) + torch.tensor([0, 0, 0.03])
    pts.append(box)
    cols.append(torch.tensor([0.8, 0.1, 0.1]).expand(box.shape[0], 3))
    grip = (torch.rand(2000, 3, generator=gen) - 0.5) * torch.tensor([0.05, 0.14, 0.08]) + torch.tensor([0, 0, 0.2])
    pts.append(grip)
    cols.append(
        torch.tensor([0.85, 0.85, 0.9]).expand(grip.shape[0], 3)
        * (0.8 + 0.2 * torch.rand(grip.shape[0], 1, generator=gen))
    )
    means = torch.cat(pts)
    colors = torch.cat(cols).clamp(0, 1)
    is_grip = torch.zeros(means.shape[0], dtype=torch.bool)
    is_grip[-grip.shape[0] :] = True
    N = means.shape[0]
    quats = torch.tensor([0.0, 0.0, 0.0, 1.0]).expand(N, 4)
    scales = torch.full((N, 3), 0.006)
    opac = torch.full((N,), 0.95)
    moved = means + is_grip[:, None] * torch.tensor([0.0, 0.02, -0.06])

    names = ["front_left", "front_right", "novel_0", "novel_1", "novel_2"]
    eyes = [(1.0, 0.45, 0.8), (1.0, -0.45, 0.8), (0.9, 0.0, 1.0), (0.3, 0.9, 0.9), (0.3, -0.9, 0.9)]
    T = torch.stack([look_at(e, (0.0, 0.0, 0.05)) for e in eyes]).float()
    f = size * 1.1
    K = torch.tensor([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1]]).expand(len(names), 3, 3)
    images, masks = [], []
    for m in (means, moved):
        rgb, _, _ = rasterize(m, quats, scales, opac, colors, K, T, size, size, background=WHITE, backend="torch")
        images.append(rgb.permute(0, 3, 1, 2))
        _, g_alpha, _ = rasterize(
            m[is_grip], quats[is_grip], scales[is_grip], opac[is_grip], colors[is_grip], K, T, size, size,
            background=WHITE, backend="torch",
        )  # fmt: skip
        masks.append(g_alpha > 0.5)
    sample = {
        "images": torch.stack(images).clamp(0, 1),
        "K": K[None].expand(2, -1, -1, -1).clone(),
        "T_cam_from_world": T[None].expand(2, -1, -1, -1).clone(),
        "masks": torch.stack(masks),
    }
    return sample, names


# --------------------------------------------------------------------------------------------------
# Training


def _subset(batch: PairBatch, idx: torch.Tensor, render_scale: int = 1) -> PairBatch:
    """The targets ``idx`` only; with ``render_scale`` s > 1 the targets are s x s area-averaged and
    their K scaled to match (pixel centres stay at integer coordinates), so rendering costs ~s^2 less."""
    import dataclasses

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
    )


def train_step(
    model: GaussianActionField,
    loss_fn: GafLoss,
    optimizer: torch.optim.Optimizer,
    batch: PairBatch,
    views_per_step: int,
    gen: torch.Generator,
    background: torch.Tensor | None = WHITE,
    render_scale: int = 1,
) -> dict[str, float]:
    """One optimisation step on ``batch`` with ``views_per_step`` random targets per time step,
    rendered at ``1 / render_scale`` of the target resolution."""
    model.train()
    M = batch.targets.shape[2]
    k = min(views_per_step, M)
    idx = torch.randperm(M, generator=gen)[:k]
    sub = _subset(batch, idx, render_scale)
    g = model.predict(sub)
    rendered, _ = render_targets(g, sub, background=background)
    gripper = None
    if loss_fn.uses_gripper:  # motion supervision: targets from the states at t and t + dt
        gripper = pair_gripper_targets(sub, future_masks=loss_fn.gripper_weights["gripper_future"] > 0)
    out = loss_fn(rendered, sub.targets, g.means, g.delta_means, gripper, gaussians=g)
    optimizer.zero_grad(set_to_none=True)
    out["loss"].backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
    optimizer.step()
    return {k: float(v.detach()) for k, v in out.items()}


@torch.no_grad()
def evaluate(
    model: GaussianActionField,
    batch: PairBatch,
    lpips_net: torch.nn.Module | None = None,
    background: torch.Tensor | None = WHITE,
) -> tuple[dict[str, Any], torch.Tensor]:
    """Metrics and the renders ``(B, 2, M, 3, H, W)`` of every target camera.

    ``psnr_now``, ``ssim_now``, ... average the targets that are NOT input cameras (the novel views);
    ``inputs_psnr_now``/``inputs_psnr_future`` the input cameras when they are targets too;
    ``psnr_per_camera`` has every camera.
    """
    model.eval()
    g = model.predict(batch)
    rendered, _ = render_targets(g, batch, background=background)
    rendered = rendered.clamp(0, 1)
    from gafmodel.metrics import psnr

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


def make_model(
    preset: str,
    seed: int,
    T_inputs: torch.Tensor | None = None,
    plane_height: float | None = None,
    init_scale: float | None = None,
    scale_max_px: float | None = None,
    **config: Any,
) -> GaussianActionField:
    """A fresh model, started at the input rig's geometry when ``T_inputs (V, 4, 4)`` is given.

    :meth:`GaussianActionField.set_scene_priors` stands in for MASt3R's weights when training from
    scratch: depth of the workspace, the rig's relative pose and (``plane_height``, m) the table plane
    as the starting surface; the network still predicts depth and pose itself.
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
    a higher rate than 1e-3 is unstable from scratch.)
    """
    optimizer = torch.optim.Adam(model.param_groups(lr, backbone_lr_scale), lr=lr)
    warm = max(1, steps // 20)
    decay_start = (1.0 - DECAY_FRACTION) * steps

    def schedule(s: int) -> float:
        tail = 1.0 if s < decay_start else max(0.0, (steps - s) / (steps - decay_start))
        return min(1.0, (s + 1) / warm) * tail

    return optimizer, torch.optim.lr_scheduler.LambdaLR(optimizer, schedule)


def add_start_arguments(ap: argparse.ArgumentParser) -> None:
    """The options shared with ``eval_world_model.py``: targets per step, backbone rate, the start."""
    ap.add_argument(
        "--views-per-step", type=int, default=99, help="random targets rendered per time step (default all)"
    )
    ap.add_argument("--backbone-lr-scale", type=float, default=1.0, help="backbone lr relative to the heads")
    ap.add_argument("--plane-height", type=float, default=0.0, help="table plane z (m, world) of the start")
    ap.add_argument("--no-plane", action="store_true", help="start from a constant depth, not the table plane")
    ap.add_argument(
        "--scale-max-px", type=float, default=None,
        help="cap of the Gaussian scales in source-view pixels (default: the preset's, tiny 1; 0 = none)",
    )  # fmt: skip
    ap.add_argument(
        "--pyramid", type=parse_sizes, default=(1, 2, 4, 8),
        help="box sizes (px) at which the MSE is summed, comma-separated (default 1,2,4,8; 1 = plain MSE)",
    )  # fmt: skip


#: Default weights of the motion supervision (gripper flow, gripper depth, gripper future) in the
#: scripts; ``--paper-loss`` sets all three to 0 (the paper's photometric loss).
GRIPPER_WEIGHTS = (1.0, 0.1, 1.0)
#: Default weights of the gripper token's terms (token motion, gripper mask), used with --gripper-token.
GRIPPER_TOKEN_WEIGHTS = (1.0, 0.1)


def add_loss_arguments(ap: argparse.ArgumentParser) -> None:
    """The motion-supervision options (see :mod:`gafmodel.motion_supervision`)."""
    f, d, u = GRIPPER_WEIGHTS
    ap.add_argument("--gripper-flow", type=float, default=f, help=f"gripper flow weight (default {f})")
    ap.add_argument("--gripper-depth", type=float, default=d, help=f"gripper depth weight (default {d})")
    ap.add_argument("--gripper-future", type=float, default=u, help=f"gripper-masked future MSE weight (default {u})")
    ap.add_argument("--paper-loss", action="store_true", help="no motion supervision: the paper's loss only")
    tw, mw = GRIPPER_TOKEN_WEIGHTS
    ap.add_argument(
        "--gripper-token", default="off", choices=["off", "images", "images+state"],
        help="the gripper's motion as one rigid transform (gafmodel.gripper_motion; default off)",
    )  # fmt: skip
    ap.add_argument("--gripper-token-weight", type=float, default=tw, help=f"gripper token weight (default {tw})")
    ap.add_argument("--gripper-mask-weight", type=float, default=mw, help=f"gripper mask BCE weight (default {mw})")


def gripper_loss_weights(args: argparse.Namespace) -> dict[str, float]:
    """``GafLoss`` keyword arguments of :func:`add_loss_arguments`' options."""
    weights = {
        "gripper_flow_weight": args.gripper_flow,
        "gripper_depth_weight": args.gripper_depth,
        "gripper_future_weight": args.gripper_future,
        "gripper_token_weight": args.gripper_token_weight,
        "gripper_mask_weight": args.gripper_mask_weight,
    }
    return {k: 0.0 if args.paper_loss else float(v) for k, v in weights.items()}


def start_plane_height(args: argparse.Namespace) -> float | None:
    """The table plane z (m) of the start from :func:`add_start_arguments`' options, None for none."""
    return None if args.no_plane else args.plane_height


def parse_sizes(text: str) -> tuple[int, ...]:
    """``"1,2,4,8"`` -> ``(1, 2, 4, 8)`` (for ``--pyramid``)."""
    try:
        sizes = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers such as 1,2,4,8, got {text!r}") from None
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"box sizes must be >= 1, got {text!r}")
    return sizes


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
    lpips_weight: float = 0.0,
    coarse_fraction: float = 0.0,
    supervise_inputs: bool = False,
    backbone_lr_scale: float = 1.0,
    scene_priors: bool = True,
    plane_height: float | None = 0.0,
    init_scale: float | None = 0.005,
    pyramid: Sequence[int] = (1, 2, 4, 8),
    scale_max_px: float | None = None,
    gripper_weights: dict[str, float] | None = None,
    gripper_token: str = "off",
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Overfit one pair; returns ``{"history": [...], "final": metrics, "rendered", "batch", "model"}``.

    Adam at ``lr`` (the backbone at ``lr * backbone_lr_scale``; the paper's 0.1 is for a pretrained
    backbone, from scratch 1 learns faster), schedule of :func:`make_optimizer`; the loss is the MSE
    summed over the ``pyramid`` box sizes (:func:`gafmodel.losses.pyramid_mse`); the first
    ``coarse_fraction`` of the steps render at half resolution (4x cheaper), the rest at full resolution.
    Stops early when ``time_budget`` seconds have passed (then evaluates once more). ``lpips_weight`` 0 by default: on
    one pair MSE is the target. ``supervise_inputs`` adds the input cameras (at t and t + dt) to the
    targets; the reported ``psnr_now``/``psnr_future`` are over the other (novel) cameras only.
    ``scene_priors`` / ``plane_height``: the starting geometry (see :func:`make_model`).
    ``gripper_weights``: ``GafLoss``'s motion-supervision weights (None: the paper's loss);
    ``gripper_token``: the model's (:mod:`gafmodel.gripper_motion`).
    Evaluation always renders every target at full resolution.
    """
    targets = list(camera_names) if supervise_inputs else None
    batch = split_pair(sample, camera_names, input_cameras, targets)
    model = make_model(
        preset,
        seed,
        batch.T_cam_from_world_inputs[0] if scene_priors else None,
        plane_height,
        init_scale=init_scale,
        scale_max_px=scale_max_px,
        gripper_token=gripper_token,
    )
    loss_fn = GafLoss(
        lpips_weight=lpips_weight, lpips="auto" if lpips_weight > 0 else None, pyramid=tuple(pyramid),
        **(gripper_weights or {}),
    )  # fmt: skip
    optimizer, sched = make_optimizer(model, lr, backbone_lr_scale, steps)
    gen = torch.Generator().manual_seed(seed)
    history: list[dict[str, Any]] = []
    per_step = min(views_per_step, len(batch.target_names))
    log(f"overfit: {preset} model (start depth {float(model.heads.prior_depth):.2f} m, plane z={plane_height}), "
        f"inputs {batch.input_names}, targets {batch.target_names}, {steps} steps, {per_step} views/step")  # fmt: skip
    log(f"{'step':>5} {'time_s':>7} {'loss':>9} {'psnr_now':>9} {'psnr_future':>11} {'inputs_now':>10}")
    m0, _ = evaluate(model, batch)  # the untrained model, for the curve's start
    history.append({"step": 0, "time_s": 0.0, **m0})
    log(f"{0:5d} {0.0:7.1f} {'':>9} {m0['psnr_now']:9.2f} {m0['psnr_future']:11.2f} "
        f"{m0.get('inputs_psnr_now', float('nan')):10.2f}")  # fmt: skip
    t0 = time.perf_counter()
    last_eval = -1
    step = 0
    for step in range(1, steps + 1):
        scale = 2 if step <= coarse_fraction * steps else 1
        out = train_step(model, loss_fn, optimizer, batch, views_per_step, gen, render_scale=scale)
        sched.step()
        elapsed = time.perf_counter() - t0
        over = time_budget is not None and elapsed > time_budget
        if step % eval_every == 0 or step == steps or over:
            m, _ = evaluate(model, batch)
            row = {"step": step, "time_s": round(elapsed, 1), "loss": out["loss"], **m}
            history.append(row)
            log(
                f"{step:5d} {elapsed:7.1f} {out['loss']:9.5f} {m['psnr_now']:9.2f} {m['psnr_future']:11.2f} "
                f"{m.get('inputs_psnr_now', float('nan')):10.2f}"
            )
            last_eval = step
        if over:
            log(f"time budget of {time_budget:.0f} s reached at step {step}")
            break
    if last_eval != step:
        m, _ = evaluate(model, batch)
        history.append({"step": step, "time_s": round(time.perf_counter() - t0, 1), **m})
    final, rendered = evaluate(model, batch)
    return {"history": history, "final": final, "rendered": rendered, "batch": batch, "model": model}


# --------------------------------------------------------------------------------------------------
# Picture


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--dataset", help="a gaf frame-pair dataset (e.g. from `gafdata sim` + `gafdata convert`)")
    src.add_argument("--synthetic", action="store_true", help="a made-up Gaussian scene instead of a dataset")
    ap.add_argument("--pair", type=int, default=10, help="pair index in the dataset (default 10)")
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--preset", default="tiny", choices=["tiny", "base", "large"])
    add_start_arguments(ap)
    add_loss_arguments(ap)
    ap.add_argument("--input-targets", action="store_true", help="supervise the input cameras too")
    ap.add_argument("--eval-every", type=int, default=50)
    ap.add_argument("--time-budget", type=float, default=None, help="stop after this many seconds")
    ap.add_argument("--lpips-weight", type=float, default=0.0)
    ap.add_argument("--coarse-fraction", type=float, default=0.0, help="share of steps rendered at half res")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="overfit_out", help="folder for overfit.png and overfit_curve.json")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.synthetic:
        sample, names = synthetic_pair(seed=args.seed)
    else:
        sample, names = load_pair(args.dataset, args.pair)
    res = overfit(
        sample, names, steps=args.steps, lr=args.lr, preset=args.preset, views_per_step=args.views_per_step,
        eval_every=args.eval_every, seed=args.seed, time_budget=args.time_budget,
        lpips_weight=args.lpips_weight, coarse_fraction=args.coarse_fraction,
        supervise_inputs=args.input_targets, backbone_lr_scale=args.backbone_lr_scale,
        plane_height=start_plane_height(args), pyramid=args.pyramid,
        scale_max_px=args.scale_max_px,
        gripper_weights=gripper_loss_weights(args) if "state" in sample else None,  # synthetic: no state
        gripper_token=args.gripper_token if "state" in sample else "off",
    )  # fmt: skip
    out = Path(args.out)
    png = save_picture(out / "overfit.png", res["batch"], res["rendered"])
    (out / "overfit_curve.json").write_text(json.dumps(res["history"], indent=1))
    f = res["final"]
    print(f"final: PSNR now {f['psnr_now']:.2f} dB, future {f['psnr_future']:.2f} dB; "
          f"SSIM now {f['ssim_now']:.3f}, future {f['ssim_future']:.3f}")  # fmt: skip
    for name, v in f["psnr_per_camera"].items():
        print(f"  {name:>12}: now {v['now']:.2f} dB, future {v['future']:.2f} dB")
    print(f"picture: {png}")
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
