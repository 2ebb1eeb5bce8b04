#!/usr/bin/env python
"""A proprioception-only reference for the init action: nearest training pairs by end-effector state.

    .venv/bin/python scripts/state_baseline.py --dataset DS --val-episodes 4 [--val-dataset DS_VAL] [--dt 8] [--k 5]

For every held-out pair (the last ``--val-episodes`` episodes, as ``scripts/eval_world_model.py``
holds them out) it predicts the end effector's displacement over ``dt`` frames as the mean displacement
of the ``k`` training pairs nearest in (EE position, opening), each coordinate standardised on the
training pairs. No images. Reports the mean translation error at t + dt (mm) against holding still,
their ratio and an episode-bootstrap 95 % interval of the ratio. It tells how much of a
state-conditioned model's accuracy proprioception alone explains. With ``--val-dataset``, as in
``scripts/fit_gripper_token.py``, every pair of ``--dataset`` is a training pair and the held-out pairs
are the last ``--val-episodes`` episodes of ``--val-dataset``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from gafdata.profile import STATE_KEY


def load_pairs(root: Path, dt: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(features (P, 4), displacement (P, 3), episode (P,))`` of every pair (t, t + dt) of ``root``."""
    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise SystemExit(f"{root}: no data/*/*.parquet files: is this a gaf dataset?")
    tables = [pq.read_table(f, columns=[STATE_KEY, "episode_index", "frame_index"]) for f in files]
    state = np.concatenate([np.stack(t.column(STATE_KEY).to_numpy(zero_copy_only=False)) for t in tables])
    episode = np.concatenate([t.column("episode_index").to_numpy() for t in tables])
    frame = np.concatenate([t.column("frame_index").to_numpy() for t in tables])
    feats, disp, eps = [], [], []
    for e in np.unique(episode):
        s = state[episode == e][np.argsort(frame[episode == e])]
        for t in range(len(s) - dt):
            feats.append(np.r_[s[t, :3], s[t, 7]])
            disp.append(s[t + dt, :3] - s[t, :3])
            eps.append(e)
    return np.array(feats), np.array(disp), np.array(eps)


def knn_errors(feats: np.ndarray, disp: np.ndarray, train: np.ndarray, val: np.ndarray, k: int) -> np.ndarray:
    """Translation errors (m) of the k-nearest-neighbour displacement on the ``val`` pairs."""
    mu, sd = feats[train].mean(0), feats[train].std(0) + 1e-9
    a, b = (feats[val] - mu) / sd, (feats[train] - mu) / sd
    d = ((a[:, None] - b[None]) ** 2).sum(-1)
    nearest = np.argsort(d, axis=1)[:, :k]
    pred = disp[train][nearest].mean(1)
    return np.linalg.norm(pred - disp[val], axis=1)


def bootstrap_ratio(num: np.ndarray, den: np.ndarray, groups: np.ndarray, n_boot: int, seed: int = 0) -> list[float]:
    """95 % interval of ``sum(num) / sum(den)`` resampling whole ``groups`` (episodes)."""
    rng = np.random.default_rng(seed)
    ids = np.unique(groups)
    ratios = []
    for _ in range(n_boot):
        pick = rng.choice(ids, size=len(ids), replace=True)
        m = np.concatenate([np.nonzero(groups == g)[0] for g in pick])
        ratios.append(num[m].sum() / den[m].sum())
    return [float(np.percentile(ratios, 2.5)), float(np.percentile(ratios, 97.5))]


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--val-episodes", type=int, default=4)
    ap.add_argument("--val-dataset", type=Path, default=None, help="hold out the last --val-episodes of this "
                    "dataset instead, and train on every pair of --dataset")  # fmt: skip
    ap.add_argument("--dt", type=int, default=8, help="frames between t and t + dt (default 8)")
    ap.add_argument("--k", type=int, default=5)
    ap.add_argument("--bootstrap", type=int, default=2000)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    feats, disp, eps = load_pairs(args.dataset, args.dt)
    if args.val_dataset is None:
        val = np.isin(eps, np.unique(eps)[-args.val_episodes :])
    else:  # the held-out episodes get indices past every training episode's
        f2, d2, e2 = load_pairs(args.val_dataset, args.dt)
        held = np.isin(e2, np.unique(e2)[-args.val_episodes :])
        offset = int(eps.max()) + 1 if len(eps) else 0
        feats, disp = np.concatenate([feats, f2[held]]), np.concatenate([disp, d2[held]])
        val = np.r_[np.zeros(len(eps), bool), np.ones(int(held.sum()), bool)]
        eps = np.concatenate([eps, e2[held] + offset])
    train = ~val
    if not train.any() or not val.any():
        raise SystemExit(f"{args.dataset}: need training and held-out pairs, got {train.sum()} and {val.sum()}")
    err = knn_errors(feats, disp, np.nonzero(train)[0], np.nonzero(val)[0], args.k)
    hold = np.linalg.norm(disp[val], axis=1)
    ratio = float(err.sum() / hold.sum())
    ci = bootstrap_ratio(err, hold, eps[val], args.bootstrap)
    out = {"dataset": args.dataset.name, "val_pairs": int(val.sum()), "train_pairs": int(train.sum()), "k": args.k,
           "state_knn_mm": float(err.mean() * 1e3), "hold_still_mm": float(hold.mean() * 1e3),
           "ratio": ratio, "ci95_ratio": ci}  # fmt: skip
    print(f"{out['val_pairs']} held-out pairs: state {args.k}-NN {out['state_knn_mm']:.1f} mm, hold still "
          f"{out['hold_still_mm']:.1f} mm, ratio {ratio:.3f} (95 % CI {ci[0]:.3f}-{ci[1]:.3f}, episodes)")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
