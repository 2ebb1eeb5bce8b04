"""The frame-pair format: writer -> disk -> LeRobotDataset and FramePairs, with values compared."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from gaf_testing import tiny_frames, write_tiny

from gafdata import FramePairs
from gafdata.errors import ConversionError, GafDataError
from gafdata.pairs import pair_index
from gafdata.profile import calibration_names
from gafdata.reader import Episode, GafDataset

LENGTHS = (12, 5, 10)


def expected(ep: int):
    return list(tiny_frames(ep, LENGTHS[ep]))


def test_meta_and_features(tiny_png_dataset):
    meta = json.loads((tiny_png_dataset / "meta" / "gaf.json").read_text())
    assert meta["dt_frames"] == 8 and meta["profile"] == "gaf"
    assert [c["name"] for c in meta["cameras"]] == ["left", "wrist"]
    info = json.loads((tiny_png_dataset / "meta" / "info.json").read_text())
    calib = info["features"]["observation.calibration"]
    assert calib["shape"] == [50] and calib["names"] == calibration_names(["left", "wrist"])
    assert calib["names"][:2] == ["left.K00", "left.K01"] and calib["names"][9] == "left.T00"
    assert calib["names"][-1] == "wrist.T33"
    assert info["total_episodes"] == 3 and info["total_frames"] == sum(LENGTHS)


def test_round_trip_lerobot_dataset(tiny_png_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("gaf/png", root=tiny_png_dataset)
    item = ds[LENGTHS[0] + 3]  # episode 1, frame 3
    fr = expected(1)[3]
    assert int(item["episode_index"]) == 1 and int(item["frame_index"]) == 3
    assert torch.allclose(item["observation.state"], torch.tensor(fr["state"], dtype=torch.float32))
    calib = item["observation.calibration"].numpy().reshape(2, 25)
    assert np.allclose(calib[1, :9].reshape(3, 3), fr["K"]["wrist"])
    assert np.allclose(calib[0, 9:].reshape(4, 4), fr["T_cam_from_world"]["left"], atol=1e-6)
    img = (item["observation.images.left"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    assert np.array_equal(img, fr["images"]["left"])  # lossless storage
    assert abs(float(item["timestamp"]) - 0.3) < 1e-6


def test_round_trip_frame_pairs(tiny_png_dataset):
    fp = FramePairs(tiny_png_dataset)
    assert len(fp) == (12 - 8) + 0 + (10 - 8)
    s = fp[5]  # episode 2, t = 1
    assert int(s["episode_index"]) == 2 and int(s["frame_index"]) == 1
    frames = expected(2)
    assert s["images"].shape == (2, 2, 3, 24, 32) and s["images"].dtype == torch.float32
    for k, f in enumerate((1, 9)):
        for c, cam in enumerate(("left", "wrist")):
            img = (s["images"][k, c].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
            assert np.array_equal(img, frames[f]["images"][cam])
            assert np.allclose(s["K"][k, c].numpy(), frames[f]["K"][cam])
            assert np.allclose(
                s["T_cam_from_world"][k, c].numpy(), frames[f]["T_cam_from_world"][cam], atol=1e-6
            )
            assert np.array_equal(s["masks"][k, c].numpy(), frames[f]["masks"][cam])
        assert np.allclose(s["state"][k].numpy(), frames[f]["state"], atol=1e-6)
    assert s["action"].shape == (8, 8)
    assert np.allclose(s["action"].numpy(), np.stack([frames[f]["action"] for f in range(1, 9)]), atol=1e-6)


def test_frame_pairs_video(tiny_video_dataset):
    fp = FramePairs(tiny_video_dataset, dt_frames=3, cameras=["wrist"])
    s = fp[len(fp) - 1]
    assert s["images"].shape == (2, 1, 3, 24, 32)
    frames = expected(2)
    f = int(s["frame_index"])
    target = frames[f]["images"]["wrist"].astype(np.float32) / 255
    got = s["images"][0, 0].permute(1, 2, 0).numpy()
    # AV1 is lossy on random noise; the right frame is far closer than any other frame.
    errs = [np.abs(got - fr["images"]["wrist"].astype(np.float32) / 255).mean() for fr in frames]
    assert int(np.argmin(errs)) == f and errs[f] < np.abs(target - 0.5).mean()


def test_dt_at_load_time(tiny_png_dataset):
    for dt, n in ((1, 11 + 4 + 9), (4, 8 + 1 + 6), (11, 1), (12, 0)):
        assert len(FramePairs(tiny_png_dataset, dt_frames=dt)) == n


def ep(index, start, length):
    return Episode(index, length, start, start + length, {}, {})


def test_pairs_never_cross_episodes():
    eps = [ep(0, 0, 5), ep(1, 5, 12), ep(2, 17, 9)]
    starts = pair_index(eps, dt_frames=8)
    assert starts.tolist() == [5, 6, 7, 8, 17]
    for t in starts:
        e = next(e for e in eps if e.start <= t < e.stop)
        assert t + 8 < e.stop
    # A longer action chunk shortens the usable range.
    assert pair_index(eps, dt_frames=2, action_chunk=10).tolist() == [5, 6, 7]
    assert len(pair_index([ep(0, 0, 8)], 8)) == 0
    with pytest.raises(GafDataError):
        pair_index(eps, 0)


def test_frame_pairs_bad_camera(tiny_png_dataset):
    with pytest.raises(GafDataError, match="not in the dataset"):
        FramePairs(tiny_png_dataset, cameras=["nope"])


def test_writer_is_atomic(tmp_path):
    out = tmp_path / "ds"
    with pytest.raises(RuntimeError):
        from gafdata.writer import CameraSpec, FramePairWriter

        with FramePairWriter.create(out, fps=10, cameras=[CameraSpec("a", "static", 8, 8)], video=False) as w:
            for fr in tiny_frames(0, 3, 8, 8):
                w.add_frame(
                    images={"a": fr["images"]["left"]},
                    K={"a": fr["K"]["left"]},
                    T_cam_from_world={"a": fr["T_cam_from_world"]["left"]},
                    state=fr["state"],
                    action=fr["action"],
                    task="t",
                )
            w.save_episode()
            raise RuntimeError("interrupted")
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == []


def test_writer_rejects_bad_frames(tmp_path):
    from gafdata.writer import CameraSpec, FramePairWriter

    fr = next(tiny_frames(0, 1, 8, 8))
    good = dict(
        images={"a": fr["images"]["left"]},
        K={"a": fr["K"]["left"]},
        T_cam_from_world={"a": fr["T_cam_from_world"]["left"]},
        state=fr["state"],
        action=fr["action"],
        task="t",
    )
    out = tmp_path / "ds"
    cams = [CameraSpec("a", "static", 8, 8)]
    with pytest.raises(ConversionError), FramePairWriter.create(out, fps=10, cameras=cams, video=False) as w:
        w.add_frame(**dict(good, state=np.array([0, 0, 0, 0, 0, 0, 2.0, 0])))
    assert not out.exists()
    write_tiny(tmp_path / "exists", lengths=(3,))
    with pytest.raises(GafDataError, match="already exists"):
        FramePairWriter.create(tmp_path / "exists", fps=10, cameras=[CameraSpec("a", "static", 8, 8)])


def test_reader_columns(tiny_png_dataset):
    ds = GafDataset(tiny_png_dataset)
    assert ds.num_frames == sum(LENGTHS)
    assert [e.length for e in ds.episodes] == list(LENGTHS)
    K, T = ds.camera_calibration([0, 1])
    assert K.shape == (2, 2, 3, 3) and T.shape == (2, 2, 4, 4)
