"""The end-effector pose and gripper opening from a LeRobot vector feature (the state or the action).

:func:`pose_reader` decides, once per feature, how its rows ``(N, D)`` give ``T_world_from_ee (N, 4, 4)``
(m, world frame) and the opening ``(N,)`` in [0, 1]: the feature itself when it is a pose (its names, or
``state_is_pose`` with ``pose_layout``), else forward kinematics of its joint states through the URDF
(:class:`converters.lerobot.kinematics.UrdfKinematics`). The opening comes from ``--gripper``, an element
named like a gripper, the URDF finger joints, or the element after the pose / the arm joints.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from converters.lerobot.options import POSE_LAYOUTS, LeRobotOptions
from gafdata.errors import ConversionError
from gafdata.geometry import make_transform, quat_to_matrix, rotvec_to_matrix
from gafdata.profile import NO_GRIPPER_OPENING


# ── names ────────────────────────────────────────────────────────────────
def feature_names(feature: dict[str, Any]) -> list[str] | None:
    """Element names of a vector feature (list, or LeRobot's older ``{"motors": [...]}``), or None."""
    names = feature.get("names")
    if isinstance(names, dict):
        flat: list[str] = []
        for v in names.values():
            flat += [str(x) for x in (v if isinstance(v, list) else [v])]
        names = flat
    if isinstance(names, list) and all(isinstance(n, str) for n in names):
        return list(names)
    return None


def _norm(name: str) -> str:
    """``"ee.pos.x"`` -> ``"x"``; ``"panda_joint1.pos"`` -> ``"panda_joint1"``."""
    n = name.strip().lower()
    n = re.sub(r"[._](pos|position)$", "", n)
    return re.split(r"[./\s]", n)[-1]


def _short(name: str) -> str:
    n = name.strip().lower()
    return re.split(r"[._/\s]", n)[-1]


def pose_layout_from_names(names: list[str] | None) -> tuple[str, list[int]] | None:
    """``(layout, element indices)`` when the names spell an x y z + quaternion pose."""
    if not names:
        return None
    short = [_short(n) for n in names]
    want = POSE_LAYOUTS["xyz_quat"]
    if all(w in short for w in want):
        return "xyz_quat", [short.index(w) for w in want]
    alias = {"qx": ("quat_x", "rot_x"), "qy": ("quat_y",), "qz": ("quat_z",), "qw": ("quat_w",)}
    idx = []
    for w in want:
        cands = [i for i, n in enumerate(names) if _short(n) == w or n.lower().endswith(alias.get(w, ()))]
        if not cands:
            return None
        idx.append(cands[0])
    return "xyz_quat", idx


# ── the gripper ──────────────────────────────────────────────────────────
@dataclass
class Gripper:
    """How to get the opening in [0, 1]: a value, state elements, or URDF finger joints."""

    kind: str  # "constant" | "element" | "fingers"
    indices: list[int] = field(default_factory=list)
    lo: np.ndarray | float = 0.0  # value when closed
    hi: np.ndarray | float = 1.0  # value when open
    value: float = 1.0
    explicit_range: bool = False
    label: str = ""

    def opening(self, values: np.ndarray, where: str) -> np.ndarray:
        """The opening ``(N,)`` in [0, 1] of rows ``values (N, D)``; ``where`` names them in errors."""
        if self.kind == "constant":
            return np.full(values.shape[0], self.value)
        raw = values[:, self.indices].astype(np.float64)
        lo, hi = np.asarray(self.lo, dtype=np.float64), np.asarray(self.hi, dtype=np.float64)
        if np.any(np.abs(hi - lo) < 1e-12):
            raise ConversionError(f"{where}: gripper range {self.lo}..{self.hi} is empty; fix --gripper-range")
        if self.kind == "element" and not self.explicit_range:
            span = (float(raw.min()), float(raw.max()))
            if span[0] < -1e-3 or span[1] > 1 + 1e-3:
                raise ConversionError(
                    f"{where}: gripper values of {self.label} span [{span[0]:.4g}, {span[1]:.4g}], "
                    "not [0, 1]; pass --gripper-range CLOSED,OPEN (the raw values when closed and fully open)"
                )
        return np.clip(np.mean((raw - lo) / (hi - lo), axis=1), 0.0, 1.0)


def _find_element(spec: str, names: list[str] | None, dim: int, key: str) -> int:
    if re.fullmatch(r"-?\d+", spec):
        i = int(spec)
        if not -dim <= i < dim:
            raise ConversionError(f"--gripper {spec}: {key} has {dim} elements")
        return i % dim
    if names:
        for i, n in enumerate(names):
            if n == spec or _norm(n) == spec.lower():
                return i
    raise ConversionError(f"--gripper {spec!r}: no such element in {key} (names: {names or 'none recorded'})")


def _parse_range(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        lo, hi = (float(x) for x in str(text).split(","))
    except ValueError as e:
        raise ConversionError(f"--gripper-range {text!r}: expected CLOSED,OPEN numbers, e.g. 0,0.08") from e
    return lo, hi


def _element_gripper(options: LeRobotOptions, i: int, label: str) -> Gripper:
    """The opening from element ``i``, scaled by ``--gripper-range`` (default: already in [0, 1])."""
    rng = _parse_range(options.gripper_range)
    lo, hi = rng or (0.0, 1.0)
    return Gripper("element", [i], lo, hi, explicit_range=rng is not None, label=label)


def gripper_from_options(options: LeRobotOptions, names: list[str] | None, dim: int, key: str) -> Gripper | None:
    """The gripper ``--gripper`` names (an element, or ``none``: always open); None when not given."""
    spec = options.gripper
    rng = _parse_range(options.gripper_range)
    if spec is None:
        return None
    if str(spec).lower() == "none":
        return Gripper("constant", value=NO_GRIPPER_OPENING, label="none (always open)")
    i = _find_element(str(spec), names, dim, key)
    lo, hi = rng or (0.0, 1.0)
    label = f"{key}[{i}]" + (f" ({names[i]})" if names else "")
    return Gripper("element", [i], lo, hi, explicit_range=rng is not None, label=label)


def _gripper_by_name(names: list[str] | None, used: set[int], options: LeRobotOptions, key: str) -> Gripper | None:
    if not names:
        return None
    rng = _parse_range(options.gripper_range)
    for i, n in enumerate(names):
        if i not in used and "grip" in n.lower():
            lo, hi = rng or (0.0, 1.0)
            return Gripper("element", [i], lo, hi, explicit_range=rng is not None, label=f"{key}[{i}] ({n})")
    return None


def _no_gripper_error(key: str, names: list[str] | None) -> ConversionError:
    return ConversionError(
        f"{key}: no gripper opening found (names: {names or 'none recorded'}); pass --gripper NAME|INDEX "
        "(with --gripper-range CLOSED,OPEN), or --gripper none if the robot has no gripper"
    )


# ── readers ──────────────────────────────────────────────────────────────
@dataclass
class PoseReader:
    """Maps rows of a vector feature ``(N, D)`` to ``T_world_from_ee (N, 4, 4)`` and opening ``(N,)``."""

    describe: dict[str, Any]
    gripper: Gripper
    ee_from_rows: Callable[[np.ndarray], np.ndarray]
    dim: int

    def __call__(self, values: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray]:
        return self.ee_from_rows(values), self.gripper.opening(values, where)


def _pose_rows(layout: str, idx: list[int], T_world_from_base: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    def ee(values: np.ndarray) -> np.ndarray:
        v = values[:, idx].astype(np.float64)
        p = v[:, :3]
        if layout == "xyz_quat":
            R = quat_to_matrix(v[:, 3:7])
        elif layout == "xyz_quat_wxyz":
            R = quat_to_matrix(v[:, [4, 5, 6, 3]])
        elif layout == "xyz_rotvec":
            R = rotvec_to_matrix(v[:, 3:6])
        else:
            from scipy.spatial.transform import Rotation

            R = Rotation.from_euler("xyz", v[:, 3:6]).as_matrix()
        return T_world_from_base @ make_transform(R, p)

    return ee


def _source_pose_reader(
    key: str,
    dim: int,
    names: list[str] | None,
    by_names: tuple[str, list[int]] | None,
    options: LeRobotOptions,
    T_world_from_base: np.ndarray,
    src_name: str,
) -> PoseReader:
    """The feature is the pose itself, laid out as ``pose_layout`` (or as its names say)."""
    layout = options.pose_layout or (by_names[0] if by_names else "xyz_quat")
    n = len(POSE_LAYOUTS[layout])
    if by_names and layout == by_names[0]:
        idx = by_names[1]
    else:
        if dim < n:
            raise ConversionError(
                f"{src_name}: features.{key} has {dim} values, too few for pose layout "
                f"{layout} ({' '.join(POSE_LAYOUTS[layout])})"
            )
        idx = list(range(n))
    gripper = gripper_from_options(options, names, dim, key) or _gripper_by_name(names, set(idx), options, key)
    if gripper is None and dim == n + 1:
        gripper = _element_gripper(options, n, f"{key}[{n}]")
    if gripper is None:
        raise _no_gripper_error(key, names)
    describe = {"ee_pose": "source pose", "feature": key, "layout": layout, "elements": idx, "gripper": gripper.label}
    return PoseReader(describe, gripper, _pose_rows(layout, idx, T_world_from_base), dim)


def _given_joint_mapping(given: str, dim: int, key: str, kin: Any) -> dict[str, int]:
    """``--joint-names J1,-,J2``: URDF joint -> state element (``-`` skips one)."""
    parts = [s.strip() for s in (given if isinstance(given, list) else str(given).split(","))]
    if len(parts) > dim:
        raise ConversionError(f"--joint-names: {len(parts)} names but {key} has {dim} elements")
    mapping: dict[str, int] = {}
    for i, j in enumerate(parts):
        if j in ("", "-", "_"):
            continue
        if j not in kin.joint_names:
            raise ConversionError(
                f"--joint-names: {j!r} is not a movable joint of {kin.urdf.name} ({', '.join(kin.joint_names)})"
            )
        mapping[j] = i
    return mapping


def _joint_mapping(
    options: LeRobotOptions, names: list[str] | None, dim: int, key: str, kin: Any, src_name: str
) -> tuple[dict[str, int], str]:
    """URDF joint -> state element, and how it was found (``--joint-names``, names, or position)."""
    given = options.joint_names
    mapping: dict[str, int] = {}
    how = "names"
    if given:
        mapping, how = _given_joint_mapping(given, dim, key, kin), "--joint-names"
    elif names:
        for j in kin.joint_names:
            for i, n in enumerate(names):
                if n == j or _norm(n) == j.lower():
                    mapping[j] = i
                    break
    arm = [j.name for j in kin.arm_joints]
    fingers = [j.name for j in kin.finger_joints]
    if not given and not all(j in mapping for j in arm):
        if dim not in (len(arm), len(arm) + 1, len(arm) + len(fingers)):
            raise ConversionError(
                f"{src_name}: cannot tell which of the {dim} {key} values are the {len(arm)} joints of "
                f"{kin.urdf.name} ({', '.join(arm)}); pass --joint-names with one URDF joint per value "
                "('-' to skip one)"
            )
        mapping = {j: i for i, j in enumerate(arm)}
        if dim == len(arm) + len(fingers):
            mapping.update({j: len(arm) + i for i, j in enumerate(fingers)})
        how = "position (first elements in URDF joint order)"
    missing = [j for j in arm if j not in mapping]
    if missing:
        raise ConversionError(f"--joint-names: no value for URDF joints {missing}; name every arm joint")
    return mapping, how


def _kinematics_gripper(
    options: LeRobotOptions, names: list[str] | None, dim: int, key: str, kin: Any, mapping: dict[str, int], how: str
) -> Gripper:
    """The opening of a joint-space feature: ``--gripper``, the URDF finger joints, a gripper name, or
    the element after the arm joints (mapped by position)."""
    gripper = gripper_from_options(options, names, dim, key)
    fingers = [j for j in kin.finger_joints if j.name in mapping]
    if gripper is None and fingers:
        gripper = Gripper(
            "fingers",
            [mapping[j.name] for j in fingers],
            np.array([j.lower for j in fingers]),
            np.array([j.upper for j in fingers]),
            label="URDF finger joints " + ", ".join(j.name for j in fingers),
        )
    if gripper is None:
        gripper = _gripper_by_name(names, set(mapping.values()), options, key)
    if gripper is None and dim == len(kin.arm_joints) + 1 and how.startswith("position"):
        gripper = _element_gripper(options, dim - 1, f"{key}[{dim - 1}]")
    if gripper is None:
        raise _no_gripper_error(key, names)
    return gripper


def _kinematics_reader(
    key: str, dim: int, names: list[str] | None, options: LeRobotOptions, kin: Any, src_name: str
) -> PoseReader:
    """The feature holds joint states: the pose by forward kinematics of the URDF."""
    mapping, how = _joint_mapping(options, names, dim, key, kin, src_name)
    gripper = _kinematics_gripper(options, names, dim, key, kin, mapping, how)
    joint_order = list(mapping)
    cols = [mapping[j] for j in joint_order]

    def ee(values: np.ndarray) -> np.ndarray:
        return kin.forward(joint_order, values[:, cols])

    describe = {
        "ee_pose": "forward kinematics",
        "feature": key,
        "urdf": kin.urdf.name,
        "ee_link": kin.ee_link,
        "joints": {j: int(i) for j, i in mapping.items()},
        "joint_mapping": how,
        "gripper": gripper.label,
    }
    return PoseReader(describe, gripper, ee, dim)


def pose_reader(
    key: str,
    feature: dict[str, Any],
    options: LeRobotOptions,
    kinematics: Any | None,
    T_world_from_base: np.ndarray,
    src_name: str,
) -> PoseReader:
    """Decide how the vector feature ``key`` gives the EE pose; raise the one-line error if it cannot.

    ``kinematics`` is the :class:`~converters.lerobot.kinematics.UrdfKinematics` of ``--urdf`` (None
    without one); ``T_world_from_base (4, 4)`` places a pose given in the robot's base frame.
    """
    shape = list(feature.get("shape") or [])
    if feature.get("dtype") not in ("float32", "float64", "float16") or len(shape) != 1:
        raise ConversionError(
            f"{src_name}: features.{key} is not a float vector (dtype {feature.get('dtype')}, shape {shape})"
        )
    dim = int(shape[0])
    names = feature_names(feature)
    if names is not None and len(names) != dim:
        names = None
    by_names = pose_layout_from_names(names)
    if options.state_is_pose or (by_names and kinematics is None):
        return _source_pose_reader(key, dim, names, by_names, options, T_world_from_base, src_name)
    if kinematics is None:
        raise ConversionError(
            f"{src_name}: features.{key} ({dim} values, names {names or 'none recorded'}) is not an "
            "end-effector pose; pass --urdf ROBOT.urdf to compute it from joint states by forward "
            "kinematics, or --state-is-pose (with --pose-layout) if it is a pose"
        )
    return _kinematics_reader(key, dim, names, options, kinematics, src_name)


def choice_notes(kin: Any | None, reader: PoseReader) -> list[str]:
    """One line per guess the user should know about: the end-effector link picked by default, and a
    joint mapping by position (the state's names do not match the URDF's joints)."""
    notes = []
    if kin is not None and kin.ee_link_reason != "--ee-link":
        notes.append(f"end-effector link {kin.ee_link} ({kin.ee_link_reason}; --ee-link to change)")
    d = reader.describe
    if str(d.get("joint_mapping", "")).startswith("position"):
        pairs = ", ".join(f"{d['feature']}[{i}]={j}" for j, i in d["joints"].items())
        notes.append(f"{d['feature']} names do not match the URDF joints; mapped by position: {pairs} (--joint-names)")
    return notes
