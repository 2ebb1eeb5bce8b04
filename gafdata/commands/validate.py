"""``gafdata validate DATASET``: exit 0 when it follows the gaf profile, 1 with one line per problem."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "validate"
HELP = "check that a dataset follows the gaf profile (one line per problem, exit 1 if any)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path, help="dataset folder")


def run(args: argparse.Namespace) -> int:
    from gafdata.validate import validate_dataset

    problems = validate_dataset(args.dataset)
    for line in problems:
        print(f"{args.dataset}: {line}", file=sys.stderr)
    if problems:
        return 1
    print(f"{args.dataset}: valid gaf dataset")
    return 0
