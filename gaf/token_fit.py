"""Fit a world model's gripper token on its own frozen decoder tokens (a second, cheap training stage).

    .venv/bin/python scripts/fit_gripper_token.py --checkpoint WM/model.pt --dataset DS --val-episodes 4 \\
        [--val-dataset DS_VAL] [--gripper-token images] [--steps 3000] [--batch-size 32] --out WM/model_token.pt

Trained jointly with the renders at batch 1, the token sees one noisy pair per step and its gradient is
clipped together with the whole network's. Here the backbone runs once per training pair (its last
decoder tokens are cached), and only :class:`gafmodel.gripper_motion.GripperMotionHead` is trained, at
``--batch-size`` pairs per step, on the token loss of :func:`gafmodel.motion_supervision.gripper_token_losses`
(motion at the end-effector origin, rotation, opening change) from the recorded states. Everything else
in the checkpoint is unchanged. Prints the token's end-effector error at t + dt on the training and the
held-out pairs (the last ``--val-episodes`` episodes, never trained on) against holding still.
``--gripper-token images`` fits a fresh images-only head instead (the ablation without the end-effector
state; the rest of the network is the checkpoint's). With
``--val-dataset`` every episode of ``--dataset`` trains and the held-out episodes are the last
``--val-episodes`` of ``--val-dataset`` (e.g. more demos for the token than the world model saw, held out
on the world model's own held-out episodes; the two must not share episodes). Also run by
``gafdata demo``'s step "fit gripper token" (``python -m gaf.token_fit``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import torch

from gafmodel.config import GafModelConfig
from gafmodel.evaluation import as_float
from gafmodel.geometry import transform_points
from gafmodel.motion_supervision import GripperTargets, ee_from_state, ee_motion_in_cam0, gripper_token_losses
from gafmodel.training import split_by_episode
from gafmodel.world_model import GaussianActionField, split_pair


def token_inputs(
    model: GaussianActionField, pairs: Any, indices: list[int], names: list[str]
) -> dict[str, torch.Tensor]:
    """Cached inputs and targets of the token for ``indices``: the last decoder tokens ``(P, V, T, D)``,
    the images of the ``token_cameras`` ``(P, Vt, 3, H, W)`` (``(P, 0)`` without),
    ``T_cam0_from_ee (P, 4, 4)``, opening ``(P,)``, true motion in cam0 ``(P, 4, 4)``, opening change, and
    ``first (P,)``: whether the pair starts at frame 0, where the state is the same in every episode and
    only the images say where to go."""
    keys = ("tokens", "token_images", "T_c0_ee", "opening", "T_motion", "change", "first")
    out: dict[str, list[torch.Tensor]] = {k: [] for k in keys}
    model.eval()
    with torch.no_grad():
        for i in indices:
            # only the inputs are used
            sample = pairs[i]
            b = split_pair(as_float(sample), names, target_cameras=names, token_cameras=model.config.token_cameras)
            assert b.state is not None
            tokens = model.backbone(b.inputs, b.K_inputs)[-1]
            token_images = b.token_inputs if b.token_inputs is not None else torch.zeros(1, 0)
            T_w_ee, open_both = ee_from_state(b.state)  # (B, 2, 4, 4), (B, 2) at t and t + dt
            T_c0_w = b.T_cam_from_world_inputs[:, 0].float()
            T_c0_ee, opening = T_c0_w @ T_w_ee[:, 0], open_both[:, 0]
            motion = ee_motion_in_cam0(T_c0_w, T_w_ee[:, 0], T_w_ee[:, 1])
            rows = {"tokens": tokens, "token_images": token_images, "T_c0_ee": T_c0_ee, "opening": opening,
                    "T_motion": motion, "change": open_both[:, 1] - open_both[:, 0],
                    "first": torch.tensor([int(sample["frame_index"]) == 0])}  # fmt: skip
            for k, v in rows.items():
                out[k].append(v)
    return {k: torch.cat(v) for k, v in out.items()}


def token_loss(model: GaussianActionField, data: dict[str, torch.Tensor], idx: torch.Tensor, grid: tuple[int, int]):
    """The token's loss terms and its end-effector error (m) on the cached pairs ``idx``."""
    from gafmodel.gripper_motion import rigid_motion

    head = model.gripper_head
    assert head is not None
    T_c0_ee = data["T_c0_ee"][idx]
    token_images = data["token_images"][idx] if head.camera_encoder is not None else None
    translation, rotvec, opening_next = head(data["tokens"][idx], grid, T_c0_ee, data["opening"][idx], token_images)
    change = opening_next - data["opening"][idx]
    origin = T_c0_ee[:, :3, 3]
    motion = rigid_motion(translation, rotvec, origin)
    n = len(idx)
    targets = GripperTargets(
        mask=torch.ones(n, 1, dtype=torch.bool), points=torch.zeros(n, 1, 3), T_motion=data["T_motion"][idx],
        part=torch.zeros(n, 1, dtype=torch.long), finger_shift=torch.zeros(n, 1, 3), ee_origin=origin,
        opening_change=data["change"][idx],
    )  # fmt: skip
    terms = gripper_token_losses(motion, change, torch.ones(n, 1), targets)
    moved = transform_points(motion, origin[:, None])[:, 0]
    true = transform_points(data["T_motion"][idx], origin[:, None])[:, 0]
    opening_error = (change - data["change"][idx]).abs()
    return terms["gripper_token"], (moved - true).norm(dim=-1), (true - origin).norm(dim=-1), opening_error


def load_world_model(path: Path) -> tuple[GafModelConfig, dict[str, torch.Tensor]]:
    """The GAF config and weights of ``path``: a ``model.pt`` of ``scripts/eval_world_model.py``, or a GAF
    policy checkpoint folder (``.../pretrained_model`` of ``lerobot-train --policy.type=gaf``, either stage)."""
    if path.is_dir():
        from lerobot_policy_gaf import GafPolicy

        if not (path / "config.json").is_file():
            raise SystemExit(f"--checkpoint {path}: a folder without config.json is not a GAF policy checkpoint")
        policy = GafPolicy.from_pretrained(path)
        if policy.gaf is None:
            raise SystemExit(f"--checkpoint {path}: the policy has no world model (use_world_model=false)")
        return policy.gaf.config, policy.gaf.state_dict()
    if not path.is_file():
        raise SystemExit(f"--checkpoint {path}: no such file")
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    return GafModelConfig.from_dict(ckpt["config"]), ckpt["state_dict"]


def load_saved_model(path: str | Path) -> GaussianActionField:
    """:func:`load_world_model`'s config and weights as a :class:`GaussianActionField`."""
    config, state = load_world_model(Path(path))
    model = GaussianActionField(config)
    model.load_state_dict(state)
    return model


def into_policy(model: GaussianActionField, src: Path, dst: Path) -> Path:
    """Save the GAF policy checkpoint ``src`` with ``model`` as its world model to ``dst``
    (its processors are copied); the GAF architectures must match, except for the kind of gripper token
    and its ``token_cameras``, which ``dst`` takes from ``model`` (e.g. the images-only token fitted for a
    policy trained with the state-fed one: the refiner does not read the token)."""
    import shutil

    from lerobot_policy_gaf import GafPolicy

    policy = GafPolicy.from_pretrained(src)
    if policy.gaf is None:
        raise SystemExit(f"--into-policy {src}: the policy has no world model (use_world_model=false)")
    token = (model.config.gripper_token, list(model.config.token_cameras))
    if (policy.config.gripper_token, list(policy.config.token_cameras)) != token:
        policy.adopt_gripper_token(*token)
    try:
        policy.gaf.load_state_dict(model.state_dict(), strict=True)
    except RuntimeError as e:
        raise SystemExit(f"--into-policy {src}: its world model does not match the checkpoint's: {e}") from None
    policy.save_pretrained(dst)
    for f in src.iterdir():  # the pre/post processors and anything else besides the weights and config
        if not (dst / f.name).exists():
            shutil.copytree(f, dst / f.name) if f.is_dir() else shutil.copy2(f, dst / f.name)
    return dst


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True, help="model.pt of scripts/eval_world_model.py, or a GAF "
                    "policy checkpoint folder (lerobot-train's .../pretrained_model)")  # fmt: skip
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--val-episodes", type=int, default=4)
    ap.add_argument("--val-dataset", default=None, help="hold out the last --val-episodes of this dataset "
                    "instead, and train on every episode of --dataset")  # fmt: skip
    ap.add_argument("--gripper-token", choices=("images+state", "images"), default=None,
                    help="fit a fresh head of this kind instead of the checkpoint's own (images: the "
                    "images-only ablation, no end-effector state)")  # fmt: skip
    ap.add_argument("--token-cameras", default=None, metavar="CAMS",
                    help="comma-separated cameras the token also reads, e.g. wrist (GafModelConfig.token_cameras); "
                    "'' for none. A fresh head is fitted when this differs from the checkpoint's")  # fmt: skip
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, help="where to write the checkpoint with the fitted token")
    ap.add_argument(
        "--into-policy", nargs=2, metavar=("SRC", "DST"), default=None,
        help="also copy the fitted GAF into the GAF policy checkpoint SRC (world-model or refiner stage, "
        "trained on this world model) and save it as DST",
    )  # fmt: skip
    ap.add_argument("--json", default=None, metavar="OUT", help="also write the figures (before/after) as JSON")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    for out in (args.out, args.json):  # made before the fit, not found missing after it
        if out:
            Path(out).parent.mkdir(parents=True, exist_ok=True)
    from gafdata.pairs import FramePairs

    config, state = load_world_model(Path(args.checkpoint))
    if config.gripper_token == "off":
        raise SystemExit(f"{args.checkpoint}: the model has no gripper token to fit (gripper_token='off')")
    changes: dict[str, Any] = {}
    if args.gripper_token is not None and args.gripper_token != config.gripper_token:
        changes["gripper_token"] = args.gripper_token  # the ablation: a fresh head of the other kind
    if args.token_cameras is not None:
        cams = tuple(c for c in args.token_cameras.split(",") if c)
        if cams != config.token_cameras:
            changes["token_cameras"] = cams
    if changes:  # a fresh head on the same frozen network
        config = dataclasses.replace(config, **changes)
        state = {k: v for k, v in state.items() if not k.startswith("gripper_head.")}
    model = GaussianActionField(config)
    missing, unexpected = model.load_state_dict(state, strict=False)
    if unexpected or any(not k.startswith("gripper_head.") for k in missing):
        raise SystemExit(f"{args.checkpoint}: its weights do not match its config ({(missing + unexpected)[:3]} ...)")
    pairs = FramePairs(args.dataset)
    val_pairs = pairs if args.val_dataset is None else FramePairs(args.val_dataset)
    for ds, p in ((args.dataset, pairs), (args.val_dataset, val_pairs)):
        lacking = [c for c in config.token_cameras if c not in p.cameras]
        if lacking:
            raise SystemExit(f"{ds}: lacks the token cameras {lacking} (has {list(p.cameras)}); "
                             "pass --token-cameras with cameras it has")  # fmt: skip
    try:
        train_idx, val_idx = split_by_episode(val_pairs, args.val_episodes, held_out_only=args.val_dataset is not None)
    except ValueError as e:
        raise SystemExit(f"{args.val_dataset or args.dataset}: {e}") from None
    if args.val_dataset is not None:
        train_idx = list(range(len(pairs)))
        if val_pairs[0]["images"].shape[-2:] != pairs[0]["images"].shape[-2:]:
            raise SystemExit(f"--val-dataset {args.val_dataset}: its images are not the size of --dataset's")
    t0 = time.perf_counter()
    train = token_inputs(model, pairs, train_idx, list(pairs.cameras))
    val = token_inputs(model, val_pairs, val_idx, list(val_pairs.cameras))
    H, W = pairs[0]["images"].shape[-2:]
    p = model.config.patch_size
    grid = (H // p, W // p)
    print(f"cached the decoder tokens of {len(train_idx)} training and {len(val_idx)} held-out pairs "
          f"in {time.perf_counter() - t0:.0f} s")  # fmt: skip

    def report(tag: str) -> dict[str, float]:
        model.eval()
        out = {}
        with torch.no_grad():
            for name, d in (("train", train), ("held_out", val)):
                _, err, hold, opening_err = token_loss(model, d, torch.arange(len(d["opening"])), grid)
                out[f"{name}_mm"], out[f"{name}_hold_mm"] = float(err.mean() * 1e3), float(hold.mean() * 1e3)
                out[f"{name}_opening_error"] = float(opening_err.mean())
                first = d["first"]
                if bool(first.any()):
                    out[f"{name}_first_mm"] = float(err[first].mean() * 1e3)
                    out[f"{name}_first_hold_mm"] = float(hold[first].mean() * 1e3)
        print(f"{tag}: token error at t+dt, training {out['train_mm']:.1f} mm (hold still {out['train_hold_mm']:.1f}), "
              f"held out {out['held_out_mm']:.1f} mm (hold still {out['held_out_hold_mm']:.1f}, "
              f"ratio {out['held_out_mm'] / out['held_out_hold_mm']:.3f}); opening change error "
              f"{out['train_opening_error']:.3f} / {out['held_out_opening_error']:.3f}")  # fmt: skip
        if "held_out_first_mm" in out:
            print(f"{tag}: held out at frame 0 ({int(val['first'].sum())} pairs), {out['held_out_first_mm']:.1f} mm "
                  f"(hold still {out['held_out_first_hold_mm']:.1f})")  # fmt: skip
        return out

    before = report("before")
    head = model.gripper_head
    opt = torch.optim.AdamW(head.parameters(), lr=args.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, args.steps)
    gen = torch.Generator().manual_seed(args.seed)
    n = len(train["opening"])
    for step in range(1, args.steps + 1):
        head.train()
        idx = torch.randint(0, n, (min(args.batch_size, n),), generator=gen)
        loss, _, _, _ = token_loss(model, train, idx, grid)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if step % max(1, args.steps // 5) == 0:
            report(f"step {step}")
    after = report("after")
    torch.save({"config": model.config.to_dict(), "state_dict": model.state_dict()}, args.out)
    print(f"wrote {args.out} ({time.perf_counter() - t0:.0f} s)")
    if args.into_policy:
        print(f"wrote {into_policy(model, Path(args.into_policy[0]), Path(args.into_policy[1]))}")
    result = {"before": before, "after": after, "n_train": len(train_idx), "n_held_out": len(val_idx)}
    if args.json:  # written last: its presence says the whole fit finished
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
