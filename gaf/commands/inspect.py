"""``gafdata inspect INPUT [--json]``: what a ROS / MCAP recording holds, and a suggested mapping; or what a
LeRobot dataset folder holds, and the ``gafdata convert`` command for it."""

from __future__ import annotations

import argparse

NAME = "inspect"
HELP = (
    "list a recording's topics, types, counts, rates, time span and TF tree, and suggest a mapping; or a "
    "LeRobot dataset's features, cameras and calibration, and the convert command"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from converters.ros.sources import container_names

    p.add_argument("input", help=f"recording ({container_names()}) or a LeRobot dataset folder")
    p.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    import json

    from converters.lerobot.inspect import inspect_lerobot, render_lerobot_text
    from converters.lerobot.source import is_lerobot_folder

    if is_lerobot_folder(args.input):
        report = inspect_lerobot(args.input)
        print(json.dumps(report, indent=1, default=str) if args.json else render_lerobot_text(report))
        return 0
    from converters.ros.inspect import inspect_recording, render_text

    report = inspect_recording(args.input)
    if args.json:
        print(json.dumps(report, indent=1, default=str))
    else:
        print(render_text(report))
    return 0
