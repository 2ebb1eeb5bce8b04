"""Command-line helpers of the converters' ``cli`` modules (the only converter code that sees argparse).

The application's commands (``gaf.commands``) use :func:`positive_int` and :func:`size_wxh` too.
"""

from __future__ import annotations

import argparse
from typing import Any, Protocol

from converters.options import CommonOptions


class ArgumentGroup(Protocol):
    """What a converter's ``add_arguments`` gets: an ``argparse`` parser or one of its argument groups
    (typed by what it does, not by argparse's private ``_ArgumentGroup`` class)."""

    def add_argument(self, *name_or_flags: str, **kwargs: Any) -> argparse.Action: ...


def positive_int(text: str) -> int:
    """An ``argparse`` type: a whole number >= 1 (frame counts, frame rates); bad values are a
    one-line usage error naming the value."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: must be at least 1")
    return value


def size_wxh(text: str) -> tuple[int, int]:
    """An ``argparse`` type: ``WIDTHxHEIGHT`` in pixels (``128x128``) -> ``(width, height)``, both >= 1;
    bad values are a one-line usage error naming the value."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT, e.g. 128x128") from e
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: width and height must be positive")
    return w, h


def common_options_from_args(args: argparse.Namespace) -> CommonOptions:
    """The :class:`CommonOptions` of a parsed ``gafdata convert`` command line."""
    return CommonOptions(
        dt_frames=args.dt_frames,
        video=not args.images,
        overwrite=args.overwrite,
        resume=args.resume,
        workers=args.workers or 1,
    )
