"""The options of a PyBullet demo conversion (built by :mod:`converters.pybullet.cli` from the command line)."""

from __future__ import annotations

from dataclasses import dataclass, field

from converters.options import CommonOptions


@dataclass(frozen=True)
class PyBulletOptions:
    """How to replay and render PyBullet demos.

    common: the options every converter takes (Δt, video, overwrite, resume, workers).
    cameras: the cameras of the rig to render, in this order (None: all, in rig order).
    size: render size ``(width, height)`` px instead of the manifest's (None: the manifest's).
    masks: write the gripper masks (False for policies that read every image feature as a camera).
    """

    common: CommonOptions = field(default_factory=CommonOptions)
    cameras: tuple[str, ...] | None = None
    size: tuple[int, int] | None = None
    masks: bool = True

    def __post_init__(self) -> None:
        if self.size is not None and (len(self.size) != 2 or min(self.size) <= 0):
            raise ValueError(f"size {self.size}: expected (width, height), both positive")
