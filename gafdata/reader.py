"""Fast, direct read access to a gaf dataset on disk (no ``datasets`` column access per sample).

:class:`GafDataset` loads the small per-frame columns (calibration, state, action, indices) into
numpy once, and decodes images on demand: video frames through torchcodec (PyAV when torchcodec
cannot load), PNG-in-parquet images through OpenCV. It is the base of :class:`gafdata.FramePairs`,
``gafdata info``, ``validate`` and ``view``.
"""

from __future__ import annotations

import json
import os
import re
import string
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gafdata.errors import GafDataError, NotADatasetError, ProfileError, parse_problem
from gafdata.profile import (
    ACTION_KEY,
    CALIBRATION_KEY,
    DEPTH_M,
    DEPTH_MM,
    DEPTH_UNIT_KEY,
    GRIPPER_MASK_CHANNEL,
    ROBOT_MASK_CHANNEL,
    STATE_KEY,
    GafMeta,
    depth_key,
    image_key,
    mask_key,
    unpack_calibration,
)

FRAME_COLUMNS = ("index", "episode_index", "frame_index", "timestamp")
#: LeRobot v3's file templates (``meta/info.json`` ``data_path`` / ``video_path``) and the fields each may use.
PATH_TEMPLATES: dict[str, tuple[str, frozenset[str]]] = {
    "data_path": (
        "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        frozenset({"chunk_index", "file_index"}),
    ),
    "video_path": (
        "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        frozenset({"video_key", "chunk_index", "file_index"}),
    ),
}
_PARTIAL_NAME = re.compile(r"^\.(?P<name>.+)\.partial$")


@dataclass(frozen=True)
class Episode:
    """One episode: its index, length and global row range ``[start, stop)``."""

    index: int
    length: int
    start: int
    stop: int
    video_from_timestamp: dict[str, float]
    video_file: dict[str, str]
    data_file: str = ""


def mask_channel(frames: np.ndarray, channel: int) -> np.ndarray:
    """``bool (..., H, W)``: one channel of stored mask images ``uint8 (..., H, W, 3)`` (0 or 255)."""
    return frames[..., channel] > 127


def partial_conversion_problem(root: Path) -> str | None:
    """Why ``root`` is the hidden ``.<name>.partial`` folder of an unfinished conversion (``None`` if not).

    A conversion killed mid-way (or one that failed with ``--resume``) leaves it beside its ``--out``;
    it is no dataset yet: ``gafdata convert ... --resume`` continues it, or it can be deleted.
    """
    root = Path(root)
    m = _PARTIAL_NAME.match(root.name)
    progress = (root / "meta" / "gaf_progress.json").is_file() and not (root / "meta" / "gaf.json").is_file()
    if not (m or progress) or not root.is_dir():
        return None
    out = root.parent / m.group("name") if m else Path("DATASET")
    return (
        f"{root}: a partial conversion (an interrupted `gafdata convert --out {out}`), not a dataset yet; "
        f"continue it with `gafdata convert INPUT... --out {out} --resume` (the same inputs and options) "
        f"or remove the folder (`rm -r {root}`)"
    )


def dataset_file(root: Path, info: dict[str, Any], template_key: str, **values: Any) -> str:
    """The path, relative to ``root``, that ``meta/info.json``'s ``template_key`` (``data_path`` or
    ``video_path``) gives for ``values``; LeRobot's default template when the key is absent.

    Raises :class:`ProfileError` when the template uses other fields than LeRobot's, does not format, or
    names a file outside ``root`` (absolute, ``..``): a downloaded dataset never makes a reader open
    files outside its own folder.
    """
    default, fields = PATH_TEMPLATES[template_key]
    template = info.get(template_key) or default
    where = f"{Path(root) / 'meta' / 'info.json'}: {template_key} {template!r}"
    try:
        if not isinstance(template, str):
            raise TypeError("not a string")
        used = {f for _, f, _, _ in string.Formatter().parse(template) if f is not None}
        if not used <= fields:
            raise ValueError(f"uses fields other than {sorted(fields)}")
        rel = template.format(**values)
    except (KeyError, IndexError, ValueError, TypeError) as e:
        raise ProfileError(f"{where} is not a LeRobot path template ({e}); reconvert the dataset") from e
    norm = os.path.normpath(rel.replace("\\", "/"))
    if (
        os.path.isabs(rel)
        or rel.startswith(("/", "\\"))
        or re.match(r"^[A-Za-z]:", rel)
        or norm == ".."
        or norm.startswith("../")
        or "\0" in rel
    ):
        raise ProfileError(
            f"{where} names {rel!r}, outside the dataset folder; refusing to read it "
            "(a dataset may only name files inside its own folder; do not use this dataset)"
        )
    return rel


def read_info(root: Path) -> dict[str, Any]:
    """``meta/info.json`` of a LeRobot dataset, with one-line errors for the usual mistakes.

    Raises :class:`NotADatasetError` for a missing folder, one without ``meta/info.json`` and the
    kept ``.<name>.partial`` folder of an unfinished conversion (saying how to resume or remove it).
    """
    root = Path(root)
    if not root.exists():
        raise NotADatasetError(f"{root}: no such file or folder")
    partial = partial_conversion_problem(root)
    if partial:
        raise NotADatasetError(partial)
    path = root / "meta" / "info.json"
    if not root.is_dir() or not path.is_file():
        raise NotADatasetError(f"{root}: not a LeRobot dataset (no meta/info.json); pass a dataset folder")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise NotADatasetError(f"{path}: not valid JSON ({parse_problem(e)})") from e


def _read_parquet(path: Path, columns: list[str] | None = None):
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path, columns=columns, memory_map=True)
    except Exception as e:  # pyarrow raises several types for damaged files
        raise GafDataError(
            f"{path}: unreadable parquet ({type(e).__name__}: {e}); the dataset is damaged, reconvert it"
        ) from e


class GafDataset:
    """A gaf-profile LeRobotDataset v3 opened for direct reading.

    Attributes: ``root``, ``info`` (meta/info.json), ``meta`` (:class:`GafMeta`), ``fps``,
    ``episodes`` (list of :class:`Episode`), and per-frame numpy columns ``index``, ``episode_index``,
    ``frame_index``, ``timestamp`` ``(F,)``, ``calibration`` ``(F, 25 * C)`` float32, ``state`` and
    ``action`` ``(F, 8)`` float32, in global row order.
    """

    def __init__(self, root: str | Path, require_profile: bool = True):
        self.root = Path(root)
        self.info = read_info(self.root)
        self.features: dict[str, Any] = self.info.get("features", {})
        if require_profile:
            self.meta = GafMeta.read(self.root)
        else:
            try:
                self.meta = GafMeta.read(self.root)
            except ProfileError:
                self.meta = None  # type: ignore[assignment]
        self.fps = int(self.info.get("fps", 0))
        self.episodes = self._read_episodes()
        self._read_frame_columns()
        self._decoders: dict[tuple[int, str], Any] = {}

    # ── loading ─────────────────────────────────────────────────────────
    def _data_files(self) -> list[Path]:
        files = sorted((self.root / "data").glob("chunk-*/file-*.parquet"))
        if not files:
            raise GafDataError(
                f"{self.root / 'data'}: no parquet data files; the dataset is empty or damaged"
            )
        return files

    def _read_episodes(self) -> list[Episode]:
        files = sorted((self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise GafDataError(f"{self.root / 'meta/episodes'}: no episode metadata; the dataset is damaged")
        video_keys = [k for k, ft in self.features.items() if ft.get("dtype") == "video"]
        episodes: list[Episode] = []
        for f in files:
            table = _read_parquet(f)
            cols = set(table.column_names)
            for row in table.to_pylist() if "length" in cols else []:
                from_ts: dict[str, float] = {}
                vfile: dict[str, str] = {}
                for key in video_keys:
                    prefix = f"videos/{key}/"
                    if prefix + "from_timestamp" in row:
                        from_ts[key] = float(row[prefix + "from_timestamp"])
                        vfile[key] = dataset_file(
                            self.root,
                            self.info,
                            "video_path",
                            video_key=key,
                            chunk_index=int(row[prefix + "chunk_index"]),
                            file_index=int(row[prefix + "file_index"]),
                        )
                data_file = ""
                if "data/chunk_index" in row and "data/file_index" in row:
                    data_file = dataset_file(
                        self.root,
                        self.info,
                        "data_path",
                        chunk_index=int(row["data/chunk_index"]),
                        file_index=int(row["data/file_index"]),
                    )
                episodes.append(
                    Episode(
                        index=int(row["episode_index"]),
                        length=int(row["length"]),
                        start=int(row["dataset_from_index"]),
                        stop=int(row["dataset_to_index"]),
                        video_from_timestamp=from_ts,
                        video_file=vfile,
                        data_file=data_file,
                    )
                )
        episodes.sort(key=lambda e: e.index)
        return episodes

    def _read_frame_columns(self) -> None:
        wanted = [*FRAME_COLUMNS, CALIBRATION_KEY, STATE_KEY, ACTION_KEY]
        image_cols = [k for k, ft in self.features.items() if ft.get("dtype") == "image"]
        parts: dict[str, list[np.ndarray]] = {k: [] for k in wanted}
        self._image_tables = []
        for f in self._data_files():
            import pyarrow.parquet as pq

            try:
                names = pq.read_schema(f).names
            except Exception as e:
                raise GafDataError(
                    f"{f}: unreadable parquet ({type(e).__name__}: {e}); reconvert the dataset"
                ) from e
            table = _read_parquet(f, [c for c in wanted + image_cols if c in names])
            for k in wanted:
                if k not in table.column_names:
                    continue
                col = table.column(k)
                if k in (CALIBRATION_KEY, STATE_KEY, ACTION_KEY):
                    flat = col.combine_chunks()
                    width = (
                        getattr(flat.type, "list_size", None) or self.features.get(k, {}).get("shape", [1])[0]
                    )
                    arr = np.asarray(flat.flatten(), dtype=np.float32).reshape(-1, width)
                else:
                    arr = col.to_numpy()
                parts[k].append(arr)
            self._image_tables.append({c: table.column(c) for c in image_cols if c in table.column_names})
        missing = [k for k in FRAME_COLUMNS if not parts[k]]
        if missing:
            raise GafDataError(f"{self.root / 'data'}: columns {missing} missing; not a LeRobot v3 dataset")
        cat = {k: np.concatenate(v) for k, v in parts.items() if v}
        order = np.argsort(cat["index"], kind="stable")
        self._image_rows = np.concatenate([np.arange(len(p)) for p in parts["index"]])[
            order
        ]  # row inside its file, for image columns
        self._image_file = np.concatenate([np.full(len(p), i) for i, p in enumerate(parts["index"])])[order]
        self.index = cat["index"][order].astype(np.int64)
        self.episode_index = cat["episode_index"][order].astype(np.int64)
        self.frame_index = cat["frame_index"][order].astype(np.int64)
        self.timestamp = cat["timestamp"][order].astype(np.float64)
        self.calibration = cat[CALIBRATION_KEY][order] if CALIBRATION_KEY in cat else None
        self.state = cat[STATE_KEY][order] if STATE_KEY in cat else None
        self.action = cat[ACTION_KEY][order] if ACTION_KEY in cat else None
        self._row_of_index = {int(v): i for i, v in enumerate(self.index)} if len(self.index) else {}

    # ── properties ──────────────────────────────────────────────────────
    @property
    def camera_names(self) -> list[str]:
        return self.meta.camera_names

    @property
    def num_frames(self) -> int:
        return len(self.index)

    def episode(self, episode_index: int) -> Episode:
        for ep in self.episodes:
            if ep.index == episode_index:
                return ep
        raise GafDataError(f"{self.root}: no episode {episode_index} (it has {len(self.episodes)})")

    # ── calibration ─────────────────────────────────────────────────────
    def camera_calibration(self, rows: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        """``K (n, C, 3, 3)`` and ``T_cam_from_world (n, C, 4, 4)`` float32 of the given rows."""
        if self.calibration is None:
            raise ProfileError(f"{self.root}: no {CALIBRATION_KEY} feature; convert the dataset with gafdata")
        return unpack_calibration(self.calibration[np.atleast_1d(rows)], len(self.camera_names))

    # ── images ──────────────────────────────────────────────────────────
    def rows_of(self, index: np.ndarray | list[int]) -> np.ndarray:
        """Global rows ``(n,)`` of the frames whose LeRobot ``index`` column holds ``index`` ``(n,)``."""
        try:
            return np.asarray([self._row_of_index[int(i)] for i in np.atleast_1d(np.asarray(index))], np.int64)
        except KeyError as e:
            raise GafDataError(f"{self.root}: no frame with index {e.args[0]}") from None

    def later_rows(self, rows: np.ndarray | list[int], frames: int) -> tuple[np.ndarray, np.ndarray]:
        """The global rows ``frames`` frames after ``rows`` in the same episode ``(n,)``, and whether each
        exists ``bool (n,)`` (past the episode's end the row is ``rows`` itself)."""
        rows = np.atleast_1d(np.asarray(rows, np.int64))
        later = np.minimum(rows + int(frames), len(self.index) - 1)
        ok = (self.episode_index[later] == self.episode_index[rows]) & (
            self.frame_index[later] == self.frame_index[rows] + int(frames)
        )
        return np.where(ok, later, rows), ok

    def images(self, camera: str, rows: np.ndarray | list[int]) -> np.ndarray:
        """RGB frames ``uint8 (n, H, W, 3)`` of one camera at global rows ``rows``."""
        return self._frames(image_key(camera), np.atleast_1d(np.asarray(rows)))

    def masks(self, camera: str, rows: np.ndarray | list[int]) -> np.ndarray:
        """Gripper masks ``bool (n, H, W)`` of one camera at global rows ``rows``."""
        return mask_channel(self.mask_frames(camera, rows), GRIPPER_MASK_CHANNEL)

    def robot_masks(self, camera: str, rows: np.ndarray | list[int]) -> np.ndarray:
        """Masks of the whole robot ``bool (n, H, W)`` (arm, hand and fingers) of one camera at ``rows``."""
        return mask_channel(self.mask_frames(camera, rows), ROBOT_MASK_CHANNEL)

    def mask_frames(self, camera: str, rows: np.ndarray | list[int]) -> np.ndarray:
        """The stored mask images ``uint8 (n, H, W, 3)`` of one camera at ``rows`` (channels:
        :data:`~gafdata.profile.GRIPPER_MASK_CHANNEL`, :data:`~gafdata.profile.ROBOT_MASK_CHANNEL`)."""
        if not self.meta.has_masks:
            raise GafDataError(f"{self.root}: stores no masks (meta/gaf.json has_masks is false)")
        return self._frames(mask_key(camera), np.atleast_1d(np.asarray(rows)))

    @property
    def depth_cameras(self) -> list[str]:
        """Cameras with a stored depth map (``depth.<cam>``, in the dataset's camera order)."""
        return [c.name for c in self.meta.cameras if depth_key(c.name) in self.features]

    def depth(self, camera: str, rows: np.ndarray | list[int]) -> np.ndarray:
        """Depth maps ``float32 (n, H, W)`` of one camera at global rows ``rows``: the OpenCV camera z (m)
        of each pixel, 0 where the sensor has no return (stored 0, NaN or inf)."""
        key = depth_key(camera)
        ft = self.features.get(key)
        if ft is None:
            raise GafDataError(
                f"{self.root}: camera {camera!r} has no depth map ({key}); cameras with depth: "
                f"{self.depth_cameras or 'none'}"
            )
        unit = (ft.get("info") or {}).get(DEPTH_UNIT_KEY)
        frames = self._png_frames(key, np.atleast_1d(np.asarray(rows)), colour=False)
        if unit == DEPTH_MM and frames.dtype == np.uint16:
            return frames.astype(np.float32) / 1000.0
        if unit == DEPTH_M and frames.dtype == np.float32:  # a ROS 32FC1 stream, stored as float TIFF
            return np.where(np.isfinite(frames) & (frames > 0), frames, np.float32(0.0))
        raise GafDataError(
            f"{self.root}: {key} is stored as {frames.dtype} in {unit!r}; this reader takes uint16 "
            f"{DEPTH_MM!r} or float32 {DEPTH_M!r} depth (reconvert with this gafdata)"
        )

    def _frames(self, key: str, rows: np.ndarray) -> np.ndarray:
        ft = self.features.get(key)
        if ft is None:
            raise ProfileError(f"{self.root}: no feature {key!r}")
        if ft["dtype"] == "video":
            return self._video_frames(key, rows)
        return self._png_frames(key, rows)

    def _png_frames(self, key: str, rows: np.ndarray, colour: bool = True) -> np.ndarray:
        """Stored images of ``key`` at ``rows``: RGB ``uint8 (n, H, W, 3)``, or with ``colour=False`` the
        single channel as stored ``(n, H, W)`` (depth maps: ``uint16``)."""
        import cv2

        out = []
        for r in rows:
            col = self._image_tables[int(self._image_file[r])][key]
            cell = col[int(self._image_rows[r])].as_py()
            data = cell.get("bytes") if isinstance(cell, dict) else None
            if data is None and isinstance(cell, dict) and cell.get("path"):
                data = (self.root / cell["path"]).read_bytes()
            flag = cv2.IMREAD_COLOR if colour else cv2.IMREAD_UNCHANGED
            img = cv2.imdecode(np.frombuffer(data or b"", np.uint8), flag) if data else None
            if img is None or (not colour and img.ndim != 2):
                raise GafDataError(f"{self.root}: {key} row {int(self.index[r])}: image cannot be decoded")
            out.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if colour else img)
        return np.stack(out)

    def _video_frames(self, key: str, rows: np.ndarray) -> np.ndarray:
        by_episode: dict[int, list[int]] = {}
        for i, r in enumerate(rows):
            by_episode.setdefault(int(self.episode_index[r]), []).append(i)
        out: list[np.ndarray | None] = [None] * len(rows)
        for ep_idx, positions in by_episode.items():
            ep = self.episode(ep_idx)
            if key not in ep.video_file:
                raise GafDataError(f"{self.root}: episode {ep_idx} has no video for {key}")
            ts = [ep.video_from_timestamp[key] + self.frame_index[rows[i]] / self.fps for i in positions]
            frames = self._decode(self.root / ep.video_file[key], ts)
            for i, f in zip(positions, frames, strict=True):
                out[i] = f
        return np.stack(out)  # type: ignore[arg-type]

    def _decode(self, path: Path, timestamps: list[float]) -> np.ndarray:
        """Frames ``uint8 (n, H, W, 3)`` played at ``timestamps`` (s) in the video file ``path``."""
        key = (os.getpid(), str(path))
        dec = self._decoders.get(key)
        if dec is None:
            if not path.is_file():
                raise GafDataError(f"{path}: video file missing; the dataset is incomplete")
            try:
                dec = _open_decoder(path)
            except Exception as e:  # PyAV and torchcodec raise several types for damaged files
                raise GafDataError(
                    f"{path}: not a readable video ({type(e).__name__}: {e}); the dataset is damaged"
                ) from e
            self._decoders[key] = dec
        try:
            return dec(timestamps)
        except GafDataError:
            raise
        except Exception as e:
            raise GafDataError(
                f"{path}: cannot decode frames at {timestamps[:3]}... ({type(e).__name__}: {e})"
            ) from e

    def __getstate__(self) -> dict[str, Any]:  # DataLoader workers reopen decoders in their own process
        d = dict(self.__dict__)
        d["_decoders"] = {}
        return d


def _open_decoder(path: Path):
    try:
        from torchcodec.decoders import VideoDecoder

        dec = VideoDecoder(str(path), seek_mode="exact")
        fps = float(dec.metadata.average_fps or 0) or None

        def torchcodec_frames(ts: list[float]) -> np.ndarray:
            # Nudge by a tenth of a frame so rounding never lands on the previous frame.
            eps = 0.1 / fps if fps else 1e-4
            batch = dec.get_frames_played_at(seconds=[t + eps for t in ts])
            return batch.data.permute(0, 2, 3, 1).numpy()

        return torchcodec_frames
    except (ImportError, RuntimeError, OSError):
        return _pyav_decoder(path)


def _pyav_decoder(path: Path):
    import av

    def pyav_frames(ts: list[float]) -> np.ndarray:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            tb = float(stream.time_base)
            fps = float(stream.average_rate or 30)
            wanted = sorted(set(ts))
            got: dict[float, np.ndarray] = {}
            container.seek(int(max(0.0, wanted[0] - 1.0) / tb), stream=stream, backward=True)
            it = iter(wanted)
            target = next(it)
            for frame in container.decode(stream):
                t = float(frame.pts) * tb
                while target is not None and t + 0.5 / fps > target:
                    got[target] = frame.to_ndarray(format="rgb24")
                    target = next(it, None)
                if target is None:
                    break
            if len(got) < len(wanted):
                raise GafDataError(f"{path}: video ends before {wanted[-1]:.3f} s")
            return np.stack([got[t] for t in ts])

    return pyav_frames


def pair_index(episodes: Sequence[Episode], dt_frames: int, action_chunk: int | None = None) -> np.ndarray:
    """Global row index of frame t for every valid pair, ``int64 (P,)``, in episode order.

    Frame t is a pair's start when ``t + dt_frames`` and ``t + action_chunk - 1`` both lie in the
    same episode. ``action_chunk`` defaults to ``dt_frames``.
    """
    if dt_frames < 1:
        raise GafDataError(f"dt_frames {dt_frames}: must be at least 1")
    chunk = dt_frames if action_chunk is None else action_chunk
    if chunk < 1:
        raise GafDataError(f"action_chunk {chunk}: must be at least 1")
    reach = max(dt_frames, chunk - 1)
    starts = [np.arange(ep.start, ep.stop - reach, dtype=np.int64) for ep in episodes if ep.length > reach]
    return np.concatenate(starts) if starts else np.zeros(0, dtype=np.int64)
