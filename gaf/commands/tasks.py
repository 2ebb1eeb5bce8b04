"""``gafdata tasks``: the PyBullet task suite, one line per task."""

from __future__ import annotations

import argparse

NAME = "tasks"
HELP = "list the PyBullet tasks of `gafdata sim` and the gaf_pybullet env"


def add_arguments(p: argparse.ArgumentParser) -> None:
    del p


def run(args: argparse.Namespace) -> int:
    from gafsim.tasks import TASKS

    width = max(len(n) for n in TASKS)
    for name, cls in TASKS.items():
        print(f"{name:<{width}}  {cls.summary}")
    return 0
