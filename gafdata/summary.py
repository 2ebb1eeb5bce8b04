"""What ``gafdata info`` reports: a JSON-ready summary of a gaf dataset."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

from gafdata.reader import GafDataset, pair_index


def dataset_summary(root: str | Path | GafDataset, dt_frames: int | None = None) -> dict[str, Any]:
    """Episodes, frames, pairs (at ``dt_frames``, default the dataset's), fps, cameras and features."""
    ds = root if isinstance(root, GafDataset) else GafDataset(root)
    dt = int(dt_frames or ds.meta.dt_frames)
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
        "cameras": [asdict(c) for c in ds.meta.cameras],
        "has_masks": ds.meta.has_masks,
        "storage": "video" if any(f.get("dtype") == "video" for f in ds.features.values()) else "image",
        "source": ds.meta.source,
        "world_frame": ds.meta.world_frame,
        "ee_frame": ds.meta.ee_frame,
        "features": {
            k: {"dtype": f.get("dtype"), "shape": list(f.get("shape", []))} for k, f in ds.features.items()
        },
        "profile_version": ds.meta.profile_version,
    }


def format_summary(s: dict[str, Any]) -> str:
    """The human-readable form of :func:`dataset_summary`."""
    lines = [
        f"dataset     {s['root']}",
        f"episodes    {s['episodes']}   frames {s['frames']}   pairs {s['pairs']} (dt_frames {s['dt_frames']}"
        + (f" = {s['dt_seconds']:.3g} s)" if s["dt_seconds"] else ")"),
        f"fps         {s['fps']}   storage {s['storage']}   masks {'yes' if s['has_masks'] else 'no'}",
        f"frames      world {s['world_frame']!r}, end effector {s['ee_frame']!r}",
        "cameras",
    ]
    for c in s["cameras"]:
        lines.append(f"  {c['name']:<16} {c['role']:<7} {c['width']}x{c['height']}")
    lines.append("features")
    for k, f in s["features"].items():
        lines.append(f"  {k:<34} {f['dtype']:<8} {f['shape']}")
    if s["source"]:
        kind = s["source"].get("kind", "?")
        lines.append(f"source      {kind}")
    return "\n".join(lines)
