"""Options every converter takes, and the interface each converter package follows.

A converter package ``converters.<kind>`` exposes:

- ``KIND: str`` and ``DESCRIPTION: str`` (one line, shown in ``gafdata convert --help``);
- ``detect(inputs: list[str]) -> bool``: every input is this converter's kind;
- an options dataclass (frozen) holding :class:`CommonOptions` as ``common`` plus its own fields;
- ``convert(inputs: list[str], out: Path, options) -> Path``: write the frame-pair dataset at ``out``
  (published atomically; returns ``out``);
- ``shards(inputs: list[str], options, parts: int) -> list[gafdata.shards.Shard]`` for ``--engine ray``.

and a module ``converters.<kind>.cli`` with ``add_arguments(group)`` (its command-line flags) and
``options_from_args(args: argparse.Namespace) -> options``: the only converter code that sees argparse.
The application's ``gafdata convert`` builds the options there and calls ``convert``.

An options field whose value is a :class:`~pathlib.Path` names a file the conversion reads (a mapping, a
calibration, a URDF): :func:`input_files` lists them, so that ``--overwrite`` never replaces one and the
Ray engine hands them to its tasks as absolute paths. Other fields hold no paths.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class CommonOptions:
    """The options of ``gafdata convert`` that every converter honours.

    dt_frames: default Δt in frames written to ``meta/gaf.json`` (None: the converter's default, 8).
    video: store images as video (False: lossless PNG, ``--images``).
    overwrite: replace ``out`` if it is a dataset gafdata wrote (checked by the caller before converting).
    resume: continue an interrupted conversion from its kept partial beside ``out``.
    workers: worker processes / decode threads of the serial engine (>= 1).
    """

    dt_frames: int | None = None
    video: bool = True
    overwrite: bool = False
    resume: bool = False
    workers: int = 1

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if self.dt_frames is not None and self.dt_frames < 1:
            raise ValueError(f"dt_frames must be >= 1, got {self.dt_frames}")


def input_files(options: Any) -> list[Path]:
    """The files a converter's ``options`` name (its :class:`~pathlib.Path` fields that are set)."""
    return [v for f in fields(options) if isinstance(v := getattr(options, f.name), Path)]
