"""gafdata: the frame-pair dataset format of GAF (a LeRobotDataset v3 profile): profile, writer, reader, pairs,
validate, geometry and errors. The format only; the command line and the Hub client live in :mod:`gaf`.

Heavy members (``FramePairs`` needs torch) are imported lazily.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

if TYPE_CHECKING:
    from gafdata.pairs import FramePairs
    from gafdata.reader import GafDataset
    from gafdata.writer import CameraSpec, FramePairWriter

__all__ = ["CameraSpec", "FramePairWriter", "FramePairs", "GafDataset"]

_LAZY = {
    "FramePairs": "gafdata.pairs",
    "GafDataset": "gafdata.reader",
    "FramePairWriter": "gafdata.writer",
    "CameraSpec": "gafdata.profile",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'gafdata' has no attribute {name!r}")
