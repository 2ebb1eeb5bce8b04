"""Procedural URDFs for the task suite: boxes with hinged lids and doors, buttons, phones and bases.

Every fixture is built from axis-aligned boxes (sizes in metres, positions in the link frame) and
written as a plain URDF file beside the episode's state log, so that a recorded demo replays with no
code from this module. Masses are in kg; inertias are those of solid boxes about the link origin
(parallel-axis theorem, diagonal terms only).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

RGBA = tuple[float, float, float, float]

WHITE: RGBA = (0.92, 0.92, 0.9, 1.0)
GREY: RGBA = (0.55, 0.56, 0.58, 1.0)
DARK: RGBA = (0.18, 0.18, 0.2, 1.0)
RED: RGBA = (0.85, 0.12, 0.1, 1.0)
BLUE: RGBA = (0.15, 0.35, 0.8, 1.0)
GREEN: RGBA = (0.2, 0.65, 0.3, 1.0)
WOOD: RGBA = (0.62, 0.45, 0.3, 1.0)
STEEL: RGBA = (0.7, 0.72, 0.75, 1.0)


@dataclass
class Box:
    """A solid box: ``size`` (x, y, z) m, centre ``xyz`` in the link frame, colour ``rgba``."""

    size: tuple[float, float, float]
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rgba: RGBA = GREY
    collide: bool = True


@dataclass
class Link:
    """A rigid link made of boxes; ``mass`` in kg (0 for a static base link)."""

    name: str
    boxes: list[Box]
    mass: float = 0.1


@dataclass
class Joint:
    """A joint between two links; ``xyz`` is the child frame origin in the parent frame.

    ``kind`` is ``fixed``, ``revolute`` (limits in rad) or ``prismatic`` (limits in m).
    """

    name: str
    kind: str
    parent: str
    child: str
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    lower: float = 0.0
    upper: float = 0.0
    damping: float = 0.0


@dataclass
class Fixture:
    """A URDF model: its links (the first is the base) and joints."""

    name: str
    links: list[Link]
    joints: list[Joint] = field(default_factory=list)

    def to_urdf(self) -> str:
        """The URDF text."""
        out = [f'<?xml version="1.0"?>\n<robot name="{self.name}">']
        colours: dict[RGBA, str] = {}
        for link in self.links:
            for b in link.boxes:
                colours.setdefault(b.rgba, f"c{len(colours)}")
        for rgba, cname in colours.items():
            out.append(f'  <material name="{cname}"><color rgba="{_f(rgba)}"/></material>')
        for link in self.links:
            out.append(_link_xml(link, colours))
        for j in self.joints:
            out.append(_joint_xml(j))
        out.append("</robot>\n")
        return "\n".join(out)

    def write(self, folder: Path) -> Path:
        """Write ``<folder>/<name>.urdf``; returns its path."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{self.name}.urdf"
        path.write_text(self.to_urdf())
        return path


def _f(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)


def _inertia(link: Link) -> tuple[float, float, float]:
    boxes = [b for b in link.boxes] or [Box((0.01, 0.01, 0.01))]
    vols = [b.size[0] * b.size[1] * b.size[2] for b in boxes]
    total = sum(vols) or 1.0
    ixx = iyy = izz = 0.0
    for b, v in zip(boxes, vols, strict=True):
        m = link.mass * v / total
        sx, sy, sz = b.size
        x, y, z = b.xyz
        ixx += m * ((sy * sy + sz * sz) / 12 + y * y + z * z)
        iyy += m * ((sx * sx + sz * sz) / 12 + x * x + z * z)
        izz += m * ((sx * sx + sy * sy) / 12 + x * x + y * y)
    return max(ixx, 1e-6), max(iyy, 1e-6), max(izz, 1e-6)


def _link_xml(link: Link, colours: dict[RGBA, str]) -> str:
    ixx, iyy, izz = _inertia(link)
    s = [f'  <link name="{link.name}">']
    s.append(
        f'    <inertial><origin xyz="0 0 0"/><mass value="{link.mass:.6g}"/>'
        f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/></inertial>'
    )
    for b in link.boxes:
        geom = f'<geometry><box size="{_f(b.size)}"/></geometry>'
        s.append(
            f'    <visual><origin xyz="{_f(b.xyz)}"/>{geom}<material name="{colours[b.rgba]}"/></visual>'
        )
        if b.collide:
            s.append(f'    <collision><origin xyz="{_f(b.xyz)}"/>{geom}</collision>')
    s.append("  </link>")
    return "\n".join(s)


def _joint_xml(j: Joint) -> str:
    s = [f'  <joint name="{j.name}" type="{j.kind}">']
    s.append(f'    <parent link="{j.parent}"/><child link="{j.child}"/><origin xyz="{_f(j.xyz)}"/>')
    if j.kind != "fixed":
        s.append(f'    <axis xyz="{_f(j.axis)}"/>')
        s.append(f'    <limit lower="{j.lower:.6g}" upper="{j.upper:.6g}" effort="100" velocity="10"/>')
        s.append(f'    <dynamics damping="{j.damping:.6g}" friction="0"/>')
    s.append("  </joint>")
    return "\n".join(s)


# ── the fixtures of the suite ────────────────────────────────────────────


def table(size: tuple[float, float] = (1.6, 1.4), thickness: float = 0.04) -> Fixture:
    """The table: its top surface is the plane z = 0 of its base frame, centred on the origin."""
    top = Box((size[0], size[1], thickness), (0.0, 0.0, -thickness / 2), WOOD)
    return Fixture("table", [Link("top", [top], mass=0.0)])


def button_box(
    name: str = "button", base: float = 0.12, height: float = 0.05, cap: float = 0.05, travel: float = 0.015
) -> Fixture:
    """A box with a square push button on top.

    The cap rides on the prismatic joint ``button`` along z: 0 is up, ``-travel`` (m) fully pressed.
    """
    housing = Link("housing", [Box((base, base, height), (0, 0, height / 2), DARK)], mass=0.0)
    button = Link("cap", [Box((cap, cap, 0.02), (0, 0, 0.01), RED)], mass=0.05)
    j = Joint("button", "prismatic", "housing", "cap", (0, 0, height - 0.012), (0, 0, 1), -travel, 0.0, 0.5)
    return Fixture(name, [housing, button], [j])


def hinged_box(
    name: str,
    body: tuple[float, float, float],
    panel: tuple[float, float, float],
    hinge_xyz: tuple[float, float, float],
    axis: tuple[float, float, float],
    panel_offset: tuple[float, float, float],
    lower: float,
    upper: float,
    body_rgba: RGBA = WHITE,
    panel_rgba: RGBA = GREY,
    extra: list[Box] | None = None,
    panel_mass: float = 0.4,
    damping: float = 0.2,
) -> Fixture:
    """A static box ``body`` (size, resting on z = 0) with one hinged panel (door, lid, seat, screen).

    The hinge joint is named ``hinge``; ``hinge_xyz`` is its position in the base frame, ``axis`` its
    axis, ``panel_offset`` the panel centre relative to the hinge at angle 0, ``extra`` boxes ride on
    the panel (handles, lips) with positions relative to the hinge.
    """
    base = Link("body", [Box(body, (0, 0, body[2] / 2), body_rgba)], mass=0.0)
    boxes = [Box(panel, panel_offset, panel_rgba), *(extra or [])]
    lid = Link("panel", boxes, mass=panel_mass)
    j = Joint("hinge", "revolute", "body", "panel", hinge_xyz, axis, lower, upper, damping)
    return Fixture(name, [base, lid], [j])


def free_box(
    name: str, size: tuple[float, float, float], rgba: RGBA, mass: float, extra: list[Box] | None = None
) -> Fixture:
    """A free rigid body made of one box centred on its origin (plus ``extra`` boxes)."""
    return Fixture(name, [Link("body", [Box(size, (0, 0, 0), rgba), *(extra or [])], mass=mass)])


def static_box(name: str, boxes: list[Box]) -> Fixture:
    """A static body made of boxes (load it with a fixed base)."""
    return Fixture(name, [Link("body", boxes, mass=0.0)])
