"""Evaluate a GAF world model: held-out pair metrics and pictures of rendered vs target views.

Used by ``scripts/eval_world_model.py``, ``scripts/overfit_world_model.py`` and, given the world model
of a policy checkpoint, by :mod:`gaf.evaluation` (``gafdata demo``, ``scripts/reproduce.py``). Everything
here takes a model; loading one from a policy checkpoint is the application's (it needs the plugin).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from gafmodel import geometry as geo
from gafmodel.chunk_metrics import cluster_bootstrap_mean
from gafmodel.depth_supervision import depth_points, expected_depth
from gafmodel.init_action import init_action
from gafmodel.metrics import image_metrics, mean_metrics, psnr
from gafmodel.motion_supervision import pair_gripper_targets
from gafmodel.robot_motion import RobotMotionTargets, robot_motion_loss
from gafmodel.world_model import (
    DEFAULT_INPUT_CAMERAS,
    GaussianActionField,
    Gaussians,
    PairBatch,
    render_targets_with_depth,
    split_pair,
)

if TYPE_CHECKING:
    from gafdata.pairs import FramePairs

#: The simulator's background: renders composite over white like the targets.
WHITE = torch.ones(3)


def as_float(sample: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The sample with float images in [0, 1] (uint8 images, as cached by the scripts, are scaled)."""
    images = sample["images"]
    return {**sample, "images": images.float() / 255.0 if images.dtype == torch.uint8 else images.float()}


def ee_pose(state: torch.Tensor) -> torch.Tensor:
    """``T_world_from_ee (..., 4, 4)`` from the state's position (m) and quaternion x, y, z, w."""
    return geo.pose8_to_matrix(state.double())[0]


@torch.no_grad()
def evaluate_pairs(
    model: GaussianActionField,
    samples: Sequence[dict[str, torch.Tensor]],
    camera_names: Sequence[str],
    lpips_net: torch.nn.Module | None,
    n_steps: int = 8,
    input_cameras: Sequence[str] | None = None,
) -> tuple[dict[str, Any], list[dict[str, Any]], tuple[PairBatch, torch.Tensor, int, torch.Tensor] | None]:
    """Mean and per-pair metrics on ``samples``; also the first pair's batch, renders, index 0 and the
    renders' expected depth (0 where uncovered): :func:`save_picture`'s arguments.

    ``input_cameras`` default to :data:`gafmodel.world_model.DEFAULT_INPUT_CAMERAS`; targets are the rest.
    """
    model.eval()
    rows: list[dict[str, Any]] = []
    per_cam: dict[str, list[torch.Tensor]] = {}
    first = None
    for s in samples:
        batch = split_pair(
            as_float(s), camera_names, input_cameras or DEFAULT_INPUT_CAMERAS,
            token_cameras=model.config.token_cameras,
        )
        g = model.predict(batch)
        rendered, alpha, depth = render_targets_with_depth(g, batch, background=WHITE)
        rendered = rendered.clamp(0, 1)
        row: dict[str, Any] = {"episode": int(s["episode_index"]), "frame": int(s["frame_index"])}
        for i, when in enumerate(("now", "future")):
            m = image_metrics(rendered[:, i], batch.targets[:, i], lpips_net)
            for k, v in m.items():
                row[f"{k}_{when}"] = None if v is None else float(v.mean())
        # Static baseline: the current Gaussians rendered into the t + dt targets (no motion).
        H, W = batch.targets.shape[-2:]
        T_w_c1 = geo.invert_transform(batch.T_cam_from_world_inputs[:, 0])
        T = batch.T_cam_from_world_targets[:, 1] @ T_w_c1[:, None]
        static, _, _ = g.render(batch.K_targets[:, 1], T, H, W, background=WHITE)
        static = static.permute(0, 1, 4, 2, 3).clamp(0, 1)
        row["psnr_future_static"] = float(psnr(static, batch.targets[:, 1]).mean())
        grip = pair_gripper_targets(batch, current_masks=True) if batch.state is not None else None
        if grip is not None and grip.current_masks is not None and int(grip.current_masks.sum()) > 0:
            # Gripper region at t: whether the gripper is reconstructed at all in the target views.
            row["psnr_now_gripper"] = masked_psnr(rendered[:, 0], batch.targets[:, 0], grip.current_masks)
        if grip is not None and grip.future_masks is not None and int(grip.future_masks.sum()) > 0:
            # Gripper region at t + dt (mesh at the recorded pose): where motion shows, if anywhere.
            row["psnr_future_gripper"] = masked_psnr(rendered[:, 1], batch.targets[:, 1], grip.future_masks)
            row["psnr_future_gripper_static"] = masked_psnr(static, batch.targets[:, 1], grip.future_masks)
        arm = arm_masks(s, camera_names, batch.target_names)
        if arm is not None:
            # The arm's links (the robot without the hand and fingers), at t and t + dt.
            if int(arm[:, 0].sum()) > 0:
                row["psnr_now_arm"] = masked_psnr(rendered[:, 0], batch.targets[:, 0], arm[:, 0])
            if int(arm[:, 1].sum()) > 0:
                row["psnr_future_arm"] = masked_psnr(rendered[:, 1], batch.targets[:, 1], arm[:, 1])
                row["psnr_future_arm_static"] = masked_psnr(static, batch.targets[:, 1], arm[:, 1])
        if batch.depth_targets is not None:
            row.update(depth_metrics(g, batch, alpha, depth, arm))
        if batch.robot_motion is not None:
            row.update(robot_motion_metrics(g, batch.robot_motion))
        # Init action vs the recorded end-effector motion, from the gripper's pixels as a rollout finds
        # them (the mesh at the current pose; the dataset's masks when there is no state).
        mask_in = None
        if grip is not None:
            mask_in = grip.mask.reshape(batch.inputs.shape[0], batch.inputs.shape[1], *batch.inputs.shape[-2:])
        elif batch.masks_inputs is not None:
            mask_in = batch.masks_inputs
        if mask_in is not None and "state" in s and int(mask_in.sum()) >= 3:
            T_ee = ee_pose(s["state"][0])[None]
            T_ee_next = ee_pose(s["state"][1])[None]
            try:
                steps = init_action(g, mask_in, T_ee, T_w_c1.double(), n_steps=n_steps)
            except ValueError:
                steps = None
            if steps is not None:
                d = steps[0, -1].double()
                row["init_action_trans_mm"] = float((d[:3, 3] - T_ee_next[0, :3, 3]).norm() * 1e3)
                row["init_action_rot_deg"] = float(
                    torch.rad2deg(geo.rotation_angle(d[:3, :3] @ T_ee_next[0, :3, :3].T))
                )
                # Holding still errs by the whole recorded motion.
                row["ee_motion_mm"] = float((T_ee_next[0, :3, 3] - T_ee[0, :3, 3]).norm() * 1e3)
                row["hold_still_rot_deg"] = float(
                    torch.rad2deg(geo.rotation_angle(T_ee[0, :3, :3] @ T_ee_next[0, :3, :3].T))
                )
        rows.append(row)
        p = psnr(rendered, batch.targets)[0]  # (2, M)
        for j, name in enumerate(batch.target_names):
            per_cam.setdefault(name, []).append(p[:, j])
        if first is None:
            first = (batch, rendered, 0, expected_depth(depth, alpha))
    keys = sorted({k for r in rows for k in r if k not in ("episode", "frame")})
    mean = mean_metrics([{k: r.get(k) for k in keys} for r in rows])
    mean["psnr_per_camera"] = {  # type: ignore[assignment]
        name: {"now": float(torch.stack(v)[:, 0].mean()), "future": float(torch.stack(v)[:, 1].mean())}
        for name, v in per_cam.items()
    }
    return mean, rows, first


def depth_metrics(
    g: Gaussians, batch: PairBatch, alpha: torch.Tensor, depth: torch.Tensor, arm: torch.Tensor | None
) -> dict[str, float]:
    """Geometry of one pair against its depth maps (``batch.depth_targets``, ``depth_inputs``; m):

    - ``depth_mm_now`` / ``depth_mm_future``: the mean absolute error (mm) of the rendered expected
      depth (``depth / alpha``, both ``(B, 2, M, H, W)``) over the target pixels with a depth and
      ``alpha > 0.5``, at t and t + dt; ``depth_mm_now_arm`` / ``depth_mm_future_arm`` over the arm's
      pixels (``arm (B, 2, M, H, W)``) among them;
    - ``covered_now``: the fraction of target pixels with a depth at t that the render covers
      (``alpha > 0.5``); ``floaters_now``: the fraction of those without one (the background) that it
      covers all the same;
    - ``inputs_point_mm``: the mean distance (mm) of the Gaussians at t from their pixel's surface point
      (:func:`gafmodel.depth_supervision.depth_points`), over input pixels with a depth.
    Figures without a pixel to average over are left out."""
    target = batch.depth_targets
    assert target is not None
    out: dict[str, float] = {}
    covered = alpha > 0.5
    has = target > 0
    err = (expected_depth(depth, alpha) - target).abs() * 1e3  # read where covered only
    for i, when in enumerate(("now", "future")):
        regions = {"": has[:, i] & covered[:, i]}
        if arm is not None:
            regions["_arm"] = regions[""] & arm[:, i]
        for name, m in regions.items():
            if int(m.sum()) > 0:
                out[f"depth_mm_{when}{name}"] = float(err[:, i][m].mean())
    if int(has[:, 0].sum()) > 0:
        out["covered_now"] = float(covered[:, 0][has[:, 0]].float().mean())
    if int((~has[:, 0]).sum()) > 0:
        out["floaters_now"] = float(covered[:, 0][~has[:, 0]].float().mean())
    if batch.depth_inputs is not None and batch.depth_inputs.shape[-2:] == (g.height, g.width):
        points = depth_points(batch.depth_inputs, batch.K_inputs, batch.T_cam_from_world_inputs)
        valid = batch.depth_inputs.flatten(1) > 0
        if int(valid.sum()) > 0:
            out["inputs_point_mm"] = float((g.means - points).norm(dim=-1)[valid].mean() * 1e3)
    return out


def robot_motion_metrics(g: Gaussians, targets: RobotMotionTargets) -> dict[str, float]:
    """Where the robot's Gaussians go over dt (:mod:`gafmodel.robot_motion`): ``robot_chamfer_mm``, the
    chamfer distance (mm, each side capped at 100 mm as in the loss) of the robot's Gaussians at t + dt
    to the robot's surface at t + dt, and ``robot_chamfer_static_mm`` the same of the Gaussians left at t
    (the static copy); where the inputs' depth at t is known, ``robot_flow_mm`` and
    ``robot_flow_static_mm`` the same of the robot's true surface at t moved by its pixels' motion (or
    not moved), which asks only for the motion, whatever the Gaussians' placement (``anchor="surface"``);
    empty without robot Gaussians or surface points."""
    if int(targets.source.sum()) == 0 or int(targets.surface()[1].sum()) == 0:
        return {}
    still = torch.zeros_like(g.delta_means)
    out = {}
    anchors = {"chamfer": "gaussians"}
    if targets.depth_now is not None and int(targets.surface_now()[1].sum()) > 0:
        anchors["flow"] = "surface"
    for name, anchor in anchors.items():
        moved = robot_motion_loss(g.means, g.delta_means, targets, max_points=4096, anchor=anchor)
        static = robot_motion_loss(g.means, still, targets, max_points=4096, anchor=anchor)
        out[f"robot_{name}_mm"] = float(moved) * 1e3
        out[f"robot_{name}_static_mm"] = float(static) * 1e3
    return out


def arm_masks(
    sample: dict[str, torch.Tensor], camera_names: Sequence[str], target_names: Sequence[str]
) -> torch.Tensor | None:
    """The arm's pixels (the robot's masks without the gripper's) in the targets, ``(B, 2, M, H, W)``
    bool at t and t + dt, from a pair sample's ``robot_masks`` and ``masks`` ``([B,] 2, C, H, W)``; None
    when the sample has no robot masks."""
    robot, grip = sample.get("robot_masks"), sample.get("masks")
    if robot is None or grip is None:
        return None
    idx = [list(camera_names).index(c) for c in target_names]
    arm = robot.bool() & ~grip.bool()
    arm = arm if arm.dim() == 5 else arm[None]
    return arm[:, :, idx]


def masked_psnr(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> float:
    """PSNR (dB) over the pixels of ``mask (B, M, H, W)`` of ``pred``, ``target`` ``(B, M, 3, H, W)`` in [0, 1]."""
    m = mask[:, :, None].to(pred.dtype).expand_as(pred)
    mse = float(((pred.clamp(0, 1) - target.clamp(0, 1)).pow(2) * m).sum() / m.sum().clamp_min(1.0))
    return -10.0 * float(np.log10(max(mse, 1e-10)))


#: The range (m) of :func:`depth_image`'s grey ramp: near is white, far black.
DEPTH_PICTURE_RANGE = (0.3, 2.0)


def depth_image(depth: torch.Tensor) -> np.ndarray:
    """``uint8 (H, W, 3)`` of a depth map ``(H, W)`` (m): grey from white (near) to black (far) over
    :data:`DEPTH_PICTURE_RANGE`, pale blue where it is 0 (no return, or not covered by the render)."""
    near, far = DEPTH_PICTURE_RANGE
    d = depth.detach().cpu().numpy()
    grey = (1 - np.clip((d - near) / (far - near), 0, 1)) * 255
    out = np.repeat(grey[..., None], 3, -1)
    out[d <= 0] = (170, 200, 255)
    return out.round().astype(np.uint8)


def save_picture(
    path: str | Path, batch: PairBatch, rendered: torch.Tensor, index: int = 0,
    rendered_depth: torch.Tensor | None = None,
) -> Path:  # fmt: skip
    """PNG grid: rows target now / rendered now / target future / rendered future; columns = targets.
    With ``rendered_depth (B, 2, M, H, W)`` (the renders' expected depth, m, 0 where uncovered) and the
    batch's ``depth_targets``, four more rows: the depth maps and the rendered depth (:func:`depth_image`)."""
    from PIL import Image, ImageDraw

    t, r = batch.targets[index], rendered[index]  # (2, M, 3, H, W)

    def rgb(x: torch.Tensor) -> np.ndarray:
        return (x.permute(1, 2, 0).clamp(0, 1).cpu().numpy() * 255).round().astype(np.uint8)

    M = t.shape[1]
    colour = (("target t", t[0]), ("render t", r[0]), ("target t+dt", t[1]), ("render t+dt", r[1]))
    rows = [(label, [rgb(x[j]) for j in range(M)]) for label, x in colour]
    if rendered_depth is not None and batch.depth_targets is not None:
        dt, dr = batch.depth_targets[index], rendered_depth[index]
        for label, x in (("depth t", dt[0]), ("render depth t", dr[0]), ("depth t+dt", dt[1]),
                         ("render depth t+dt", dr[1])):  # fmt: skip
            rows.append((label, [depth_image(x[j]) for j in range(M)]))
    H, W = t.shape[-2:]
    pad_left, pad_top = 110, 16
    canvas = Image.new("RGB", (pad_left + M * W, pad_top + len(rows) * H), "white")
    draw = ImageDraw.Draw(canvas)
    for j, name in enumerate(batch.target_names):
        draw.text((pad_left + j * W + 3, 2), name, fill="black")
    for i, (label, images) in enumerate(rows):
        draw.text((4, pad_top + i * H + H // 2 - 6), label, fill="black")
        for j, arr in enumerate(images):
            canvas.paste(Image.fromarray(arr), (pad_left + j * W, pad_top + i * H))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(path)
    return path


def pair_subset(n_pairs: int, max_pairs: int | None) -> list[int]:
    """Up to ``max_pairs`` pair indices spread evenly over ``range(n_pairs)`` (all of them when None)."""
    if max_pairs is None or n_pairs <= max_pairs:
        return list(range(n_pairs))
    return sorted({round(i) for i in np.linspace(0, n_pairs - 1, max_pairs)})


@torch.no_grad()
def evaluate_model(
    model: GaussianActionField,
    pairs: FramePairs,
    input_cameras: Sequence[str] | None,
    max_pairs: int | None = 64,
    lpips: bool = True,
) -> dict[str, Any]:
    """PSNR / SSIM / LPIPS of current and future views of ``model`` on up to ``max_pairs`` of ``pairs``.

    The inputs are ``input_cameras`` at t; the targets every other camera of the dataset at t and t + Δt.
    Returns ``{"current_psnr", "current_ssim", "current_lpips", "future_psnr", ..., "future_psnr_static",
    "current_psnr_gripper", "future_psnr_gripper", "future_psnr_gripper_static", "current_psnr_arm",
    "future_psnr_arm", "future_psnr_arm_static", "init_action_mm", "hold_still_mm", "pairs"}``
    (LPIPS None when the VGG weights are not on disk; the gripper and init-action figures None where the
    pairs have no end-effector state, the arm's where the dataset has no robot masks), and
    ``gripper_gain`` (:func:`gripper_gain`, None without them).
    """
    from gafmodel.losses import load_lpips

    samples = [pairs[i] for i in pair_subset(len(pairs), max_pairs)]
    mean, rows, _ = evaluate_pairs(
        model, samples, pairs.cameras, load_lpips() if lpips else None, input_cameras=input_cameras
    )
    out: dict[str, Any] = {"pairs": len(samples)}
    for when, key in (("current", "now"), ("future", "future")):
        for m in ("psnr", "ssim", "lpips"):
            out[f"{when}_{m}"] = mean.get(f"{m}_{key}")
    out["future_psnr_static"] = mean.get("psnr_future_static")
    # Where the motion shows (the gripper's mesh at t + dt; None without state and masks), and the init
    # action's end-effector error at t + dt against holding still (mm, None without gripper pixels).
    out["current_psnr_gripper"] = mean.get("psnr_now_gripper")
    out["future_psnr_gripper"] = mean.get("psnr_future_gripper")
    out["future_psnr_gripper_static"] = mean.get("psnr_future_gripper_static")
    # The arm's links (robot masks minus gripper masks; None for datasets without robot masks).
    out["current_psnr_arm"] = mean.get("psnr_now_arm")
    out["future_psnr_arm"] = mean.get("psnr_future_arm")
    out["future_psnr_arm_static"] = mean.get("psnr_future_arm_static")
    out["init_action_mm"] = mean.get("init_action_trans_mm")
    out["hold_still_mm"] = mean.get("ee_motion_mm")
    out["gripper_gain"] = gripper_gain(rows)
    return out


def gripper_gain(rows: Sequence[dict[str, Any]], n_boot: int = 10_000, seed: int = 0) -> dict[str, Any] | None:
    """The gripper region's PSNR at t + dt, render minus static copy (dB), paired over :func:`evaluate_pairs`'
    ``rows``: ``{"mean", "ci95_pairs", "ci95_episodes", "episodes", "below_zero", "n"}``, or None when no
    row has the region.

    ``ci95_pairs`` resamples pairs, ``ci95_episodes`` whole episodes (pairs of one episode are
    correlated; with few held-out episodes that interval is rough, with one it is a point);
    ``episodes`` maps each episode to its mean gain, ``below_zero`` counts pairs with a negative gain.
    """
    return region_gain(rows, "psnr_future_gripper", "psnr_future_gripper_static", n_boot, seed)


def region_gain(
    rows: Sequence[dict[str, Any]], key: str, static_key: str, n_boot: int = 10_000, seed: int = 0
) -> dict[str, Any] | None:
    """``row[key] - row[static_key]`` paired over the ``rows`` that have both, summarised as
    :func:`gripper_gain` (e.g. the arm's PSNR at t + dt, ``psnr_future_arm`` against
    ``psnr_future_arm_static``; the robot's chamfer, ``robot_chamfer_mm`` against
    ``robot_chamfer_static_mm``), or None when no row has them."""
    ok = [r for r in rows if r.get(key) is not None and r.get(static_key) is not None]
    if not ok:
        return None
    gains = [r[key] - r[static_key] for r in ok]
    episodes = [r["episode"] for r in ok]
    per_ep = {str(e): float(np.mean([g for g, x in zip(gains, episodes, strict=True) if x == e]))
              for e in sorted(set(episodes))}  # fmt: skip
    return {**_paired_summary(gains, episodes, n_boot, seed), "episodes": per_ep}


def _paired_summary(diffs: Sequence[float], episodes: Sequence[Any], n_boot: int, seed: int) -> dict[str, Any]:
    """``{"mean", "ci95_pairs", "ci95_episodes", "below_zero", "n"}`` of per-pair differences ``diffs``:
    95 % bootstraps resampling pairs and whole ``episodes`` (one per difference)."""
    mean, lo_p, hi_p = cluster_bootstrap_mean(diffs, list(range(len(diffs))), n_boot, seed)
    _, lo_e, hi_e = cluster_bootstrap_mean(diffs, episodes, n_boot, seed)
    return {"mean": mean, "ci95_pairs": [lo_p, hi_p], "ci95_episodes": [lo_e, hi_e],
            "below_zero": int(sum(d < 0 for d in diffs)), "n": len(diffs)}  # fmt: skip


def paired_difference(
    rows: Sequence[dict[str, Any]], baseline_rows: Sequence[dict[str, Any]], key: str,
    n_boot: int = 10_000, seed: int = 0,
) -> dict[str, Any] | None:  # fmt: skip
    """``rows[i][key] - baseline_rows[i][key]`` over the pairs where both have ``key`` (two models'
    :func:`evaluate_pairs` rows on the same samples, in the same order): ``{"mean", "ci95_pairs",
    "ci95_episodes", "below_zero", "n"}`` (bootstraps as in :func:`gripper_gain`), or None."""
    if len(rows) != len(baseline_rows):
        raise ValueError(f"paired rows differ in length: {len(rows)} and {len(baseline_rows)}")
    diffs, episodes = [], []
    for a, b in zip(rows, baseline_rows, strict=True):
        if (a["episode"], a["frame"]) != (b["episode"], b["frame"]):
            raise ValueError(f"rows are not paired: episode/frame {a['episode']}/{a['frame']} against "
                             f"{b['episode']}/{b['frame']}")  # fmt: skip
        if a.get(key) is not None and b.get(key) is not None:
            diffs.append(a[key] - b[key])
            episodes.append(a["episode"])
    return _paired_summary(diffs, episodes, n_boot, seed) if diffs else None


@torch.no_grad()
def save_model_renders(
    model: GaussianActionField,
    pairs: FramePairs,
    input_cameras: Sequence[str] | None,
    out_dir: str | Path,
    n_pictures: int = 2,
) -> tuple[list[Path], dict[str, Any]]:
    """Pictures of ``model``'s rendered vs target views (current and future; with the pairs' depth maps,
    the rendered depth too) for ``n_pictures`` pairs spread over ``pairs`` (inputs: ``input_cameras``
    at t), and their PSNR / SSIM."""
    idx = pair_subset(len(pairs), n_pictures)
    samples = [pairs[i] for i in idx]
    mean, rows, _ = evaluate_pairs(model, samples, pairs.cameras, None, input_cameras=input_cameras)
    paths = []
    for s, row in zip(samples, rows, strict=True):
        batch = split_pair(as_float(s), pairs.cameras, input_cameras, token_cameras=model.config.token_cameras)
        rendered, alpha, depth = render_targets_with_depth(model.predict(batch), batch, background=WHITE)
        expected = expected_depth(depth, alpha)
        name = f"episode{row['episode']:03d}_frame{row['frame']:04d}.png"
        paths.append(save_picture(Path(out_dir) / name, batch, rendered.clamp(0, 1), rendered_depth=expected))
    metrics = {f"{m}_{w}": mean.get(f"{m}_{w}") for m in ("psnr", "ssim") for w in ("now", "future")}
    return paths, metrics
