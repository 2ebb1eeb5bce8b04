"""The nine tasks of the suite: seeded placement, fixtures, a scripted expert and a success test.

A task is a plain object. :meth:`Task.sample` draws its placement parameters from a seed (floats,
metres and radians, in the world frame); :meth:`Task.bodies` turns them into the scene (fixture URDFs
written by :mod:`gafsim.fixtures`); :meth:`Task.plan` is the scripted expert: end-effector
waypoints computed from the parameters alone, turned into one 8-d command per frame by
:func:`waypoints_to_commands`; :meth:`Task.success` reads the object state (joint angle, pose).

Fixture frames: each fixture's base frame sits on the table (z = 0) with its local +x axis pointing away
from the robot, so its front (local -x side) faces the Panda.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gafdata.errors import GafDataError
from gafdata.geometry import matrix_to_quat, quat_slerp
from gafsim import fixtures as fx
from gafsim.scene import BodySpec, joint_index

#: Tip of the closed fingers below the TCP along the hand z axis (m), from the Panda collision meshes.
FINGER_TIP = 0.012
#: Half the finger thickness across the hand x axis (m).
FINGER_HALF_X = 0.015


# ── small rotation helpers (world frame, radians) ─────────────────────────


def Rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def Ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


#: Hand pointing down (hand z = world -z), fingers moving along world y.
R_DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


def yaw_quat(yaw: float, R_local: np.ndarray = R_DOWN) -> np.ndarray:
    """Quaternion (x, y, z, w) of the hand orientation ``R_local`` turned by ``yaw`` about world z."""
    return matrix_to_quat(Rz(yaw) @ R_local)


def _up(p, dz: float) -> np.ndarray:
    """The point ``p`` (3,) raised by ``dz`` metres along world z."""
    return np.asarray(p, dtype=np.float64) + np.array([0.0, 0.0, dz])


# ── waypoints → per-frame commands ───────────────────────────────────────


@dataclass
class Waypoint:
    """A TCP target: position (m, world), quaternion (x, y, z, w), gripper opening [0, 1].

    ``speed`` (m/s) is the travel speed to reach it, ``hold`` the number of frames to stay there.
    """

    pos: np.ndarray
    quat: np.ndarray
    grip: float
    speed: float = 0.25
    hold: int = 0


def waypoints_to_commands(
    start: np.ndarray, waypoints: list[Waypoint], fps: int, max_rot_speed: float = 1.5
) -> np.ndarray:
    """One 8-d command per frame ``(N, 8)``: straight lines at each waypoint's speed, SLERP for rotation.

    Command k is the TCP target the controller should reach by frame k + 1.
    """
    cur_p = np.asarray(start[:3], dtype=np.float64)
    cur_q = np.asarray(start[3:7], dtype=np.float64)
    out: list[np.ndarray] = []
    for wp in waypoints:
        dist = float(np.linalg.norm(wp.pos - cur_p))
        dot = abs(float(np.dot(cur_q, wp.quat)))
        ang = 2 * math.acos(min(1.0, dot))
        n = max(1, math.ceil(max(dist / (wp.speed / fps), ang / (max_rot_speed / fps))))
        for k in range(1, n + 1):
            f = k / n
            q = quat_slerp(cur_q, wp.quat, f)
            out.append(np.concatenate([cur_p + f * (wp.pos - cur_p), q, [wp.grip]]))
        cur_p, cur_q = np.asarray(wp.pos, dtype=np.float64), np.asarray(wp.quat, dtype=np.float64)
        out.extend(np.concatenate([cur_p, cur_q, [wp.grip]]) for _ in range(wp.hold))
    cmds = np.stack(out)
    cmds[:, 3:7] *= np.where(cmds[:, 6:7] < 0, -1.0, 1.0)
    return cmds


# ── the task interface ───────────────────────────────────────────────────


class Task:
    """Base class of a task (see the module docstring)."""

    name: str = ""
    instruction: str = ""
    summary: str = ""
    #: Episode step limit of the env (frames at 10 fps).
    max_steps: int = 130
    #: Names of the placement parameters, in the order of :meth:`param_vector`.
    param_names: tuple[str, ...] = ("x", "y", "yaw")
    #: Range of the fixture's distance from the robot base (m) and of its bearing (rad).
    DIST: tuple[float, float] = (0.5, 0.62)
    BEARING: float = 0.35

    def __init__(self) -> None:
        self.uids: dict[str, int] = {}
        self.params: dict[str, float] = {}

    # placement
    def sample(self, rng: np.random.Generator) -> dict[str, float]:
        """Placement parameters for one episode (world frame, m and rad)."""
        r = rng.uniform(*self.DIST)
        a = rng.uniform(-self.BEARING, self.BEARING)
        return {"x": r * math.cos(a), "y": r * math.sin(a), "yaw": a + rng.uniform(-0.15, 0.15)}

    def param_vector(self, params: dict[str, float]) -> np.ndarray:
        return np.array([params[k] for k in self.param_names], dtype=np.float64)

    def params_from_vector(self, v: np.ndarray) -> dict[str, float]:
        return {k: float(x) for k, x in zip(self.param_names, v, strict=True)}

    def fixture_frame(self, params: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
        """``R_world_from_fixture`` (3, 3) and its origin ``(3,)`` on the table."""
        return Rz(params["yaw"]), np.array([params["x"], params["y"], 0.0])

    def to_world(self, params: dict[str, float], p_local) -> np.ndarray:
        R, t = self.fixture_frame(params)
        return R @ np.asarray(p_local, dtype=np.float64) + t

    # scene
    def bodies(self, params: dict[str, float], urdf_dir: Path) -> list[BodySpec]:
        """Write the fixture URDFs into ``urdf_dir``; returns the task's bodies (not the Panda or table)."""
        raise NotImplementedError

    def setup(self, bc, uids: dict[str, int]) -> None:
        """Physics settings that are not in the URDF (joint friction, springs, contact friction)."""
        self.uids = dict(uids)

    def update(self, bc) -> None:
        """Called after every frame (10 Hz) during a rollout: latches events such as a press."""

    def success(self, bc) -> bool:
        raise NotImplementedError

    # expert
    def plan(self, params: dict[str, float], start: np.ndarray) -> list[Waypoint]:
        raise NotImplementedError

    def expert_commands(self, params: dict[str, float], start: np.ndarray, fps: int) -> np.ndarray:
        """The expert's commands ``(N, 8)``, one per frame, from the start state ``(8,)``."""
        return waypoints_to_commands(start, self.plan(params, start), fps)

    # helpers
    def _joint(self, bc, body: str, joint: str) -> float:
        uid = self.uids[body]
        return float(bc.getJointState(uid, joint_index(bc, uid)[joint])[0])

    def _friction(self, bc, body: str, joint: str, torque: float) -> None:
        import pybullet as p

        uid = self.uids[body]
        bc.setJointMotorControl2(
            uid, joint_index(bc, uid)[joint], p.VELOCITY_CONTROL, targetVelocity=0.0, force=torque
        )


def _spec(
    name: str,
    path: Path,
    urdf_dir: Path,
    pos,
    yaw: float,
    fixed: bool = True,
    joints: dict[str, float] | None = None,
) -> BodySpec:
    q = matrix_to_quat(Rz(yaw))
    rel = path.relative_to(urdf_dir.parent).as_posix()
    return BodySpec(
        name,
        rel,
        tuple(float(v) for v in pos),
        tuple(float(v) for v in q),
        fixed,
        joint_positions=dict(joints or {}),
    )


def _hinged_fixture(params: dict[str, float], path: Path, urdf_dir: Path) -> BodySpec:
    """The task's fixture at its placement (x, y, yaw) with its hinge opened to ``params["angle"]``."""
    return _spec(
        "fixture", path, urdf_dir, (params["x"], params["y"], 0.0), params["yaw"], joints={"hinge": params["angle"]}
    )


def _sweep(
    contact: Callable[[float, float], np.ndarray], th0: float, th1: float, off: float, q: np.ndarray
) -> list[Waypoint]:
    """The push of a hinged panel from angle ``th0`` to ``th1`` (rad) in 11 steps at 0.18 m/s, the hand
    ``off`` metres off the panel (``contact(theta, dist)``: world point (3,)), holding 2 frames at the end."""
    wps = [Waypoint(contact(float(th), off), q, 0.0, 0.18) for th in np.linspace(th0, th1, 12)[1:]]
    wps[-1].hold = 2
    return wps


# ── push_button ──────────────────────────────────────────────────────────


class PushButton(Task):
    name = "push_button"
    instruction = "push the button"
    summary = "press the red button on the box until it clicks (5 mm of its 15 mm travel)"
    max_steps = 80
    HEIGHT = 0.05
    TRAVEL = 0.015

    def bodies(self, params, urdf_dir):
        path = fx.button_box("button", height=self.HEIGHT, travel=self.TRAVEL).write(urdf_dir)
        return [_spec("button", path, urdf_dir, (params["x"], params["y"], 0.0), params["yaw"])]

    def setup(self, bc, uids):
        super().setup(bc, uids)
        import pybullet as p

        uid = uids["button"]
        # The spring: a weak position motor holding the button up (2 N).
        bc.setJointMotorControl2(
            uid,
            joint_index(bc, uid)["button"],
            p.POSITION_CONTROL,
            targetPosition=0.0,
            force=2.0,
            positionGain=0.3,
        )
        self.pressed = False

    def update(self, bc):
        if self._joint(bc, "button", "button") <= -0.005:
            self.pressed = True

    def success(self, bc):
        self.update(bc)
        return bool(self.pressed)

    def plan(self, params, start):
        top = self.HEIGHT - 0.012 + 0.02
        q = yaw_quat(params["yaw"])
        c = np.array([params["x"], params["y"], 0.0])
        above = _up(c, top + FINGER_TIP + 0.1)
        near = _up(c, top + FINGER_TIP + 0.02)
        press = _up(c, top + FINGER_TIP - 0.011)
        return [
            Waypoint(above, q, 0.0, 0.3),
            Waypoint(near, q, 0.0, 0.2),
            Waypoint(press, q, 0.0, 0.05, hold=3),
            Waypoint(above, q, 0.0, 0.2, hold=2),
        ]


# ── hinged doors (vertical axis): close_microwave, close_fridge ──────────


class CloseDoor(Task):
    """A box with a door on a vertical hinge at its front, opened towards the robot; push it shut."""

    max_steps = 130
    param_names = ("x", "y", "yaw", "angle")
    BODY = (0.26, 0.30, 0.24)
    SIDE = 1  # +1: hinge on the local -y edge (door opens with a positive angle), -1: on the +y edge
    OPEN = (1.1, 1.45)
    COLOUR = fx.WHITE
    RADIUS = 0.75  # contact point as a fraction of the door width
    DIST = (0.55, 0.65)
    BEARING = 0.3

    def sample(self, rng):
        p = super().sample(rng)
        p["angle"] = self.SIDE * rng.uniform(*self.OPEN)
        return p

    def _hinge(self) -> np.ndarray:
        d, w, h = self.BODY
        return np.array([-d / 2 - 0.012, -self.SIDE * w / 2, h / 2])

    def bodies(self, params, urdf_dir):
        _d, w, h = self.BODY
        lo, hi = (0.0, 1.75) if self.SIDE > 0 else (-1.75, 0.0)
        door = fx.hinged_box(
            self.name.split("_", 1)[1],
            self.BODY,
            (0.02, w, h),
            tuple(self._hinge()),
            (0, 0, 1),
            (0.0, self.SIDE * w / 2, 0.0),
            lo,
            hi,
            body_rgba=self.COLOUR,
            panel_rgba=fx.GREY,
            extra=[fx.Box((0.02, 0.02, h * 0.5), (-0.02, self.SIDE * w * 0.85, 0.0), fx.STEEL)],
        )
        path = door.write(urdf_dir)
        return [_hinged_fixture(params, path, urdf_dir)]

    def setup(self, bc, uids):
        super().setup(bc, uids)
        self._friction(bc, "fixture", "hinge", 0.3)

    def success(self, bc):
        return abs(self._joint(bc, "fixture", "hinge")) < 0.1

    def plan(self, params, start):
        _d, w, h = self.BODY
        hinge = self._hinge()
        z = h - 0.035 - h / 2  # TCP height relative to the hinge centre: hand stays above the door
        r = self.RADIUS * w
        off = 0.01 + FINGER_HALF_X + 0.008

        def contact(theta: float, dist: float) -> np.ndarray:
            u = np.array([-math.sin(theta), math.cos(theta), 0.0]) * self.SIDE
            n = np.array([-math.cos(theta), -math.sin(theta), 0.0])
            return self.to_world(params, hinge + r * u + dist * n + [0, 0, z])

        q = yaw_quat(params["yaw"])
        th0 = params["angle"]
        wps = [
            Waypoint(_up(contact(th0, off + 0.06), 0.12), q, 0.0, 0.35),
            Waypoint(contact(th0, off + 0.06), q, 0.0, 0.25),
            Waypoint(contact(th0, off), q, 0.0, 0.15),
        ]
        wps += _sweep(contact, th0, -self.SIDE * 0.02, off, q)
        wps.append(Waypoint(contact(0.0, off + 0.08), q, 0.0, 0.2))
        wps.append(Waypoint(_up(contact(0.0, off + 0.08), 0.1), q, 0.0, 0.25, hold=3))
        return wps


class CloseMicrowave(CloseDoor):
    name = "close_microwave"
    instruction = "close the microwave"
    summary = "push the microwave door (vertical hinge, open 63-83 deg) shut to within 6 deg"


class CloseFridge(CloseDoor):
    name = "close_fridge"
    instruction = "close the fridge"
    summary = "push the tall fridge door (vertical hinge on the left, open 57-80 deg) shut to within 6 deg"
    BODY = (0.24, 0.28, 0.40)
    SIDE = -1
    OPEN = (1.0, 1.4)
    COLOUR = fx.STEEL


# ── hinged lids (horizontal axis): close_laptop, toilet_seat_down, close_grill, open_grill ──


# Twin of CloseDoor on purpose (horizontal hinge instead of vertical): the same methods with other axes
# and constants; tests/test_pybullet_tasks.py runs every task's expert.
class CloseLid(Task):
    """A base with a panel on a horizontal hinge along its back edge, standing open; push it down."""

    max_steps = 130
    param_names = ("x", "y", "yaw", "angle")
    BASE = (0.22, 0.28, 0.03)  # base box
    PANEL = (0.20, 0.28, 0.012)  # panel size at angle 0 (x length from the hinge, y width, z thickness)
    OPEN = (1.55, 1.85)
    UPPER = 1.95
    RADIUS = 0.8
    BASE_RGBA = fx.DARK
    PANEL_RGBA = fx.GREY
    FRICTION = 0.15
    EXTRA: tuple[fx.Box, ...] = ()

    def sample(self, rng):
        p = super().sample(rng)
        p["angle"] = rng.uniform(*self.OPEN)
        return p

    def _hinge(self) -> np.ndarray:
        return np.array([self.BASE[0] / 2 - 0.005, 0.0, self.BASE[2] + 0.001])

    def _fixture(self) -> fx.Fixture:
        L, _W, T = self.PANEL
        return fx.hinged_box(
            self.name.split("_")[-1],
            self.BASE,
            self.PANEL,
            tuple(self._hinge()),
            (0, 1, 0),
            (-L / 2, 0.0, T / 2),
            0.0,
            self.UPPER,
            self.BASE_RGBA,
            self.PANEL_RGBA,
            list(self.EXTRA),
        )

    def bodies(self, params, urdf_dir):
        path = self._fixture().write(urdf_dir)
        return [_hinged_fixture(params, path, urdf_dir)]

    def setup(self, bc, uids):
        super().setup(bc, uids)
        self._friction(bc, "fixture", "hinge", self.FRICTION)

    def success(self, bc):
        return self._joint(bc, "fixture", "hinge") < 0.15

    def plan(self, params, start):
        L, _W, T = self.PANEL
        hinge = self._hinge()
        r = self.RADIUS * L
        off = T + 0.012

        def contact(theta: float, dist: float) -> np.ndarray:
            u = np.array([-math.cos(theta), 0.0, math.sin(theta)])
            n = np.array([math.sin(theta), 0.0, math.cos(theta)])
            return self.to_world(params, hinge + r * u + dist * n)

        q = yaw_quat(params["yaw"])
        th0 = params["angle"]
        above = contact(th0, off + 0.05)
        # Clear the panel's free edge by 8 cm on the way in and over.
        top = self.to_world(params, hinge + L * np.array([-math.cos(th0), 0.0, math.sin(th0)]))
        z_safe = max(above[2] + 0.10, top[2] + FINGER_TIP + 0.08)
        wps = [
            Waypoint(np.array([start[0], start[1], max(start[2], z_safe)]), q, 0.0, 0.35),
            Waypoint(np.array([above[0], above[1], z_safe]), q, 0.0, 0.35),
            Waypoint(contact(th0, off + 0.05), q, 0.0, 0.2),
            Waypoint(contact(th0, off), q, 0.0, 0.15),
        ]
        wps += _sweep(contact, th0, 0.02, off, q)
        wps.append(Waypoint(contact(0.0, off + 0.10), q, 0.0, 0.25, hold=3))
        return wps


# Task declarations share a shape on purpose (like CloseMicrowave, CloseFridge): name, texts, constants.
class CloseLaptop(CloseLid):
    name = "close_laptop"
    instruction = "close the laptop lid"
    summary = "fold the laptop screen (open 89-106 deg) down onto the keyboard, to within 9 deg"


class ToiletSeatDown(CloseLid):
    name = "toilet_seat_down"
    instruction = "put the toilet seat down"
    summary = "lower the raised toilet seat (89-100 deg) onto the bowl, to within 9 deg"
    BASE = (0.26, 0.26, 0.16)
    PANEL = (0.22, 0.24, 0.02)
    OPEN = (1.55, 1.75)
    UPPER = 1.8
    RADIUS = 0.65
    BASE_RGBA = fx.WHITE
    PANEL_RGBA = (0.85, 0.85, 0.82, 1.0)
    DIST = (0.42, 0.5)
    BEARING = 0.3

    def _fixture(self) -> fx.Fixture:
        f = super()._fixture()
        # The tank behind the hinge, part of the static base.
        bx, _by, bz = self.BASE
        f.links[0].boxes.append(fx.Box((0.06, 0.24, 0.16), (bx / 2 + 0.12, 0.0, bz + 0.08), fx.WHITE))
        return f


class CloseGrill(CloseLid):
    name = "close_grill"
    instruction = "close the grill"
    summary = "push the open grill lid (63-83 deg, held by hinge friction) down, to within 9 deg"
    BASE = (0.24, 0.30, 0.10)
    PANEL = (0.24, 0.30, 0.045)
    OPEN = (1.1, 1.45)
    UPPER = 1.85
    RADIUS = 0.8
    BASE_RGBA = fx.DARK
    PANEL_RGBA = (0.3, 0.3, 0.32, 1.0)
    FRICTION = 0.9


class OpenGrill(CloseGrill):
    """The grill lid starts closed; the expert pinches the handle fin on its front and lifts it open."""

    name = "open_grill"
    instruction = "open the grill"
    summary = "pinch the closed grill lid's front handle and lift the lid open beyond 45 deg"
    FIN = (0.04, 0.016, 0.035)
    FRICTION = 0.4
    DIST = (0.5, 0.58)
    END = 1.0

    @property
    def EXTRA(self):
        L, _W, T = self.PANEL
        return (fx.Box(self.FIN, (-L - self.FIN[0] / 2, 0.0, T / 2), fx.STEEL),)

    def sample(self, rng):
        p = Task.sample(self, rng)
        p["angle"] = 0.0
        return p

    def setup(self, bc, uids):
        super().setup(bc, uids)
        bc.changeDynamics(uids["fixture"], 0, lateralFriction=1.2)  # the lid link, with its handle fin

    def success(self, bc):
        return self._joint(bc, "fixture", "hinge") > 0.8

    def plan(self, params, start):
        L, _W, T = self.PANEL
        hinge = self._hinge()
        c0 = np.array([-L - 0.022, 0.0, T / 2 + 0.004])
        R_f, _ = self.fixture_frame(params)

        def grip_pose(theta: float, lift: float = 0.0, grip: float = 0.0) -> Waypoint:
            R = R_f @ Ry(theta) @ Rz(0.0) @ R_DOWN
            p_local = hinge + Ry(theta) @ c0
            pos = self.to_world(params, p_local) - lift * R[:, 2]
            return Waypoint(pos, matrix_to_quat(R), grip)

        wps = [
            grip_pose(0.0, 0.12, 1.0),
            grip_pose(0.0, 0.03, 1.0),
            grip_pose(0.0, 0.0, 1.0),
            grip_pose(0.0, 0.0, 0.0),
        ]
        wps[0].speed, wps[1].speed, wps[2].speed, wps[2].hold, wps[3].hold = 0.35, 0.2, 0.1, 1, 4
        for th in np.linspace(0.0, self.END, 12)[1:]:
            w = grip_pose(float(th))
            w.speed = 0.12
            wps.append(w)
        wps[-1].hold = 2
        release = grip_pose(self.END, 0.0, 1.0)
        release.hold = 3
        back = grip_pose(self.END, 0.08, 1.0)
        back.hold = 2
        return [*wps, release, back]


# ── grasping: lift_lid, phone_on_base ────────────────────────────────────


class LiftLid(Task):
    name = "lift_lid"
    instruction = "lift the lid off the pot"
    summary = "grasp the lid's knob and lift the lid 8 cm above the pot"
    max_steps = 90
    POT = (0.18, 0.18, 0.10)
    LID = (0.20, 0.20, 0.014)
    KNOB = (0.025, 0.03, 0.035)
    param_names = ("x", "y", "yaw")

    def bodies(self, params, urdf_dir):
        pot = fx.static_box("pot", [fx.Box(self.POT, (0, 0, self.POT[2] / 2), fx.STEEL)]).write(urdf_dir)
        knob = fx.Box(self.KNOB, (0, 0, self.LID[2] / 2 + self.KNOB[2] / 2), fx.DARK)
        lid = fx.free_box("lid", self.LID, fx.GREY, 0.12, [knob]).write(urdf_dir)
        z = self.POT[2] + self.LID[2] / 2 + 0.0005
        xy = (params["x"], params["y"])
        return [
            _spec("pot", pot, urdf_dir, (*xy, 0.0), params["yaw"]),
            _spec("lid", lid, urdf_dir, (*xy, z), params["yaw"], fixed=False),
        ]

    def setup(self, bc, uids):
        super().setup(bc, uids)
        bc.changeDynamics(uids["lid"], -1, lateralFriction=1.2)
        self.z0 = self.POT[2] + self.LID[2] / 2

    def success(self, bc):
        z = bc.getBasePositionAndOrientation(self.uids["lid"])[0][2]
        return z > self.z0 + 0.08

    def plan(self, params, start):
        knob_c = self.POT[2] + self.LID[2] + self.KNOB[2] / 2
        # Fingers close along hand y: across the knob's local x (25 mm) when the hand is turned 90 deg.
        q = yaw_quat(params["yaw"] + math.pi / 2)
        c = np.array([params["x"], params["y"], 0.0])
        grasp = _up(c, knob_c + 0.003)
        return [
            Waypoint(_up(grasp, 0.12), q, 1.0, 0.35),
            Waypoint(_up(grasp, 0.03), q, 1.0, 0.2),
            Waypoint(grasp, q, 1.0, 0.1, hold=1),
            Waypoint(grasp, q, 0.0, 0.1, hold=5),
            Waypoint(_up(grasp, 0.14), q, 0.0, 0.12, hold=3),
        ]


class PhoneOnBase(Task):
    name = "phone_on_base"
    instruction = "put the phone on the base"
    summary = "pick up the phone and place it on its charging base (centre within 3 cm, resting on it)"
    max_steps = 130
    PHONE = (0.045, 0.10, 0.022)
    BASE = (0.09, 0.14, 0.016)
    param_names = ("x", "y", "yaw", "bx", "by", "byaw")

    def sample(self, rng):
        r = rng.uniform(0.45, 0.58)
        a = rng.uniform(-0.45, -0.05) * (1 if rng.uniform() < 0.5 else -1)
        rb = rng.uniform(0.48, 0.6)
        ab = -a * rng.uniform(0.6, 1.0)
        if abs(ab - a) < 0.35:
            ab = a - math.copysign(0.35, a)
        return {
            "x": r * math.cos(a),
            "y": r * math.sin(a),
            "yaw": a + rng.uniform(-0.3, 0.3),
            "bx": rb * math.cos(ab),
            "by": rb * math.sin(ab),
            "byaw": ab + rng.uniform(-0.3, 0.3),
        }

    def bodies(self, params, urdf_dir):
        phone = fx.free_box(
            "phone",
            self.PHONE,
            fx.DARK,
            0.12,
            [fx.Box((0.038, 0.085, 0.002), (0, 0, self.PHONE[2] / 2), fx.BLUE, False)],
        )
        base = fx.static_box(
            "phone_base",
            [
                fx.Box(self.BASE, (0, 0, self.BASE[2] / 2), fx.WHITE),
                fx.Box((0.03, 0.03, 0.002), (0, 0.045, self.BASE[2] + 0.001), fx.GREEN, False),
            ],
        )
        pp = phone.write(urdf_dir)
        bp = base.write(urdf_dir)
        return [
            _spec(
                "phone",
                pp,
                urdf_dir,
                (params["x"], params["y"], self.PHONE[2] / 2 + 0.0005),
                params["yaw"],
                fixed=False,
            ),
            _spec("base", bp, urdf_dir, (params["bx"], params["by"], 0.0), params["byaw"]),
        ]

    def setup(self, bc, uids):
        super().setup(bc, uids)
        bc.changeDynamics(uids["phone"], -1, lateralFriction=1.2)

    def success(self, bc):
        (x, y, z), _ = bc.getBasePositionAndOrientation(self.uids["phone"])
        (bx, by, _), _ = bc.getBasePositionAndOrientation(self.uids["base"])
        on_top = z > self.BASE[2] + self.PHONE[2] / 2 - 0.004
        return bool(math.hypot(x - bx, y - by) < 0.03 and on_top and z < self.BASE[2] + self.PHONE[2])

    def plan(self, params, start):
        # Fingers close along hand y: across the phone's 45 mm width (local x) with the hand turned 90 deg.
        q_pick = yaw_quat(params["yaw"] + math.pi / 2)
        q_place = yaw_quat(params["byaw"] + math.pi / 2)
        pick = np.array([params["x"], params["y"], self.PHONE[2] / 2 + 0.004])
        place = np.array([params["bx"], params["by"], self.BASE[2] + self.PHONE[2] / 2 + 0.006])
        return [
            Waypoint(_up(pick, 0.12), q_pick, 1.0, 0.35),
            Waypoint(_up(pick, 0.03), q_pick, 1.0, 0.2),
            Waypoint(pick, q_pick, 1.0, 0.1, hold=1),
            Waypoint(pick, q_pick, 0.0, 0.1, hold=5),
            Waypoint(_up(pick, 0.12), q_pick, 0.0, 0.2),
            Waypoint(_up(place, 0.1), q_place, 0.0, 0.25),
            Waypoint(place, q_place, 0.0, 0.1, hold=2),
            Waypoint(place, q_place, 1.0, 0.1, hold=4),
            Waypoint(_up(place, 0.1), q_place, 1.0, 0.2, hold=2),
        ]


TASKS: dict[str, type[Task]] = {
    t.name: t
    for t in (
        PushButton,
        CloseMicrowave,
        LiftLid,
        CloseLaptop,
        ToiletSeatDown,
        OpenGrill,
        CloseGrill,
        CloseFridge,
        PhoneOnBase,
    )
}


def make_task(name: str) -> Task:
    """A fresh task object by name; raises GafDataError listing the known names."""
    if name not in TASKS:
        raise GafDataError(f"unknown task {name!r}; choose one of: {', '.join(TASKS)} (see `gafdata tasks`)")
    return TASKS[name]()
