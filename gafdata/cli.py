"""The ``gafdata`` command line: one sub-command per module in :mod:`gafdata.commands`.

Every command module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``.
Command modules import only ``argparse`` at top level; the work (and heavy imports) happens in ``run``.
Errors of the :class:`~gafdata.errors.GafDataError` family are printed as one line, never a traceback
(set ``GAF_DEBUG=1`` to see one).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
from collections.abc import Sequence

from gafdata.errors import GafDataError, one_line

#: Sub-commands in the order ``gafdata --help`` lists them.
COMMAND_MODULES = [
    "gafdata.commands.demo",
    "gafdata.commands.info",
    "gafdata.commands.validate",
    "gafdata.commands.view",
    "gafdata.commands.tasks",
    "gafdata.commands.sim",
    "gafdata.commands.inspect",
    "gafdata.commands.convert",
    "gafdata.commands.hub",
]


def _load_commands() -> list:
    mods = []
    for name in COMMAND_MODULES:
        try:
            mods.append(importlib.import_module(name))
        except ModuleNotFoundError as e:
            if e.name != name:  # a real import error inside an existing command module
                raise
    return mods


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gafdata",
        description="Frame-pair datasets for GAF: simulate, convert, inspect, validate, view, share.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in _load_commands():
        if hasattr(mod, "COMMANDS"):
            entries = mod.COMMANDS
        elif all(hasattr(mod, a) for a in ("NAME", "HELP", "add_arguments", "run")):
            entries = [(mod.NAME, mod.HELP, mod.add_arguments, mod.run)]
        else:  # a command module still being written
            continue
        for name, help_, add, run in entries:
            p = sub.add_parser(name, help=help_, description=help_)
            add(p)
            p.set_defaults(_run=run)
    return parser


def _closed_stdout() -> int:
    """The reader of our output went away (``gafdata info --json | head``): stop quietly, exit 141
    like a program killed by SIGPIPE, and keep Python from reporting the failed final flush."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
    return 141


def _raise_interrupt(signum, frame):  # SIGTERM behaves like Ctrl-C: writers clean up
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="gafdata: %(levelname)s: %(message)s",
    )
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        rc = int(args._run(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
        return rc
    except BrokenPipeError:
        return _closed_stdout()
    except GafDataError as e:
        if os.environ.get("GAF_DEBUG"):
            raise
        print(f"gafdata {args.command}: error: {one_line(str(e))}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print(f"gafdata {args.command}: interrupted; nothing was published", file=sys.stderr)
        return 130
    except Exception as e:
        if os.environ.get("GAF_DEBUG"):
            raise
        print(
            f"gafdata {args.command}: internal error: {type(e).__name__}: {one_line(str(e))} "
            "(rerun with GAF_DEBUG=1 for a traceback and report it)",
            file=sys.stderr,
        )
        return 3


if __name__ == "__main__":
    sys.exit(main())
