"""gaf's streaming video encoder (gafdata.video) and the writer's codec choice."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from gaf_testing import tiny_frames

from gafdata.errors import GafDataError
from gafdata.video import StreamEncoder, encoder_config, normalise_vcodec


def _frames(n: int, h: int = 48, w: int = 64, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    out = []
    for k in range(n):
        img = np.stack([(xx * 4 + 9 * k) % 256, (yy * 5) % 256, np.full_like(xx, 20 + 5 * k)], -1).astype(np.uint8)
        out.append(np.clip(img.astype(int) + rng.integers(-8, 9, img.shape), 0, 255).astype(np.uint8))
    return out


def _encode(tmp_path: Path, frames: list[np.ndarray], vcodec: str = "h264") -> tuple[Path, dict]:
    enc = StreamEncoder(10, encoder_config(vcodec), threads=1)
    enc.start_episode(["observation.images.cam"], tmp_path)
    for img in frames:
        enc.feed_frame("observation.images.cam", img)
        img[:] = 0  # the caller may reuse its buffer at once
    ((path, stats),) = enc.finish_episode().values()
    return path, stats


@pytest.mark.parametrize("vcodec", ["h264", "hevc"])
def test_every_frame_is_encoded_in_order(vcodec, tmp_path):
    from torchcodec.decoders import VideoDecoder

    frames = _frames(40)
    originals = [f.copy() for f in frames]
    path, _stats = _encode(tmp_path, frames, vcodec)
    dec = VideoDecoder(str(path), seek_mode="exact")
    assert dec.metadata.num_frames == 40 and dec.metadata.codec == vcodec
    got = dec.get_frames_in_range(start=0, stop=40).data.permute(0, 2, 3, 1).numpy().astype(float)
    for k in range(len(originals)):
        errs = [np.abs(got[k] - o).mean() for o in originals]
        assert int(np.argmin(errs)) == k and errs[k] < 8, (k, errs[k])  # noise of +-8 is lost


def test_stats_are_exact(tmp_path):
    frames = _frames(30, h=480, w=640)  # LeRobot subsamples every 4th pixel at this size
    small = np.concatenate([f[::4, ::4].reshape(-1, 3) for f in frames]).astype(np.float64)
    _path, stats = _encode(tmp_path, frames)
    np.testing.assert_array_equal(stats["min"], small.min(0))
    np.testing.assert_array_equal(stats["max"], small.max(0))
    np.testing.assert_allclose(stats["mean"], small.mean(0), rtol=1e-12)
    np.testing.assert_allclose(stats["std"], small.std(0), rtol=1e-9)
    assert stats["count"].tolist() == [small.shape[0]]
    for q in (0.01, 0.10, 0.50, 0.90, 0.99):
        np.testing.assert_allclose(stats[f"q{int(q * 100):02d}"], np.quantile(small, q, axis=0), atol=1e-9)


def test_a_bad_frame_is_one_line(tmp_path):
    from gafdata.errors import ConversionError

    enc = StreamEncoder(10, encoder_config("h264"), threads=1)
    enc.start_episode(["k"], tmp_path)
    enc.feed_frame("k", _frames(1)[0])
    with pytest.raises(ConversionError, match="the episode's first was"):
        enc.feed_frame("k", np.zeros((24, 32, 3), np.uint8))
    with pytest.raises(ConversionError, match="uint8"):
        enc.feed_frame("k", np.zeros((48, 64, 3), np.float32))
    enc.cancel_episode()
    assert not any(tmp_path.iterdir())  # the temporary video is gone


def test_codec_names():
    assert normalise_vcodec("av1") == "libsvtav1" and normalise_vcodec("libx264") == "h264"
    with pytest.raises(GafDataError, match="choose one of h264, hevc, libsvtav1"):
        normalise_vcodec("mpeg2")
    cfg = encoder_config("h264")
    assert (cfg.vcodec, cfg.preset, cfg.crf, cfg.g, cfg.pix_fmt) == ("h264", "ultrafast", 23, 2, "yuv420p")
    assert encoder_config("av1").vcodec == "libsvtav1"


def test_writer_rejects_odd_sizes_for_video(tmp_path):
    from gafdata.writer import CameraSpec, FramePairWriter

    with pytest.raises(GafDataError, match=r"cam \(33x24\): video needs an even width and height"):
        FramePairWriter.create(tmp_path / "ds", fps=10, cameras=[CameraSpec("cam", "static", 33, 24)], vcodec="h264")
    assert not (tmp_path / ".ds.partial").exists()


def _write(out: Path, vcodec: str, lengths=(12, 6), **kw):
    from gafdata.writer import CameraSpec, FramePairWriter

    cams = [CameraSpec("left", "static", 32, 24), CameraSpec("wrist", "wrist", 32, 24)]
    w = FramePairWriter.create(out, fps=10, cameras=cams, video=True, vcodec=vcodec, **kw)
    for ep, n in enumerate(lengths):
        for fr in tiny_frames(ep, n):
            w.add_frame(task="t", **{k: v for k, v in fr.items() if k != "masks"})
        w.save_episode(source_id=f"ep{ep}")
    return w


@pytest.mark.slow
def test_writer_h264_round_trip_and_resume_keeps_the_codec(tmp_path):
    from gafdata import FramePairs
    from gafdata.validate import validate_dataset

    out = tmp_path / "ds"
    _write(out, "h264").close()
    assert validate_dataset(out) == []
    info = json.loads((out / "meta" / "info.json").read_text())["features"]["observation.images.wrist"]["info"]
    assert (info["video.codec"], info["video.preset"], info["video.crf"]) == ("h264", "ultrafast", 23)
    stats = json.loads((out / "meta" / "stats.json").read_text())["observation.images.wrist"]
    assert np.array(stats["mean"]).shape == (3, 1, 1) and 0.3 < float(np.mean(stats["mean"])) < 0.7
    fp = FramePairs(out, dt_frames=3, cameras=["wrist"])
    frames = list(tiny_frames(1, 6))
    s = fp[len(fp) - 1]
    f = int(s["frame_index"])
    got = s["images"][0, 0].permute(1, 2, 0).numpy()
    errs = [np.abs(got - fr["images"]["wrist"].astype(np.float32) / 255).mean() for fr in frames]
    assert int(np.argmin(errs)) == f
    # An interrupted conversion resumes only with the codec it started with.
    part = tmp_path / "p"
    _write(part, "h264", lengths=(8,), keep_partial=True).abort()
    with pytest.raises(GafDataError, match="stores h264 video; rerun with the same storage"):
        _write(part, "libsvtav1", resume=True)
    w = _write(part, "h264", lengths=(), resume=True)
    assert w.completed_sources == ["ep0"]
    w.abort()


def _jpegs(n: int, sampling: int | None = None) -> list[bytes]:
    import cv2

    params = [cv2.IMWRITE_JPEG_QUALITY, 90] + ([cv2.IMWRITE_JPEG_SAMPLING_FACTOR, sampling] if sampling else [])
    return [cv2.imencode(".jpg", f[..., ::-1], params)[1].tobytes() for f in _frames(n)]


def test_jpeg_layout():
    import cv2

    from gafdata.video import encode_jpeg, jpeg_layout

    (jpg,) = _jpegs(1)
    assert jpeg_layout(jpg) == (64, 48, "yuvj420p")
    assert jpeg_layout(np.frombuffer(jpg, np.uint8)) == (64, 48, "yuvj420p")
    (j422,) = _jpegs(1, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422)
    assert jpeg_layout(j422) == (64, 48, "yuvj422p")
    assert jpeg_layout(jpg[: len(jpg) // 2]) is None  # cut off: no end marker
    assert jpeg_layout(cv2.imencode(".png", _frames(1)[0])[1].tobytes()) is None
    assert jpeg_layout(cv2.imencode(".jpg", _frames(1)[0][..., 0])[1].tobytes()) is None  # greyscale
    for fmt in ("yuvj420p", "yuvj422p", "yuvj444p"):
        assert jpeg_layout(encode_jpeg(_frames(1)[0], fmt)) == (64, 48, fmt)


def test_copied_jpeg_stream(tmp_path):
    import cv2
    from torchcodec.decoders import VideoDecoder

    from gafdata.errors import ConversionError
    from gafdata.video import EncodedFrame, encoded_frame

    jpegs = _jpegs(13)
    frames = [encoded_frame(j, 64, 48, "yuvj420p") for j in jpegs]
    assert isinstance(frames[0], EncodedFrame) and frames[0].shape == (48, 64, 3) and frames[0].dtype == np.uint8
    enc = StreamEncoder(10, encoder_config("h264"), threads=1)
    enc.start_episode(["cam"], tmp_path)
    for f in frames:
        enc.feed_frame("cam", f)
    with pytest.raises(ConversionError, match="pixel frames in a stream of recorded 64x48 yuvj420p JPEG frames"):
        enc.feed_frame("cam", _frames(1)[0])
    ((path, stats),) = enc.finish_episode().values()
    dec = VideoDecoder(str(path), seek_mode="exact")
    assert (dec.metadata.codec, dec.metadata.num_frames) == ("mjpeg", 13)
    got = dec.get_frames_in_range(start=0, stop=13).data.permute(0, 2, 3, 1).numpy().astype(float)
    ref = [cv2.imdecode(np.frombuffer(j, np.uint8), cv2.IMREAD_COLOR_RGB).astype(float) for j in jpegs]
    for k in range(13):
        errs = [np.abs(got[k] - r).mean() for r in ref]
        assert int(np.argmin(errs)) == k and errs[k] < 3  # FFmpeg's and libjpeg's decoders differ slightly
    # Stats come from every 6th frame (0, 6, 12), decoded.
    sample = np.concatenate([ref[k].reshape(-1, 3) for k in (0, 6, 12)])
    assert stats["count"].tolist() == [sample.shape[0]]
    np.testing.assert_allclose(stats["mean"], sample.mean(0), rtol=1e-12)
    # A later episode must keep the camera's mode: LeRobot appends it to the same video.
    enc.start_episode(["cam"], tmp_path)
    with pytest.raises(ConversionError, match="in a stream of recorded"):
        enc.feed_frame("cam", _frames(1)[0])
    enc.cancel_episode()
