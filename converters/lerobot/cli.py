"""The LeRobot converter's ``gafdata convert`` flags and the :class:`LeRobotOptions` they give."""

from __future__ import annotations

import argparse
from pathlib import Path

from converters.cli import ArgumentGroup, common_options_from_args
from converters.lerobot.options import ACTION_MODES, POSE_LAYOUTS, STATE_KEY, LeRobotOptions


def _add_camera_and_robot_arguments(group: ArgumentGroup) -> None:
    """The cameras and their calibration, and the robot whose joint states give the end-effector pose."""
    group.add_argument(
        "--calibration",
        type=Path,
        default=None,
        metavar="CAMS.yaml",
        help="camera calibration: per camera K and T_cam_from_world, or T_cam_from_ee for a wrist camera",
    )
    group.add_argument(
        "--camera-map",
        action="append",
        default=None,
        metavar="SRC=DST,...",
        help="cameras to convert and their names, e.g. observation.images.top=front (default: all)",
    )
    group.add_argument(
        "--urdf",
        type=Path,
        default=None,
        help="robot URDF: end-effector pose by forward kinematics of the joint states (headless PyBullet)",
    )
    group.add_argument("--ee-link", default=None, help="URDF link of the end effector (default: last non-finger link)")
    group.add_argument(
        "--joint-names",
        default=None,
        metavar="J1,J2,...",
        help="URDF joint held by each state element, in order ('-' skips one); default: matched by name",
    )
    group.add_argument(
        "--base-pose",
        default=None,
        metavar="X,Y,Z[,QX,QY,QZ,QW]",
        help="T_world_from_base of the robot (m, quaternion x y z w); default identity",
    )


def _add_state_and_selection_arguments(group: ArgumentGroup) -> None:
    """How the state, gripper and action read, the masks, and which episodes of which revision."""
    group.add_argument("--state-key", default=None, help=f"feature with joint states or the pose (default {STATE_KEY})")
    group.add_argument(
        "--state-is-pose",
        action="store_true",
        help="the state is already the end-effector pose (layout from --pose-layout)",
    )
    group.add_argument(
        "--pose-layout",
        default=None,
        choices=list(POSE_LAYOUTS),
        help="element order of a pose state (default xyz_quat: x y z qx qy qz qw)",
    )
    # argparse flag declarations: the same shape flag after flag, on purpose.
    group.add_argument(
        "--gripper",
        default=None,
        metavar="NAME|INDEX|none",
        help="state element with the gripper opening ('none': no gripper, written as open)",
    )
    group.add_argument(
        "--gripper-range",
        default=None,
        metavar="CLOSED,OPEN",
        help="raw gripper values when closed and fully open, mapped to 0 and 1",
    )
    group.add_argument(
        "--action",
        default=None,
        choices=list(ACTION_MODES),
        help="action: the source's action mapped like the state, or the next frame's pose (default auto)",
    )
    group.add_argument(
        "--masks", action="store_true", help="render Panda gripper masks at the end-effector pose into every camera"
    )
    group.add_argument("--lerobot-episodes", default=None, metavar="0,2,5-7", help="convert only these source episodes")
    group.add_argument("--source-revision", default=None, help="branch, tag or commit of a Hub source (default main)")


def add_arguments(group: ArgumentGroup) -> None:
    """The LeRobot converter's flags (none is shared with another converter; the shared ones are the app's)."""
    _add_camera_and_robot_arguments(group)
    _add_state_and_selection_arguments(group)


def options_from_args(args: argparse.Namespace) -> LeRobotOptions:
    """The :class:`LeRobotOptions` of a parsed ``gafdata convert`` command line."""
    return LeRobotOptions(
        common=common_options_from_args(args),
        calibration=args.calibration,
        camera_map=tuple(args.camera_map) if args.camera_map else None,
        urdf=args.urdf,
        ee_link=args.ee_link,
        joint_names=args.joint_names,
        base_pose=args.base_pose,
        state_key=args.state_key or STATE_KEY,
        state_is_pose=args.state_is_pose,
        pose_layout=args.pose_layout,
        gripper=args.gripper,
        gripper_range=args.gripper_range,
        action=args.action,
        masks=args.masks,
        lerobot_episodes=args.lerobot_episodes,
        source_revision=args.source_revision,
    )
