"""``gafdata convert DIR``: replay PyBullet demos headless, render every camera, write frame pairs.

The generic-robot state log (``p.STATE_LOGGING_GENERIC_ROBOT``) is read here without PyBullet's help.
Its layout, as PyBullet writes it:

- line 1: the column names, comma-separated, ending in ``\\n``:
  ``stepCount,timeStamp,objectId,posX,posY,posZ,oriX,oriY,oriZ,oriW,velX,velY,velZ,omegaX,omegaY,omegaZ,
  qNum,q0..q{D-1},u0..u{D-1}`` (D = ``maxLogDof``, 12 by default);
- line 2: a Python ``struct`` format of one record, one character per column (``I`` uint32, ``i`` int32,
  ``f`` float32), ending in ``\\n``;
- then records, each the two marker bytes ``0xAA 0xBB`` followed by the packed columns (little-endian,
  no padding): one record per logged body per physics step. The record with ``timeStamp`` t holds the
  state *after* that step, i.e. at time t + 1/physics_hz; the state before the first logged step is
  the initial state the manifest gives (base poses and ``joint_positions``), which is frame 0.
  ``pos``/``ori`` are the base pose (m, quaternion x, y, z, w), ``q0 ..`` the positions of the body's
  one-degree-of-freedom joints in joint order (``qNum`` of them are valid), ``u0 ..`` the motor torques.
"""

from __future__ import annotations

import itertools
import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gafdata.errors import ConversionError, RecordingError, parse_problem
from gafdata.profile import depth_key

MANIFEST_NAME = "scene.json"
MANIFEST_FORMAT = "gaf-pybullet-demo"
LOG_MARKER = b"\xaa\xbb"
REQUIRED_COLUMNS = (
    "stepCount",
    "timeStamp",
    "objectId",
    "posX",
    "posY",
    "posZ",
    "oriX",
    "oriY",
    "oriZ",
    "oriW",
    "qNum",
)


# ── the state log ────────────────────────────────────────────────────────


@dataclass
class GenericRobotLog:
    """A parsed generic-robot log: ``columns`` and one structured ``records`` array (one row per record)."""

    path: Path
    columns: list[str]
    records: np.ndarray
    max_dof: int

    def body(self, object_id: int) -> dict[str, np.ndarray]:
        """The rows of one body sorted by step: ``step (S,)``, ``time (S,)`` s, ``pos (S, 3)`` m,
        ``orn (S, 4)`` xyzw, ``q (S, D)``, ``q_num (S,)``."""
        r = self.records[self.records["objectId"] == object_id]
        if len(r) == 0:
            ids = sorted(set(self.records["objectId"].tolist()))
            raise RecordingError(
                f"{self.path}: no records of objectId {object_id} (the log has {ids}); "
                "fix log_object_id in the manifest"
            )
        r = r[np.argsort(r["stepCount"], kind="stable")]
        return {
            "step": r["stepCount"].astype(np.int64),
            "time": r["timeStamp"].astype(np.float64),
            "pos": np.stack([r[k] for k in ("posX", "posY", "posZ")], -1).astype(np.float64),
            "orn": np.stack([r[k] for k in ("oriX", "oriY", "oriZ", "oriW")], -1).astype(np.float64),
            "q": np.stack([r[f"q{i}"] for i in range(self.max_dof)], -1).astype(np.float64)
            if self.max_dof
            else np.zeros((len(r), 0)),
            "q_num": r["qNum"].astype(np.int64),
        }


def read_generic_robot_log(path: str | Path) -> GenericRobotLog:
    """Parse a ``STATE_LOGGING_GENERIC_ROBOT`` file (layout in the module docstring).

    Raises :class:`RecordingError` naming the file and the byte offset / record of any damage.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise RecordingError(f"{path}: cannot read the state log ({e.strerror})") from e
    nl1 = data.find(b"\n")
    nl2 = data.find(b"\n", nl1 + 1) if nl1 >= 0 else -1
    if nl1 < 0 or nl2 < 0:
        raise RecordingError(
            f"{path}: truncated at byte {len(data)}: the two header lines are incomplete; "
            "re-record the episode"
        )
    try:
        columns = data[:nl1].decode("ascii").strip().split(",")
        fmt = data[nl1 + 1 : nl2].decode("ascii").strip()
    except UnicodeDecodeError as e:
        raise RecordingError(f"{path}: not a PyBullet generic-robot log (header is not text)") from e
    missing = [c for c in REQUIRED_COLUMNS if c not in columns]
    if missing or len(fmt) != len(columns) or any(ch not in "Iif" for ch in fmt):
        raise RecordingError(
            f"{path}: not a PyBullet generic-robot log (header lacks {missing or 'a valid format'}); "
            "record with p.startStateLogging(p.STATE_LOGGING_GENERIC_ROBOT, ...)"
        )
    rec_size = struct.calcsize("<" + fmt)
    stride = len(LOG_MARKER) + rec_size
    start = nl2 + 1
    body = memoryview(data)[start:]
    n_full, rest = divmod(len(body), stride)
    dtype = np.dtype(
        [("_marker", "<u2")]
        + [(c, {"I": "<u4", "i": "<i4", "f": "<f4"}[ch]) for c, ch in zip(columns, fmt, strict=True)]
    )
    recs = np.frombuffer(body[: n_full * stride], dtype=dtype)
    marker = np.frombuffer(LOG_MARKER, dtype="<u2")[0]
    bad = np.flatnonzero(recs["_marker"] != marker)
    if len(bad):
        i = int(bad[0])
        raise RecordingError(
            f"{path}: corrupt at byte {start + i * stride} (record {i}): the 0xAABB record "
            "marker is missing; re-record the episode"
        )
    if rest:
        raise RecordingError(
            f"{path}: truncated at byte {len(data)}: record {n_full} has {rest} of {stride} bytes; "
            "the recording was cut short (re-record it, or cut the file to the last whole record)"
        )
    if n_full == 0:
        raise RecordingError(f"{path}: the state log has no records; re-record the episode")
    max_dof = sum(1 for c in columns if c.startswith("q") and c[1:].isdigit())
    return GenericRobotLog(path, columns, recs, max_dof)


# ── manifests ────────────────────────────────────────────────────────────


def find_manifests(inputs: list[str]) -> list[Path]:
    """The ``scene.json`` of every episode under the inputs (an episode folder or a folder of them)."""
    found: list[Path] = []
    for inp in inputs:
        d = Path(inp)
        if (d / MANIFEST_NAME).is_file():
            found.append(d / MANIFEST_NAME)
        elif d.is_dir():
            found += sorted(d.glob(f"*/{MANIFEST_NAME}"))
    return found


def require_manifests(inputs: list[str]) -> list[Path]:
    """:func:`find_manifests`, or a one-line error when the inputs hold none."""
    found = find_manifests(inputs)
    if not found:
        raise ConversionError(f"{' '.join(inputs)}: no {MANIFEST_NAME} found (expected DIR/*/{MANIFEST_NAME})")
    return found


def is_demo_folder(path: str | Path) -> bool:
    """Cheap check: the folder (or one of its sub-folders) holds a manifest of our format."""
    ms = find_manifests([str(path)])
    if not ms:
        return False
    try:
        return json.loads(ms[0].read_text()).get("format") == MANIFEST_FORMAT
    except (OSError, ValueError, AttributeError):  # ValueError: not JSON, not even text
        return False


def load_manifest(path: Path) -> dict[str, Any]:
    """Read and check a scene manifest; errors name the file and the field."""
    try:
        m = json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ConversionError(f"{path}: not valid JSON ({parse_problem(e)})") from e
    if not isinstance(m, dict) or m.get("format") != MANIFEST_FORMAT:
        raise ConversionError(f"{path}: field 'format' must be {MANIFEST_FORMAT!r} (see docs/pybullet.md)")
    for key, kind in (("fps", (int, float)), ("bodies", list), ("robot", dict), ("log", dict)):
        if not isinstance(m.get(key), kind):
            raise ConversionError(f"{path}: field {key!r} is missing or not a {kind}; see docs/pybullet.md")
    for i, b in enumerate(m["bodies"]):
        for key in ("name", "urdf", "log_object_id"):
            if key not in b:
                raise ConversionError(f"{path}: bodies[{i}] lacks field {key!r}; see docs/pybullet.md")
    names = [b["name"] for b in m["bodies"]]
    if m["robot"].get("body") not in names:
        raise ConversionError(
            f"{path}: robot.body {m['robot'].get('body')!r} is not one of the bodies {names}"
        )
    if "file" not in m["log"]:
        raise ConversionError(f"{path}: field 'log.file' is missing; name the state log file")
    return m


# ── replay ───────────────────────────────────────────────────────────────


class ReplayRobot:
    """The robot of a replayed scene, as the manifest's ``robot`` block describes it."""

    def __init__(self, bc, body: int, cfg: dict[str, Any], where: str):
        from gafsim.scene import joint_index, link_index

        self.bc, self.body = bc, body
        links, joints = link_index(bc, body), joint_index(bc, body)
        ee = cfg.get("ee_link", "panda_grasptarget")
        if ee not in links:
            raise ConversionError(
                f"{where}: robot.ee_link {ee!r} is not a link of the robot (has {sorted(links)})"
            )
        self.ee_link = links[ee]
        self.finger_joints = []
        for j in cfg.get("finger_joints", []):
            if j not in joints:
                raise ConversionError(f"{where}: robot.finger_joints names {j!r}, not a joint of the robot")
            self.finger_joints.append(joints[j])
        self.finger_max = float(cfg.get("finger_max", 0.04))
        glinks = cfg.get("gripper_links", ["panda_hand", "panda_leftfinger", "panda_rightfinger"])
        bad = [g for g in glinks if g not in links]
        if bad:
            raise ConversionError(f"{where}: robot.gripper_links {bad} are not links of the robot")
        self.gripper_links = tuple(links[g] for g in glinks)

    def T_world_from_link(self, link: int) -> np.ndarray:
        from gafdata.geometry import pose_to_matrix

        st = self.bc.getLinkState(self.body, link, computeForwardKinematics=True)
        return pose_to_matrix(st[4], st[5])

    def state(self) -> np.ndarray:
        st = self.bc.getLinkState(self.body, self.ee_link, computeForwardKinematics=True)
        q = np.asarray(st[5], dtype=np.float64)
        if q[3] < 0:
            q = -q
        if self.finger_joints:
            w = sum(self.bc.getJointState(self.body, j)[0] for j in self.finger_joints)
            g = float(np.clip(w / (len(self.finger_joints) * self.finger_max), 0.0, 1.0))
        else:
            g = 0.0
        return np.concatenate([st[4], q, [g]])


def frame_rows(
    times: np.ndarray, fps: float, physics_hz: float, num_frames: int | None, where: str
) -> np.ndarray:
    """Log row per frame ``(F,)``; -1 for frame 0, which is the manifest's initial state.

    Frame k is the state at ``t0 + k / fps`` where ``t0`` is the first record's ``timeStamp``; a record
    holds the state at ``timeStamp + 1 / physics_hz`` (after its step). The nearest record within half
    a frame is used.
    """
    t0 = times[0]
    t_state = times + 1.0 / physics_hz
    n_avail = int(np.floor((t_state[-1] - t0) * fps + 0.5)) + 1
    if num_frames is not None:
        if n_avail < num_frames:
            raise RecordingError(
                f"{where}: the log covers {n_avail} frames but the manifest says num_frames "
                f"{num_frames}; the log was cut short, re-record the episode"
            )
        n_avail = num_frames
    t = t0 + np.arange(1, n_avail) / fps
    idx = np.clip(np.searchsorted(t_state, t), 1, len(t_state) - 1)
    idx = np.where(np.abs(t_state[idx - 1] - t) <= np.abs(t_state[idx] - t), idx - 1, idx)
    gap = np.abs(t_state[idx] - t) > 0.5 / fps + 1e-6
    if np.any(gap):
        k = int(np.argmax(gap))
        raise RecordingError(
            f"{where}: no log record within half a frame of t = {t[k]:.3f} s (frame {k + 1}); "
            "the log has a gap"
        )
    return np.concatenate([[-1], idx]).astype(np.int64)


def check_episode(manifest_path: Path, m: dict[str, Any]) -> None:
    """Fail early (before any rendering) on a missing URDF or a damaged or short state log."""
    from gafsim.scene import resolve_urdf

    for b in m["bodies"]:
        resolve_urdf(b["urdf"], manifest_path.parent, f"{manifest_path}: body {b['name']!r}")
    log_path = manifest_path.parent / m["log"]["file"]
    if not log_path.is_file():
        raise ConversionError(f"{manifest_path}: log.file {m['log']['file']!r} not found beside the manifest")
    log = read_generic_robot_log(log_path)
    robot = next(b for b in m["bodies"] if b["name"] == m["robot"]["body"])
    rows = log.body(int(robot["log_object_id"]))
    frame_rows(
        rows["time"], float(m["fps"]), float(m.get("physics_hz", 240)), m.get("num_frames"), str(log_path)
    )


def _rig(m: dict[str, Any], cameras: list[str] | None, size: tuple[int, int] | None, where: str) -> list[Any]:
    """The manifest's camera rig (or the default one), cut to ``cameras`` and resized to ``size`` (W, H) px."""
    from gafsim.cameras import CameraConfig, default_rig

    cams = [CameraConfig.from_json(c) for c in m["cameras"]] if m.get("cameras") else default_rig()
    if cameras:
        unknown = [c for c in cameras if c not in {x.name for x in cams}]
        if unknown:
            raise ConversionError(f"{where}: cameras {unknown} are not in the manifest's rig {[c.name for c in cams]}")
        cams = [c for c in cams if c.name in cameras]
    if size is not None:
        for c in cams:
            c.width, c.height = size
    return cams


def _load_bodies(
    bc: Any, m: dict[str, Any], base_dir: Path, log: GenericRobotLog, where: str
) -> tuple[dict[str, int], dict[str, dict[str, np.ndarray]]]:
    """Load the manifest's bodies: their PyBullet ids and their log rows (:meth:`GenericRobotLog.body`), by name."""
    from gafsim.scene import BodySpec, load_body

    uids: dict[str, int] = {}
    rows: dict[str, dict[str, np.ndarray]] = {}
    for b in m["bodies"]:
        spec = BodySpec(
            b["name"],
            b["urdf"],
            tuple(b.get("base_position", (0, 0, 0))),
            tuple(b.get("base_orientation", (0, 0, 0, 1))),
            bool(b.get("fixed_base", True)),
            float(b.get("global_scaling", 1.0)),
            dict(b.get("joint_positions", {})),
        )
        uids[b["name"]] = load_body(bc, spec, base_dir, where)
        rows[b["name"]] = log.body(int(b["log_object_id"]))
    return uids, rows


class _Scene:
    """The replayed bodies: put every one where the log has it at a frame's time."""

    def __init__(self, bc: Any, uids: dict[str, int], rows: dict[str, dict[str, np.ndarray]], log: GenericRobotLog):
        from gafsim.scene import movable_joints

        self.bc, self.uids, self.rows, self.log = bc, uids, rows, log
        self.movable = {n: movable_joints(bc, u) for n, u in uids.items()}
        self.initial = {
            n: (bc.getBasePositionAndOrientation(u), [bc.getJointState(u, j)[0] for j in self.movable[n]])
            for n, u in uids.items()
        }

    def set_time(self, t: float) -> None:
        """Pose every body as the log has it at ``t`` s (``-inf``: the manifest's initial state, frame 0)."""
        for name, uid in self.uids.items():
            js = self.movable[name]
            if not np.isfinite(t):  # frame 0: the initial state of the manifest
                (pos, orn), qs = self.initial[name]
            else:
                r = self.rows[name]
                i = min(int(np.searchsorted(r["time"], t - 1e-9)), len(r["time"]) - 1)
                pos, orn = r["pos"][i].tolist(), r["orn"][i].tolist()
                if len(js) > self.log.max_dof:
                    raise RecordingError(
                        f"{self.log.path}: body {name!r} has {len(js)} joints but the log keeps "
                        f"{self.log.max_dof}; record with maxLogDof >= {len(js)}"
                    )
                qs = [float(v) for v in r["q"][i, : len(js)]]
            self.bc.resetBasePositionAndOrientation(uid, pos, orn)
            for j, q in zip(js, qs, strict=True):
                self.bc.resetJointState(uid, j, q)


def _render_frames(scene: _Scene, robot: ReplayRobot, cams: list[Any], t_frames: np.ndarray) -> dict[str, np.ndarray]:
    """Render every camera at every frame time ``t_frames (F,)`` s: ``images``, ``depth``, ``masks``,
    ``robot_masks``, ``K``, ``T_cam_from_world`` and ``state`` (shapes in :func:`replay_episode`)."""
    from gafsim.cameras import render

    F, C = len(t_frames), len(cams)
    H, W = cams[0].height, cams[0].width
    out = {
        "images": np.zeros((F, C, H, W, 3), np.uint8),
        "depth": np.zeros((F, C, H, W), np.float32),
        "masks": np.zeros((F, C, H, W), bool),
        "robot_masks": np.zeros((F, C, H, W), bool),
        "K": np.zeros((F, C, 3, 3)),
        "T_cam_from_world": np.zeros((F, C, 4, 4)),
        "state": np.zeros((F, 8)),
    }
    for f, t in enumerate(t_frames):
        scene.set_time(t)
        out["state"][f] = robot.state()
        rendered = render(scene.bc, cams, robot)
        for c_i, cam in enumerate(cams):
            e = rendered[cam.name]
            out["images"][f, c_i] = e["image"]
            out["depth"][f, c_i] = e["depth"]
            out["masks"][f, c_i] = e["mask"]
            out["robot_masks"][f, c_i] = e["robot_mask"]
            out["K"][f, c_i] = e["K"]
            out["T_cam_from_world"][f, c_i] = e["T_cam_from_world"]
    return out


def _episode_action(m: dict[str, Any], state: np.ndarray) -> np.ndarray:
    """``action (F, 8)``: the manifest's commands, else the next frame's EE pose; quaternions normalised."""
    F = len(state)
    cmds = np.asarray(m.get("commands") or [], dtype=np.float64).reshape(-1, 8) if m.get("commands") else None
    if cmds is not None and len(cmds) >= F:
        action = cmds[:F].copy()
    else:  # demos without commands: the next frame's EE pose is the target
        action = np.concatenate([state[1:], state[-1:]], 0)
    action[:, 3:7] /= np.linalg.norm(action[:, 3:7], axis=-1, keepdims=True)
    return action


def replay_episode(
    manifest_path: str | Path, cameras: list[str] | None = None, size: tuple[int, int] | None = None
) -> dict[str, Any]:
    """Replay one episode and render its cameras.

    Returns ``images (F, C, H, W, 3) uint8``, ``depth (F, C, H, W) float32`` (camera z, m; 0 where no
    surface is hit), ``masks (F, C, H, W) bool`` (the hand and fingers),
    ``robot_masks (F, C, H, W) bool`` (every Panda link), ``K (F, C, 3, 3)``,
    ``T_cam_from_world (F, C, 4, 4)``, ``state (F, 8)``, ``action (F, 8)``, ``cameras`` (configs as
    JSON), ``task`` (the instruction) and ``source_id``.
    """
    from gafsim.scene import connect, disconnect, link_index

    mpath = Path(manifest_path)
    m = load_manifest(mpath)
    where = str(mpath)
    log = read_generic_robot_log(mpath.parent / m["log"]["file"])
    cams = _rig(m, cameras, size, where)
    bc = connect()
    try:
        uids, rows = _load_bodies(bc, m, mpath.parent, log, where)
        robot = ReplayRobot(bc, uids[m["robot"]["body"]], m["robot"], where)
        for c in cams:
            if c.attach_link is not None and c.attach_link not in link_index(bc, robot.body):
                raise ConversionError(f"{where}: camera {c.name!r} rides on {c.attach_link!r}, not a link of the robot")
        ref = rows[m["robot"]["body"]]
        hz = float(m.get("physics_hz", 240))
        sel = frame_rows(ref["time"], float(m["fps"]), hz, m.get("num_frames"), str(log.path))
        t_frames = np.where(sel < 0, -np.inf, ref["time"][np.maximum(sel, 0)])
        out = _render_frames(_Scene(bc, uids, rows, log), robot, cams, t_frames)
    finally:
        disconnect(bc)
    out["action"] = _episode_action(m, out["state"])
    out["cameras"] = [c.to_json() for c in cams]
    out["task"] = str(m.get("instruction") or m.get("task") or "")
    out["source_id"] = episode_source_id(mpath)
    return out


def episode_source_id(manifest_path: str | Path) -> str:
    """What the writer records for a converted episode (its folder), so that ``--resume`` skips it."""
    return str(Path(manifest_path).parent.resolve())


_Job = tuple[str, list[str] | None, tuple[int, int] | None]  # replay_episode's arguments


def _replay_job(job: _Job) -> dict[str, Any]:
    return replay_episode(*job)


def _replayed(todo: list[_Job], workers: int) -> Iterator[dict[str, Any]]:
    """:func:`replay_episode` of every job, in order; with ``workers`` > 1 in as many spawned processes
    (at most ``workers + 1`` episodes replayed ahead of the writer)."""
    if workers <= 1 or len(todo) < 2:
        for j in todo:
            yield replay_episode(*j)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(min(workers, len(todo)), mp_context=mp.get_context("spawn")) as ex:
        pending = [ex.submit(_replay_job, j) for j in todo[: workers + 1]]
        nxt = len(pending)
        while pending:
            res = pending.pop(0).result()
            if nxt < len(todo):
                pending.append(ex.submit(_replay_job, todo[nxt]))
                nxt += 1
            yield res


def _check_demos(inputs: list[str]) -> tuple[list[Path], list[dict[str, Any]], float, bool]:
    """The demos' manifests, their contents, their one fps and whether they share one camera rig;
    every episode's URDFs and log checked before any rendering starts."""
    from gafsim.cameras import CameraConfig

    manifests = require_manifests(inputs)
    metas = [load_manifest(mp) for mp in manifests]
    fps_set = {float(m["fps"]) for m in metas}
    if len(fps_set) > 1:
        raise ConversionError(f"{inputs[0]}: the demos have different fps {sorted(fps_set)}; convert them apart")
    for mp, m in zip(manifests, metas, strict=True):
        check_episode(mp, m)
    rigs = []
    for m in metas:
        cams = [CameraConfig.from_json(c) for c in m["cameras"]] if m.get("cameras") else None
        rigs.append(json.dumps([c.to_json() for c in cams]) if cams else "default")
    return manifests, metas, fps_set.pop(), len(set(rigs)) == 1


def depth_mm(depth: np.ndarray) -> np.ndarray:
    """``uint16 (H, W, 1)`` millimetres (the stored depth maps, :func:`gafdata.profile.depth_feature`) of
    a depth map ``float32 (H, W)`` in m, 0 (no surface) kept; beyond 65.535 m saturates."""
    return np.clip(np.rint(np.asarray(depth, np.float64) * 1000.0), 0, 65535).astype(np.uint16)[..., None]


def _write_episode(writer: Any, ep: dict[str, Any], names: list[str], masks: bool, bar: Any) -> None:
    """Add one replayed episode's frames (cameras ``names``, in the dataset's order) and save it; with
    ``masks``, also its gripper and robot masks and its depth maps."""
    if [c["name"] for c in ep["cameras"]] != names:
        raise ConversionError(
            f"{ep['source_id']}: its cameras differ from the first episode's; "
            "convert demos with one camera rig together"
        )
    for f in range(len(ep["state"])):
        writer.add_frame(
            images={n: ep["images"][f, i] for i, n in enumerate(names)},
            K={n: ep["K"][f, i] for i, n in enumerate(names)},
            T_cam_from_world={n: ep["T_cam_from_world"][f, i] for i, n in enumerate(names)},
            state=ep["state"][f],
            action=ep["action"][f],
            task=ep["task"],
            masks={n: ep["masks"][f, i] for i, n in enumerate(names)} if masks else None,
            robot_masks={n: ep["robot_masks"][f, i] for i, n in enumerate(names)} if masks else None,
            extra={depth_key(n): depth_mm(ep["depth"][f, i]) for i, n in enumerate(names)} if masks else None,
        )
        bar.update()
    writer.save_episode(source_id=ep["source_id"])


def convert_demos(
    inputs: list[str],
    out: Path,
    dt_frames: int | None = None,
    video: bool = True,
    overwrite: bool = False,
    workers: int = 1,
    cameras: list[str] | None = None,
    size: tuple[int, int] | None = None,
    progress: bool = True,
    masks: bool = True,
    resume: bool = False,
) -> Path:
    """Convert every demo under ``inputs`` into one frame-pair dataset at ``out``.

    ``masks=False`` leaves out the gripper and robot masks and the depth maps (``depth.<cam>``, uint16
    mm), for policies that take every image feature as an input camera, such as LeRobot's ``diffusion``.
    ``resume=True`` continues the partial an interrupted run left, skipping the episodes it holds.
    """
    from tqdm import tqdm

    from gafdata.disk import estimate_bytes
    from gafdata.profile import DEFAULT_DT_FRAMES, CameraSpec, depth_feature
    from gafdata.writer import FramePairWriter, source_inputs

    manifests, metas, fps, same_rig = _check_demos(inputs)
    jobs: list[_Job] = [(str(mp), cameras, size) for mp in manifests]
    ep0 = replay_episode(*jobs[0])  # its cameras and calibration shape the dataset
    specs = [CameraSpec(c["name"], c["role"], int(c["width"]), int(c["height"])) for c in ep0["cameras"]]
    static_cal = None
    if same_rig:
        static_cal = {
            c.name: (ep0["K"][0, i], ep0["T_cam_from_world"][0, i]) for i, c in enumerate(specs) if c.role != "wrist"
        }
    if int(fps) != fps:
        raise ConversionError(f"{manifests[0]}: fps {fps} must be a whole number")
    total = sum(int(m.get("num_frames") or 0) for m in metas) or None
    source = {
        "kind": "pybullet",
        "inputs": source_inputs(inputs),
        "tasks": sorted({str(m.get("task", "")) for m in metas}),
        "episodes": len(manifests),
        "ee_link": str(metas[0]["robot"].get("ee_link", "panda_grasptarget")),
    }
    pixels = (total or len(manifests)) * sum(c.width * c.height for c in specs)
    with FramePairWriter.create(
        out,
        # The depth maps (16-bit PNG) take about as much again as the masks.
        space_needed=estimate_bytes(pixels, "libsvtav1" if video else "png", mask_pixels=2 * pixels if masks else 0),
        fps=int(fps),
        cameras=specs,
        source=source,
        dt_frames=dt_frames or DEFAULT_DT_FRAMES,
        video=video,
        masks=masks,
        robot_masks=masks,
        robot_type="panda",
        ee_frame=source["ee_link"],
        static_calibration=static_cal,
        extra_features={depth_key(c.name): depth_feature(c.width, c.height) for c in specs} if masks else None,
        overwrite=overwrite,
        resume=resume,
        keep_partial=resume,
    ) as writer:
        done = set(writer.completed_sources)
        todo = [j for j in jobs[1:] if episode_source_id(j[0]) not in done]
        episodes = itertools.chain([] if ep0["source_id"] in done else [ep0], _replayed(todo, workers))
        bar = tqdm(total=total, desc="convert", unit="frame", disable=not progress)
        try:
            for ep in episodes:
                _write_episode(writer, ep, [c.name for c in specs], masks, bar)
        finally:
            bar.close()
    return Path(out)
