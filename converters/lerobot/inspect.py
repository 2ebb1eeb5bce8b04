"""``gafdata inspect`` for a LeRobot dataset folder: what it holds and the ``gafdata convert`` to run.

Reads ``meta/info.json`` only (no LeRobot, no torch, no video decoding), so it answers at once.
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path
from typing import Any

from converters.lerobot.calibration import calibration_from_info
from gafdata.errors import GafDataError, NotADatasetError
from gafdata.profile import STATE_KEY


def inspect_lerobot(path: str | Path) -> dict[str, Any]:
    """A JSON-ready report: version, robot, episodes, frames, fps, features, cameras (with whether each
    carries its calibration in its feature ``info``) and the suggested ``gafdata convert`` command."""
    root = Path(path)
    info_path = root / "meta" / "info.json"
    try:
        info = json.loads(info_path.read_text())
    except (OSError, ValueError) as e:
        raise NotADatasetError(f"{info_path}: not readable JSON ({e}); is this a LeRobot dataset?") from e
    features = info.get("features")
    if not isinstance(features, dict):
        raise NotADatasetError(f"{info_path}: no 'features' mapping; is this a LeRobot dataset?")
    cameras = []
    for key, feat in features.items():
        if not isinstance(feat, dict) or feat.get("dtype") not in ("video", "image"):
            continue
        try:
            calib = calibration_from_info(feat, key, str(info_path))
        except GafDataError as e:
            calib, problem = None, str(e)
        else:
            problem = None
        shape = list(feat.get("shape") or [])
        cameras.append(
            {
                "key": key,
                "storage": feat["dtype"],
                "shape": shape,
                "calibration": "in features info" if calib is not None else "missing",
                **({"calibration_problem": problem} if problem else {}),
            }
        )
    state = features.get(STATE_KEY) or {}
    return {
        "kind": "lerobot",
        "path": str(root),
        "codebase_version": info.get("codebase_version"),
        "robot_type": info.get("robot_type"),
        "episodes": info.get("total_episodes"),
        "frames": info.get("total_frames"),
        "fps": info.get("fps"),
        "features": {
            k: {"dtype": f.get("dtype"), "shape": list(f.get("shape") or []), "names": f.get("names")}
            for k, f in features.items()
            if isinstance(f, dict)
        },
        "cameras": cameras,
        "calibration_present": bool(cameras) and all(c["calibration"] != "missing" for c in cameras),
        "state_names": state.get("names"),
        "convert": _convert_command(root, cameras),
    }


def _convert_command(root: Path, cameras: list[dict[str, Any]]) -> dict[str, Any]:
    argv = ["gafdata", "convert", str(root), "--out", str(root.parent / f"{root.name}_gaf")]
    notes = []
    if any(c["calibration"] == "missing" for c in cameras):
        argv += ["--calibration", "cams.yaml"]
        missing = ", ".join(c["key"] for c in cameras if c["calibration"] == "missing")
        notes.append(
            f"no calibration for {missing}: write cams.yaml with K and T_cam_from_world (or T_cam_from_ee "
            "for a wrist camera) per camera (docs/recordings.md, 'LeRobot datasets')"
        )
    argv += ["--urdf", "ROBOT.urdf"]
    notes.append(
        "the end-effector pose: --urdf ROBOT.urdf when observation.state holds joint positions, or "
        "--state-is-pose (with --pose-layout) when it already is the pose; --gripper NAME|INDEX|none"
    )
    return {"command": shlex.join(argv), "notes": notes}


def render_lerobot_text(report: dict[str, Any]) -> str:
    """The human-readable form of :func:`inspect_lerobot`."""
    lines = [
        f"LeRobot dataset {report['path']} (codebase {report['codebase_version']}, robot {report['robot_type']})",
        f"episodes {report['episodes']}   frames {report['frames']}   fps {report['fps']}",
        "features",
    ]
    for k, f in report["features"].items():
        lines.append(f"  {k:<34} {f['dtype']!s:<8} {f['shape']}")
    lines.append("cameras")
    for c in report["cameras"]:
        lines.append(f"  {c['key']:<34} {c['storage']:<6} calibration {c['calibration']}")
    if not report["cameras"]:
        lines.append("  none (a gaf dataset needs at least one image or video feature)")
    lines.append("convert with")
    lines.append(f"  {report['convert']['command']}")
    lines += [f"  note: {n}" for n in report["convert"]["notes"]]
    return "\n".join(lines)
