"""What ``gafdata info`` reports: a JSON-ready summary of a gaf dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gafdata.profile import CameraSpec
from gafdata.reader import GafDataset, pair_index


def dataset_summary(root: str | Path | GafDataset, dt_frames: int | None = None) -> dict[str, Any]:
    """Episodes, frames, pairs (at ``dt_frames``, default the dataset's), fps, cameras and features."""
    ds = root if isinstance(root, GafDataset) else GafDataset(root)
    dt = int(ds.meta.dt_frames if dt_frames is None else dt_frames)
    lengths = [ep.length for ep in ds.episodes]
    return {
        "root": str(ds.root),
        "episodes": len(ds.episodes),
        "frames": ds.num_frames,
        "pairs": len(pair_index(ds.episodes, dt)),
        "fps": ds.fps,
        "dt_frames": dt,
        "dt_seconds": dt / ds.fps if ds.fps else None,
        "episode_length": {"min": min(lengths), "max": max(lengths)} if lengths else None,
        "cameras": [_camera_entry(c) for c in ds.meta.cameras],
        "has_masks": ds.meta.has_masks,
        "has_robot_masks": ds.meta.has_robot_masks,
        "depth_cameras": ds.depth_cameras,
        "storage": "video" if any(f.get("dtype") == "video" for f in ds.features.values()) else "image",
        "source": ds.meta.source,
        "world_frame": ds.meta.world_frame,
        "ee_frame": ds.meta.ee_frame,
        "features": {
            k: {"dtype": f.get("dtype"), "shape": list(f.get("shape", []))} for k, f in ds.features.items()
        },
        "profile_version": ds.meta.profile_version,
    }


def _camera_entry(cam: CameraSpec) -> dict[str, Any]:
    """A camera's ``meta/gaf.json`` entry plus ``distortion``: ``{model, coeffs, undistorted}`` of the
    stored images (``None`` each for a profile 1.0 dataset, which did not record them)."""
    coeffs = None if cam.distortion_coeffs is None else [float(v) for v in cam.distortion_coeffs]
    distortion = {"model": cam.distortion_model, "coeffs": coeffs, "undistorted": cam.undistorted}
    return {**cam.to_json(), "distortion": distortion}


def depth_text(depth_cameras: list[str], n_cameras: int) -> str:
    """``all cameras``, ``no`` or the names of the cameras with depth maps."""
    if not depth_cameras:
        return "no"
    return "all cameras" if len(depth_cameras) == n_cameras else ", ".join(depth_cameras)


def format_summary(s: dict[str, Any]) -> str:
    """The human-readable form of :func:`dataset_summary`."""
    lines = [
        f"dataset     {s['root']}",
        f"episodes    {s['episodes']}   frames {s['frames']}   pairs {s['pairs']} (dt_frames {s['dt_frames']}"
        + (f" = {s['dt_seconds']:.3g} s)" if s["dt_seconds"] else ")"),
        f"fps         {s['fps']}   storage {s['storage']}   masks "
        + ("gripper and robot" if s.get("has_robot_masks") else "gripper" if s["has_masks"] else "no")
        + f"   depth {depth_text(s.get('depth_cameras') or [], len(s['cameras']))}",
        f"frames      world {s['world_frame']!r}, end effector {s['ee_frame']!r}",
        "cameras",
    ]
    for c in s["cameras"]:
        lens = ""
        if c.get("distortion_model") not in (None, "none"):
            lens = f"  distorted ({c['distortion_model']}; K alone does not describe the images)"
        elif c.get("undistorted"):
            lens = "  undistorted by the converter"
        lines.append(f"  {c['name']:<16} {c['role']:<7} {c['width']}x{c['height']}{lens}")
    lines.append("features")
    for k, f in s["features"].items():
        lines.append(f"  {k:<34} {f['dtype']:<8} {f['shape']}")
    if s["source"]:
        kind = s["source"].get("kind", "?")
        lines.append(f"source      {kind}")
    return "\n".join(lines)
