"""The offline gate: chunk error of GAF's arms against the recorded chunks on held-out episodes.

    .venv/bin/python scripts/eval_chunks.py --dataset DS --world-model WM --refiner RF \\
        --held-out-episodes 4 --json chunks.json [--refiner-no-gaf RF0]

``WM`` is a world-model-stage GAF checkpoint, ``RF`` a refiner-stage one (``.../pretrained_model``
folders or Hub repo ids), both trained on the dataset's other episodes: the last
``--held-out-episodes`` episodes are the evaluation set and must not have been trained on (the script
cannot check that; the commands that trained the checkpoints should say ``--dataset.episodes``).

On every held-out pair (frame t of a held-out episode with a whole recorded chunk after it) each arm
predicts the ``n_action_steps`` chunk from the observation at t, and is compared with the recorded
commands of frames t .. t + S - 1 (:func:`gafmodel.chunk_metrics.chunk_errors`):

- ``hold_still``: keep the current pose and gripper command;
- ``init_action``: GAF's init action from ``WM`` (its motion and its predicted opening);
- ``refiner_from_noise``: the refiner from pure noise, i.e. without GAF (``RF0`` when given: a
  refiner trained with ``--policy.use_world_model=false``; else ``RF`` itself started from noise);
- ``gaf``: the full method, ``RF`` refining its own GAF's init action;
- ``oracle_init``: ``RF`` refining the recorded chunk (what the refiner does with a perfect init).

``--episodes 16,17,18`` evaluates those episodes instead (e.g. training episodes, to choose a
setting such as ``--init-noise-level`` without looking at the held-out ones). Every arm gets the same
sampling noise (the policy's seed, reset per pair). The JSON holds, per arm,
``mean_mm``, ``last_mm``, ``rot_deg``, ``gripper_acc`` and ``ci95_mean_mm`` (a 95 % bootstrap interval
that resamples whole episodes), and the paired differences ``gaf - hold_still`` and
``gaf - refiner_from_noise`` of ``mean_mm`` with their intervals.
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

ARMS = ("hold_still", "init_action", "refiner_from_noise", "gaf", "oracle_init")


def policy_batch(sample: dict[str, torch.Tensor], cameras: Sequence[str], config: Any) -> dict[str, torch.Tensor]:
    """The observation at t of a :class:`gafdata.FramePairs` sample as a GAF policy batch (B = 1):
    ``observation.images.<cam> (1, 3, H, W)``, ``observation.calibration (1, n)`` in the policy's
    ``calibration_names`` order, ``observation.state (1, 8)``."""
    from gafdata.profile import CALIBRATION_KEY, STATE_KEY, calibration_layout, image_key

    idx = {c: i for i, c in enumerate(cameras)}
    batch: dict[str, torch.Tensor] = {STATE_KEY: sample["state"][0][None].float()}
    for cam in config.used_cameras():
        batch[image_key(cam)] = sample["images"][0, idx[cam]][None].float()
    calib = torch.zeros(len(config.calibration_names))
    for cam, (k_idx, t_idx) in calibration_layout(config.calibration_names).items():
        calib[k_idx] = sample["K"][0, idx[cam]].reshape(-1).float()
        calib[t_idx] = sample["T_cam_from_world"][0, idx[cam]].reshape(-1).float()
    batch[CALIBRATION_KEY] = calib[None]
    return batch


def load(path: str) -> Any:
    from lerobot_policy_gaf.modeling_gaf import GafPolicy

    policy = GafPolicy.from_pretrained(path)
    policy.eval()
    return policy


def episode_pairs(pairs: Any, n_last: int | None, chosen: Sequence[int] | None = None) -> list[int]:
    """Indices of the pairs whose episode is among the last ``n_last`` (or in ``chosen``)."""
    ep_of_pair = np.asarray(pairs.data.episode_index)[pairs.starts]
    episodes = sorted(set(ep_of_pair.tolist()))
    if chosen is not None:
        missing = sorted(set(chosen) - set(episodes))
        if missing:
            have = f"{episodes[0]}..{episodes[-1]}" if episodes else "none"
            raise SystemExit(f"--episodes {missing}: not in the dataset (it has episodes {have})")
        keep = set(chosen)
    else:
        assert n_last is not None
        if len(episodes) <= n_last:
            raise SystemExit(f"dataset has {len(episodes)} episodes; --held-out-episodes must be fewer")
        keep = set(episodes[-n_last:])
    return [i for i, e in enumerate(ep_of_pair) if e in keep]


def parse_episodes(text: str) -> list[int]:
    """``"16,17,18"`` -> ``[16, 17, 18]``."""
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--episodes wants comma-separated episode indices, got {text!r}") from None


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--world-model", required=True, help="world-model-stage GAF checkpoint (init_action arm)")
    ap.add_argument("--refiner", required=True, help="refiner-stage GAF checkpoint (gaf, oracle_init arms)")
    ap.add_argument("--refiner-no-gaf", default=None, help="refiner trained with use_world_model=false")
    which = ap.add_mutually_exclusive_group(required=True)
    which.add_argument("--held-out-episodes", type=int, help="evaluate the last N episodes")
    which.add_argument("--episodes", type=parse_episodes, help="evaluate these episodes (e.g. 16,17,18)")
    ap.add_argument("--init-noise-level", type=float, default=None, help="override the refiners' sampling start")
    ap.add_argument("--max-pairs", type=int, default=None, help="evaluate at most this many pairs (evenly spread)")
    ap.add_argument("--bootstrap", type=int, default=2000, help="bootstrap resamples (default 2000)")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--json", required=True, help="where to write the results")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    from gafdata.pairs import FramePairs
    from gafmodel.chunk_metrics import chunk_errors, hold_still_chunk, paired_difference, summarise_arms

    t0 = time.perf_counter()
    rf = load(args.refiner)
    wm = load(args.world_model)
    rf0 = load(args.refiner_no_gaf) if args.refiner_no_gaf else None
    if rf.refiner is None:
        raise SystemExit(f"--refiner {args.refiner}: not a refiner-stage checkpoint")
    if args.init_noise_level is not None:
        if not 0 < args.init_noise_level <= 1:
            raise SystemExit(f"--init-noise-level must be in (0, 1], got {args.init_noise_level}")
        for p in (rf, rf0):
            if p is not None:
                p.config.init_noise_level = args.init_noise_level
                for r in (p.refiner, p.refiner_ema):
                    if r is not None:
                        r.config.init_noise_level = args.init_noise_level
    S = rf.config.n_action_steps
    pairs = FramePairs(args.dataset, dt_frames=rf.config.dt_frames, action_chunk=S)
    cams = list(pairs.cameras)
    idx = episode_pairs(pairs, args.held_out_episodes, args.episodes)
    if args.max_pairs is not None and len(idx) > args.max_pairs:
        idx = [idx[int(i)] for i in np.linspace(0, len(idx) - 1, args.max_pairs).round()]
    rows: dict[str, list[dict[str, float]]] = {a: [] for a in ARMS}
    episodes: list[int] = []
    for n, i in enumerate(idx):
        s = pairs[i]
        target = s["action"].float()
        episodes.append(int(s["episode_index"]))
        chunks: dict[str, torch.Tensor] = {"hold_still": hold_still_chunk(s["state"][0].float(), S)}
        for arm, policy, how in (
            ("init_action", wm, "predict"),
            ("gaf", rf, "predict"),
            ("refiner_from_noise", rf0 or rf, "predict" if rf0 is not None else "noise"),
            ("oracle_init", rf, "oracle"),
        ):
            policy.reset()  # same noise for every arm and pair
            b = policy_batch(s, cams, policy.config)
            if how == "predict":
                chunk = policy.predict_action_chunk(b)
            elif how == "noise":
                chunk = policy.refine_chunk(b, None)
            else:
                chunk = policy.refine_chunk(b, target[None])
            chunks[arm] = chunk[0, :S]
        for arm in ARMS:
            rows[arm].append(chunk_errors(chunks[arm], target))
        if (n + 1) % 10 == 0 or n + 1 == len(idx):
            print(f"{n + 1}/{len(idx)} pairs ({time.perf_counter() - t0:.0f} s)", flush=True)
    result: dict[str, Any] = summarise_arms(rows, episodes, args.bootstrap)
    result["paired"] = {
        "gaf - hold_still": paired_difference(rows["gaf"], rows["hold_still"], episodes, n_boot=args.bootstrap),
        "gaf - refiner_from_noise": paired_difference(
            rows["gaf"], rows["refiner_from_noise"], episodes, n_boot=args.bootstrap
        ),
        "init_action - hold_still": paired_difference(
            rows["init_action"], rows["hold_still"], episodes, n_boot=args.bootstrap
        ),
    }
    result["setup"] = {
        "dataset": Path(args.dataset).name, "world_model": args.world_model, "refiner": args.refiner,
        "refiner_no_gaf": args.refiner_no_gaf, "held_out_episodes": sorted(set(episodes)), "pairs": len(idx),
        "init_noise_level": rf.config.init_noise_level,
        "chunk_steps": S, "bootstrap_unit": "episode", "seconds": round(time.perf_counter() - t0, 1),
    }  # fmt: skip
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(result, indent=1))
    print(f"held-out: {len(idx)} pairs of {len(set(episodes))} episodes; chunk of {S} steps")
    print(f"{'arm':>20} {'mean_mm':>8} {'95% CI':>17} {'last_mm':>8} {'rot_deg':>8} {'grip_acc':>8}")
    for arm in ARMS:
        r = result[arm]
        lo, hi = r["ci95_mean_mm"]
        print(f"{arm:>20} {r['mean_mm']:8.1f} {f'{lo:.1f}-{hi:.1f}':>17} {r['last_mm']:8.1f} "
              f"{r['rot_deg']:8.2f} {r['gripper_acc']:8.3f}")  # fmt: skip
    for name, d in result["paired"].items():
        print(f"{name:>26}: {d['mean']:+.1f} mm (95 % CI {d['ci95'][0]:+.1f} to {d['ci95'][1]:+.1f})")
    print(f"wrote {args.json}")
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
