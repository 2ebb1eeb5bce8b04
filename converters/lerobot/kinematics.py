"""Forward kinematics of joint states through a URDF, with headless PyBullet (``DIRECT``, no GUI).

:class:`UrdfKinematics` loads the URDF once (fixed base at ``T_world_from_base``) and returns the
end-effector link frame ``T_world_from_ee (N, 4, 4)`` for joint positions ``q (N, J)`` (radians for
revolute joints, metres for prismatic ones), in the order of :attr:`UrdfKinematics.joint_names`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gafdata.errors import ConversionError
from gafdata.geometry import make_transform, matrix_to_pose, pose_to_matrix

#: Link names that mark a tool frame, tried in this order (lower case, searched).
_EE_LINK_NAMES = (r"tool", r"tcp", r"gripper_frame", r"(^|_)(ee|eef|end_effector)(_|$)")


@dataclass(frozen=True)
class JointInfo:
    """A movable URDF joint: name, PyBullet index, kind and position limits."""

    name: str
    index: int
    prismatic: bool
    lower: float
    upper: float
    child_link: str


class UrdfKinematics:
    """PyBullet forward kinematics of one URDF (see module docstring)."""

    def __init__(
        self, urdf: str | Path, ee_link: str | None = None, T_world_from_base: np.ndarray | None = None
    ):
        import pybullet as p

        self.urdf = Path(urdf)
        if not self.urdf.is_file():
            raise ConversionError(f"{self.urdf}: URDF not found (--urdf)")
        self._p = p
        self._cid = p.connect(p.DIRECT)
        self.T_world_from_base = (
            np.eye(4) if T_world_from_base is None else np.asarray(T_world_from_base, float)
        )
        pos, quat = matrix_to_pose(self.T_world_from_base)
        try:
            self._body = p.loadURDF(
                str(self.urdf),
                basePosition=pos.tolist(),
                baseOrientation=quat.tolist(),
                useFixedBase=True,
                physicsClientId=self._cid,
            )
        except p.error as e:
            p.disconnect(self._cid)
            raise ConversionError(
                f"{self.urdf}: PyBullet cannot load this URDF ({e}); check its meshes and syntax"
            ) from e
        self.links: dict[str, int] = {}
        self.joints: list[JointInfo] = []
        self._parent: dict[int, int] = {}  # link (= joint) index -> parent link index (-1: the base)
        self._fixed: set[int] = set()  # links attached to their parent by a fixed joint
        for j in range(p.getNumJoints(self._body, physicsClientId=self._cid)):
            info = p.getJointInfo(self._body, j, physicsClientId=self._cid)
            name, kind, lower, upper, link = info[1].decode(), info[2], info[8], info[9], info[12].decode()
            self.links[link] = j
            self._parent[j] = int(info[16])
            if kind == p.JOINT_FIXED:
                self._fixed.add(j)
            if kind in (p.JOINT_REVOLUTE, p.JOINT_PRISMATIC):
                self.joints.append(
                    JointInfo(name, j, kind == p.JOINT_PRISMATIC, float(lower), float(upper), link)
                )
        #: Why this link is the end effector (printed by the converter).
        self.ee_link_reason = "--ee-link"
        if ee_link is None:
            ee_link, self.ee_link_reason = self.default_ee_link()
        if ee_link not in self.links:
            self.close()
            raise ConversionError(
                f"{self.urdf}: no link {ee_link!r} (--ee-link); links: {', '.join(self.links) or 'none'}"
            )
        self.ee_link = ee_link
        self._ee = self.links[ee_link]

    def _depth(self, j: int) -> int:
        d = 0
        while j >= 0 and d <= len(self._parent):
            j, d = self._parent[j], d + 1
        return d

    def _under(self, j: int, ancestors: set[int]) -> bool:
        while j >= 0:
            if j in ancestors:
                return True
            j = self._parent[j]
        return False

    def default_ee_link(self) -> tuple[str, str]:
        """``(link, why)``: the tool frame, never a finger. The deepest link named like a tool frame
        (``*tool*``, ``*tcp*``, ``*gripper_frame*``, ``*ee*``), else the last link fixed below the
        arm's last movable joint (``panda_grasptarget`` for pybullet_data's Panda)."""
        if not self.links:
            raise ConversionError(f"{self.urdf}: the URDF has no links; pass --ee-link")
        fingers = {j.index for j in self.finger_joints}
        names = {j: n for n, j in self.links.items() if not self._under(j, fingers) and "finger" not in n.lower()}
        for pattern in _EE_LINK_NAMES:
            hits = [j for j, n in names.items() if re.search(pattern, n.lower())]
            if hits:
                j = max(hits, key=lambda k: (self._depth(k), k))
                return names[j], f"named like a tool frame ({pattern.strip('()^$|_')})"
        arm = [j.index for j in self.arm_joints]
        top = max(arm, key=lambda k: (self._depth(k), k)) if arm else -1
        fixed_below = [j for j in names if j in self._fixed and (top < 0 or self._under(j, {top})) and j != top]
        if fixed_below:
            j = max(fixed_below, key=lambda k: (self._depth(k), k))
            return names[j], "the last fixed link after the arm's last joint"
        if top >= 0 and top in names:
            return names[top], "the link of the arm's last joint"
        if not names:
            raise ConversionError(f"{self.urdf}: every link is a finger; pass --ee-link")
        return names[max(names)], "the last link that is not a finger"

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def finger_joints(self) -> list[JointInfo]:
        """Movable joints that drive gripper fingers (prismatic, or named ``*finger*``)."""
        return [
            j for j in self.joints if "finger" in j.name.lower() or (j.prismatic and "grip" in j.name.lower())
        ]

    @property
    def arm_joints(self) -> list[JointInfo]:
        fingers = {j.name for j in self.finger_joints}
        return [j for j in self.joints if j.name not in fingers]

    def forward(self, joint_names: Sequence[str], q: np.ndarray) -> np.ndarray:
        """``T_world_from_ee (N, 4, 4)`` for joint positions ``q (N, len(joint_names))``."""
        p = self._p
        q = np.asarray(q, dtype=np.float64)
        index = {j.name: j.index for j in self.joints}
        idx = [index[n] for n in joint_names]
        out = np.empty((q.shape[0], 4, 4))
        for i in range(q.shape[0]):
            for j, value in zip(idx, q[i], strict=True):
                p.resetJointState(self._body, j, float(value), physicsClientId=self._cid)
            ls = p.getLinkState(
                self._body, self._ee, computeForwardKinematics=True, physicsClientId=self._cid
            )
            out[i] = pose_to_matrix(ls[4], ls[5])  # the link frame, not its centre of mass
        return out

    def close(self) -> None:
        if self._cid is not None:
            self._p.disconnect(self._cid)
            self._cid = None

    def __enter__(self) -> UrdfKinematics:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def parse_base_pose(text: str | None) -> np.ndarray:
    """``T_world_from_base`` from ``x,y,z`` or ``x,y,z,qx,qy,qz,qw`` (metres; quaternion x, y, z, w)."""
    if not text:
        return np.eye(4)
    try:
        v = [float(x) for x in str(text).split(",")]
    except ValueError as e:
        raise ConversionError(f"--base-pose {text!r}: expected x,y,z or x,y,z,qx,qy,qz,qw numbers") from e
    if len(v) == 3:
        return make_transform(np.eye(3), v)
    if len(v) == 7:
        if np.linalg.norm(v[3:]) < 1e-9:
            raise ConversionError(f"--base-pose {text!r}: zero quaternion")
        return pose_to_matrix(v[:3], v[3:])
    raise ConversionError(f"--base-pose {text!r}: expected 3 or 7 comma-separated numbers")
