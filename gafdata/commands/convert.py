"""``gafdata convert INPUT... --out DATASET``: any supported source into the frame-pair format.

The source kind is detected from the inputs; each converter package (``converters.<kind>``) exposes
``KIND``, ``DESCRIPTION``, ``detect(inputs) -> bool``, ``add_arguments(group)`` and
``convert(inputs, args) -> Path``. Converters are tried in :data:`CONVERTERS` order.
"""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path

NAME = "convert"
HELP = "convert PyBullet demos, ROS/MCAP recordings or a LeRobot dataset into a frame-pair dataset"

CONVERTERS = ["converters.pybullet", "converters.ros", "converters.lerobot"]


def _converters() -> list:
    mods = []
    for name in CONVERTERS:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name != name:
                raise
            continue
        if all(hasattr(mod, attr) for attr in ("KIND", "DESCRIPTION", "detect", "add_arguments", "convert")):
            mods.append(mod)
    return mods


def add_arguments(p: argparse.ArgumentParser) -> None:
    from gafdata.commands import positive_int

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
    p.add_argument(
        "--source-kind",
        choices=None,
        default=None,
        help="force the converter (default: detected from the inputs)",
    )
    for mod in _converters():
        group = p.add_argument_group(f"{mod.KIND} options", mod.DESCRIPTION)
        mod.add_arguments(group)


#: Options whose values are files the conversion reads (besides the positional inputs).
INPUT_OPTIONS = ("mapping", "calibration", "urdf")


def run(args: argparse.Namespace) -> int:
    from gafdata.errors import ConversionError, GafDataError
    from gafdata.writer import check_output, check_partial

    if args.engine != "ray" and (args.ray_address or args.strict):
        flag = "--ray-address" if args.ray_address else "--strict"
        raise GafDataError(f"{flag}: works with --engine ray only (the serial engine publishes all or nothing)")
    if args.engine == "ray" and getattr(args, "resume", False):
        raise GafDataError("--resume: works with the serial engine only; --engine ray converts every recording again")
    read = [*args.inputs, *(v for v in (getattr(args, o, None) for o in INPUT_OPTIONS) if v)]
    check_output(args.out, read, overwrite=args.overwrite)  # before any converter reads or writes
    check_partial(args.out, resume=getattr(args, "resume", False), force=args.force)
    mods = _converters()
    if args.source_kind:
        chosen = [m for m in mods if args.source_kind == m.KIND]
    else:
        chosen = [m for m in mods if m.detect(list(args.inputs))]
    if not chosen:
        kinds = ", ".join(m.KIND for m in mods)
        raise ConversionError(
            f"{' '.join(map(str, args.inputs))}: not a recognised source (supported: {kinds}); "
            "check the path or pass --source-kind"
        )
    if args.engine == "ray":
        from gafdata.ray_engine import convert_with_ray

        out, failed = convert_with_ray(chosen[0], list(args.inputs), args)
        print(f"wrote {out}")
        return 1 if failed else 0
    out = chosen[0].convert(list(args.inputs), args)
    print(f"wrote {out}")
    return 0
