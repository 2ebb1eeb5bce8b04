"""The options of a LeRobot conversion (built by :mod:`converters.lerobot.cli` from the command line).

Field names follow the ``gafdata convert`` flags (``--lerobot-episodes`` is ``lerobot_episodes``), so that
a Ray shard's per-shard options (``{"lerobot_episodes": "0-2"}``) apply with :func:`dataclasses.replace`.
Texts that need the source to be understood (episode lists, gripper ranges, poses) are kept as given and
checked by the conversion, whose one-line errors name the flag.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from converters.options import CommonOptions
from gafdata.profile import STATE_KEY  # the feature read for the end-effector pose unless ``state_key`` names another

#: ``pose_layout`` choices: element names in order (orientation after x y z).
POSE_LAYOUTS: dict[str, list[str]] = {
    "xyz_quat": ["x", "y", "z", "qx", "qy", "qz", "qw"],
    "xyz_quat_wxyz": ["x", "y", "z", "qw", "qx", "qy", "qz"],
    "xyz_rotvec": ["x", "y", "z", "rx", "ry", "rz"],
    "xyz_rpy": ["x", "y", "z", "roll", "pitch", "yaw"],
}
#: ``action`` choices: the source's action mapped like the state, or the next frame's pose.
ACTION_MODES = ("auto", "source", "next-state")


@dataclass(frozen=True)
class LeRobotOptions:
    """How to convert one LeRobot dataset (folder or Hub repo id).

    common: the options every converter takes (Δt, video, overwrite, resume, workers).
    calibration: camera calibration YAML (``--calibration``; see :mod:`converters.lerobot.calibration`).
    camera_map: ``SRC=DST,...`` texts, cameras to convert and their names (None: all).
    urdf: robot URDF for forward kinematics of joint states; ee_link: its end-effector link.
    joint_names: ``J1,J2,...``, the URDF joint of each state element (``-`` skips one).
    base_pose: ``X,Y,Z[,QX,QY,QZ,QW]``, T_world_from_base (m, quaternion x y z w; None: identity).
    state_key: the feature with joint states or the pose.
    state_is_pose: the state is the end-effector pose, laid out as ``pose_layout`` (a key of
        :data:`POSE_LAYOUTS`; None: from the names, else ``xyz_quat``).
    gripper: ``NAME|INDEX|none``, the state element with the opening; gripper_range: ``CLOSED,OPEN``.
    action: one of :data:`ACTION_MODES` (None: ``auto``).
    masks: render Panda gripper masks at the end-effector pose into every camera.
    lerobot_episodes: ``0,2,5-7``, the source episodes to convert (None: all).
    source_revision: branch, tag or commit of a Hub source (None: main).
    """

    common: CommonOptions = field(default_factory=CommonOptions)
    calibration: Path | None = None
    camera_map: tuple[str, ...] | None = None
    urdf: Path | None = None
    ee_link: str | None = None
    joint_names: str | None = None
    base_pose: str | None = None
    state_key: str = STATE_KEY
    state_is_pose: bool = False
    pose_layout: str | None = None
    gripper: str | None = None
    gripper_range: str | None = None
    action: str | None = None
    masks: bool = False
    lerobot_episodes: str | None = None
    source_revision: str | None = None

    def __post_init__(self) -> None:
        if self.pose_layout is not None and self.pose_layout not in POSE_LAYOUTS:
            raise ValueError(f"pose_layout {self.pose_layout!r}: use one of {', '.join(POSE_LAYOUTS)}")
        if self.action is not None and self.action not in ACTION_MODES:
            raise ValueError(f"action {self.action!r}: use one of {', '.join(ACTION_MODES)}")
