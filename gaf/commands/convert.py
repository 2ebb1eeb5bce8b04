"""``gafdata convert INPUT... --out DATASET``: any supported source into the frame-pair format.

The source kind is detected from the inputs; each converter package (``converters.<kind>``) follows the
interface of :mod:`converters.options`: ``KIND``, ``DESCRIPTION``, ``detect(inputs) -> bool``,
``convert(inputs, out, options) -> Path`` and ``shards(inputs, options, parts)``, with its flags and
options in ``converters.<kind>.cli`` (``add_arguments(group)``, ``options_from_args(args)``). This
command owns the flags every converter shares. Converters are tried in :data:`CONVERTERS` order.
"""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path
from types import ModuleType
from typing import Any

NAME = "convert"
HELP = "convert PyBullet demos, ROS/MCAP recordings or a LeRobot dataset into a frame-pair dataset"

CONVERTERS = ["converters.pybullet", "converters.ros", "converters.lerobot"]


def _converters() -> list[tuple[ModuleType, ModuleType]]:
    """Every converter package with its ``cli`` module, in :data:`CONVERTERS` order."""
    return [(importlib.import_module(name), importlib.import_module(f"{name}.cli")) for name in CONVERTERS]


def add_arguments(p: argparse.ArgumentParser) -> None:
    from converters.cli import positive_int

    p.add_argument(
        "inputs", nargs="+", help="demo folder, recording file(s)/bag folder(s), or LeRobot dataset"
    )
    p.add_argument("--out", required=True, type=Path, help="output dataset folder (must not exist)")
    p.add_argument("--dt-frames", type=positive_int, default=None, help="default Δt in frames (default 8)")
    p.add_argument(
        "--images", action="store_true", help="store images losslessly (PNG) instead of video (see --vcodec)"
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace --out if it is a dataset gafdata wrote (never an input, a file or another folder)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted conversion from its kept partial (.NAME.partial beside --out); never "
        "contacts the Hub",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="discard a kept partial conversion (.NAME.partial beside --out) instead of refusing to start over",
    )
    p.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help="parallel workers: the CPUs of the local Ray instance with --engine ray (default: every core), "
        "else worker processes and decode threads of the serial engine (default 1)",
    )
    p.add_argument(
        "--engine",
        choices=["serial", "ray"],
        default="serial",
        help="serial (default): one process writes the dataset; ray: one Ray task per recording (episode "
        "groups for a LeRobot dataset), each into a shard, merged with LeRobot's aggregate and published at once",
    )
    p.add_argument(
        "--ray-address",
        default=None,
        metavar="auto|HOST:PORT",
        help="with --engine ray: run the tasks on this Ray cluster (its nodes see the inputs and --out at the "
        "same paths) instead of a local instance",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="with --engine ray: publish nothing when a recording fails (default: publish the others, exit 1)",
    )
    for mod, cli in _converters():
        cli.add_arguments(p.add_argument_group(f"{mod.KIND} options", mod.DESCRIPTION))


def run(args: argparse.Namespace) -> int:
    from converters.options import input_files
    from gafdata.errors import ConversionError, GafDataError
    from gafdata.writer import check_output, check_partial

    if args.engine != "ray" and (args.ray_address or args.strict):
        flag = "--ray-address" if args.ray_address else "--strict"
        raise GafDataError(f"{flag}: works with --engine ray only (the serial engine publishes all or nothing)")
    if args.engine == "ray" and args.resume:
        raise GafDataError("--resume: works with the serial engine only; --engine ray converts every recording again")
    mods = _converters()
    options: dict[str, Any] = {mod.KIND: cli.options_from_args(args) for mod, cli in mods}
    read = [*args.inputs, *(f for o in options.values() for f in input_files(o))]  # never replaced
    check_output(args.out, read, overwrite=args.overwrite)  # before any converter reads or writes
    check_partial(args.out, resume=args.resume, force=args.force)
    chosen = [mod for mod, _cli in mods if mod.detect(list(args.inputs))]
    if not chosen:
        kinds = ", ".join(mod.KIND for mod, _cli in mods)
        raise ConversionError(
            f"{' '.join(map(str, args.inputs))}: not a recognised source (supported: {kinds}); check the path"
        )
    mod = chosen[0]
    if args.engine == "ray":
        from gaf.ray_engine import convert_with_ray

        out, failed = convert_with_ray(
            mod,
            list(args.inputs),
            args.out,
            options[mod.KIND],
            workers=args.workers,
            address=args.ray_address,
            strict=args.strict,
        )
        print(f"wrote {out}")
        return 1 if failed else 0
    out = mod.convert(list(args.inputs), args.out, options[mod.KIND])
    print(f"wrote {out}")
    return 0
