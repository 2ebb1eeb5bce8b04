"""The output's disk: is it writable, and is there room for the conversion.

:func:`check_writable` refuses an output folder that cannot be written (a read-only file system, no
write permission) before any work starts. :func:`estimate_bytes` gives a rough figure of the space a
conversion needs, from the frames and the storage (PNG images, a video codec, or recorded JPEG frames
copied as they are, whose size is the recording's); :func:`check_free_space` refuses to start when the
free space is clearly below it, and :func:`space_note` is the figure the full-disk errors quote.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path

from gafdata.errors import GafDataError

#: Bytes stored per RGB pixel, rough upper figures for camera images: lossless PNG (LeRobot's image
#: storage), and the video codecs at gaf's settings. Simulated images compress far better: a
#: 24-episode PyBullet dataset (823 frames x 7 cameras at 128x128, PNG, with masks) took 23 MB, 0.24
#: bytes per pixel, so the estimate is an upper bound there.
BYTES_PER_PIXEL = {"png": 2.0, "h264": 0.15, "hevc": 0.15, "libsvtav1": 0.15, "av1": 0.15}
#: Bytes per pixel of a gripper mask stored as PNG.
MASK_BYTES_PER_PIXEL = 0.1
#: Metadata, parquet rows and stats of a dataset, on top of its images.
OVERHEAD_BYTES = 2 * 2**20
#: Start only when the free space is at least this share of the estimate (the estimate is rough: a
#: conversion is refused only when it clearly cannot fit).
FREE_SHARE = 0.5


def human_bytes(n: float) -> str:
    """``1.5 GiB``, ``300 MiB``, ``12 KiB``."""
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if abs(n) >= size:
            return f"{n / size:.1f} {unit}"
    return f"{int(n)} B"


def existing_folder(out: str | Path, inside: bool = False) -> Path:
    """The nearest existing folder at or above where ``out``'s files will be created: its parent (a
    dataset is assembled beside ``out`` and renamed into place), or ``out`` itself with ``inside``."""
    here = Path(out).absolute() if inside else Path(out).absolute().parent
    while not here.exists() and here != here.parent:
        here = here.parent
    return here


def check_writable(out: str | Path, option: str = "--out", inside: bool = False) -> None:
    """Refuse ``out`` when the folder that will hold its files (:func:`existing_folder`) cannot be
    written: one line naming the folder and why (read-only file system, no permission)."""
    folder = existing_folder(out, inside)
    if not folder.is_dir():
        return  # a file in the way: check_output names it
    readonly = False
    with contextlib.suppress(OSError):
        readonly = bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    if readonly or not os.access(folder, os.W_OK | os.X_OK):
        why = "is on a read-only file system" if readonly else "is not writable (no permission)"
        raise GafDataError(f"{option} {out}: {folder} {why}; choose an {option} on a writable disk")


def path_bytes(paths: list[str | Path]) -> int:
    """Total size of files and folder trees (0 for what does not exist, such as a Hub repo id)."""
    total = 0
    for p in map(Path, paths):
        if p.is_file():
            total += p.stat().st_size
        elif p.is_dir():
            total += sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
    return total


def estimate_bytes(pixels: int, storage: str, copied_bytes: int = 0, mask_pixels: int = 0) -> int:
    """Space a conversion needs: ``pixels`` RGB pixels (frames x cameras x width x height) stored as
    ``storage`` (``png`` or a codec), ``copied_bytes`` of recorded frames stored as they are, and
    ``mask_pixels`` of gripper masks (PNG, nearly all one value)."""
    images = pixels * BYTES_PER_PIXEL.get(storage, BYTES_PER_PIXEL["h264"])
    return int(images + mask_pixels * MASK_BYTES_PER_PIXEL) + int(copied_bytes) + OVERHEAD_BYTES


def free_bytes(out: str | Path) -> int | None:
    """Free bytes on the disk that will hold ``out`` (``None`` when it cannot be measured)."""
    try:
        return int(shutil.disk_usage(existing_folder(out)).free)
    except OSError:
        return None


def space_note(out: str | Path, need: int | None) -> str:
    """``the conversion needs about 1.2 GiB, 300.0 MiB are free`` (``""`` without an estimate)."""
    if not need:
        return ""
    free = free_bytes(out)
    return f"the conversion needs about {human_bytes(need)}" + (
        f", {human_bytes(free)} are free" if free is not None else ""
    )


def check_free_space(out: str | Path, need: int, what: str) -> None:
    """Refuse to start when the disk of ``out`` has clearly less free space than ``need`` bytes."""
    free = free_bytes(out)
    if free is not None and free < need * FREE_SHARE:
        raise GafDataError(
            f"{out}: not enough free space: the conversion needs about {human_bytes(need)} ({what}), the disk "
            f"of {existing_folder(out)} has {human_bytes(free)} free; free some space or choose another --out"
        )
