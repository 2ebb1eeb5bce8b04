"""Turn an existing LeRobot dataset (v3.0) into a gaf frame-pair dataset.

What the converter needs and where it comes from:

- **images**: every camera stream of the source (``image`` or ``video`` features, depth skipped), or the
  ones ``--camera-map src=dst,...`` selects and renames; frames, fps and timing are kept as they are.
- **calibration** per camera: ``--calibration cams.yaml`` (see :mod:`converters.lerobot.calibration`) or
  the source's ``features[key]["info"]``; a wrist camera given as ``T_cam_from_ee`` is chained with the
  end-effector pose of each frame.
- **end-effector pose** ``T_world_from_ee``: the source state itself when it is a pose (auto-detected
  from its names, or ``--state-is-pose`` with ``--pose-layout``), or forward kinematics of its joint
  states through ``--urdf`` (``--ee-link``, ``--joint-names``, ``--base-pose``) with headless PyBullet.
- **gripper opening** in [0, 1]: URDF finger joints, a state element (``--gripper NAME|INDEX`` with
  ``--gripper-range CLOSED,OPEN``), or ``--gripper none`` (always open).
- **action**: the source's ``action`` mapped like the state when it has the state's layout, else the
  next frame's pose (``--action``).
- **masks** (``--masks``): the Panda gripper mesh rendered at the EE pose into every camera
  (:func:`gafmodel.gripper.render_gripper`; the EE frame is the Panda TCP, ``panda_grasptarget``).

A source that lacks one of these gets one :class:`~gafdata.errors.ConversionError` line naming what is
missing and the option that supplies it, before anything is written.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from converters.lerobot.calibration import CameraCalibration, calibration_from_info, load_calibration_yaml
from gafdata.errors import ConversionError, GafDataError, NotADatasetError, parse_problem
from gafdata.geometry import (
    invert_transform,
    make_transform,
    matrix_to_pose,
    quat_to_matrix,
    rotvec_to_matrix,
)
from gafdata.profile import NO_GRIPPER_OPENING

log = logging.getLogger(__name__)

REPO_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*/[A-Za-z0-9][A-Za-z0-9._-]*$")
IMAGE_PREFIX = "observation.images."
STATE_KEY = "observation.state"
#: ``--pose-layout`` choices: element names in order (orientation after x y z).
POSE_LAYOUTS: dict[str, list[str]] = {
    "xyz_quat": ["x", "y", "z", "qx", "qy", "qz", "qw"],
    "xyz_quat_wxyz": ["x", "y", "z", "qw", "qx", "qy", "qz"],
    "xyz_rotvec": ["x", "y", "z", "rx", "ry", "rz"],
    "xyz_rpy": ["x", "y", "z", "roll", "pitch", "yaw"],
}
DECODE_CHUNK = 32


# ── the source ───────────────────────────────────────────────────────────
@dataclass
class SourceEpisode:
    index: int
    start: int  # global row range [start, stop) in the source
    stop: int


@dataclass
class Source:
    """An opened LeRobot dataset and what the conversion reads from it."""

    name: str
    root: Path
    dataset: Any  # LeRobotDataset
    info: dict[str, Any]
    features: dict[str, dict[str, Any]]
    fps: int
    episodes: list[SourceEpisode]
    tasks: dict[int, str]
    camera_keys: list[str]
    repo_id: str | None = None
    revision: str | None = None


def is_lerobot_folder(path: Path) -> bool:
    return (path / "meta" / "info.json").is_file() and not (path / "meta" / "gaf.json").is_file()


def looks_like_repo_id(text: str) -> bool:
    return (
        bool(REPO_ID_RE.match(text))
        and not Path(text).exists()
        and Path(text).suffix.lower() not in (".mcap", ".bag", ".db3", ".yaml", ".json", ".urdf")
    )


def _read_info(root: Path) -> dict[str, Any]:
    path = root / "meta" / "info.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError as e:
        raise NotADatasetError(f"{root}: not a LeRobot dataset (no meta/info.json)") from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ConversionError(f"{path}: not valid JSON ({parse_problem(e)})") from e


def _check_version(info: dict[str, Any], where: str) -> None:
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        hint = (
            "convert it first with `python -m lerobot.scripts.convert_dataset_v21_to_v30 --repo-id=<id> "
            "--root=<folder>` (LeRobot 0.6 reads v3.0 only)"
            if version.startswith("v2")
            else "this converter reads LeRobot v3.0 datasets"
        )
        raise ConversionError(f"{where}: LeRobot dataset version {version or 'unknown'}; {hint}")


def _parse_episode_list(text: str | None, total: int, where: str) -> list[int] | None:
    if not text:
        return None
    out: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise ConversionError(f"--lerobot-episodes {text!r}: use indices and ranges like 0,2,5-7")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        out += list(range(lo, hi + 1))
    bad = [e for e in out if e >= total]
    if bad:
        raise ConversionError(f"{where}: episodes {bad} do not exist (it has {total}, 0..{total - 1})")
    return sorted(set(out))


def single_input(inputs: list[str]) -> str:
    """The one dataset of a LeRobot conversion, or a one-line error for several."""
    if len(inputs) != 1:
        raise ConversionError(f"lerobot: convert one dataset at a time (got {len(inputs)} inputs)")
    return inputs[0]


def check_arguments(inp: str, args: argparse.Namespace) -> None:
    """Fail fast on argument mistakes, reading only JSON, YAML and parquet metadata (no LeRobot, no
    torch): a missing --calibration or --urdf file, --lerobot-episodes out of range, a --camera-map
    source the dataset lacks, and (local folders) video files the episodes need but the folder lacks."""
    for opt in ("calibration", "urdf"):
        value = getattr(args, opt, None)
        if value is not None and not Path(value).is_file():
            raise ConversionError(f"--{opt} {value}: file not found")
    if getattr(args, "calibration", None) is not None:
        load_calibration_yaml(args.calibration)
    cmap = _parse_camera_map(getattr(args, "camera_map", None))
    path = Path(inp)
    if not path.is_dir():
        return  # a Hub repo id: checked once its metadata is downloaded
    if (path / "meta" / "gaf.json").is_file():
        raise ConversionError(f"{path}: already a gaf frame-pair dataset (meta/gaf.json); use it as it is")
    info = _read_info(path)
    _check_version(info, str(path))
    total = int(info.get("total_episodes", 0))
    selected = _parse_episode_list(getattr(args, "lerobot_episodes", None), total, str(path))
    features = info.get("features") or {}
    cams = [k for k, f in features.items() if isinstance(f, dict) and f.get("dtype") in ("image", "video")]
    for src_key, _dst in cmap:
        _resolve_key(src_key, cams, "--camera-map")
    _check_video_files(path, info, selected)


def _check_video_files(root: Path, info: dict[str, Any], episodes: list[int] | None) -> None:
    """Name the first video file that the (selected) episodes need and ``root`` lacks."""
    template = info.get("video_path")
    keys = [k for k, f in (info.get("features") or {}).items() if isinstance(f, dict) and f.get("dtype") == "video"]
    files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not template or not keys or not files:
        return
    import pyarrow.parquet as pq

    wanted = None if episodes is None else set(episodes)
    for f in files:
        cols = ["episode_index"] + [f"videos/{k}/{c}" for k in keys for c in ("chunk_index", "file_index")]
        try:
            table = pq.read_table(f, columns=cols).to_pydict()
        except Exception:  # an unusual layout: LeRobot itself reports it when it opens the dataset
            return
        for row, ep in enumerate(table["episode_index"]):
            if wanted is not None and int(ep) not in wanted:
                continue
            for k in keys:
                rel = template.format(
                    video_key=k,
                    chunk_index=int(table[f"videos/{k}/chunk_index"][row]),
                    file_index=int(table[f"videos/{k}/file_index"][row]),
                )
                if not (root / rel).is_file():
                    raise ConversionError(
                        f"{root / rel}: video of {k} (episode {ep}) is missing; the source dataset is "
                        "incomplete: copy the whole folder, or leave the episode out with --lerobot-episodes"
                    )


def _hub_info(repo_id: str, revision: str | None) -> dict[str, Any]:
    """``meta/info.json`` of a Hub dataset (its version checked); Hub errors are the caller's to word."""
    from huggingface_hub import hf_hub_download

    path = hf_hub_download(repo_id, "meta/info.json", repo_type="dataset", revision=revision)
    info = json.loads(Path(path).read_text())
    _check_version(info, repo_id)
    return info


def source_episodes(inp: str, revision: str | None = None, episodes: str | None = None) -> list[int]:
    """The source episode indices a conversion of ``inp`` reads (``--lerobot-episodes``, else all), from
    ``meta/info.json`` alone (downloaded for a Hub repo id)."""
    path = Path(inp)
    if path.is_dir():
        info = _read_info(path)
        _check_version(info, str(path))
    else:
        from gafdata.hub import _hub_errors

        with _hub_errors("download of", inp, "check the repo id or convert a local LeRobot dataset folder"):
            info = _hub_info(inp, revision)
    total = int(info.get("total_episodes", 0))
    return _parse_episode_list(episodes, total, inp) or list(range(total))


def open_source(inp: str, revision: str | None = None, episodes: str | None = None) -> Source:
    """Open a local LeRobot dataset folder or download a Hub repo id into LeRobot's cache."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    path = Path(inp)
    repo_id: str | None = None
    if path.is_dir():
        if (path / "meta" / "gaf.json").is_file():
            raise ConversionError(
                f"{path}: already a gaf frame-pair dataset (meta/gaf.json); use it as it is"
            )
        info = _read_info(path)
        _check_version(info, str(path))
        if not sorted((path / "data").glob("*/*.parquet")):
            raise ConversionError(
                f"{path / 'data'}: no parquet data files; the LeRobot dataset is empty or incomplete"
            )
        total = int(info.get("total_episodes", 0))
        selected = _parse_episode_list(episodes, total, str(path))
        try:
            local_id = "local/" + (
                re.sub(r"[^A-Za-z0-9._-]+", "_", path.resolve().name).strip("._-") or "dataset"
            )
            ds = LeRobotDataset(local_id, root=path, episodes=selected, return_uint8=True)
        except GafDataError:
            raise
        except Exception as e:
            raise ConversionError(
                f"{path}: LeRobot cannot open this dataset ({type(e).__name__}: {e})"
            ) from e
        root = path
    elif looks_like_repo_id(inp):
        from gafdata.hub import _hub_errors

        repo_id = inp
        with _hub_errors(
            "download of",
            repo_id,
            "check the repo id, pass --source-revision for another branch, tag or commit, or convert a local "
            "LeRobot dataset folder (its root, with meta/info.json) instead",
        ):
            try:
                from huggingface_hub import hf_hub_download
                from huggingface_hub.errors import EntryNotFoundError, LocalEntryNotFoundError

                info = _hub_info(repo_id, revision)
                try:
                    hf_hub_download(repo_id, "meta/gaf.json", repo_type="dataset", revision=revision)
                except LocalEntryNotFoundError:
                    raise  # no answer from the Hub: not a sign that the file is absent
                except EntryNotFoundError:
                    pass
                else:
                    raise ConversionError(
                        f"{repo_id}: already a gaf frame-pair dataset; get it with "
                        f"`gafdata pull {repo_id} --out DIR`"
                    )
                selected = _parse_episode_list(episodes, int(info.get("total_episodes", 0)), repo_id)
                ds = LeRobotDataset(repo_id, revision=revision, episodes=selected, return_uint8=True)
            except GafDataError:
                raise
            except Exception as e:
                import httpx

                if type(e).__module__.startswith(("huggingface_hub", "httpx")) or isinstance(e, httpx.TransportError):
                    raise  # the Hub's answer (or gaf's timeout): _hub_errors names the endpoint
                raise ConversionError(
                    f"{repo_id}: LeRobot cannot open this dataset ({type(e).__name__}: {e})"
                ) from e
        root = Path(ds.root)
        info = _read_info(root)
    else:
        raise NotADatasetError(
            f"{inp}: neither a LeRobot dataset folder (with meta/info.json) nor a Hub repo id USER/NAME"
        )

    meta = ds.meta
    features = {k: dict(v) for k, v in meta.features.items()}
    fps_value = float(meta.fps)
    if fps_value != int(fps_value) or fps_value <= 0:
        raise ConversionError(
            f"{inp}: fps {fps_value} is not a positive whole number; resample the dataset first"
        )
    eps = []
    wanted = set(ds.episodes) if ds.episodes is not None else None
    for row in meta.episodes:
        e = int(row["episode_index"])
        if wanted is None or e in wanted:
            eps.append(SourceEpisode(e, int(row["dataset_from_index"]), int(row["dataset_to_index"])))
    if not eps:
        raise ConversionError(f"{inp}: the dataset has no episodes")
    tasks: dict[int, str] = {}
    if meta.tasks is not None:
        for task, row in meta.tasks.iterrows():
            tasks[int(row["task_index"])] = str(task)
    depth = set(getattr(meta, "depth_keys", []) or [])
    cams = [k for k in meta.camera_keys if k not in depth]
    return Source(
        name=inp,
        root=root,
        dataset=ds,
        info=info,
        features=features,
        fps=int(fps_value),
        episodes=eps,
        tasks=tasks,
        camera_keys=cams,
        repo_id=repo_id,
        revision=revision,
    )


# ── names and layouts ────────────────────────────────────────────────────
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


def _image_size(feature: dict[str, Any], key: str) -> tuple[int, int]:
    shape = list(feature.get("shape") or [])
    names = feature.get("names") or []
    if len(shape) != 3:
        raise ConversionError(f"features.{key}: image shape {shape} is not (height, width, channels)")
    if names and str(names[0]).startswith("channel"):
        return int(shape[2]), int(shape[1])
    return int(shape[1]), int(shape[0])


def camera_name(key: str) -> str:
    """A gaf camera name (``[a-z0-9_]+``) for a source image key."""
    short = key[len(IMAGE_PREFIX) :] if key.startswith(IMAGE_PREFIX) else key
    name = re.sub(r"[^a-z0-9_]+", "_", short.lower()).strip("_")
    return name or "camera"


# ── gripper and pose sources ─────────────────────────────────────────────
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
        if self.kind == "constant":
            return np.full(values.shape[0], self.value)
        raw = values[:, self.indices].astype(np.float64)
        lo, hi = np.asarray(self.lo, dtype=np.float64), np.asarray(self.hi, dtype=np.float64)
        if np.any(np.abs(hi - lo) < 1e-12):
            raise ConversionError(
                f"{where}: gripper range {self.lo}..{self.hi} is empty; fix --gripper-range"
            )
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


@dataclass
class PoseReader:
    """Maps rows of a vector feature ``(N, D)`` to ``T_world_from_ee (N, 4, 4)`` and opening ``(N,)``."""

    describe: dict[str, Any]
    gripper: Gripper
    ee_from_rows: Callable[[np.ndarray], np.ndarray]
    dim: int

    def __call__(self, values: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray]:
        return self.ee_from_rows(values), self.gripper.opening(values, where)


def _gripper_from_args(
    args: argparse.Namespace, names: list[str] | None, dim: int, key: str
) -> Gripper | None:
    spec = getattr(args, "gripper", None)
    rng = _parse_range(getattr(args, "gripper_range", None))
    if spec is None:
        return None
    if str(spec).lower() == "none":
        return Gripper("constant", value=NO_GRIPPER_OPENING, label="none (always open)")
    i = _find_element(str(spec), names, dim, key)
    lo, hi = rng or (0.0, 1.0)
    label = f"{key}[{i}]" + (f" ({names[i]})" if names else "")
    return Gripper("element", [i], lo, hi, explicit_range=rng is not None, label=label)


def _gripper_by_name(
    names: list[str] | None, used: set[int], args: argparse.Namespace, key: str
) -> Gripper | None:
    if not names:
        return None
    rng = _parse_range(getattr(args, "gripper_range", None))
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


def pose_layout_from_names(names: list[str] | None) -> tuple[str, list[int]] | None:
    """``(layout, element indices)`` when the names spell an x y z + quaternion pose."""
    if not names:
        return None
    short = [_short(n) for n in names]
    want = POSE_LAYOUTS["xyz_quat"]
    if all(w in short for w in want):
        return "xyz_quat", [short.index(w) for w in want]
    alt = ["x", "y", "z", "qx", "qy", "qz", "qw"]
    alias = {"qx": ("quat_x", "rot_x"), "qy": ("quat_y",), "qz": ("quat_z",), "qw": ("quat_w",)}
    idx = []
    for w in alt:
        cands = [i for i, n in enumerate(names) if _short(n) == w or n.lower().endswith(alias.get(w, ()))]
        if not cands:
            return None
        idx.append(cands[0])
    return "xyz_quat", idx


def _pose_rows(
    layout: str, idx: list[int], T_world_from_base: np.ndarray
) -> Callable[[np.ndarray], np.ndarray]:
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


def pose_reader(
    key: str,
    feature: dict[str, Any],
    args: argparse.Namespace,
    kinematics: Any | None,
    T_world_from_base: np.ndarray,
    src_name: str,
) -> PoseReader:
    """Decide how the vector feature ``key`` gives the EE pose; raise the one-line error if it cannot."""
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
    if getattr(args, "state_is_pose", False) or (by_names and kinematics is None):
        layout = getattr(args, "pose_layout", None) or (by_names[0] if by_names else "xyz_quat")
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
        gripper = _gripper_from_args(args, names, dim, key) or _gripper_by_name(names, set(idx), args, key)
        if gripper is None and dim == n + 1:
            rng = _parse_range(getattr(args, "gripper_range", None))
            lo, hi = rng or (0.0, 1.0)
            gripper = Gripper("element", [n], lo, hi, explicit_range=rng is not None, label=f"{key}[{n}]")
        if gripper is None:
            raise _no_gripper_error(key, names)
        return PoseReader(
            {
                "ee_pose": "source pose",
                "feature": key,
                "layout": layout,
                "elements": idx,
                "gripper": gripper.label,
            },
            gripper,
            _pose_rows(layout, idx, T_world_from_base),
            dim,
        )
    if kinematics is None:
        raise ConversionError(
            f"{src_name}: features.{key} ({dim} values, names {names or 'none recorded'}) is not an "
            "end-effector pose; pass --urdf ROBOT.urdf to compute it from joint states by forward "
            "kinematics, or --state-is-pose (with --pose-layout) if it is a pose"
        )
    kin = kinematics
    urdf_names = kin.joint_names
    mapping: dict[str, int] = {}
    given = getattr(args, "joint_names", None)
    how = "names"
    if given:
        parts = [s.strip() for s in (given if isinstance(given, list) else str(given).split(","))]
        if len(parts) > dim:
            raise ConversionError(f"--joint-names: {len(parts)} names but {key} has {dim} elements")
        for i, j in enumerate(parts):
            if j in ("", "-", "_"):
                continue
            if j not in urdf_names:
                raise ConversionError(
                    f"--joint-names: {j!r} is not a movable joint of {kin.urdf.name} "
                    f"({', '.join(urdf_names)})"
                )
            mapping[j] = i
        how = "--joint-names"
    elif names:
        for j in urdf_names:
            for i, n in enumerate(names):
                if n == j or _norm(n) == j.lower():
                    mapping[j] = i
                    break
    arm = [j.name for j in kin.arm_joints]
    fingers = [j.name for j in kin.finger_joints]
    if not given and not all(j in mapping for j in arm):
        if dim in (len(arm), len(arm) + 1, len(arm) + len(fingers)):
            mapping = {j: i for i, j in enumerate(arm)}
            if dim == len(arm) + len(fingers):
                mapping.update({j: len(arm) + i for i, j in enumerate(fingers)})
            how = "position (first elements in URDF joint order)"
        else:
            raise ConversionError(
                f"{src_name}: cannot tell which of the {dim} {key} values are the {len(arm)} joints of "
                f"{kin.urdf.name} ({', '.join(arm)}); pass --joint-names with one URDF joint per value "
                "('-' to skip one)"
            )
    missing = [j for j in arm if j not in mapping]
    if missing:
        raise ConversionError(f"--joint-names: no value for URDF joints {missing}; name every arm joint")
    used = set(mapping.values())
    gripper = _gripper_from_args(args, names, dim, key)
    mapped_fingers = [j for j in kin.finger_joints if j.name in mapping]
    if gripper is None and mapped_fingers:
        gripper = Gripper(
            "fingers",
            [mapping[j.name] for j in mapped_fingers],
            np.array([j.lower for j in mapped_fingers]),
            np.array([j.upper for j in mapped_fingers]),
            label="URDF finger joints " + ", ".join(j.name for j in mapped_fingers),
        )
    if gripper is None:
        gripper = _gripper_by_name(names, used, args, key)
    if gripper is None and dim == len(arm) + 1 and how.startswith("position"):
        rng = _parse_range(getattr(args, "gripper_range", None))
        lo, hi = rng or (0.0, 1.0)
        gripper = Gripper(
            "element", [dim - 1], lo, hi, explicit_range=rng is not None, label=f"{key}[{dim - 1}]"
        )
    if gripper is None:
        raise _no_gripper_error(key, names)
    joint_order = list(mapping)
    cols = [mapping[j] for j in joint_order]

    def ee(values: np.ndarray) -> np.ndarray:
        return kin.forward(joint_order, values[:, cols])

    return PoseReader(
        {
            "ee_pose": "forward kinematics",
            "feature": key,
            "urdf": kin.urdf.name,
            "ee_link": kin.ee_link,
            "joints": {j: int(i) for j, i in mapping.items()},
            "joint_mapping": how,
            "gripper": gripper.label,
        },
        gripper,
        ee,
        dim,
    )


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


# ── cameras ──────────────────────────────────────────────────────────────
@dataclass
class Camera:
    name: str
    key: str
    role: str
    width: int
    height: int
    calib: CameraCalibration
    K: np.ndarray


def _parse_camera_map(value: Any) -> list[tuple[str, str]]:
    if not value:
        return []
    items = value if isinstance(value, list) else [value]
    pairs: list[tuple[str, str]] = []
    for item in items:
        for part in str(item).split(","):
            part = part.strip()
            if not part:
                continue
            if "=" not in part:
                raise ConversionError(
                    f"--camera-map {part!r}: use SOURCE_KEY=NAME pairs, e.g. observation.images.top=front"
                )
            src, dst = (s.strip() for s in part.split("=", 1))
            pairs.append((src, dst))
    return pairs


def _resolve_key(src: str, keys: list[str], what: str) -> str:
    for k in keys:
        if src in (k, k[len(IMAGE_PREFIX) :] if k.startswith(IMAGE_PREFIX) else k):
            return k
    raise ConversionError(f"{what} {src!r}: the source has no such camera (it has {', '.join(keys)})")


def resolve_cameras(src: Source, args: argparse.Namespace) -> list[Camera]:
    """The cameras to convert, each with a name, role, size and calibration (or the one-line error)."""
    if not src.camera_keys:
        raise ConversionError(
            f"{src.name}: no camera streams (no image or video features; it has {', '.join(src.features)}); "
            "GAF needs calibrated images"
        )
    calib_path = getattr(args, "calibration", None)
    yaml_cams = load_calibration_yaml(calib_path) if calib_path else {}
    cmap = _parse_camera_map(getattr(args, "camera_map", None))
    if cmap:
        selected = [(_resolve_key(s, src.camera_keys, "--camera-map"), d) for s, d in cmap]
    else:
        selected = []
        for k in src.camera_keys:
            name = camera_name(k)
            for yname, yc in yaml_cams.items():
                if (
                    yc.source
                    and _resolve_key(yc.source, src.camera_keys, f"{calib_path}: cameras.{yname}.source") == k
                ):
                    name = yname
            selected.append((k, name))
    names = [d for _, d in selected]
    if len(set(names)) != len(names):
        raise ConversionError(f"cameras {names}: two source cameras map to one name; fix --camera-map")
    cams: list[Camera] = []
    missing: list[str] = []
    for key, name in selected:
        calib = yaml_cams.get(name)
        if calib is None:
            for yc in yaml_cams.values():
                if yc.source and _resolve_key(yc.source, src.camera_keys, "source") == key:
                    calib = yc
        if calib is None:
            calib = calibration_from_info(src.features[key], key, src.name)
        if calib is None:
            missing.append(key)
            continue
        width, height = _image_size(src.features[key], key)
        info = src.features[key].get("info") or {}
        role = calib.role or (info.get("gaf.role") if isinstance(info, dict) else None) or "static"
        if role == "wrist" and calib.T_cam_from_ee is None:
            raise ConversionError(
                f"{calib.origin}: camera {name!r} has role wrist but a fixed T_cam_from_world; "
                "give T_cam_from_ee for a camera on the end effector"
            )
        cams.append(Camera(name, key, str(role), width, height, calib, calib.K_for(width, height)))
    if missing:
        raise ConversionError(
            f"{src.name}: no calibration for camera(s) {', '.join(missing)}; add them to --calibration "
            "cams.yaml (K and T_cam_from_world, or T_cam_from_ee for a wrist camera) or leave them out with "
            "--camera-map"
        )
    return cams


# ── frames ───────────────────────────────────────────────────────────────
def _rows(src: Source, start: int, stop: int, columns: list[str]) -> dict[str, list[Any]]:
    hf = src.dataset.hf_dataset
    abs_to_rel = getattr(src.dataset, "absolute_to_relative_idx", None)
    rel = [abs_to_rel[i] for i in range(start, stop)] if abs_to_rel else list(range(start, stop))
    sub = hf.with_format(None).select_columns(columns)
    if rel == list(range(rel[0], rel[0] + len(rel))):
        return sub[rel[0] : rel[0] + len(rel)]
    return sub[rel]


def _to_uint8_rgb(img: Any, key: str, size: tuple[int, int]) -> np.ndarray:
    if hasattr(img, "convert"):  # PIL image
        img = img.convert("RGB")
    a = np.asarray(img)
    if a.dtype != np.uint8:
        a = np.clip(np.round(a.astype(np.float64) * (255.0 if a.max() <= 1.0 else 1.0)), 0, 255).astype(
            np.uint8
        )
    if a.ndim == 3 and a.shape[0] == 3 and a.shape[-1] != 3:
        a = np.moveaxis(a, 0, -1)
    if a.shape != (size[1], size[0], 3):
        raise ConversionError(f"{key}: a frame is {list(a.shape)}, the feature says {size[1]}x{size[0]}x3")
    return np.ascontiguousarray(a)


def _episode_images(src: Source, ep: SourceEpisode, cam: Camera, timestamps: np.ndarray) -> np.ndarray:
    """``uint8 (N, H, W, 3)`` frames of one camera over one episode."""
    size = (cam.width, cam.height)
    if src.features[cam.key].get("dtype") == "video":
        from lerobot.datasets.video_utils import decode_video_frames

        meta = src.dataset.meta
        row = meta.episodes[next(i for i, e in enumerate(meta.episodes["episode_index"]) if e == ep.index)]
        from_ts = float(row[f"videos/{cam.key}/from_timestamp"])
        path = src.root / meta.get_video_file_path(ep.index, cam.key)
        if not path.is_file():
            raise ConversionError(f"{path}: video of {cam.key} missing; the source dataset is incomplete")
        out = []
        for i in range(0, len(timestamps), DECODE_CHUNK):
            ts = [from_ts + float(t) for t in timestamps[i : i + DECODE_CHUNK]]
            try:
                frames = decode_video_frames(path, ts, src.dataset.tolerance_s, None, return_uint8=True)
            except Exception as e:
                raise ConversionError(f"{path}: cannot decode {cam.key} ({type(e).__name__}: {e})") from e
            out += [_to_uint8_rgb(f.permute(1, 2, 0).numpy(), cam.key, size) for f in frames]
        return np.stack(out)
    col = _rows(src, ep.start, ep.stop, [cam.key])[cam.key]
    return np.stack([_to_uint8_rgb(img, cam.key, size) for img in col])


def _pose8(T_world_from_ee: np.ndarray, opening: np.ndarray) -> np.ndarray:
    p, q = matrix_to_pose(T_world_from_ee)
    return np.concatenate([p, q, opening[:, None]], axis=1).astype(np.float32)


def _masks(
    cams: Sequence[Camera],
    T_cam_from_world: dict[str, np.ndarray],
    T_world_from_ee: np.ndarray,
    opening: np.ndarray,
) -> dict[str, np.ndarray]:
    """Gripper masks ``bool (N, H, W)`` per camera: the Panda hand mesh rendered at each EE pose."""
    import torch

    from gafmodel.gripper import render_gripper

    out = {}
    for cam in cams:
        T_cam_from_ee = T_cam_from_world[cam.name] @ T_world_from_ee
        r = render_gripper(
            torch.as_tensor(T_cam_from_ee[:, None], dtype=torch.float64),
            torch.as_tensor(cam.K[None], dtype=torch.float64),
            cam.width,
            cam.height,
            opening=torch.as_tensor(opening, dtype=torch.float64),
            mesh="visual",  # what cameras see (the collision hulls are coarser)
        )
        out[cam.name] = r.mask[:, 0].numpy()
    return out


def convert(inputs: list[str], args: argparse.Namespace) -> Path:
    """Convert one LeRobot dataset (folder or repo id) into ``args.out``; returns the published path."""
    from converters.lerobot.kinematics import UrdfKinematics, parse_base_pose
    from gafdata.disk import estimate_bytes
    from gafdata.profile import DEFAULT_DT_FRAMES, CameraSpec
    from gafdata.writer import FramePairWriter

    check_arguments(single_input(inputs), args)  # argument mistakes fail here, before LeRobot or torch is imported
    masks = bool(getattr(args, "masks", False))
    src = open_source(
        inputs[0], getattr(args, "source_revision", None), getattr(args, "lerobot_episodes", None)
    )
    cams = resolve_cameras(src, args)
    T_world_from_base = parse_base_pose(getattr(args, "base_pose", None))
    state_key = getattr(args, "state_key", None) or STATE_KEY
    if state_key not in src.features:
        raise ConversionError(
            f"{src.name}: no {state_key} feature (it has {', '.join(src.features)}); GAF needs the "
            "end-effector pose: pass --state-key with the feature that holds joint states or the pose"
        )
    urdf = getattr(args, "urdf", None)
    kin = UrdfKinematics(urdf, getattr(args, "ee_link", None), T_world_from_base) if urdf else None
    try:
        state_reader = pose_reader(state_key, src.features[state_key], args, kin, T_world_from_base, src.name)
        for line in choice_notes(kin, state_reader):
            print(f"gafdata convert: note: {line}", file=sys.stderr)
        action_mode = getattr(args, "action", None) or "auto"
        action_reader: PoseReader | None = None
        if action_mode in ("auto", "source") and "action" in src.features:
            af = src.features["action"]
            same = feature_names(af) == feature_names(src.features[state_key]) and list(
                af.get("shape", [])
            ) == list(src.features[state_key].get("shape", []))
            if same or action_mode == "source":
                action_reader = pose_reader("action", af, args, kin, T_world_from_base, src.name)
        if action_mode == "source" and action_reader is None:
            raise ConversionError(f"{src.name}: --action source but the dataset has no action feature")
        dt = int(getattr(args, "dt_frames", None) or DEFAULT_DT_FRAMES)
        wrist_needs_pose = [c.name for c in cams if c.calib.T_cam_from_ee is not None]
        static_cal = {
            c.name: (c.K, c.calib.T_cam_from_world) for c in cams if c.calib.T_cam_from_world is not None
        }
        source_meta: dict[str, Any] = {
            "kind": "lerobot",
            "inputs": [src.repo_id or src.root.name],  # no local folders in a dataset that may be shared
            "codebase_version": src.info.get("codebase_version"),
            "robot_type": src.info.get("robot_type"),
            "episodes": [e.index for e in src.episodes],
            "cameras": {c.name: c.key for c in cams},
            "calibration": {c.name: c.calib.origin for c in cams},
            "state": state_reader.describe,
            "action": action_reader.describe if action_reader else "next frame's end-effector pose",
            "timing": "kept: frame k of an episode at k / fps s",
        }
        if src.repo_id:
            source_meta["repo_id"] = src.repo_id
            source_meta["revision"] = src.revision or "main"
        if wrist_needs_pose:
            source_meta["wrist_cameras"] = wrist_needs_pose
        specs = [CameraSpec(c.name, c.role, c.width, c.height) for c in cams]
        video = not getattr(args, "images", False)
        pixels = sum(ep.stop - ep.start for ep in src.episodes) * sum(c.width * c.height for c in cams)
        resume = bool(getattr(args, "resume", False))
        with FramePairWriter.create(
            args.out,
            space_needed=estimate_bytes(pixels, "libsvtav1" if video else "png", mask_pixels=pixels if masks else 0),
            resume=resume,
            keep_partial=resume,
            fps=src.fps,
            cameras=specs,
            source=source_meta,
            dt_frames=dt,
            video=video,
            masks=masks,
            robot_type=src.info.get("robot_type"),
            static_calibration=static_cal,
            overwrite=bool(getattr(args, "overwrite", False)),
        ) as writer:
            for ep in src.episodes:
                if episode_source_id(ep) in writer.completed_sources:
                    continue  # converted before the interruption (--resume)
                _write_episode(writer, src, ep, cams, state_key, state_reader, action_reader, masks)
        return Path(args.out)
    finally:
        if kin is not None:
            kin.close()


def episode_source_id(ep: SourceEpisode) -> str:
    """What the writer records for a converted episode, so that ``--resume`` skips it."""
    return f"episode_{ep.index}"


def _write_episode(
    writer: Any,
    src: Source,
    ep: SourceEpisode,
    cams: list[Camera],
    state_key: str,
    state_reader: PoseReader,
    action_reader: PoseReader | None,
    masks: bool,
) -> None:
    where = f"{src.name} episode {ep.index}"
    cols = [state_key, "timestamp", "frame_index", "task_index"] + (["action"] if action_reader else [])
    rows = _rows(src, ep.start, ep.stop, cols)
    n = ep.stop - ep.start
    ts = np.asarray(rows["timestamp"], dtype=np.float64)
    expected = ts[0] + np.arange(n) / src.fps
    if n > 1 and np.max(np.abs(ts - expected)) > 0.5 / src.fps:
        k = int(np.argmax(np.abs(ts - expected)))
        raise ConversionError(
            f"{where}: frame {k} is at {ts[k]:.4f} s, not {expected[k]:.4f} s; frames must be evenly "
            f"spaced at {src.fps} fps (resample the dataset first)"
        )
    state_vals = np.asarray(rows[state_key], dtype=np.float64).reshape(n, -1)
    T_world_from_ee, opening = state_reader(state_vals, f"{where}: {state_key}")
    state = _pose8(T_world_from_ee, opening)
    if action_reader is not None:
        T_a, open_a = action_reader(
            np.asarray(rows["action"], dtype=np.float64).reshape(n, -1), f"{where}: action"
        )
        action = _pose8(T_a, open_a)
    else:
        action = np.concatenate([state[1:], state[-1:]], axis=0)
    T_cw: dict[str, np.ndarray] = {}
    for cam in cams:
        if cam.calib.T_cam_from_ee is not None:
            T_cw[cam.name] = cam.calib.T_cam_from_ee @ invert_transform(T_world_from_ee)
        else:
            T_cw[cam.name] = np.broadcast_to(cam.calib.T_cam_from_world, (n, 4, 4))
    images = {cam.name: _episode_images(src, ep, cam, ts) for cam in cams}
    mask = _masks(cams, T_cw, T_world_from_ee, opening) if masks else None
    task_idx = rows["task_index"]
    for i in range(n):
        writer.add_frame(
            images={c: images[c][i] for c in images},
            K={cam.name: cam.K for cam in cams},
            T_cam_from_world={c: T_cw[c][i] for c in T_cw},
            state=state[i],
            action=action[i],
            task=src.tasks.get(int(task_idx[i]), ""),
            masks={c: mask[c][i] for c in mask} if mask is not None else None,
        )
    writer.save_episode(source_id=episode_source_id(ep))
