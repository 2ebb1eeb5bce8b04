"""``gafdata view``: a contact sheet of one frame pair with the end effector projected on every image.

Rows are the times t and t + Δt, columns the cameras. A cross marks where the end-effector position
lands through that frame's K and ``T_cam_from_world``: a wrong calibration is visible at a glance.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gafdata.errors import GafDataError
from gafdata.geometry import project_points
from gafdata.reader import GafDataset, pair_index

SCALE = 2
LABEL_H = 18


def _draw_cross(img: np.ndarray, uv: np.ndarray, in_front: bool) -> None:
    import cv2

    h, w = img.shape[:2]
    u, v = float(uv[0]) * SCALE, float(uv[1]) * SCALE
    color = (255, 40, 40) if in_front else (120, 120, 120)
    if in_front and -20 <= u < w + 20 and -20 <= v < h + 20:
        c = (round(u), round(v))
        cv2.drawMarker(img, c, (0, 0, 0), cv2.MARKER_CROSS, 17, 4, cv2.LINE_AA)
        cv2.drawMarker(img, c, color, cv2.MARKER_CROSS, 15, 2, cv2.LINE_AA)
        cv2.circle(img, c, 9, color, 1, cv2.LINE_AA)


#: Picture formats a contact sheet may be written in, when this OpenCV build has their writer.
SHEET_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm")


def check_sheet_name(out: str | Path) -> None:
    """Refuse an output name OpenCV has no writer for, before any work: one line naming the file and the
    extensions that work."""
    import cv2

    name = str(out)
    if Path(name).suffix and cv2.haveImageWriter(name):
        return
    usable = [s for s in SHEET_SUFFIXES if cv2.haveImageWriter(f"sheet{s}")]
    got = f"'{Path(name).suffix}' is not a picture format OpenCV can write" if Path(name).suffix else "has no extension"
    raise GafDataError(f"--out {out}: {got}; name it with one of {', '.join(usable)} (e.g. sheet.png)")


def contact_sheet(
    root: str | Path | GafDataset,
    out: str | Path,
    episode: int = 0,
    frame: int = 0,
    dt_frames: int | None = None,
) -> Path:
    """Write the contact sheet PNG of pair (``frame``, ``frame`` + Δt) of ``episode`` to ``out``."""
    import cv2

    check_sheet_name(out)
    ds = root if isinstance(root, GafDataset) else GafDataset(root)
    dt = int(ds.meta.dt_frames if dt_frames is None else dt_frames)
    if dt < 1:
        raise GafDataError(f"{ds.root}: dt_frames {dt}: must be at least 1 (frames between t and t+Δt)")
    ep = ds.episode(episode)
    if frame < 0 or frame + dt >= ep.length:
        valid = len(pair_index([ep], dt))
        raise GafDataError(
            f"{ds.root}: episode {episode} has {ep.length} frames, so frame {frame} has no partner "
            f"{dt} frames later (valid --frame 0..{valid - 1})"
        )
    rows = np.array([ep.start + frame, ep.start + frame + dt])
    K, T = ds.camera_calibration(rows)
    p_ee = ds.state[rows, :3].astype(np.float64)
    tiles_h = max(c.height for c in ds.meta.cameras) * SCALE
    rows_img = []
    for r, when in enumerate(("t", f"t+{dt}")):
        tiles = []
        for c, cam in enumerate(ds.meta.cameras):
            img = ds.images(cam.name, rows[r : r + 1])[0]
            img = cv2.resize(img, (cam.width * SCALE, cam.height * SCALE), interpolation=cv2.INTER_NEAREST)
            img = np.ascontiguousarray(img)
            uv, z = project_points(K[r, c], T[r, c], p_ee[r][None])
            _draw_cross(img, uv[0], bool(z[0] > 0))
            tile = np.full((tiles_h + LABEL_H, img.shape[1], 3), 255, np.uint8)
            tile[LABEL_H : LABEL_H + img.shape[0]] = img
            label = f"{cam.name} ({cam.role}) {when}"
            cv2.putText(tile, label, (3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
            tiles.append(tile)
            tiles.append(np.full((tile.shape[0], 4, 3), 255, np.uint8))
        rows_img.append(np.concatenate(tiles[:-1], axis=1))
    sheet = np.concatenate([rows_img[0], np.full((6, rows_img[0].shape[1], 3), 255, np.uint8), rows_img[1]])
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
        raise GafDataError(f"{out}: cannot write the PNG (check the folder and the .png extension)")
    return out
