"""``gafdata demo``: the whole pipeline on the embedded PyBullet default (no downloads, no GPU)."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "demo"
HELP = "run the whole pipeline on simulated push_button demos: simulate, convert, train, evaluate"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from gaf.demo import DemoConfig

    d = DemoConfig()
    p.add_argument("--out", type=Path, default=d.out, help=f"working folder (default {d.out})")
    p.add_argument("--task", default=d.task, help=f"task to simulate (default {d.task})")
    p.add_argument("--episodes", type=int, default=d.episodes, help="demos to simulate")
    p.add_argument("--world-model-steps", type=int, default=d.world_model_steps, help="lerobot-train steps")
    p.add_argument("--token-steps", type=int, default=d.token_steps, help="steps of the gripper token's fit")
    p.add_argument("--refiner-steps", type=int, default=d.refiner_steps, help="lerobot-train steps")
    p.add_argument("--eval-episodes", type=int, default=d.eval_episodes, help="lerobot-eval rollouts")
    p.add_argument("--size", type=int, default=d.image_size, help="camera image size in pixels (square)")
    p.add_argument("--novel", type=int, default=d.n_novel, help="novel-view cameras in the rig")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--overwrite", action="store_true", help="replace --out if it is not empty")


def run(args: argparse.Namespace) -> int:
    from gaf.demo import Demo, DemoConfig

    cfg = DemoConfig(
        out=args.out,
        task=args.task,
        episodes=args.episodes,
        seed=args.seed,
        world_model_steps=args.world_model_steps,
        token_steps=args.token_steps,
        refiner_steps=args.refiner_steps,
        eval_episodes=args.eval_episodes,
        image_size=args.size,
        n_novel=args.novel,
        overwrite=args.overwrite,
    )
    return Demo(cfg).run()
