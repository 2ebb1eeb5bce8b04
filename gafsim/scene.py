"""The simulated scene: a headless PyBullet world with a table, a Franka Panda and task fixtures.

Frames: the world frame ``world`` is PyBullet's world frame (z up, metres); the table top is the plane
z = 0 and the Panda's base sits at the origin facing +x. The end-effector frame is the Panda URDF link
``panda_grasptarget``: the ``panda_hand`` orientation at the grasp point between the fingertips, 0.105 m
along the hand's z axis (see docs/pybullet.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as p
import pybullet_data
from pybullet_utils.bullet_client import BulletClient

from gafdata.errors import ConversionError

PHYSICS_HZ = 240
PYBULLET_DATA_PREFIX = "pybullet_data://"
PANDA_URDF = PYBULLET_DATA_PREFIX + "franka_panda/panda.urdf"
EE_LINK_NAME = "panda_grasptarget"
HAND_LINK_NAME = "panda_hand"
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
GRIPPER_LINK_NAMES = ("panda_hand", "panda_leftfinger", "panda_rightfinger")
FINGER_MAX = 0.04  # m per finger; the opening in [0, 1] is (q1 + q2) / (2 * FINGER_MAX)
#: Joint angles (rad) of the Panda's home configuration, arm joints 1..7.
HOME_JOINTS = (0.0, -0.35, 0.0, -2.3, 0.0, 1.95, 0.785)
ARM_FORCE = 240.0  # N m, motor limit of the position controllers used for IK tracking
FINGER_FORCE = 60.0  # N


def connect() -> BulletClient:
    """A new headless (DIRECT) PyBullet client with gravity and the 240 Hz time step."""
    bc = BulletClient(connection_mode=p.DIRECT)
    bc.setAdditionalSearchPath(pybullet_data.getDataPath())
    bc.setGravity(0, 0, -9.81)
    bc.setTimeStep(1.0 / PHYSICS_HZ)
    bc.setPhysicsEngineParameter(numSolverIterations=80, deterministicOverlappingPairs=1)
    return bc


def disconnect(bc: BulletClient) -> None:
    """Disconnect a client now (and keep BulletClient's destructor from trying again at exit)."""
    if getattr(bc, "_client", -1) >= 0:
        bc.disconnect()
        bc._client = -1


def resolve_urdf(urdf: str, base_dir: Path, where: str) -> Path:
    """The file a manifest ``urdf`` names: ``pybullet_data://rel``, absolute, or relative to ``base_dir``."""
    if urdf.startswith(PYBULLET_DATA_PREFIX):
        path = Path(pybullet_data.getDataPath()) / urdf[len(PYBULLET_DATA_PREFIX) :]
    else:
        path = Path(urdf)
        if not path.is_absolute():
            path = Path(base_dir) / path
    if not path.is_file():
        raise ConversionError(
            f"{where}: URDF {urdf!r} not found (looked for {path}); copy it there or fix the path "
            "(relative to the manifest, absolute, or pybullet_data://...)"
        )
    return path


@dataclass
class BodySpec:
    """One body of a scene as the manifest records it.

    ``urdf`` is a manifest path (see :func:`resolve_urdf`); ``base_position`` (m) and
    ``base_orientation`` (x, y, z, w) place the base in the world; ``joint_positions`` maps joint
    names to initial positions (rad or m).
    """

    name: str
    urdf: str
    base_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    fixed_base: bool = True
    global_scaling: float = 1.0
    joint_positions: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "urdf": self.urdf,
            "base_position": [float(v) for v in self.base_position],
            "base_orientation": [float(v) for v in self.base_orientation],
            "fixed_base": bool(self.fixed_base),
            "global_scaling": float(self.global_scaling),
            "joint_positions": {k: float(v) for k, v in self.joint_positions.items()},
        }


def load_body(bc: BulletClient, spec: BodySpec, base_dir: Path, where: str = "manifest") -> int:
    """Load a body into ``bc`` at its initial pose and joint positions; returns its unique id."""
    path = resolve_urdf(spec.urdf, base_dir, f"{where}: body {spec.name!r}")
    flags = p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT if spec.name == "panda" else 0
    try:
        uid = bc.loadURDF(
            str(path),
            spec.base_position,
            spec.base_orientation,
            useFixedBase=spec.fixed_base,
            globalScaling=spec.global_scaling,
            flags=flags,
        )
    except p.error as e:
        raise ConversionError(f"{where}: body {spec.name!r}: PyBullet cannot load {path} ({e})") from e
    names = joint_index(bc, uid)
    for jname, q in spec.joint_positions.items():
        if jname not in names:
            raise ConversionError(f"{where}: body {spec.name!r} has no joint {jname!r} (has {sorted(names)})")
        bc.resetJointState(uid, names[jname], q)
    return uid


def joint_index(bc: BulletClient, body: int) -> dict[str, int]:
    """Joint name -> joint index of a body (every joint, fixed ones included)."""
    return {bc.getJointInfo(body, j)[1].decode(): j for j in range(bc.getNumJoints(body))}


def link_index(bc: BulletClient, body: int) -> dict[str, int]:
    """Link name -> link index (= index of the joint above it) of a body."""
    return {bc.getJointInfo(body, j)[12].decode(): j for j in range(bc.getNumJoints(body))}


def movable_joints(bc: BulletClient, body: int) -> list[int]:
    """Indices of the one-degree-of-freedom (revolute, prismatic) joints, in joint order.

    This is the order of the ``q0, q1, ...`` columns of a generic-robot state log.
    """
    return [
        j
        for j in range(bc.getNumJoints(body))
        if bc.getJointInfo(body, j)[2] in (p.JOINT_REVOLUTE, p.JOINT_PRISMATIC)
    ]


def panda_spec() -> BodySpec:
    """The Panda at the world origin in its home configuration, fingers open."""
    joints = {f"panda_joint{i + 1}": q for i, q in enumerate(HOME_JOINTS)}
    joints.update({FINGER_JOINTS[0]: FINGER_MAX, FINGER_JOINTS[1]: FINGER_MAX})
    return BodySpec("panda", PANDA_URDF, joint_positions=joints)


class Panda:
    """The Panda of a scene: end-effector state and the IK controller that executes EE commands.

    A command is the 8-d pose of the profile: TCP position (m, world), quaternion (x, y, z, w) and the
    gripper opening in [0, 1] (1 = 0.08 m between the fingers).
    """

    def __init__(self, bc: BulletClient, body: int):
        self.bc = bc
        self.body = body
        links = link_index(bc, body)
        joints = joint_index(bc, body)
        self.ee_link = links[EE_LINK_NAME]
        self.hand_link = links[HAND_LINK_NAME]
        self.gripper_links = tuple(links[n] for n in GRIPPER_LINK_NAMES)
        self.arm_joints = [joints[f"panda_joint{i + 1}"] for i in range(7)]
        self.finger_joints = [joints[n] for n in FINGER_JOINTS]
        self.movable = movable_joints(bc, body)
        info = [bc.getJointInfo(body, j) for j in self.movable]
        self._lower = [i[8] for i in info]
        self._upper = [i[9] for i in info]
        self._ranges = [u - lo for lo, u in zip(self._lower, self._upper, strict=True)]
        self._rest = [*HOME_JOINTS, FINGER_MAX, FINGER_MAX]

    def reset_home(self) -> None:
        for j, q in zip(self.arm_joints, HOME_JOINTS, strict=True):
            self.bc.resetJointState(self.body, j, q)
        for j in self.finger_joints:
            self.bc.resetJointState(self.body, j, FINGER_MAX)

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """TCP position ``(3,)`` m and orientation ``(4,)`` x, y, z, w in the world."""
        st = self.bc.getLinkState(self.body, self.ee_link, computeForwardKinematics=True)
        return np.asarray(st[4], dtype=np.float64), np.asarray(st[5], dtype=np.float64)

    def T_world_from_link(self, link: int) -> np.ndarray:
        """``T_world_from_link`` (4, 4) of the URDF frame of a Panda link."""
        from gafdata.geometry import pose_to_matrix

        st = self.bc.getLinkState(self.body, link, computeForwardKinematics=True)
        return pose_to_matrix(st[4], st[5])

    def gripper_opening(self) -> float:
        q = [self.bc.getJointState(self.body, j)[0] for j in self.finger_joints]
        return float(np.clip(sum(q) / (2 * FINGER_MAX), 0.0, 1.0))

    def state(self) -> np.ndarray:
        """The 8-d state: TCP position, quaternion (x, y, z, w), gripper opening in [0, 1]."""
        pos, quat = self.ee_pose()
        if quat[3] < 0:
            quat = -quat
        return np.concatenate([pos, quat, [self.gripper_opening()]]).astype(np.float64)

    def apply(self, command: np.ndarray) -> None:
        """Set the motor targets that move the TCP to ``command`` (8-d) with IK."""
        cmd = np.asarray(command, dtype=np.float64)
        q = self.bc.calculateInverseKinematics(
            self.body,
            self.ee_link,
            cmd[:3].tolist(),
            cmd[3:7].tolist(),
            lowerLimits=self._lower,
            upperLimits=self._upper,
            jointRanges=self._ranges,
            restPoses=self._rest,
            maxNumIterations=60,
            residualThreshold=1e-5,
        )
        self.bc.setJointMotorControlArray(
            self.body,
            self.arm_joints,
            p.POSITION_CONTROL,
            targetPositions=list(q[:7]),
            forces=[ARM_FORCE] * 7,
            positionGains=[0.08] * 7,
        )
        width = float(np.clip(cmd[7], 0.0, 1.0)) * FINGER_MAX
        self.bc.setJointMotorControlArray(
            self.body,
            self.finger_joints,
            p.POSITION_CONTROL,
            targetPositions=[width, width],
            forces=[FINGER_FORCE] * 2,
            positionGains=[0.2] * 2,
        )
