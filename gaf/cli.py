"""The ``gafdata`` command line: one sub-command per module in :mod:`gaf.commands`.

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
from collections.abc import Callable, Sequence
from types import ModuleType

from gafdata.errors import GafDataError, one_line

#: Sub-commands in the order ``gafdata --help`` lists them.
COMMAND_MODULES = [
    "gaf.commands.demo",
    "gaf.commands.info",
    "gaf.commands.validate",
    "gaf.commands.view",
    "gaf.commands.tasks",
    "gaf.commands.sim",
    "gaf.commands.inspect",
    "gaf.commands.convert",
    "gaf.commands.hub",
]


def _command_entries(mod: ModuleType) -> list[tuple[str, str, Callable, Callable]]:
    """``(name, help, add_arguments, run)`` of each sub-command a command module defines: its ``COMMANDS``
    list, or its ``NAME``, ``HELP``, ``add_arguments`` and ``run``."""
    if hasattr(mod, "COMMANDS"):
        return list(mod.COMMANDS)
    return [(mod.NAME, mod.HELP, mod.add_arguments, mod.run)]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gafdata",
        description="Frame-pair datasets for GAF: simulate, convert, inspect, validate, view, share.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in COMMAND_MODULES:
        for name, help_, add, run in _command_entries(importlib.import_module(module_name)):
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
