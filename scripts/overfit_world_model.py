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
(no dataset needed). The loop, its schedule and its loss are :func:`gafmodel.training.overfit`'s.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from gaf.training_options import (
    add_loss_arguments,
    add_start_arguments,
    loss_config,
    loss_data_problem,
    start_plane_height,
)
from gafmodel import geometry as geo
from gafmodel.evaluation import WHITE, save_picture
from gafmodel.training import load_pair, overfit

# --------------------------------------------------------------------------------------------------
# Data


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
    centre = torch.tensor([0.0, 0.0, 0.05], dtype=torch.float64)
    T = torch.stack([geo.look_at(torch.tensor(e, dtype=torch.float64), centre) for e in eyes]).float()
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
# Command line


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
        try:
            sample, names = load_pair(args.dataset, args.pair)
        except ValueError as e:
            raise SystemExit(str(e)) from None
    problem = loss_data_problem(args, sample, "the synthetic pair" if args.synthetic else str(args.dataset))
    if problem:
        raise SystemExit(problem)
    res = overfit(
        sample, names, steps=args.steps, lr=args.lr, preset=args.preset, views_per_step=args.views_per_step,
        eval_every=args.eval_every, seed=args.seed, time_budget=args.time_budget,
        loss=loss_config(args, motion_supervision="state" in sample),  # synthetic: no state
        coarse_fraction=args.coarse_fraction,
        supervise_inputs=args.input_targets, backbone_lr_scale=args.backbone_lr_scale,
        plane_height=start_plane_height(args), scale_max_px=args.scale_max_px,
        gripper_token=args.gripper_token if "state" in sample else "off",
    )  # fmt: skip
    out = Path(args.out)
    png = save_picture(out / "overfit.png", res["batch"], res["rendered"])
    (out / "overfit_curve.json").write_text(json.dumps(res["history"], indent=1))
    f = res["final"]
    # The printed summary shares only its shape with scripts/eval_chunks.py's (other fields); nothing to share.
    print(f"final: PSNR now {f['psnr_now']:.2f} dB, future {f['psnr_future']:.2f} dB; "
          f"SSIM now {f['ssim_now']:.3f}, future {f['ssim_future']:.3f}")  # fmt: skip
    for name, v in f["psnr_per_camera"].items():
        print(f"  {name:>12}: now {v['now']:.2f} dB, future {v['future']:.2f} dB")
    print(f"picture: {png}")
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
