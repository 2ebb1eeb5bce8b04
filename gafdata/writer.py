"""The one writer every converter uses: frames in, a published frame-pair dataset out.

A :class:`FramePairWriter` writes a LeRobotDataset v3 that follows the gaf profile into a hidden
temporary folder beside the destination and renames it into place only when every episode has been
written and finalised. A failed or interrupted conversion therefore never leaves a half dataset at the
destination. With ``keep_partial=True`` the temporary folder survives a failure (closed cleanly) so that
a later run with ``resume=True`` can continue where it stopped.

Example::

    cams = [CameraSpec("front_left", "static", 128, 128), CameraSpec("wrist", "wrist", 128, 128)]
    with FramePairWriter.create(out, fps=10, cameras=cams, source={"kind": "pybullet"}) as w:
        for frame in frames:
            w.add_frame(images=..., K=..., T_cam_from_world=..., state=..., action=..., task="push")
        w.save_episode()
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
import shutil
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gafdata.disk import check_free_space, check_writable, space_note
from gafdata.errors import ConversionError, GafDataError, one_line
from gafdata.geometry import is_rigid
from gafdata.lerobot_internals import skip_embed_images
from gafdata.profile import (
    ACTION_KEY,
    CALIB_PER_CAMERA,
    CALIBRATION_KEY,
    DEFAULT_DT_FRAMES,
    POSE_DIM,
    POSE_NAMES,
    ROBOT_MASK_CHANNEL,
    STATE_KEY,
    CameraSpec,
    GafMeta,
    calibration_names,
    image_key,
    mask_key,
    pack_calibration,
    split_pose8,
    unpack_calibration,
)
from gafdata.video import DEFAULT_VCODEC, EncodedFrame, normalise_vcodec, record_copied_streams

log = logging.getLogger(__name__)

PROGRESS_FILE = "meta/gaf_progress.json"

__all__ = [
    "CameraSpec",
    "FramePairWriter",
    "build_features",
    "check_output",
    "check_partial",
    "is_gaf_dataset",
    "partial_path",
    "source_inputs",
]

#: Below this many free bytes on the output's disk, a failed write is blamed on the full disk.
LOW_DISK_BYTES = 16 * 1024 * 1024


def partial_path(out: Path) -> Path:
    """The hidden folder beside ``out`` where a conversion is assembled before it is published."""
    out = Path(out)
    return out.parent / f".{out.name}.partial"


def source_inputs(inputs: Sequence[str | Path]) -> list[str]:
    """The inputs as ``meta/gaf.json`` (and so the dataset card) records them: relative to their common
    folder (a single input: its name), never the absolute path of the machine that converted them."""
    paths = [Path(i).resolve() for i in inputs]
    if not paths:
        return []
    if len(paths) == 1:
        return [paths[0].name]
    common = Path(os.path.commonpath(paths))
    return [p.name if p == common else p.relative_to(common).as_posix() for p in paths]


def is_gaf_dataset(path: str | Path) -> bool:
    """Whether ``path`` is a folder gaf wrote: a dataset (``meta/info.json`` and ``meta/gaf.json``) or a
    kept partial of one (``meta/info.json`` and ``meta/gaf_progress.json``). Symlinks never are."""
    p = Path(path)
    if p.is_symlink() or not p.is_dir() or not (p / "meta" / "info.json").is_file():
        return False
    return (p / "meta" / "gaf.json").is_file() or (p / PROGRESS_FILE).is_file()


def check_output(out: str | Path, inputs: Sequence[str | Path] = (), overwrite: bool = False) -> None:
    """Refuse an output path that would destroy something: one line naming what and what to do.

    ``out`` may never be one of ``inputs`` or a folder above one (whatever ``overwrite`` says). When
    ``out`` exists it is replaced only with ``overwrite`` and only when it is a gaf dataset
    (:func:`is_gaf_dataset`); a file, a symlink or any other folder is left alone.
    """
    out = Path(out)
    for above in out.parents:  # the nearest existing folder above out: a file there fails only at the end
        if above.exists():
            if not above.is_dir():
                raise GafDataError(f"--out {out}: {above} is a file, not a folder; choose an --out in a folder")
            break
    check_writable(out)
    target = out.resolve()
    for inp in inputs:
        src = Path(inp)
        if not (src.exists() or src.is_symlink()):
            continue  # a Hub repo id, not a path
        real = src.resolve()
        if real == target or target in real.parents:
            what = "is" if real == target else "holds"
            raise GafDataError(f"--out {out} {what} the input {inp}; choose an --out outside every input")
    if not (out.exists() or out.is_symlink()):
        return
    if not overwrite:
        raise GafDataError(f"{out}: already exists; choose another --out or pass --overwrite")
    if not is_gaf_dataset(out):
        kind = "a symlink" if out.is_symlink() else "a folder" if out.is_dir() else "a file"
        raise GafDataError(
            f"{out}: is {kind} that is not a gaf dataset; --overwrite only replaces a dataset gafdata wrote "
            "(remove it yourself or choose another --out)"
        )


def check_partial(out: str | Path, resume: bool = False, force: bool = False) -> None:
    """Refuse to start over silently: a kept partial conversion beside ``out`` (``.<name>.partial``, left
    by an interrupted or failed multi-input run) is continued with ``resume`` and discarded only with
    ``force``; anything else is an error naming both options."""
    partial = partial_path(Path(out))
    if resume or force or not (partial.is_dir() or partial.is_symlink()):
        return
    raise GafDataError(f"{partial}: is a kept partial conversion: add --resume to continue it or --force to start over")


def _remove(path: Path) -> None:
    """Delete a file or a folder tree (best effort)."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def publish(partial: Path, out: Path, overwrite: bool) -> None:
    """Rename the finished folder ``partial`` to ``out``, replacing an existing gaf dataset at ``out`` only
    with ``overwrite``; nothing of the old one is left behind."""
    if not (out.exists() or out.is_symlink()):
        os.replace(partial, out)
        return
    if not overwrite:
        raise GafDataError(f"{out}: appeared during the conversion; not overwriting it")
    check_output(out, (), overwrite=True)
    trash = out.parent / f".{out.name}.old-{os.getpid()}"
    _remove(trash)
    os.replace(out, trash)
    try:
        os.replace(partial, out)
    except BaseException:
        os.replace(trash, out)
        raise
    _remove(trash)


def _disk_full(path: Path, error: BaseException | None) -> str | None:
    """A reason naming the full disk when ``error`` (or its cause) is ENOSPC/EDQUOT or the disk of ``path``
    has less than :data:`LOW_DISK_BYTES` free; else ``None``."""
    e: BaseException | None = error
    while e is not None:
        if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT):
            return f"no space left on the device of {path} ({os.strerror(e.errno)})"
        if isinstance(e, OSError) and ("[Errno 28]" in str(e) or os.strerror(errno.ENOSPC) in str(e)):
            return f"no space left on the device of {path} ({os.strerror(errno.ENOSPC)})"  # pyarrow's wording
        e = e.__cause__ or e.__context__
    try:
        free = shutil.disk_usage(path).free
    except OSError:
        return None
    if free < LOW_DISK_BYTES:
        return f"no space left on the device of {path} ({free / 2**20:.1f} MiB free)"
    return None


class _ImageWriteErrors(logging.Handler):
    """Collects the image-write failures LeRobot only logs (``lerobot.datasets.image_writer``)."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.errors: list[tuple[str, str, BaseException | None]] = []

    def emit(self, record: logging.LogRecord) -> None:
        args = record.args if isinstance(record.args, tuple) else ()
        exc = next((a for a in args if isinstance(a, BaseException)), None)
        path = next((str(a) for a in args if isinstance(a, str | os.PathLike)), "an image")
        self.errors.append((record.getMessage(), path, exc))


def build_features(
    cameras: Sequence[CameraSpec],
    video: bool = True,
    masks: bool = False,
    static_calibration: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
    extra_features: Mapping[str, dict[str, Any]] | None = None,
) -> dict[str, dict[str, Any]]:
    """LeRobot ``features`` of a gaf dataset.

    ``static_calibration`` maps a static camera to its ``(K (3, 3), T_cam_from_world (4, 4))``, copied
    into ``features["observation.images.<cam>"]["info"]`` as ``gaf.K`` / ``gaf.T_cam_from_world``.
    """
    feats: dict[str, dict[str, Any]] = {}
    for cam in cameras:
        ft: dict[str, Any] = {
            "dtype": "video" if video else "image",
            "shape": (cam.height, cam.width, 3),
            "names": ["height", "width", "channels"],
        }
        info: dict[str, Any] = {"gaf.role": cam.role}
        if static_calibration and cam.name in static_calibration:
            K, T = static_calibration[cam.name]
            info["gaf.K"] = np.asarray(K, dtype=float).round(9).tolist()
            info["gaf.T_cam_from_world"] = np.asarray(T, dtype=float).round(9).tolist()
        ft["info"] = info
        feats[image_key(cam.name)] = ft
    names = [c.name for c in cameras]
    feats[CALIBRATION_KEY] = {
        "dtype": "float32",
        "shape": (CALIB_PER_CAMERA * len(cameras),),
        "names": calibration_names(names),
    }
    feats[STATE_KEY] = {"dtype": "float32", "shape": (POSE_DIM,), "names": list(POSE_NAMES)}
    feats[ACTION_KEY] = {"dtype": "float32", "shape": (POSE_DIM,), "names": list(POSE_NAMES)}
    if masks:
        for cam in cameras:
            feats[mask_key(cam.name)] = {
                "dtype": "image",
                "shape": (cam.height, cam.width, 3),
                "names": ["height", "width", "channels"],
            }
    for key, ft in (extra_features or {}).items():
        if key in feats:
            raise GafDataError(f"extra feature {key!r} collides with a gaf profile feature")
        feats[key] = dict(ft)
    return feats


def _quiet_encoders() -> None:
    """Keep SVT-AV1's banner, FFmpeg's muxer notes and ``datasets``' per-episode "Map:" bars off the
    terminal, so the converters' own progress bars and one-line errors stay readable."""
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1: errors only
    try:
        import datasets

        datasets.disable_progress_bars()
    except ImportError:
        pass
    try:
        import av

        av.logging.set_level(av.logging.ERROR)
    except (ImportError, AttributeError):
        pass


def _resume_problem(partial: Path, completed: Sequence[str]) -> str | None:
    """Why the partial folder cannot be continued as it is, or ``None`` when every episode it holds checks:
    ``meta/info.json``, the progress file, the episode and task tables and every data and video file the
    episodes point to agree and are complete (a folder whose writer was killed has open parquet files)."""
    import pyarrow.parquet as pq

    try:
        info = json.loads((partial / "meta" / "info.json").read_text())
    except (OSError, ValueError) as e:
        return f"meta/info.json is unreadable ({type(e).__name__})"
    total = int(info.get("total_episodes") or 0)
    if total == 0:
        return "it holds no finished episode"
    if total != len(completed):
        return f"meta/info.json lists {total} episodes, its progress file {len(completed)}"
    episode_files = sorted((partial / "meta" / "episodes").rglob("*.parquet"))
    if not episode_files:
        return "it has no meta/episodes file (the conversion stopped before LeRobot wrote one)"
    rel = "meta/tasks.parquet"
    try:
        pq.read_metadata(partial / rel)
        tables = []
        for f in episode_files:
            rel = f.relative_to(partial).as_posix()
            tables.append(pq.read_table(f))
        import pyarrow as pa

        episodes = pa.concat_tables(tables, promote_options="default").to_pylist()
        if len(episodes) != total:
            return f"meta/episodes holds {len(episodes)} episodes, meta/info.json {total}"
        frames = 0
        seen: set[str] = set()
        for ep in episodes:
            keys = [("data", info["data_path"], {})]
            keys += [
                (f"videos/{k}", info.get("video_path") or "", {"video_key": k})
                for k in {c.split("/")[1] for c in ep if c.startswith("videos/") and c.endswith("/chunk_index")}
            ]
            for prefix, pattern, extra in keys:
                rel = pattern.format(
                    chunk_index=ep[f"{prefix}/chunk_index"], file_index=ep[f"{prefix}/file_index"], **extra
                )
                if rel in seen:
                    continue
                seen.add(rel)
                if not (partial / rel).is_file() or (partial / rel).stat().st_size == 0:
                    return f"{rel} is missing"
                if rel.endswith(".parquet"):
                    frames += pq.read_metadata(partial / rel).num_rows
    except Exception as e:  # a truncated parquet file, a missing column: the partial is not to be trusted
        return f"{rel} is unreadable ({type(e).__name__})"
    if frames != int(info.get("total_frames") or 0):
        return f"the data files hold {frames} frames, meta/info.json {info.get('total_frames')}"
    return None


@contextlib.contextmanager
def _hub_offline() -> Iterator[None]:
    """Make every ``huggingface_hub`` request fail at once (``HF_HUB_OFFLINE``): a local partial is all a
    resumed conversion may read, whatever LeRobot would fetch."""
    try:
        from huggingface_hub import constants
    except ImportError:
        yield
        return
    before = constants.HF_HUB_OFFLINE
    constants.HF_HUB_OFFLINE = True
    try:
        yield
    finally:
        constants.HF_HUB_OFFLINE = before


def _dataset_setup(video: bool, vcodec: str, encoder_threads: int | None, n_cameras: int) -> tuple[Any, Any, int]:
    """LeRobot's dataset class with gaf's encoder, the ``RGBEncoderConfig`` (``None`` for images) and the
    codec threads per camera; quiets the encoders' logs."""
    # Imported here: LeRobot (and torch behind it) is heavy and not needed to build features.
    from gafdata.video import dataset_class, encoder_config, encoder_threads_for

    dataset = dataset_class()
    rgb_encoder = encoder_config(vcodec) if video else None
    threads = encoder_threads if encoder_threads is not None else encoder_threads_for(n_cameras)
    _quiet_encoders()
    return dataset, rgb_encoder, threads


def _resume_dataset(dataset_class: Any, repo: str, partial: Path, rgb_encoder: Any, threads: int) -> Any:
    """``LeRobotDataset.resume`` of the kept partial folder, offline: everything is local, so LeRobot
    must never look the repo id up on the Hub."""
    with _hub_offline():
        return dataset_class.resume(
            repo,
            root=partial,
            streaming_encoding=True,
            rgb_encoder=rgb_encoder,
            encoder_threads=threads,
        )


def _create_dataset(dataset_class: Any, out: Path, space_needed: int | None, **kwargs: Any) -> Any:
    """``LeRobotDataset.create(**kwargs)``; a failure to write its first files (a full disk) removes the
    partial folder and is one line naming the disk."""
    try:
        return dataset_class.create(**kwargs)
    except OSError as e:
        partial = partial_path(out)
        _remove(partial)
        full = _disk_full(partial.parent, e)
        note = space_note(out, space_needed)
        raise ConversionError(
            f"{out}: starting the dataset failed: "
            + (f"{full}; {note + '; ' if note else ''}free some space and rerun" if full else one_line(str(e)))
        ) from e


def _checked_pose8(key: str, value: np.ndarray) -> np.ndarray:
    """``observation.state`` or ``action`` of one frame as ``float32 (8,)``, its quaternion normalised;
    refuses non-finite values and a quaternion whose norm is more than 1e-3 off 1."""
    v = np.asarray(value, dtype=np.float32).reshape(-1)
    if v.shape != (POSE_DIM,) or not np.all(np.isfinite(v)):
        raise ConversionError(f"{key}: expected 8 finite values (x y z qx qy qz qw gripper), got {v}")
    _, q, _ = split_pose8(v)
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > 1e-3:
        raise ConversionError(f"{key}: quaternion {q.tolist()} is not unit (norm {n:.4f})")
    q /= n
    return v


def _check_request(
    out: Path,
    fps: int,
    dt_frames: int,
    cameras: Sequence[CameraSpec],
    video: bool,
    vcodec: str,
    overwrite: bool,
    space_needed: int | None,
) -> str:
    """Refuse a conversion :meth:`FramePairWriter.create` cannot start (one line naming the setting);
    returns the normalised ``vcodec``."""
    if int(fps) != fps or fps <= 0:
        raise GafDataError(f"fps {fps!r}: must be a positive whole number (resample the recording first)")
    if dt_frames < 1:
        raise GafDataError(f"dt_frames {dt_frames}: must be at least 1")
    names = [c.name for c in cameras]
    if not cameras or len(set(names)) != len(names):
        raise GafDataError(f"cameras {names}: need at least one camera and unique names")
    bad_distortion = [p for c in cameras for p in c.distortion_problems()]
    if bad_distortion:
        raise GafDataError(bad_distortion[0])
    check_output(out, (), overwrite)
    if space_needed:
        storage = f"{normalise_vcodec(vcodec)} video" if video else "lossless PNG images"
        check_free_space(out, space_needed, storage)
    vcodec = normalise_vcodec(vcodec)
    if video:
        odd = [f"{c.name} ({c.width}x{c.height})" for c in cameras if c.width % 2 or c.height % 2]
        if odd:
            raise GafDataError(
                f"cameras {', '.join(odd)}: video needs an even width and height; resize them or store images"
            )
    return vcodec


def _resumable_progress(partial: Path) -> dict[str, Any] | None:
    """The progress record of the kept partial folder when it can be continued as it is, else ``None``
    (no folder, or a folder :func:`_resume_problem` refuses: logged, the conversion starts over)."""
    if not (partial.is_dir() and (partial / "meta" / "info.json").is_file()):
        return None
    try:
        progress = json.loads((partial / PROGRESS_FILE).read_text())
    except (OSError, ValueError):
        progress = {}
    problem = _resume_problem(partial, progress.get("completed_sources", []))
    if problem:
        log.warning("%s: cannot be resumed as it is (%s); converting every episode again", partial, problem)
        return None
    return progress


def _check_same_settings(partial: Path, progress: Mapping[str, Any], meta: GafMeta, vcodec: str | None) -> None:
    """Refuse to resume a partial conversion written with other settings than ``meta`` and ``vcodec``
    (``None``: lossless images)."""
    old = progress.get("gaf_meta")
    if old is not None and GafMeta.from_json(old).to_json() != meta.to_json():
        raise GafDataError(
            f"{partial}: the interrupted conversion used other settings (cameras, dt_frames, "
            "source); rerun without --resume to start over"
        )
    had = progress.get("vcodec", vcodec)
    if had != vcodec:
        stored = f"{had} video" if had else "lossless images"
        raise GafDataError(
            f"{partial}: the interrupted conversion stores {stored}; rerun with the same storage "
            f"({f'--vcodec {had}' if had else '--images'}) or without --resume"
        )


class FramePairWriter:
    """Write episodes of synchronised multi-camera frames into a gaf dataset (see module docstring)."""

    def __init__(
        self,
        out: Path,
        meta: GafMeta,
        dataset: Any,
        keep_partial: bool,
        completed: list[str],
        overwrite: bool = False,
    ):
        self.out = Path(out)
        self.meta = meta
        self.partial = partial_path(self.out)
        self._ds = dataset
        self._keep_partial = keep_partial
        self._overwrite = overwrite
        self._cams = meta.cameras
        self._frames_in_episode = 0
        self._closed = False
        self.completed_sources: list[str] = list(completed)
        self.episodes_written = 0
        self.frames_written = 0
        #: The video codec of the image streams (``None`` when images are stored losslessly).
        self.vcodec: str | None = None
        self._copied: set[str] = set()  # cameras whose recorded JPEG frames are copied
        self._copied_before: set[str] | None = None  # the same, of the conversion this one resumes
        self._image_errors = _ImageWriteErrors()
        logging.getLogger("lerobot.datasets.image_writer").addHandler(self._image_errors)
        #: The converter's estimate of the bytes the dataset needs (quoted by full-disk errors).
        self.space_needed: int | None = None

    # ── construction ────────────────────────────────────────────────────
    @classmethod
    def create(
        cls,
        out: str | Path,
        fps: int,
        cameras: Sequence[CameraSpec],
        source: Mapping[str, Any] | None = None,
        dt_frames: int = DEFAULT_DT_FRAMES,
        video: bool = True,
        masks: bool = False,
        robot_masks: bool = False,
        robot_type: str | None = None,
        world_frame: str = "world",
        ee_frame: str = "ee",
        static_calibration: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
        extra_features: Mapping[str, dict[str, Any]] | None = None,
        overwrite: bool = False,
        resume: bool = False,
        keep_partial: bool = False,
        repo_id: str | None = None,
        vcodec: str = DEFAULT_VCODEC,
        encoder_threads: int | None = None,
        space_needed: int | None = None,
    ) -> FramePairWriter:
        """Start a conversion into ``out`` (which must not exist unless ``overwrite``).

        ``resume=True`` reopens the partial folder a previous run left with ``keep_partial=True``;
        :attr:`completed_sources` then lists the ``source_id`` of every episode it already holds.
        ``vcodec`` is the video codec (``h264``, ``hevc`` or ``libsvtav1``, see :mod:`gafdata.video`);
        ``encoder_threads`` the codec threads per camera (default: the CPUs shared by the cameras).
        ``space_needed`` is the converter's estimate of the bytes it will write (:mod:`gafdata.disk`): the
        conversion is refused at once when the disk clearly lacks it, and a full-disk error quotes it.
        """
        out = Path(out)
        vcodec = _check_request(out, fps, dt_frames, cameras, video, vcodec, overwrite, space_needed)
        meta = GafMeta(
            list(cameras), int(dt_frames), world_frame, ee_frame, dict(source or {}), has_masks=bool(masks),
            has_robot_masks=bool(masks and robot_masks),
        )
        partial = partial_path(out)
        repo = repo_id or f"gaf/{out.name}"
        LeRobotDataset, rgb_encoder, threads = _dataset_setup(video, vcodec, encoder_threads, len(cameras))
        completed: list[str] = []
        copied_before: set[str] | None = None
        progress = _resumable_progress(partial) if resume else None
        if progress is not None:
            _check_same_settings(partial, progress, meta, vcodec if video else None)
            completed = list(progress.get("completed_sources", []))
            copied_before = set(progress.get("copied", []))
            ds = _resume_dataset(LeRobotDataset, repo, partial, rgb_encoder, threads)
            log.info("resuming %s: %d episodes already converted", partial, len(completed))
        else:
            if partial.exists() or partial.is_symlink():
                _remove(partial)
            features = build_features(cameras, video, masks, static_calibration, extra_features)
            ds = _create_dataset(
                LeRobotDataset,
                out,
                space_needed,
                repo_id=repo,
                fps=int(fps),
                features=features,
                root=partial,
                robot_type=robot_type,
                use_videos=video,
                # Encode while frames arrive instead of writing PNGs and re-reading them per episode,
                # through gaf's own streaming encoder (gafdata.video: no dropped frames, no PIL round
                # trip, exact histogram stats).
                streaming_encoding=video,
                rgb_encoder=rgb_encoder,
                encoder_threads=threads,
            )
        writer = cls(out, meta, ds, keep_partial=keep_partial or resume, completed=completed, overwrite=overwrite)
        writer.vcodec = vcodec if video else None
        writer._copied_before = copied_before if completed else None
        writer.space_needed = space_needed
        try:
            with writer._blame_disk("starting the dataset"):
                writer._write_progress()
        except BaseException:
            writer.abort()
            raise
        return writer

    # ── writing ─────────────────────────────────────────────────────────
    def add_frame(
        self,
        images: Mapping[str, np.ndarray],
        K: Mapping[str, np.ndarray],
        T_cam_from_world: Mapping[str, np.ndarray],
        state: np.ndarray,
        action: np.ndarray,
        task: str,
        masks: Mapping[str, np.ndarray] | None = None,
        extra: Mapping[str, Any] | None = None,
        robot_masks: Mapping[str, np.ndarray] | None = None,
    ) -> None:
        """Append one synchronised frame to the current episode.

        images: per camera ``uint8 (H, W, 3)`` RGB, or a :class:`gafdata.video.EncodedFrame` to store a
        recorded JPEG as it is (MJPEG video; decoded for image storage); K: per camera ``(3, 3)`` pixels;
        T_cam_from_world: per camera ``(4, 4)`` OpenCV; state, action: ``(8,)`` as in the profile;
        masks: per camera ``bool/uint8 (H, W)`` gripper pixels (required when the dataset has masks);
        robot_masks: per camera ``bool/uint8 (H, W)`` pixels of the whole robot (required when the dataset
        has robot masks, ``create(robot_masks=True)``).
        """
        frame: dict[str, Any] = {"task": task}
        ks: list[np.ndarray] = []
        ts: list[np.ndarray] = []
        for cam in self._cams:
            img, k, t = self._camera_frame(cam, images, K, T_cam_from_world)
            frame[image_key(cam.name)] = img
            ks.append(k)
            ts.append(t)
        frame[CALIBRATION_KEY] = self._checked_calibration(ks, ts)
        for key, value in ((STATE_KEY, state), (ACTION_KEY, action)):
            frame[key] = _checked_pose8(key, value)
        if self.meta.has_masks:
            frame.update(self._mask_images(masks, robot_masks))
        for key, value in (extra or {}).items():
            frame[key] = value
        with self._blame_disk("writing a frame"):
            self._ds.add_frame(frame)
            self._raise_image_errors()
        self._frames_in_episode += 1

    def _camera_frame(
        self,
        cam: CameraSpec,
        images: Mapping[str, np.ndarray],
        K: Mapping[str, np.ndarray],
        T_cam_from_world: Mapping[str, np.ndarray],
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One camera's checked image (or :class:`EncodedFrame`), ``K (3, 3)`` and ``T_cam_from_world
        (4, 4)`` float64 of a frame given to :meth:`add_frame`."""
        name = cam.name
        if name not in images or name not in K or name not in T_cam_from_world:
            raise ConversionError(f"frame {self._frames_in_episode}: camera {name!r} lacks an image, K or T")
        img = np.asanyarray(images[name])
        if isinstance(img, EncodedFrame):
            if self.vcodec is None:  # lossless images: store the pixels
                img = img.decode()
            else:  # muxed as recorded (gafdata.video)
                self._copied.add(name)
        before = self._copied_before
        if before is not None and self.vcodec is not None and (name in before) != isinstance(img, EncodedFrame):
            raise ConversionError(
                f"camera {name!r}: the interrupted conversion stored its frames "
                f"{'as recorded JPEG' if name in before else 'as encoded video'}; "
                "rerun with the same --vcodec or without --resume"
            )
        if img.dtype != np.uint8 or img.shape != (cam.height, cam.width, 3):
            raise ConversionError(
                f"camera {name!r}: image is {img.dtype} {img.shape}, expected uint8 {(cam.height, cam.width, 3)}"
            )
        k = np.asarray(K[name], dtype=np.float64)
        t = np.asarray(T_cam_from_world[name], dtype=np.float64)
        if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise ConversionError(f"camera {name!r}: K must be a finite 3x3 with positive focal lengths")
        if t.shape != (4, 4):
            raise ConversionError(f"camera {name!r}: T_cam_from_world is not a rigid 4x4 transform")
        return img, k, t

    def _checked_calibration(self, ks: list[np.ndarray], ts: list[np.ndarray]) -> np.ndarray:
        """The frame's ``observation.calibration`` ``float32 (25 * C,)``; every ``T_cam_from_world`` rigid."""
        calib = pack_calibration(ks, ts)
        _, T = unpack_calibration(calib, len(self._cams))
        # One batched rigidity check for all cameras (a third of the per-frame cost of checking each).
        if not is_rigid(T.astype(np.float64), atol=1e-3):
            bad = next(c.name for i, c in enumerate(self._cams) if not is_rigid(T[i], 1e-3))
            raise ConversionError(f"camera {bad!r}: T_cam_from_world is not a rigid 4x4 transform")
        return calib

    def _mask_images(
        self, masks: Mapping[str, np.ndarray] | None, robot_masks: Mapping[str, np.ndarray] | None = None
    ) -> dict[str, np.ndarray]:
        """The frame's mask features: per camera ``uint8 (H, W, 3)`` of 0 or 255, the gripper in every
        channel but, with robot masks, :data:`~gafdata.profile.ROBOT_MASK_CHANNEL`, the whole robot."""
        if masks is None:
            raise ConversionError("this dataset stores gripper masks: pass masks= for every frame")
        if self.meta.has_robot_masks and robot_masks is None:
            raise ConversionError("this dataset stores robot masks: pass robot_masks= for every frame")
        out: dict[str, np.ndarray] = {}
        for cam in self._cams:
            shape = (cam.height, cam.width)
            m = self._one_mask(cam.name, "mask", masks, shape)
            # LeRobot's image pipeline is RGB-only: the mask is stored as 0/255 in 3 channels.
            img = np.repeat((m * 255)[..., None], 3, -1)
            if self.meta.has_robot_masks:
                assert robot_masks is not None
                img[..., ROBOT_MASK_CHANNEL] = self._one_mask(cam.name, "robot mask", robot_masks, shape) * 255
            out[mask_key(cam.name)] = img
        return out

    @staticmethod
    def _one_mask(camera: str, what: str, masks: Mapping[str, np.ndarray], shape: tuple[int, int]) -> np.ndarray:
        """Camera ``camera``'s mask of ``masks`` as ``uint8 (H, W)`` 0 / 1, checked against ``shape``."""
        if camera not in masks:
            raise ConversionError(f"camera {camera!r}: no {what} in this frame")
        m = np.asarray(masks[camera])
        if m.shape != shape:
            raise ConversionError(f"camera {camera!r}: {what} is {m.shape}, expected {shape}")
        return m.astype(bool).astype(np.uint8)

    def _raise_image_errors(self) -> None:
        """Raise the first image write LeRobot failed (it only logs them), naming the file and the cause."""
        if not self._image_errors.errors:
            return
        message, path, exc = self._image_errors.errors[0]
        full = _disk_full(self.partial.parent, exc)
        with contextlib.suppress(ValueError):
            path = Path(path).relative_to(self.partial).as_posix()
        raise ConversionError(
            f"{self.out}: writing {path} failed: {full or one_line(message)}; "
            + (self._free_some_space() if full else "check the output folder")
            + "; nothing was published"
        ) from exc

    def _free_some_space(self) -> str:
        """What a full-disk error tells the user to do, with the conversion's estimated size."""
        note = space_note(self.out, self.space_needed)
        return f"{note}; free some space and rerun" if note else "free some space and rerun"

    @contextlib.contextmanager
    def _blame_disk(self, what: str) -> Iterator[None]:
        """Turn an ``OSError`` of LeRobot's writer into a one-line :class:`ConversionError` that names the
        full disk when it is one (an image LeRobot failed to write surfaces later as a missing file)."""
        try:
            yield
        except GafDataError:
            raise
        except OSError as e:
            self._raise_image_errors()
            full = _disk_full(self.partial.parent, e)
            if full:
                raise ConversionError(
                    f"{self.out}: {what} failed: {full}; {self._free_some_space()}; nothing was published"
                ) from e
            raise ConversionError(
                f"{self.out}: {what} failed ({type(e).__name__}: {one_line(str(e))}); nothing was published"
            ) from e

    def save_episode(self, source_id: str | None = None) -> None:
        """Close the current episode (encode its videos, write its rows).

        ``source_id`` names what the episode came from (an input file); it is recorded so that a
        resumed conversion can skip it.
        """
        if self._frames_in_episode == 0:
            raise ConversionError("save_episode: the episode has no frames")
        with self._blame_disk("saving an episode"), skip_embed_images():
            self._ds.save_episode()
            self._raise_image_errors()
        self.episodes_written += 1
        self.frames_written += self._frames_in_episode
        self._frames_in_episode = 0
        if source_id is not None:
            self.completed_sources.append(source_id)
        with self._blame_disk("saving an episode"):
            self._write_progress()

    def discard_episode(self) -> None:
        """Drop the frames added since the last :meth:`save_episode`."""
        if self._frames_in_episode:
            self._ds.clear_episode_buffer()
        self._frames_in_episode = 0

    # ── publishing ──────────────────────────────────────────────────────
    def close(self) -> Path:
        """Finalise the dataset and publish it atomically at :attr:`out`; returns that path.

        Any failure (an unsaved episode, a full disk while LeRobot flushes its metadata) aborts: the
        temporary folder is removed (or kept for ``--resume``) and nothing appears at :attr:`out`.
        """
        if self._closed:
            return self.out
        try:
            if self._frames_in_episode:
                raise ConversionError("close: an episode has frames but was never saved (call save_episode)")
            total = self._ds.meta.total_episodes
            if total == 0:
                raise ConversionError(f"{self.out}: nothing to write, no episode was converted")
            with self._blame_disk("finalising the dataset"):
                self._ds.finalize()
                self._raise_image_errors()
                if self._copied:
                    record_copied_streams(self.partial, [image_key(c) for c in sorted(self._copied)])
                self.meta.write(self.partial)
                (self.partial / PROGRESS_FILE).unlink(missing_ok=True)
                publish(self.partial, self.out, self._overwrite)
        except BaseException:
            self.abort()
            raise
        self._closed = True
        self._detach()
        return self.out

    def abort(self) -> None:
        """Give up: remove the temporary folder, or close it cleanly for ``--resume`` when kept."""
        if self._closed:
            return
        self._closed = True
        self._detach()
        try:
            self.discard_episode()
            self._ds.finalize()
        except Exception as e:  # finalising a broken writer must not hide the original error
            log.debug("finalize during abort failed: %s", one_line(str(e)))
        kept = False
        if self._keep_partial and self.partial.is_dir() and self._ds.meta.total_episodes > 0:
            try:
                self._write_progress()
                kept = _resume_problem(self.partial, self.completed_sources) is None
            except OSError as e:
                log.debug("progress not written during abort: %s", one_line(str(e)))
        if kept:
            log.warning(
                "partial conversion kept at %s; rerun with --resume to continue (or --force to start over)",
                self.partial,
            )
        else:
            _remove(self.partial)

    def _detach(self) -> None:
        logging.getLogger("lerobot.datasets.image_writer").removeHandler(self._image_errors)

    def _write_progress(self) -> None:
        path = self.partial / PROGRESS_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(
            json.dumps(
                {
                    "gaf_meta": self.meta.to_json(),
                    "completed_sources": self.completed_sources,
                    "vcodec": self.vcodec,
                    "copied": sorted(self._copied | (self._copied_before or set())),
                },
                indent=1,
            )
        )

    def __enter__(self) -> FramePairWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
