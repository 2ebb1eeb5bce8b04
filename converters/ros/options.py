"""The options of a ROS / MCAP conversion (:class:`RosOptions`), built by :mod:`converters.ros.cli`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from converters.options import CommonOptions

__all__ = ["VCODECS", "RosOptions"]

#: ``--vcodec`` values: ``copy`` stores each JPEG camera's recorded frames as they are; the others
#: name the encoder of the stored video (``av1`` = ``libsvtav1``).
VCODECS = ("copy", "h264", "hevc", "libsvtav1", "av1")


@dataclass(frozen=True)
class RosOptions:
    """How to convert recordings.

    mapping: the mapping YAML (None: the mapping ``gafdata inspect`` suggests for each input).
    fps: output frames per second, overriding the mapping's (None: the mapping's).
    task: task text of every episode, overriding the mapping's (None: the mapping's).
    vcodec: codec of the stored images, one of :data:`VCODECS`.
    """

    common: CommonOptions = field(default_factory=CommonOptions)
    mapping: Path | None = None
    fps: int | None = None
    task: str | None = None
    vcodec: str = "copy"

    def __post_init__(self) -> None:
        if self.fps is not None and self.fps < 1:
            raise ValueError(f"fps must be >= 1, got {self.fps}")
        if self.vcodec not in VCODECS:
            raise ValueError(f"vcodec must be one of {', '.join(VCODECS)}, got {self.vcodec!r}")

    def overrides(self) -> dict[str, int | str | None]:
        """The mapping fields these options override (``None``: keep the mapping's value)."""
        return {"fps": self.fps, "dt_frames": self.common.dt_frames, "task": self.task}
