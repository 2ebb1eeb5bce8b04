"""The error family of gaf: every message is one line a user can act on.

The CLI catches :class:`GafDataError` and prints ``gafdata: error: <message>`` with exit code 1 (2 for
usage errors). Messages name the file, the topic or field, and what to do.
"""

from __future__ import annotations


class GafDataError(Exception):
    """Base class: bad input, a dataset that breaks the profile, a failed conversion."""

    exit_code = 1


class NotADatasetError(GafDataError):
    """The path is not a LeRobot dataset (no ``meta/info.json``)."""


class ProfileError(GafDataError):
    """A LeRobot dataset that lacks or breaks the gaf profile (``meta/gaf.json``)."""


class ConversionError(GafDataError):
    """A converter could not turn its input into a frame-pair dataset."""


class RecordingError(ConversionError):
    """A recording (MCAP, bag, PyBullet log) is unreadable, truncated or lacks a mapped stream."""


class MissingWeightsError(GafDataError):
    """Model weights that must be present locally are absent (nothing is downloaded at run time)."""


def one_line(message: str) -> str:
    """Collapse a message onto one line (newlines and runs of spaces become single spaces)."""
    return " ".join(str(message).split())


def parse_problem(error: ValueError) -> str:
    """Where a JSON file failed to parse (``Expecting value at line 1``), or that it is no UTF-8 text at
    all (random bytes), for a one-line message."""
    if isinstance(error, UnicodeDecodeError):
        return f"not UTF-8 text at byte {error.start}"
    msg, line = getattr(error, "msg", str(error)), getattr(error, "lineno", None)
    return f"{msg} at line {line}" if line else msg
