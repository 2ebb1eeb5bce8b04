"""Video encoding for the writer: the codec settings and a streaming encoder that keeps up.

LeRobot's own streaming encoder (``lerobot.datasets.video_utils.StreamingVideoEncoder``) turns every
frame into a PIL image and lets FFmpeg convert it to YUV (1.3 ms per 640x480 frame), updates a
5000-bin running histogram per channel for the stats (2.0 ms), and drops a frame when its queue stays
full for 0.1 s, which leaves a video shorter than its parquet rows (CPU per image measured by
``scripts/bench_ros.py --costs``; x264's ultrafast preset itself takes 2.1 ms).

:class:`StreamEncoder` is a drop-in replacement that LeRobot's ``DatasetWriter`` drives through the
same five calls (``start_episode``, ``feed_frame``, ``finish_episode``, ``cancel_episode``,
``close``). Per frame it converts RGB to I420 with OpenCV (0.3 ms, the GIL released), hands the
planes to PyAV without another conversion, and counts 256-bin histograms of LeRobot's subsampled
frame (0.14 ms), from which min, max, mean, std and the quantiles are exact. ``feed_frame`` blocks
when a camera's queue is full: no frame is ever dropped. One encoder thread runs per camera.

A camera fed :class:`EncodedFrame` s (recorded JPEG frames, see :func:`encoded_frame`) is stored
without decoding or encoding anything: the JPEG bytes are muxed as an MJPEG video, every frame a
keyframe, and every :data:`STATS_EVERY`-th frame is decoded for the stats.

:func:`encoder_config` gives LeRobot's :class:`~lerobot.configs.video.RGBEncoderConfig` for a codec
name; LeRobot records it in each video feature's ``info`` (``video.codec``, ``video.preset``,
``video.crf``, ``video.g``, ``video.pix_fmt``); :func:`record_copied_streams` corrects that record for
copied JPEG streams.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import shutil
import tempfile
import threading
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from gafdata.errors import ConversionError, GafDataError, one_line

__all__ = [
    "DEFAULT_VCODEC",
    "RECORDING_VCODEC",
    "STATS_EVERY",
    "VCODECS",
    "EncodedFrame",
    "StreamEncoder",
    "dataset_class",
    "decode_jpeg",
    "encode_jpeg",
    "encoded_frame",
    "encoder_config",
    "encoder_threads_for",
    "jpeg_layout",
    "layout_of",
    "normalise_vcodec",
    "record_copied_streams",
]

#: Codec names accepted by ``FramePairWriter.create(vcodec=...)`` and ``gafdata convert --vcodec``.
VCODECS: tuple[str, ...] = ("h264", "hevc", "libsvtav1")
#: The writer's default (LeRobot's): AV1, about 30 ms of CPU per 640x480 frame.
DEFAULT_VCODEC = "libsvtav1"
#: The default for recordings: H.264 at x264's ultrafast preset, about 2 ms of CPU per 640x480 frame.
RECORDING_VCODEC = "h264"

# Codec settings. g=2 is LeRobot's GOP (a keyframe every other frame: cheap random access for
# training). crf 23 for H.264 gives about the PSNR of LeRobot's AV1 at crf 30 (31.6 against 31.8 dB
# on the benchmark's 640x480 frames) at a similar size (62 against 58 KiB a frame), and x264's
# ultrafast preset encodes it with about 15x less CPU. HEVC keeps x265's own default crf, 28.
_SETTINGS: dict[str, dict[str, Any]] = {
    "h264": {"preset": "ultrafast", "crf": 23, "g": 2},
    "hevc": {"preset": "ultrafast", "crf": 28, "g": 2, "extra_options": {"x265-params": "log-level=error"}},
    "libsvtav1": {},  # LeRobot's defaults: preset 12, crf 30, g 2
}
_QUEUE_FRAMES = 8  # per camera; feed_frame blocks beyond this (I420 frames: 0.45 MiB at 640x480)


def normalise_vcodec(vcodec: str) -> str:
    """``av1`` -> ``libsvtav1``; raises :class:`GafDataError` for a codec outside :data:`VCODECS`."""
    name = {"av1": "libsvtav1", "x264": "h264", "libx264": "h264", "x265": "hevc", "libx265": "hevc"}.get(
        vcodec, vcodec
    )
    if name not in VCODECS:
        raise GafDataError(f"video codec {vcodec!r} is not supported; choose one of {', '.join(VCODECS)} (or av1)")
    return name


def encoder_config(vcodec: str = DEFAULT_VCODEC) -> Any:
    """LeRobot's ``RGBEncoderConfig`` for ``vcodec`` with gaf's settings (see :data:`VCODECS`)."""
    from lerobot.configs.video import RGBEncoderConfig

    name = normalise_vcodec(vcodec)
    try:
        return RGBEncoderConfig(vcodec=name, **_SETTINGS[name])
    except ValueError as e:  # the codec is missing from this FFmpeg build
        raise GafDataError(f"video codec {name}: {one_line(str(e))}; choose another --vcodec") from e


def encoder_threads_for(cameras: int) -> int:
    """Codec threads per camera: the CPUs this process may use, shared by the per-camera encoders."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cpus = os.cpu_count() or 1
    return max(1, cpus // max(1, cameras))


class EncodedFrame(np.ndarray):
    """A camera frame kept in its recorded JPEG encoding.

    To every array check it is a ``uint8 (H, W, 3)`` image (a zero-stride, read-only view whose pixels
    all read 0); the JPEG bytes ride along in :attr:`jpeg` and its chroma layout in :attr:`pix_fmt`
    (``yuvj420p``, ``yuvj422p`` or ``yuvj444p``). :class:`StreamEncoder` muxes the bytes unchanged
    into an MJPEG video; anything that needs the pixels calls :meth:`decode`. Make one with
    :func:`encoded_frame`.
    """

    jpeg: bytes
    pix_fmt: str

    def __array_finalize__(self, obj: Any) -> None:
        self.jpeg = getattr(obj, "jpeg", b"")
        self.pix_fmt = getattr(obj, "pix_fmt", "")

    def decode(self) -> np.ndarray:
        """The RGB pixels, ``uint8 (H, W, 3)``."""
        return decode_jpeg(self.jpeg)


def encoded_frame(jpeg: bytes, width: int, height: int, pix_fmt: str) -> EncodedFrame:
    """An :class:`EncodedFrame` of ``width`` x ``height`` pixels holding ``jpeg``."""
    zeros = np.lib.stride_tricks.as_strided(
        np.zeros(1, np.uint8), shape=(height, width, 3), strides=(0, 0, 0), writeable=False
    )
    frame = zeros.view(EncodedFrame)
    frame.jpeg, frame.pix_fmt = bytes(jpeg), pix_fmt
    return frame


def decode_jpeg(jpeg: bytes | np.ndarray) -> np.ndarray:
    """RGB ``uint8 (H, W, 3)`` of a JPEG (EXIF orientation ignored, as the stored K expects)."""
    import cv2

    img = cv2.imdecode(
        np.frombuffer(jpeg, np.uint8) if isinstance(jpeg, bytes) else jpeg,
        cv2.IMREAD_COLOR_RGB | cv2.IMREAD_IGNORE_ORIENTATION,
    )
    if img is None:
        raise ConversionError(f"a JPEG of {len(jpeg)} bytes cannot be decoded")
    return img


_SAMPLING = {(2, 2): "yuvj420p", (2, 1): "yuvj422p", (1, 1): "yuvj444p"}


def jpeg_layout(data: bytes | np.ndarray | memoryview) -> tuple[int, int, str] | None:
    """``(width, height, pix_fmt)`` of a complete 8-bit YCbCr JPEG that FFmpeg's MJPEG decoder reads
    as one stream (baseline or progressive, 4:2:0, 4:2:2 or 4:4:4), else ``None`` (not a JPEG, cut
    off before its end marker, greyscale, CMYK, 12-bit, lossless or arithmetic-coded)."""
    b = memoryview(data).cast("B") if not isinstance(data, np.ndarray) else memoryview(data.reshape(-1))
    n = len(b)
    if n < 4 or b[0] != 0xFF or b[1] != 0xD8 or b"\xff\xd9" not in bytes(b[max(0, n - 32) :]):
        return None
    i = 2
    while i + 4 <= n:
        if b[i] != 0xFF:
            return None
        marker = b[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # markers without a length
            i += 2
            continue
        length = (b[i + 2] << 8) | b[i + 3]
        if marker in (0xC0, 0xC1, 0xC2):  # start of frame: baseline, extended, progressive (Huffman)
            if i + 10 + 9 > n or b[i + 4] != 8 or b[i + 9] != 3:
                return None
            height, width = (b[i + 5] << 8) | b[i + 6], (b[i + 7] << 8) | b[i + 8]
            ids = [b[i + 10 + 3 * c] for c in range(3)]
            sampling = [(b[i + 11 + 3 * c] >> 4, b[i + 11 + 3 * c] & 15) for c in range(3)]
            if ids != [1, 2, 3] or sampling[1] != (1, 1) or sampling[2] != (1, 1):
                return None  # RGB-coded or unusual chroma siting
            pix_fmt = _SAMPLING.get(sampling[0])
            return (width, height, pix_fmt) if pix_fmt and width and height else None
        if marker in (0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF, 0xDA):
            return None  # lossless / arithmetic / hierarchical, or scan data before any frame header
        i += 2 + length
    return None


def encode_jpeg(img: np.ndarray, pix_fmt: str, quality: int = 95) -> bytes:
    """``img`` (RGB ``uint8``) as a JPEG with the chroma layout ``pix_fmt`` (for a frame that must join
    a copied JPEG stream but was recorded otherwise)."""
    import cv2

    sampling = {
        "yuvj420p": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420,
        "yuvj422p": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422,
        "yuvj444p": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444,
    }[pix_fmt]
    params = [cv2.IMWRITE_JPEG_QUALITY, quality, cv2.IMWRITE_JPEG_SAMPLING_FACTOR, sampling]
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise ConversionError(f"an image of {img.shape} cannot be encoded as JPEG")
    return buf.tobytes()


#: A copied JPEG stream decodes every STATS_EVERY-th frame for the stats (LeRobot samples about as
#: many frames of an episode when it computes image stats from files: 100 of 600).
STATS_EVERY = 6


def layout_of(frame: np.ndarray) -> tuple[int, int, str] | None:
    """``(width, height, pix_fmt)`` of an :class:`EncodedFrame`, ``None`` for pixels."""
    return (frame.shape[1], frame.shape[0], frame.pix_fmt) if isinstance(frame, EncodedFrame) else None


def _mode_text(layout: tuple[int, int, str] | None) -> str:
    return f"recorded {layout[0]}x{layout[1]} {layout[2]} JPEG frames" if layout else "pixel frames"


def _stats_sample(img: np.ndarray) -> np.ndarray:
    """LeRobot's stats subsample of a frame (every 4th pixel at 640x480), as a copy."""
    from lerobot.datasets.compute_stats import auto_downsample_height_width

    return auto_downsample_height_width(img.transpose(2, 0, 1)).transpose(1, 2, 0).copy()


class _CameraEncoder(threading.Thread):
    """Encode one camera's frames of one episode into an MP4 and count its pixel histograms.

    :attr:`copy` is ``None`` (encode arrays with ``config``) or the ``(width, height, pix_fmt)`` of a
    copied JPEG stream (:class:`EncodedFrame` only, muxed as MJPEG); :class:`StreamEncoder` sets it
    before the first frame.
    """

    def __init__(self, key: str, path: Path, fps: int, config: Any, threads: int | None):
        super().__init__(name=f"gaf-encode-{key}", daemon=True)
        self.key, self.path, self.fps, self.config, self.threads = key, path, fps, config, threads
        self.copy: tuple[int, int, str] | None = None
        self.frames: queue.Queue = queue.Queue(maxsize=_QUEUE_FRAMES)
        self.cancelled = threading.Event()
        self.error: str | None = None
        self.encoded = 0
        self.fed = 0
        self.hist = np.zeros((3, 256), dtype=np.int64)
        self.size: tuple[int, int] | None = None

    def run(self) -> None:
        container = stream = None
        try:
            import av

            tb = Fraction(1, self.fps)
            while True:
                item = self.frames.get()
                if item is None or self.cancelled.is_set():
                    break
                payload, sample = item
                if container is None:
                    container, stream = self._open(av)
                if self.copy:
                    packet = av.Packet(payload)
                    packet.stream = stream
                    packet.pts = packet.dts = self.encoded
                    packet.duration = 1
                    packet.time_base = tb
                    packet.is_keyframe = True
                    container.mux(packet)
                    sample = _stats_sample(decode_jpeg(payload)) if sample else None
                else:
                    frame = av.VideoFrame.from_ndarray(payload, format=self._format)
                    frame.pts = self.encoded
                    frame.time_base = tb
                    for packet in stream.encode(frame):
                        container.mux(packet)
                if sample is not None:
                    for c in range(3):
                        self.hist[c] += np.bincount(sample[..., c].ravel(), minlength=256)
                self.encoded += 1
            if container is not None and not self.cancelled.is_set() and not self.copy:
                for packet in stream.encode():
                    container.mux(packet)
        except Exception as e:  # reported by feed_frame / finish_episode as one line
            self.error = f"{type(e).__name__}: {one_line(str(e))}"
            self.cancelled.set()
        finally:
            if container is not None:
                try:
                    container.close()
                except Exception as e:
                    self.error = self.error or f"closing the video failed ({one_line(str(e))})"
            if self.cancelled.is_set():  # unblock a producer waiting on a full queue
                while True:
                    try:
                        self.frames.get_nowait()
                    except queue.Empty:
                        break

    def _open(self, av: Any) -> tuple[Any, Any]:
        size = self.copy[:2] if self.copy else self.size
        assert size is not None
        w, h = size
        # LeRobot's video probes restore FFmpeg's own logger (x264 prints its summary at info level).
        av.logging.set_level(av.logging.ERROR)
        container = av.open(str(self.path), "w")
        if self.copy:
            stream = container.add_stream("mjpeg", self.fps)
            stream.pix_fmt = self.copy[2]
        else:
            options = self.config.get_codec_options(self.threads, as_strings=True)
            stream = container.add_stream(self.config.vcodec, self.fps, options=options)
            stream.pix_fmt = self.config.pix_fmt
        stream.width, stream.height = w, h
        stream.time_base = Fraction(1, self.fps)
        return container, stream

    @property
    def _format(self) -> str:
        return "yuv420p" if self._i420 else "rgb24"

    @property
    def _i420(self) -> bool:
        assert self.size is not None
        return self.config.pix_fmt == "yuv420p" and self.size[0] % 2 == 0 and self.size[1] % 2 == 0

    def put(self, image: np.ndarray) -> None:
        if isinstance(image, EncodedFrame):
            if self.copy != layout_of(image):
                raise ConversionError(
                    f"{self.key}: {_mode_text(layout_of(image))} in a stream of {_mode_text(self.copy)}"
                )
            item: tuple[Any, Any] = (image.jpeg, self.fed % STATS_EVERY == 0)
        else:
            if self.copy:
                raise ConversionError(f"{self.key}: {_mode_text(None)} in a stream of {_mode_text(self.copy)}")
            item = self._pixels(image)
        while True:
            if self.error or not self.is_alive():
                raise ConversionError(f"{self.key}: the video encoder stopped ({self.error or 'no error given'})")
            try:
                self.frames.put(item, timeout=0.5)
                break
            except queue.Full:
                continue
        self.fed += 1

    def _pixels(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        img = np.asarray(image)
        if img.ndim == 3 and img.shape[0] == 3 and img.shape[2] != 3:
            img = img.transpose(1, 2, 0)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise ConversionError(f"{self.key}: video frames must be uint8 (H, W, 3) RGB, got {img.dtype} {img.shape}")
        size = (img.shape[1], img.shape[0])
        if self.size is None:
            self.size = size
        elif size != self.size:
            raise ConversionError(f"{self.key}: frame is {size[0]}x{size[1]}, the episode's first was {self.size}")
        # The conversion is also the copy that frees the caller's buffer; OpenCV releases the GIL.
        planes = cv2.cvtColor(img, cv2.COLOR_RGB2YUV_I420) if self._i420 else img.copy()
        return planes, _stats_sample(img)

    def stats(self) -> dict[str, np.ndarray] | None:
        """LeRobot's per-channel image stats (0..255; LeRobot divides by 255), exact from the histograms."""
        from lerobot.datasets.compute_stats import DEFAULT_QUANTILES

        n = int(self.hist[0].sum())
        if self.encoded < 2 or n < 2:
            return None
        values = np.arange(256, dtype=np.float64)
        cum = np.cumsum(self.hist, axis=1)
        mean = (self.hist * values).sum(axis=1) / n
        var = (self.hist * values**2).sum(axis=1) / n - mean**2
        out: dict[str, np.ndarray] = {
            "min": np.array([np.flatnonzero(h)[0] for h in self.hist], dtype=np.float64),
            "max": np.array([np.flatnonzero(h)[-1] for h in self.hist], dtype=np.float64),
            "mean": mean,
            "std": np.sqrt(np.maximum(var, 0.0)),
            "count": np.array([n]),
        }
        for q in DEFAULT_QUANTILES:
            # numpy's "linear" quantile: interpolate between the order statistics around (n - 1) q.
            pos = (n - 1) * q
            lo, frac = int(np.floor(pos)), pos - np.floor(pos)
            v_lo = np.array([np.searchsorted(c, lo, side="right") for c in cum], dtype=np.float64)
            v_hi = np.array([np.searchsorted(c, min(lo + 1, n - 1), side="right") for c in cum], dtype=np.float64)
            out[f"q{int(q * 100):02d}"] = v_lo + frac * (v_hi - v_lo)
        return out


class StreamEncoder:
    """Per-camera encoder threads for LeRobot's ``DatasetWriter`` (see module docstring).

    ``config`` is the ``RGBEncoderConfig`` of every camera; ``threads`` the codec threads per camera
    (``None``: the codec decides).
    """

    def __init__(self, fps: int, config: Any, threads: int | None = None):
        self.fps = int(fps)
        self.config = config
        self.threads = threads
        self._cams: dict[str, _CameraEncoder] = {}
        self._dirs: list[Path] = []
        #: Per video key, whether its frames are copied JPEG (their layout) or pixels (``None``):
        #: fixed by the first frame, since LeRobot appends each episode to one video per camera.
        self.modes: dict[str, tuple[int, int, str] | None] = {}

    def start_episode(self, video_keys: list[str], temp_dir: Path, depth_video_keys: list[str] | None = None) -> None:
        if self._cams:
            self.cancel_episode()
        depth = set(depth_video_keys or ()) & set(video_keys)
        if depth:
            raise GafDataError(f"{sorted(depth)}: depth is stored as lossless images in gaf, not as video")
        for key in video_keys:
            d = Path(tempfile.mkdtemp(dir=temp_dir))
            self._dirs.append(d)
            enc = _CameraEncoder(key, d / f"{key.replace('/', '_')}.mp4", self.fps, self.config, self.threads)
            if key in self.modes:
                enc.copy = self.modes[key]
            enc.start()
            self._cams[key] = enc

    def feed_frame(self, video_key: str, image: np.ndarray) -> None:
        enc = self._cams.get(video_key)
        if enc is None:
            raise ConversionError(f"{video_key}: no episode is being encoded (start_episode first)")
        if video_key not in self.modes:
            self.modes[video_key] = enc.copy = layout_of(image)
        enc.put(image)

    def finish_episode(self) -> dict[str, tuple[Path, dict | None]]:
        """Flush every camera; returns LeRobot's ``{key: (mp4 path, stats)}``."""
        for enc in self._cams.values():
            if enc.is_alive():
                enc.frames.put(None)
        results: dict[str, tuple[Path, dict | None]] = {}
        problems = []
        for key, enc in self._cams.items():
            enc.join()
            if enc.error or enc.encoded != enc.fed:
                problems.append(f"{key}: {enc.error or f'{enc.encoded} of {enc.fed} frames encoded'}")
            results[key] = (enc.path, enc.stats())
        self._cams = {}
        self._dirs = []  # DatasetWriter moves each video and removes its folder
        if problems:
            raise ConversionError(f"video encoding failed: {'; '.join(problems)}")
        return results

    def cancel_episode(self) -> None:
        for enc in self._cams.values():
            enc.cancelled.set()
            with contextlib.suppress(queue.Full):
                enc.frames.put_nowait(None)
        for enc in self._cams.values():
            enc.join()
        for d in self._dirs:
            shutil.rmtree(d, ignore_errors=True)
        self._cams = {}
        self._dirs = []

    def close(self) -> None:
        self.cancel_episode()


def record_copied_streams(root: Path, keys: list[str]) -> None:
    """Describe copied JPEG streams in ``meta/info.json``: LeRobot recorded the stream's own
    ``video.codec`` (``mjpeg``) and ``video.pix_fmt`` but the encoder settings of the other cameras."""
    path = Path(root) / "meta" / "info.json"
    info = json.loads(path.read_text())
    for key in keys:
        vi = info["features"][key].setdefault("info", {})
        vi.update({"video.g": 1, "video.crf": None, "video.preset": None, "video.fast_decode": 0})
        vi["video.extra_options"] = {}
        vi["gaf.video"] = "the recording's JPEG frames, copied without re-encoding"
    path.write_text(json.dumps(info, indent=4, ensure_ascii=False))


_DATASET_CLASS: Any = None


def dataset_class() -> Any:
    """A ``LeRobotDataset`` subclass whose streaming encoder is :class:`StreamEncoder`; its ``create``
    and ``resume`` are LeRobot's own (``encoder_threads`` becomes the codec threads per camera)."""
    global _DATASET_CLASS
    if _DATASET_CLASS is None:
        from gafdata.lerobot_internals import dataset_class_with_encoder

        def make_encoder(fps: int, rgb_encoder: Any, encoder_threads: int | None) -> StreamEncoder:
            return StreamEncoder(fps, rgb_encoder or encoder_config(), encoder_threads)

        _DATASET_CLASS = dataset_class_with_encoder(make_encoder)
    return _DATASET_CLASS
