"""Message decoding: ROS 1, ROS 2 and Foxglove messages into plain numpy values.

Decoded messages come from rosbags (attribute access, ROS 1 or ROS 2 field names), from protobuf
(Foxglove schemas) or from JSON (dicts, ``bytes`` fields base64-encoded). Every function here
accepts all three. Times are integer nanoseconds; frame ids lose a leading ``/`` (as tf2 does).
Images come out as RGB ``uint8 (H, W, 3)``; depth as ``uint16 (H, W)`` millimetres or ``float32
(H, W)`` metres, never reduced to 8 bits.
"""

from __future__ import annotations

import base64
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gafdata.errors import GafDataError

__all__ = [
    "CameraInfo",
    "FrameError",
    "Transform",
    "classify",
    "compressed_data",
    "compressed_size",
    "decode_depth",
    "decode_image",
    "jpeg_layout_of",
    "max_image_pixels",
    "parse_camera_info",
    "parse_joint_state",
    "parse_pose",
    "parse_scalar",
    "parse_transforms",
    "peek_stamp",
    "stamp_ns",
]

#: Normalised message type -> the role it plays in a conversion.
KINDS: dict[str, str] = {
    "sensor_msgs/msg/Image": "image",
    "foxglove.RawImage": "image",
    "sensor_msgs/msg/CompressedImage": "compressed_image",
    "foxglove.CompressedImage": "compressed_image",
    "sensor_msgs/msg/CameraInfo": "camera_info",
    "foxglove.CameraCalibration": "camera_info",
    "tf2_msgs/msg/TFMessage": "tf",
    "tf/msg/tfMessage": "tf",
    "foxglove.FrameTransform": "tf",
    "foxglove.FrameTransforms": "tf",
    "sensor_msgs/msg/JointState": "joints",
    "foxglove.JointStates": "joints",
    "geometry_msgs/msg/PoseStamped": "pose",
    "geometry_msgs/msg/TransformStamped": "pose",
    "foxglove.PoseInFrame": "pose",
    "nav_msgs/msg/Odometry": "pose",
    "geometry_msgs/msg/PoseWithCovarianceStamped": "pose",
}


def classify(msgtype: str) -> str | None:
    """The role of a normalised type (``image``, ``compressed_image``, ``camera_info``, ``tf``,
    ``joints``, ``pose``) or ``None``."""
    return KINDS.get(msgtype)


class FrameError(GafDataError):
    """One message cannot be decoded (corrupt image, size mismatch); the caller drops and counts it."""


def _get(msg: Any, *names: str, default: Any = None) -> Any:
    """The first present field of ``names`` (attribute or dict key)."""
    for name in names:
        if isinstance(msg, dict):
            if name in msg:
                return msg[name]
        elif hasattr(msg, name):
            return getattr(msg, name)
    return default


def _bytes(data: Any) -> np.ndarray:
    """A ``uint8`` array view of a bytes-like field (JSON carries base64 strings)."""
    if isinstance(data, str):
        data = base64.b64decode(data)
    if isinstance(data, np.ndarray):
        return data.view(np.uint8).reshape(-1)
    return np.frombuffer(bytes(data) if not isinstance(data, bytes | bytearray | memoryview) else data, np.uint8)


def _frame_id(value: Any) -> str:
    return str(value or "").lstrip("/")


def stamp_ns(msg: Any) -> int:
    """``header.stamp`` (ROS) or ``timestamp`` (Foxglove) in ns; 0 when absent or zero."""
    header = _get(msg, "header")
    t = _get(header, "stamp") if header is not None else _get(msg, "timestamp")
    if t is None:
        return 0
    sec = _get(t, "sec", "secs", "seconds", default=0)
    nsec = _get(t, "nanosec", "nsecs", "nsec", "nanos", default=0)
    return int(sec) * 1_000_000_000 + int(nsec)


def peek_stamp(raw: bytes | memoryview, encoding: str) -> tuple[int, str] | None:
    """``(header.stamp ns, frame_id)`` read from the first bytes of a message whose first field is a
    ``std_msgs/Header``, without deserialising the rest (images); ``None`` for other encodings."""
    mv = memoryview(raw)
    try:
        if encoding == "cdr":
            little = mv[1] == 1
            order = "<" if little else ">"
            sec, nsec, n = np.frombuffer(mv[4:16], dtype=np.dtype(f"{order}i4")).tolist()
            return sec * 1_000_000_000 + (nsec & 0xFFFFFFFF), bytes(mv[16 : 16 + n - 1]).decode()
        if encoding == "ros1":
            _seq, sec, nsec, n = np.frombuffer(mv[:16], dtype="<u4").tolist()
            return sec * 1_000_000_000 + nsec, bytes(mv[16 : 16 + n]).decode()
    except (ValueError, UnicodeDecodeError, IndexError):
        return None
    return None


# ── images ──────────────────────────────────────────────────────────────
#: The largest image, in pixels, that is ever decoded or stored (``GAF_MAX_IMAGE_PIXELS`` overrides):
#: 8192 x 8192, 192 MiB as RGB. A header claiming more is refused before anything is allocated.
MAX_IMAGE_PIXELS = 8192 * 8192

_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}  # start of frame, every coding process


def max_image_pixels() -> int:
    """:data:`MAX_IMAGE_PIXELS`, or ``GAF_MAX_IMAGE_PIXELS`` when set to a positive whole number."""
    raw = os.environ.get("GAF_MAX_IMAGE_PIXELS", "").strip()
    if raw.isdigit() and int(raw) > 0:
        return int(raw)
    if raw:
        raise GafDataError(f"GAF_MAX_IMAGE_PIXELS={raw!r}: must be a positive whole number of pixels")
    return MAX_IMAGE_PIXELS


def compressed_size(data: np.ndarray | bytes) -> tuple[int, int] | None:
    """``(width, height)`` a JPEG (frame header) or PNG (``IHDR``) claims, read without decoding; ``None``
    for other formats or a header that cannot be found."""
    b = bytes(memoryview(data)[:33]) if not isinstance(data, np.ndarray) else data[:33].tobytes()
    if b[:8] == b"\x89PNG\r\n\x1a\n" and len(b) >= 24 and b[12:16] == b"IHDR":
        return int.from_bytes(b[16:20], "big"), int.from_bytes(b[20:24], "big")
    if b[:2] != b"\xff\xd8":
        return None
    buf = data if isinstance(data, np.ndarray) else np.frombuffer(bytes(data), np.uint8)
    i, n = 2, int(buf.size)
    while i + 9 <= n:
        if buf[i] != 0xFF:
            return None
        marker = int(buf[i + 1])
        if marker == 0xFF:
            i += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:
            i += 2
            continue
        if marker in _SOF_MARKERS:
            height = (int(buf[i + 5]) << 8) | int(buf[i + 6])
            width = (int(buf[i + 7]) << 8) | int(buf[i + 8])
            return width, height
        if marker == 0xDA:  # scan data before any frame header
            return None
        i += 2 + ((int(buf[i + 2]) << 8) | int(buf[i + 3]))
    return None


def _check_size(what: str, size: tuple[int, int] | None, expect: tuple[int, int] | None, claim: str) -> None:
    """Refuse an image ``size`` (``(width, height)``) over the pixel limit or unlike ``expect``."""
    if size is None:
        return
    w, h = size
    limit = max_image_pixels()
    if w * h > limit:
        raise FrameError(
            f"{what}: {claim} {w}x{h} pixels, more than the limit of {limit} (GAF_MAX_IMAGE_PIXELS); "
            "the image is corrupt or far larger than a camera image"
        )
    if expect is not None and (w, h) != tuple(expect):
        raise FrameError(f"{what}: {claim} {w}x{h}, the stream's first was {expect[0]}x{expect[1]}")


_CHANNELS = {
    "rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1, "8uc3": 3, "8uc4": 4,
    "rgb16": 3, "bgr16": 3, "rgba16": 4, "bgra16": 4, "mono16": 1, "16uc1": 1, "16uc3": 3,
    "bayer_rggb8": 1, "bayer_bggr8": 1, "bayer_gbrg8": 1, "bayer_grbg8": 1,
    "yuv422": 2, "uyvy": 2, "yuyv": 2, "yuv422_yuy2": 2, "32fc1": 1, "nv12": 1,
}  # fmt: skip


def _raw_pixels(msg: Any, what: str) -> tuple[np.ndarray, str]:
    """The pixel array ``(H, W[, C])`` of a raw image honouring ``step`` padding, and its encoding."""
    h = int(_get(msg, "height", default=0))
    w = int(_get(msg, "width", default=0))
    enc = str(_get(msg, "encoding", default="")).lower()
    step = int(_get(msg, "step", default=0))
    big = bool(_get(msg, "is_bigendian", default=0))
    data = _bytes(_get(msg, "data", default=b""))
    if enc not in _CHANNELS:
        raise FrameError(f"{what}: image encoding {enc!r} is not supported")
    ch = _CHANNELS[enc]
    depth = 4 if enc == "32fc1" else 2 if "16" in enc else 1
    if enc == "nv12":
        rows, row_bytes = h * 3 // 2, w
    else:
        rows, row_bytes = h, w * ch * depth
    step = step or row_bytes
    if h <= 0 or w <= 0 or step < row_bytes or data.size < step * (rows - 1) + row_bytes:
        raise FrameError(f"{what}: {enc} {w}x{h} (step {step}) needs {step * rows} bytes, the message has {data.size}")
    if data.size < step * rows:
        data = np.concatenate([data, np.zeros(step * rows - data.size, np.uint8)])
    rowsarr = data[: step * rows].reshape(rows, step)[:, :row_bytes]
    if depth == 1:
        px = rowsarr.reshape(rows, w, ch) if enc != "nv12" else rowsarr
    else:
        dt = np.dtype("f4" if depth == 4 else "u2").newbyteorder(">" if big else "<")
        px = np.ascontiguousarray(rowsarr).view(dt).reshape(rows, w, ch).astype(dt.newbyteorder("="))
    return px, enc


def compressed_data(msg: Any) -> np.ndarray:
    """The ``data`` bytes of a ``CompressedImage`` (ROS or Foxglove) as a ``uint8`` array."""
    return _bytes(_get(msg, "data", default=b""))


def jpeg_layout_of(msg: Any) -> tuple[int, int, str] | None:
    """``(width, height, pix_fmt)`` when a ``CompressedImage`` holds a JPEG that can be stored as
    recorded (see :func:`gafdata.video.jpeg_layout`), else ``None``."""
    from gafdata.video import jpeg_layout

    fmt = str(_get(msg, "format", default="")).lower()
    return None if "compresseddepth" in fmt else jpeg_layout(compressed_data(msg))


def decode_image(msg: Any, kind: str, what: str = "image", expect: tuple[int, int] | None = None) -> np.ndarray:
    """RGB ``uint8 (H, W, 3)`` of an Image/RawImage (``kind="image"``) or CompressedImage.

    Raises :class:`FrameError` (naming ``what``) on a corrupt or unsupported frame, and before decoding
    when the header claims more than :func:`max_image_pixels` or a size other than ``expect``
    (``(width, height)``, pixels).
    """
    import cv2

    if kind == "compressed_image":
        data = compressed_data(msg)
        fmt = str(_get(msg, "format", default="")).lower()
        if "compresseddepth" in fmt:
            raise FrameError(f"{what}: a compressedDepth stream is depth, not colour (map it as depth)")
        if data.size == 0:
            raise FrameError(f"{what}: empty compressed image")
        _check_size(what, compressed_size(data), expect, "the header claims")
        if data.size > 3 and data[0] == 0xFF and data[1] == 0xD8:
            # JPEG is always 8-bit: let libjpeg write RGB directly (no BGR pass, about 10 % faster);
            # EXIF orientation is ignored, as IMREAD_UNCHANGED does (K describes the stored pixels).
            img = cv2.imdecode(data, cv2.IMREAD_COLOR_RGB | cv2.IMREAD_IGNORE_ORIENTATION)
            if img is None:
                raise FrameError(f"{what}: corrupt {fmt or 'jpeg'} image ({data.size} bytes cannot be decoded)")
            return img
        img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise FrameError(f"{what}: corrupt {fmt or 'compressed'} image ({data.size} bytes cannot be decoded)")
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        if img.ndim == 2:
            return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
        if img.shape[2] == 4:
            return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
        # OpenCV decodes to BGR whatever the format string says ("rgb8; jpeg compressed bgr8").
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    _check_size(what, _raw_size(msg), expect, "the message is")
    px, enc = _raw_pixels(msg, what)
    if px.dtype == np.uint16:
        px = (px >> 8).astype(np.uint8)
    elif px.dtype != np.uint8:
        raise FrameError(f"{what}: {enc} is a depth encoding, not colour (map it as depth)")
    if enc in ("rgb8", "8uc3", "rgb16"):
        return np.ascontiguousarray(px)
    if enc in ("bgr8", "bgr16"):
        return np.ascontiguousarray(px[..., ::-1])
    if enc in ("rgba8", "8uc4", "rgba16"):
        return np.ascontiguousarray(px[..., :3])
    if enc in ("bgra8", "bgra16"):
        return np.ascontiguousarray(px[..., 2::-1])
    if enc in ("mono8", "8uc1", "mono16", "16uc1"):
        return np.repeat(px[..., :1], 3, axis=2)
    if enc.startswith("bayer_"):
        # OpenCV names Bayer patterns by the second row: RGGB -> BayerBG (see its docs).
        code = {
            "bayer_rggb8": cv2.COLOR_BayerBG2RGB,
            "bayer_bggr8": cv2.COLOR_BayerRG2RGB,
            "bayer_gbrg8": cv2.COLOR_BayerGR2RGB,
            "bayer_grbg8": cv2.COLOR_BayerGB2RGB,
        }[enc]
        return cv2.cvtColor(np.ascontiguousarray(px[..., 0]), code)
    if enc in ("yuv422", "uyvy"):
        return cv2.cvtColor(np.ascontiguousarray(px), cv2.COLOR_YUV2RGB_UYVY)
    if enc in ("yuyv", "yuv422_yuy2"):
        return cv2.cvtColor(np.ascontiguousarray(px), cv2.COLOR_YUV2RGB_YUYV)
    if enc == "nv12":
        return cv2.cvtColor(np.ascontiguousarray(px), cv2.COLOR_YUV2RGB_NV12)
    raise FrameError(f"{what}: image encoding {enc!r} is not supported")


def _raw_size(msg: Any) -> tuple[int, int]:
    """``(width, height)`` fields of a raw image message."""
    return int(_get(msg, "width", default=0)), int(_get(msg, "height", default=0))


def decode_depth(msg: Any, kind: str, what: str = "depth", expect: tuple[int, int] | None = None) -> np.ndarray:
    """Depth ``uint16 (H, W)`` (mm, as recorded) or ``float32 (H, W)`` (m) of a depth stream.

    Handles raw ``16UC1`` / ``mono16`` / ``32FC1``, 16-bit PNG and ``compressedDepth`` (a 12-byte
    header before the PNG: int32 format, then two float32 quantisation parameters). Like
    :func:`decode_image`, a header over the pixel limit or unlike ``expect`` is refused before decoding.
    """
    import cv2

    if kind == "compressed_image":
        data = compressed_data(msg)
        fmt = str(_get(msg, "format", default="")).lower()
        header = None
        if "compresseddepth" in fmt:
            if data.size <= 12:
                raise FrameError(f"{what}: compressedDepth message shorter than its 12-byte header")
            header = np.frombuffer(data[:12].tobytes(), dtype="<i4,<f4,<f4")[0]
            data = data[12:]
        _check_size(what, compressed_size(data), expect, "the header claims")
        img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        if img is None or img.ndim != 2:
            raise FrameError(f"{what}: corrupt depth image ({data.size} bytes)")
        if "32fc1" in fmt and header is not None:
            # Inverse-depth quantisation: depth = a / (q - b), q = 0 meaning no return.
            _fmt, a, b = (float(x) for x in header)
            q = img.astype(np.float32)
            with np.errstate(divide="ignore"):
                depth = np.where(q > 0, a / (q - b), 0.0).astype(np.float32)
            return depth
        if img.dtype != np.uint16:
            raise FrameError(f"{what}: depth PNG is {img.dtype}, expected 16-bit")
        return img
    _check_size(what, _raw_size(msg), expect, "the message is")
    px, enc = _raw_pixels(msg, what)
    if enc in ("16uc1", "mono16"):
        return np.ascontiguousarray(px[..., 0])
    if enc == "32fc1":
        return np.ascontiguousarray(px[..., 0].astype(np.float32))
    raise FrameError(f"{what}: encoding {enc!r} is not a depth encoding (16UC1, mono16, 32FC1)")


# ── calibration ─────────────────────────────────────────────────────────
@dataclass
class CameraInfo:
    """Intrinsics of one CameraInfo / CameraCalibration message, as recorded (full sensor).

    ``K (3, 3)`` pixels, ``D`` distortion coefficients, ``binning_x/_y`` (0 stored as 1),
    ``roi = (x_offset, y_offset, width, height)`` (zeros: full image).
    """

    frame_id: str
    width: int
    height: int
    K: np.ndarray
    D: np.ndarray
    distortion_model: str
    binning_x: int = 1
    binning_y: int = 1
    roi: tuple[int, int, int, int] = (0, 0, 0, 0)
    stamp_ns: int = 0
    P: np.ndarray = field(default_factory=lambda: np.zeros((3, 4)))

    @property
    def calibrated(self) -> bool:
        return bool(self.K[0, 0] > 0 and self.K[1, 1] > 0)

    def image_size(self) -> tuple[int, int]:
        """``(width, height)`` of the published image after ROI and binning."""
        w = self.roi[2] or self.width
        h = self.roi[3] or self.height
        return w // self.binning_x, h // self.binning_y

    def image_K(self) -> np.ndarray:
        """``K (3, 3)`` of the published image: ROI crop, then binning, pixel centres at integers.

        A binned pixel ``j`` covers full-resolution pixels ``b*j .. b*j + b - 1`` (centre
        ``b*j + (b - 1) / 2``), hence ``c' = (c - offset - (b - 1) / 2) / b`` and ``f' = f / b``.
        """
        K = self.K.astype(np.float64).copy()
        bx, by = self.binning_x, self.binning_y
        K[0, 2] -= self.roi[0]
        K[1, 2] -= self.roi[1]
        K[0, :] /= bx
        K[1, :] /= by
        K[0, 2] -= (bx - 1) / (2 * bx)
        K[1, 2] -= (by - 1) / (2 * by)
        K[2] = [0.0, 0.0, 1.0]
        return K

    def same_as(self, other: CameraInfo, rtol: float = 1e-6) -> bool:
        return (
            self.width == other.width
            and self.height == other.height
            and np.allclose(self.K, other.K, rtol=rtol, atol=1e-9)
            and self.D.shape == other.D.shape
            and np.allclose(self.D, other.D, rtol=rtol, atol=1e-12)
            and (self.binning_x, self.binning_y, self.roi) == (other.binning_x, other.binning_y, other.roi)
        )


def parse_camera_info(msg: Any) -> CameraInfo:
    """A :class:`CameraInfo` from ``sensor_msgs/CameraInfo`` (ROS 1 ``K, D, P`` or ROS 2 ``k, d, p``)
    or ``foxglove.CameraCalibration``."""
    K = np.asarray(_get(msg, "k", "K", default=np.zeros(9)), dtype=np.float64).reshape(-1)
    if K.size != 9:
        raise FrameError(f"CameraInfo K has {K.size} values, expected 9")
    D = np.asarray(_get(msg, "d", "D", default=[]), dtype=np.float64).reshape(-1)
    P = np.asarray(_get(msg, "p", "P", default=np.zeros(12)), dtype=np.float64).reshape(-1)
    roi_msg = _get(msg, "roi")
    roi = (0, 0, 0, 0)
    if roi_msg is not None:
        roi = tuple(int(_get(roi_msg, k, default=0)) for k in ("x_offset", "y_offset", "width", "height"))  # type: ignore[assignment]
    header = _get(msg, "header")
    frame = _get(header, "frame_id") if header is not None else _get(msg, "frame_id")
    return CameraInfo(
        frame_id=_frame_id(frame),
        width=int(_get(msg, "width", default=0)),
        height=int(_get(msg, "height", default=0)),
        K=K.reshape(3, 3),
        D=D,
        distortion_model=str(_get(msg, "distortion_model", default="") or ""),
        binning_x=max(1, int(_get(msg, "binning_x", default=1) or 1)),
        binning_y=max(1, int(_get(msg, "binning_y", default=1) or 1)),
        roi=roi,
        stamp_ns=stamp_ns(msg),
        P=P.reshape(3, 4) if P.size == 12 else np.zeros((3, 4)),
    )


# ── transforms, joints, poses ───────────────────────────────────────────
@dataclass
class Transform:
    """One TF edge sample: ``T_parent_from_child`` as translation ``t (3,)`` m and quaternion
    ``q (4,)`` x, y, z, w, at ``stamp_ns``."""

    stamp_ns: int
    parent: str
    child: str
    t: np.ndarray
    q: np.ndarray


def _vec(v: Any, names: tuple[str, ...]) -> np.ndarray:
    return np.array([float(_get(v, n, default=0.0) or 0.0) for n in names])


def _edge(msg: Any, parent: Any, tr: Any, fields: tuple[str, str] = ("translation", "rotation")) -> Transform:
    """The edge of ``msg`` (stamp, ``child_frame_id``) from ``parent`` with the pose in ``tr``: its
    ``fields`` name the translation (m) and the quaternion (x, y, z, w)."""
    return Transform(
        stamp_ns=stamp_ns(msg),
        parent=_frame_id(parent),
        child=_frame_id(_get(msg, "child_frame_id")),
        t=_vec(_get(tr, fields[0]), ("x", "y", "z")),
        q=_vec(_get(tr, fields[1]), ("x", "y", "z", "w")),
    )


def _transform_stamped(ts: Any) -> Transform:
    return _edge(ts, _get(_get(ts, "header"), "frame_id"), _get(ts, "transform"))


def _frame_transform(ft: Any) -> Transform:
    return _edge(ft, _get(ft, "parent_frame_id"), ft)


def parse_transforms(msg: Any, msgtype: str) -> list[Transform]:
    """Every edge in a ``tf2_msgs/TFMessage``, legacy ``tf/tfMessage``, ``TransformStamped``, or
    Foxglove ``FrameTransform(s)``."""
    if msgtype == "foxglove.FrameTransform":
        return [_frame_transform(msg)]
    if msgtype == "foxglove.FrameTransforms":
        return [_frame_transform(x) for x in _get(msg, "transforms", default=[])]
    if msgtype == "geometry_msgs/msg/TransformStamped":
        return [_transform_stamped(msg)]
    return [_transform_stamped(x) for x in _get(msg, "transforms", default=[])]


def parse_joint_state(msg: Any, msgtype: str) -> tuple[int, list[str], np.ndarray]:
    """``(stamp ns, names, positions (J,))`` of a ``sensor_msgs/JointState`` or ``foxglove.JointStates``."""
    if msgtype == "foxglove.JointStates":
        joints = list(_get(msg, "joints", default=[]))
        names = [str(_get(j, "name")) for j in joints]
        pos = np.array([float(_get(j, "position", default=np.nan)) for j in joints])
        return stamp_ns(msg), names, pos
    names = [str(n) for n in _get(msg, "name", default=[])]
    pos = np.asarray(_get(msg, "position", default=[]), dtype=np.float64).reshape(-1)
    if pos.size != len(names):
        raise FrameError(f"JointState has {len(names)} names but {pos.size} positions")
    return stamp_ns(msg), names, pos


def parse_pose(msg: Any, msgtype: str) -> Transform:
    """``T_frame_from_child`` of a ``PoseStamped``, ``TransformStamped``, ``foxglove.PoseInFrame``,
    ``nav_msgs/Odometry`` or ``PoseWithCovarianceStamped`` (child named ``""`` for poses; the
    ``child_frame_id`` of an odometry message)."""
    if msgtype == "geometry_msgs/msg/TransformStamped":
        return _transform_stamped(msg)
    pose = _get(msg, "pose")
    if _get(pose, "pose") is not None:  # PoseWithCovariance (Odometry, PoseWithCovarianceStamped)
        pose = _get(pose, "pose")
    header = _get(msg, "header")
    frame = _get(header, "frame_id") if header is not None else _get(msg, "frame_id")
    return _edge(msg, frame, pose, ("position", "orientation"))


def parse_scalar(msg: Any, field_name: str = "data") -> float:
    """A number from a message field (``std_msgs/Float64``, ``Bool``, ``Int32``, ... or a dotted path)."""
    value: Any = msg
    for part in field_name.split("."):
        value = _get(value, part)
        if value is None:
            raise FrameError(f"message has no field {field_name!r}")
    if isinstance(value, np.ndarray | list | tuple):
        raise FrameError(f"field {field_name!r} is an array, not a number")
    return float(value)
