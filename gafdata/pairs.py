"""Frame pairs: (frame t, frame t + Δt) of one episode, as a ``torch.utils.data.Dataset``.

A pair never crosses an episode boundary; frames without a partner are not pairs. Δt (``dt_frames``)
is chosen at load time and defaults to the dataset's ``meta/gaf.json`` value.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from gafdata.errors import GafDataError
from gafdata.profile import GRIPPER_MASK_CHANNEL, ROBOT_MASK_CHANNEL
from gafdata.reader import GafDataset, mask_channel, pair_index

__all__ = ["FramePairs", "pair_index"]


class FramePairs(torch.utils.data.Dataset):
    """Pairs of a gaf dataset, ready for the world model.

    Each item is a dict of tensors (C cameras in ``meta/gaf.json`` order, or ``cameras`` order):

    - ``images``: float32 ``(2, C, 3, H, W)`` in [0, 1], times t and t + Δt.
    - ``K``: float32 ``(2, C, 3, 3)`` pixels; ``T_cam_from_world``: float32 ``(2, C, 4, 4)`` OpenCV.
    - ``state``: float32 ``(2, 8)``: end-effector pose (m, world; quaternion x, y, z, w) and gripper.
    - ``action``: float32 ``(A, 8)``: the commands of frames t .. t + A - 1 (A = ``action_chunk``).
    - ``masks``: bool ``(2, C, H, W)`` gripper pixels, only when the dataset stores masks.
    - ``robot_masks``: bool ``(2, C, H, W)`` pixels of the whole robot (arm, hand, fingers), only when the
      dataset stores them (``meta.has_robot_masks``: PyBullet demos converted by this version).
    - ``depth``: float32 ``(2, C, H, W)`` camera z (m; 0 without a return), only when the dataset stores
      depth maps of every camera selected (``depth.<cam>``) and ``with_depth``.
    - ``episode_index``, ``frame_index`` (of t), ``index`` (global index of t): int64 scalars.

    All cameras selected must share one image size.
    """

    def __init__(
        self,
        root: str | Path | GafDataset,
        dt_frames: int | None = None,
        cameras: Sequence[str] | None = None,
        action_chunk: int | None = None,
        with_masks: bool = True,
        with_depth: bool = True,
    ):
        self.data = root if isinstance(root, GafDataset) else GafDataset(root)
        meta = self.data.meta
        self.dt_frames = int(dt_frames if dt_frames is not None else meta.dt_frames)
        self.action_chunk = int(action_chunk if action_chunk is not None else self.dt_frames)
        all_names = meta.camera_names
        self.cameras = list(cameras) if cameras is not None else list(all_names)
        unknown = [c for c in self.cameras if c not in all_names]
        if unknown:
            raise GafDataError(f"{self.data.root}: cameras {unknown} not in the dataset (it has {all_names})")
        self._cam_idx = np.array([all_names.index(c) for c in self.cameras])
        sizes = {(c.width, c.height) for c in meta.cameras if c.name in self.cameras}
        if len(sizes) > 1:
            raise GafDataError(
                f"{self.data.root}: cameras {self.cameras} have different sizes {sorted(sizes)}; "
                "select cameras of one size with cameras=[...]"
            )
        self.with_masks = bool(with_masks and meta.has_masks)
        self.with_depth = bool(with_depth) and all(c in self.data.depth_cameras for c in self.cameras)
        self.starts = pair_index(self.data.episodes, self.dt_frames, self.action_chunk)

    def __len__(self) -> int:
        return len(self.starts)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"pair {i} out of range ({len(self)} pairs)")
        t = int(self.starts[i])
        rows = np.array([t, t + self.dt_frames])
        d = self.data
        imgs = np.stack([d.images(cam, rows) for cam in self.cameras], axis=1)  # (2, C, H, W, 3)
        K, T = d.camera_calibration(rows)
        out = {
            "images": torch.from_numpy(imgs).permute(0, 1, 4, 2, 3).float().div_(255.0),
            "K": torch.from_numpy(np.ascontiguousarray(K[:, self._cam_idx])),
            "T_cam_from_world": torch.from_numpy(np.ascontiguousarray(T[:, self._cam_idx])),
            "state": torch.from_numpy(d.state[rows]),
            "action": torch.from_numpy(d.action[t : t + self.action_chunk]),
            "episode_index": torch.tensor(int(d.episode_index[t])),
            "frame_index": torch.tensor(int(d.frame_index[t])),
            "index": torch.tensor(int(d.index[t])),
        }
        if self.with_masks:
            m = np.stack([d.mask_frames(cam, rows) for cam in self.cameras], axis=1)  # (2, C, H, W, 3)
            out["masks"] = torch.from_numpy(mask_channel(m, GRIPPER_MASK_CHANNEL))
            if d.meta.has_robot_masks:
                out["robot_masks"] = torch.from_numpy(mask_channel(m, ROBOT_MASK_CHANNEL))
        if self.with_depth:
            out["depth"] = torch.from_numpy(np.stack([d.depth(cam, rows) for cam in self.cameras], axis=1))
        return out
