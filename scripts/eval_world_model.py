"""Train a GAF world model on a small PyBullet dataset and report held-out pairs' image quality.

    .venv/bin/gafdata sim --task push_button --episodes 8 --out /tmp/demos
    .venv/bin/gafdata convert /tmp/demos --out /tmp/ds
    .venv/bin/python scripts/eval_world_model.py --dataset /tmp/ds --val-episodes 2 --steps 1500

Split: the last ``--val-episodes`` episodes are held out (no frame of theirs is seen in training).
Inputs: ``front_left``, ``front_right`` at t; targets: every other camera at t and t + dt, placed with
the dataset's extrinsics. Reported per held-out pair and averaged: PSNR, SSIM (scikit-image
compatible), LPIPS (only when the VGG16 weights are on disk) for current and future views; the
"static" future baseline (current Gaussians rendered at t + dt, i.e. a zero motion head); and the init
action's error against the recorded end-effector motion (gripper masks of the input views, weighted
Kabsch). ``--checkpoint`` evaluates a saved model (or a GAF policy checkpoint folder) without training,
on the last ``--val-episodes`` episodes, which may be all of them. Where the dataset has robot masks, the
arm's links (robot minus gripper) get their own PSNR at t and t + dt. ``--baseline-checkpoint`` scores a
second saved model on the same pairs and prints the paired differences (this model minus the baseline)
of the novel views, the arm and the gripper region, with 95 % bootstrap intervals. Writes ``--out/metrics.json`` and
``--out/model.pt``; ``--save-policy DIR`` also writes the model as a world-model-stage GAF policy
checkpoint (``config.json``, ``model.safetensors`` and LeRobot's processor files), for
``lerobot-train --policy.stage=refiner --policy.world_model_path=DIR``, ``lerobot-eval --policy.path=DIR``
(the init-action arm) and ``scripts/eval_chunks.py``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gaf.token_fit import load_saved_model
from gaf.training_options import (
    add_loss_arguments,
    add_start_arguments,
    loss_config,
    loss_data_problem,
    start_plane_height,
)
from gafdata.profile import CALIBRATION_KEY
from gafmodel.evaluation import (
    as_float,
    evaluate_pairs,
    gripper_gain,
    paired_difference,
    region_gain,
    save_picture,
)
from gafmodel.losses import load_lpips
from gafmodel.training import cache_pairs, make_model, split_by_episode, train_on_pairs
from gafmodel.world_model import DEFAULT_INPUT_CAMERAS, GaussianActionField, split_pair

#: The per-pair figures compared with ``--baseline-checkpoint``: (row key, label).
COMPARED = (
    ("psnr_now", "novel views at t"),
    ("psnr_future", "novel views at t+dt"),
    ("psnr_now_arm", "arm at t"),
    ("psnr_future_arm", "arm at t+dt"),
    ("psnr_now_gripper", "gripper at t"),
    ("psnr_future_gripper", "gripper region at t+dt"),
    ("depth_mm_now", "depth error at t"),
    ("depth_mm_now_arm", "arm's depth error at t"),
    ("depth_mm_future_arm", "arm's depth error t+dt"),
    ("floaters_now", "background covered"),
    ("robot_chamfer_mm", "robot's chamfer t+dt"),
    ("robot_flow_mm", "robot's surface moved, t+dt"),
)
#: The units of :data:`COMPARED`'s figures other than PSNR (dB).
UNITS = {"depth_mm_now": "mm", "depth_mm_now_arm": "mm", "depth_mm_future_arm": "mm", "floaters_now": "",
         "robot_chamfer_mm": "mm", "robot_flow_mm": "mm"}


def compare_with_baseline(
    rows: Sequence[dict[str, Any]], baseline: GaussianActionField, samples: Sequence[dict[str, Any]],
    names: Sequence[str], label: str,
) -> dict[str, Any]:  # fmt: skip
    """Score ``baseline`` on ``samples`` (those ``rows`` came from) and print this model minus it, paired."""
    _, base_rows, _ = evaluate_pairs(baseline, samples, names, None)
    out: dict[str, Any] = {"checkpoint": label, "pairs": base_rows, "differences": {}}
    print(f"paired against the baseline {label} (this model minus it, 95 % bootstrap CI over pairs):")
    for key, text in COMPARED:
        d = paired_difference(rows, base_rows, key)
        if d is None:
            continue
        out["differences"][key] = d
        lo, hi = d["ci95_pairs"]
        unit = UNITS.get(key, "dB")
        print(f"  {text:>22}: {d['mean']:+.2f} {unit} ({lo:+.2f} to {hi:+.2f}; n={d['n']}, {d['below_zero']} below 0)")
    return out


def paired_ratio(
    rows: Sequence[dict[str, Any]], num: str, den: str, n_boot: int = 2000, seed: int = 0
) -> dict[str, Any] | None:
    """``mean(num) / mean(den)`` over the pairs that have both, with a 95 % bootstrap interval that
    resamples whole episodes (pairs of one episode are not independent)."""
    ok = [r for r in rows if r.get(num) is not None and r.get(den) is not None]
    if not ok:
        return None
    eps = sorted({r["episode"] for r in ok})
    by_ep = {e: ([r[num] for r in ok if r["episode"] == e], [r[den] for r in ok if r["episode"] == e])
             for e in eps}  # fmt: skip
    rng = np.random.default_rng(seed)
    ratios = []
    for _ in range(n_boot):
        pick = rng.integers(0, len(eps), len(eps))
        a = sum(sum(by_ep[eps[i]][0]) for i in pick)
        b = sum(sum(by_ep[eps[i]][1]) for i in pick)
        ratios.append(a / b if b > 0 else float("nan"))
    lo, hi = np.nanpercentile(ratios, [2.5, 97.5])
    ratio = sum(r[num] for r in ok) / max(sum(r[den] for r in ok), 1e-12)
    return {"ratio": float(ratio), "ci95": [float(lo), float(hi)], "n": len(ok), "episodes": len(eps)}


def save_policy(model: GaussianActionField, dataset: str | Path, out_dir: str | Path, **config: Any) -> Path:
    """Write ``model`` as a world-model-stage GAF policy checkpoint for ``dataset``'s features.

    ``config``: further :class:`GafConfig` fields (e.g. ``model_size``, ``dt_frames``, the loss settings
    it was trained with, for the record). The policy's GAF must have ``model``'s architecture.
    """
    from lerobot.configs.types import FeatureType
    from lerobot.utils.feature_utils import dataset_to_policy_features
    from lerobot_policy_gaf import GafConfig, GafPolicy, make_gaf_pre_post_processors

    info = json.loads((Path(dataset) / "meta" / "info.json").read_text())
    feats = dataset_to_policy_features(info["features"])
    outputs = {k: f for k, f in feats.items() if f.type is FeatureType.ACTION}
    inputs = {k: f for k, f in feats.items() if k not in outputs}
    names = list(info["features"][CALIBRATION_KEY]["names"])
    cfg = GafConfig(
        stage="world_model", input_features=inputs, output_features=outputs, calibration_names=names,
        device="cpu", **config,
    )  # fmt: skip
    policy = GafPolicy(cfg)
    assert policy.gaf is not None
    policy.gaf.load_state_dict(model.state_dict(), strict=True)
    out = Path(out_dir)
    policy.save_pretrained(out)
    pre, post = make_gaf_pre_post_processors(cfg, dataset_stats=None)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--val-episodes", type=int, default=1, help="last episodes held out (default 1)")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--lr", type=float, default=1e-3, help="heads' learning rate")
    ap.add_argument("--batch-size", type=int, default=1)
    add_start_arguments(ap)
    add_loss_arguments(ap)
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    ap.add_argument("--lpips-weight", type=float, default=0.05)
    ap.add_argument("--preset", default="tiny", choices=["tiny", "base", "large"])
    ap.add_argument("--time-budget", type=float, default=None, help="stop training after this many seconds")
    ap.add_argument("--max-val-pairs", type=int, default=None, help="evaluate at most this many held-out pairs")
    ap.add_argument(
        "--checkpoint", default=None,
        help="evaluate this saved model instead of training: a model.pt of this script or a GAF policy "
        "checkpoint folder (lerobot-train's pretrained_model, gaf.token_fit --into-policy's output)",
    )  # fmt: skip
    ap.add_argument(
        "--baseline-checkpoint", default=None,
        help="also score this saved model on the same held-out pairs and print the paired differences",
    )  # fmt: skip
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--save-policy", default=None, help="also write a world-model-stage GAF policy checkpoint here")
    ap.add_argument("--out", default="eval_out")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    from gafdata.pairs import FramePairs

    pairs = FramePairs(args.dataset)
    names = list(pairs.cameras)
    missing = [c for c in DEFAULT_INPUT_CAMERAS if c not in names]
    if missing:
        raise SystemExit(f"{args.dataset}: lacks input cameras {missing} (has {names})")
    try:  # a saved model trains on nothing: every episode may be held out
        train_idx, val_idx = split_by_episode(pairs, args.val_episodes, held_out_only=bool(args.checkpoint))
    except ValueError as e:
        raise SystemExit(f"{args.dataset}: {e}") from None
    if args.max_val_pairs is not None and len(val_idx) > args.max_val_pairs:
        val_idx = [val_idx[int(i)] for i in np.linspace(0, len(val_idx) - 1, args.max_val_pairs).round()]
    print(f"{args.dataset}: {len(train_idx)} training pairs, {len(val_idx)} held-out pairs "
          f"(last {args.val_episodes} episode(s)); cameras {names}")  # fmt: skip
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(args.seed)
    curve: list[dict[str, float]] = []
    if args.checkpoint:
        model = load_saved_model(args.checkpoint)
    else:
        t0 = time.perf_counter()
        train_samples = cache_pairs(pairs, train_idx)
        problem = loss_data_problem(args, train_samples[0], str(args.dataset))
        if problem:
            raise SystemExit(problem)
        print(f"decoded {len(train_samples)} training pairs in {time.perf_counter() - t0:.1f} s")
        # Starting geometry from the TRAINING split's extrinsics (see make_model).
        first = split_pair(as_float(train_samples[0]), names)
        model = make_model(
            args.preset, args.seed, first.T_cam_from_world_inputs[0], start_plane_height(args),
            init_scale=0.005, scale_max_px=args.scale_max_px, gripper_token=args.gripper_token,
        )  # fmt: skip
        curve = train_on_pairs(
            model, train_samples, names, args.steps, args.lr, args.batch_size, args.views_per_step,
            loss_config(args), args.time_budget, args.seed, backbone_lr_scale=args.backbone_lr_scale,
        )  # fmt: skip
        torch.save({"config": model.config.to_dict(), "state_dict": model.state_dict()}, out / "model.pt")
    if args.save_policy:
        path = save_policy(
            model, args.dataset, args.save_policy, model_size=args.preset,
            lpips_weight=args.lpips_weight, loss_pyramid=list(args.pyramid),
            prior_plane_height=start_plane_height(args),
            motion_supervision=not args.paper_loss, loss_gripper_flow=args.gripper_flow,
            loss_gripper_depth=args.gripper_depth, loss_gripper_future=args.gripper_future,
            loss_gripper_now=args.gripper_now, loss_robot_now=args.robot_now, loss_depth=args.depth,
            loss_depth_render=args.depth_render, loss_silhouette=args.silhouette,
            loss_silhouette_future=not args.silhouette_now_only, loss_robot_motion=args.robot_motion,
            loss_robot_motion_anchor=args.robot_motion_anchor, gripper_token=args.gripper_token,
            loss_gripper_token=args.gripper_token_weight, loss_gripper_mask=args.gripper_mask_weight,
        )  # fmt: skip
        print(f"wrote the world-model policy checkpoint {path}")
    lpips_net = load_lpips()
    val_samples = cache_pairs(pairs, val_idx)
    mean, rows, first = evaluate_pairs(model, val_samples, names, lpips_net)
    result = {"dataset": str(args.dataset), "train_pairs": len(train_idx), "val_pairs": len(val_idx),
              "args": vars(args), "mean": mean, "pairs": rows, "curve": curve}  # fmt: skip
    if first is not None:
        save_picture(out / "heldout.png", *first)

    def f(key: str, fmt: str = "{:.2f}") -> str:
        v = mean.get(key)
        return "n/a" if v is None else fmt.format(v)

    print(f"held-out ({len(val_idx)} pairs): PSNR now {f('psnr_now')} dB, future {f('psnr_future')} dB "
          f"(static baseline {f('psnr_future_static')} dB); SSIM now {f('ssim_now', '{:.3f}')}, "
          f"future {f('ssim_future', '{:.3f}')}; LPIPS now {f('lpips_now', '{:.3f}')}, "
          f"future {f('lpips_future', '{:.3f}')}")  # fmt: skip
    print(f"gripper region at t+dt: PSNR {f('psnr_future_gripper')} dB against "
          f"{f('psnr_future_gripper_static')} dB for the static copy; at t {f('psnr_now_gripper')} dB")  # fmt: skip
    if mean.get("psnr_now_arm") is not None:
        print(f"arm links (robot masks minus the gripper's): PSNR at t {f('psnr_now_arm')} dB, at t+dt "
              f"{f('psnr_future_arm')} dB (static copy {f('psnr_future_arm_static')} dB)")  # fmt: skip
    if mean.get("depth_mm_now") is not None:
        print(f"depth (rendered against the dataset's depth maps, covered pixels): error at t "
              f"{f('depth_mm_now', '{:.0f}')} mm, t+dt {f('depth_mm_future', '{:.0f}')} mm; arm at t "
              f"{f('depth_mm_now_arm', '{:.0f}')} mm, t+dt {f('depth_mm_future_arm', '{:.0f}')} mm; covered "
              f"{f('covered_now', '{:.3f}')} of the surface and {f('floaters_now', '{:.3f}')} of the background; "
              f"input Gaussians {f('inputs_point_mm', '{:.0f}')} mm from their surface points")  # fmt: skip
    gain = gripper_gain(rows)
    if gain is not None:
        (lo, hi), (elo, ehi) = gain["ci95_pairs"], gain["ci95_episodes"]
        print(f"gripper region, render - static copy (paired): {gain['mean']:+.2f} dB (95 % bootstrap CI over "
              f"pairs {lo:+.2f} to {hi:+.2f}, over episodes {elo:+.2f} to {ehi:+.2f}; n={gain['n']} pairs, "
              f"{gain['below_zero']} below 0)")  # fmt: skip
        result["gripper_gain"] = gain
    for name, key, static, unit in (
        ("arm links' PSNR at t+dt", "psnr_future_arm", "psnr_future_arm_static", "dB"),
        ("robot's chamfer to its surface at t+dt", "robot_chamfer_mm", "robot_chamfer_static_mm", "mm"),
        ("robot's true surface at t moved by its motion, chamfer at t+dt", "robot_flow_mm", "robot_flow_static_mm",
         "mm"),
    ):
        d = region_gain(rows, key, static)
        if d is not None:
            (lo, hi), (elo, ehi) = d["ci95_pairs"], d["ci95_episodes"]
            print(f"{name}, render - static copy (paired): {d['mean']:+.2f} {unit} (95 % CI over pairs "
                  f"{lo:+.2f} to {hi:+.2f}, over episodes {elo:+.2f} to {ehi:+.2f}; n={d['n']}); moved "
                  f"{f(key)} {unit}, static {f(static)} {unit}")  # fmt: skip
            result[f"{key}_gain"] = d
    print(
        f"init action vs recorded EE motion: {f('init_action_trans_mm', '{:.1f}')} mm, "
        f"{f('init_action_rot_deg', '{:.2f}')} deg; hold still {f('ee_motion_mm', '{:.1f}')} mm, "
        f"{f('hold_still_rot_deg', '{:.2f}')} deg"
    )
    ratio = paired_ratio(rows, "init_action_trans_mm", "ee_motion_mm")
    if ratio is not None:
        lo, hi = ratio["ci95"]
        print(f"init action / hold still translation error: {ratio['ratio']:.3f} "
              f"(95 % bootstrap CI over episodes {lo:.3f}-{hi:.3f}, n={ratio['n']} pairs)")  # fmt: skip
        result["init_action_over_hold_still"] = ratio
    for name, v in mean["psnr_per_camera"].items():  # type: ignore[union-attr]
        print(f"  {name:>12}: PSNR now {v['now']:.2f} dB, future {v['future']:.2f} dB")
    if args.baseline_checkpoint:
        result["baseline"] = compare_with_baseline(
            rows, load_saved_model(args.baseline_checkpoint), val_samples, names, args.baseline_checkpoint
        )
    (out / "metrics.json").write_text(json.dumps(result, indent=1))
    print(f"wrote {out / 'metrics.json'}")
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
