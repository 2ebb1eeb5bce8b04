"""PyBullet demos -> frame-pair dataset: exact replay, CLI round trip, workers, and bad-input errors."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import converters.pybullet as pb
from converters.pybullet.replay import convert_demos, read_generic_robot_log, replay_episode
from gaf.cli import main as gafdata_main
from gafdata.errors import ConversionError, RecordingError
from gafsim.record import record_demos, record_episode
from gafsim.sim import TaskSim


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    """Two push_button episodes with the default rig (128x128, 7 cameras)."""
    out = tmp_path_factory.mktemp("pb") / "demos"
    assert (
        gafdata_main(["sim", "--task", "push_button", "--episodes", "2", "--out", str(out), "--seed", "5"])
        == 0
    )
    return out


def test_sim_writes_manifest_log_and_urdfs(demos):
    index = json.loads((demos / "demos.json").read_text())
    assert [e["seed"] for e in index["episodes"]] == [5, 6] and all(e["success"] for e in index["episodes"])
    ep = demos / "episode_000000"
    m = json.loads((ep / "scene.json").read_text())
    assert m["format"] == "gaf-pybullet-demo" and m["task"] == "push_button" and m["fps"] == 10
    assert [c["name"] for c in m["cameras"]] == [
        "front_left",
        "front_right",
        "wrist",
        "novel_0",
        "novel_1",
        "novel_2",
        "novel_3",
    ]
    assert (ep / "urdf" / "button.urdf").is_file() and (ep / "urdf" / "table.urdf").is_file()
    assert len(m["commands"]) == m["num_frames"]
    log = read_generic_robot_log(ep / "state.log")
    panda = next(b for b in m["bodies"] if b["name"] == "panda")
    rows = log.body(panda["log_object_id"])
    assert rows["q_num"][0] == 9  # 7 arm joints + 2 fingers
    assert len(rows["step"]) == m["num_frames"] * 24  # one record per 240 Hz step
    assert pb.detect([str(demos)]) and pb.detect([str(ep)])
    assert not pb.detect([str(ep / "urdf")])


def test_replay_reproduces_the_recorded_states_exactly(tmp_path):
    ep = tmp_path / "ep"
    man = record_episode("close_microwave", 3, ep)
    with TaskSim("close_microwave", 3) as sim:
        live = []
        for c in man["commands"]:
            live.append(sim.state())
            sim.step(np.asarray(c))
    out = replay_episode(ep / "scene.json", cameras=["wrist"], size=(32, 32))
    np.testing.assert_allclose(out["state"], np.array(live), atol=2e-5)  # float32 log precision
    np.testing.assert_allclose(out["action"], np.asarray(man["commands"]), atol=1e-6)
    assert out["images"].shape == (man["num_frames"], 1, 32, 32, 3) and out["masks"][:, 0].any()


def test_cli_round_trip_validates(demos, tmp_path):
    ds = tmp_path / "ds"
    # One episode folder with the full default rig (the two-episode folder is covered below).
    assert gafdata_main(["convert", str(demos / "episode_000000"), "--out", str(ds)]) == 0
    from gafdata.reader import GafDataset
    from gafdata.validate import validate_dataset

    assert validate_dataset(ds) == []
    d = GafDataset(ds)
    assert d.camera_names == [
        "front_left",
        "front_right",
        "wrist",
        "novel_0",
        "novel_1",
        "novel_2",
        "novel_3",
    ]
    assert d.meta.dt_frames == 8 and d.meta.has_masks and d.meta.ee_frame == "panda_grasptarget"
    assert [c.role for c in d.meta.cameras] == [
        "static",
        "static",
        "wrist",
        "novel",
        "novel",
        "novel",
        "novel",
    ]
    m0 = json.loads((demos / "episode_000000" / "scene.json").read_text())
    ep0 = d.episode(0)
    assert ep0.length == m0["num_frames"]
    # Actions are the expert's commands; the state of frame t+1 follows the command of frame t.
    np.testing.assert_allclose(
        d.action[ep0.start : ep0.stop], np.asarray(m0["commands"], np.float32), atol=1e-6
    )
    err = np.linalg.norm(
        d.state[ep0.start + 1 : ep0.stop, :3] - d.action[ep0.start : ep0.stop - 1, :3], axis=1
    )
    assert err.max() < 0.02
    # The wrist camera moves with the hand, the static ones do not.
    _K, T = d.camera_calibration(np.arange(ep0.start, ep0.stop))
    assert np.ptp(T[:, 0], axis=0).max() < 1e-6 and np.ptp(T[:, 2], axis=0).max() > 0.01
    # Gripper masks: the fingers fill part of the wrist view.
    masks = d.masks("wrist", [ep0.start + 5])
    assert 0.01 < masks.mean() < 0.6
    # Robot masks (every Panda link): they hold the gripper's pixels, and the front cameras see the arm
    # besides; the front cameras show no robot pixel the robot mask lacks.
    assert d.meta.has_robot_masks
    rows = [ep0.start + 5, ep0.stop - 1]
    for cam in ("front_left", "novel_0"):
        grip, robot = d.masks(cam, rows), d.robot_masks(cam, rows)
        assert not (grip & ~robot).any()
        assert (robot & ~grip).sum() > grip.sum() > 0, cam
    from gafdata.pairs import FramePairs

    pair = FramePairs(ds)[0]
    assert pair["robot_masks"].shape == pair["masks"].shape == (2, 7, 128, 128)
    assert pair["robot_masks"].dtype == pair["masks"].dtype
    # Depth maps of every camera: the table's pixels back-project onto the table plane (world z = 0,
    # to the millimetre of the storage), the robot's stand above it, and the sky has no depth.
    assert d.depth_cameras == d.camera_names
    assert d.features["depth.front_left"]["info"]["gaf.depth_unit"] == "mm"
    for cam in ("front_left", "novel_1"):
        depth = d.depth(cam, rows)
        K, T = d.camera_calibration(rows)
        c = d.camera_names.index(cam)
        assert depth.dtype == np.float32 and depth.shape == (2, 128, 128)
        assert 0.05 < (depth == 0).mean() < 0.5, cam  # the background above the table's far edge
        v, u = np.nonzero(depth[0] > 0)
        z = depth[0][v, u]
        p_cam = np.stack([(u - K[0, c, 0, 2]) / K[0, c, 0, 0] * z, (v - K[0, c, 1, 2]) / K[0, c, 1, 1] * z, z], 1)
        T_world_from_cam = np.linalg.inv(T[0, c])
        p_world = p_cam @ T_world_from_cam[:3, :3].T + T_world_from_cam[:3, 3]
        robot = d.robot_masks(cam, rows[:1])[0][v, u]
        assert np.mean(np.abs(p_world[~robot, 2]) < 0.003) > 0.7, cam  # most of the scene is the table
        assert np.median(p_world[robot, 2]) > 0.1, cam
    assert pair["depth"].shape == (2, 7, 128, 128) and pair["depth"].dtype == torch.float32
    np.testing.assert_array_equal(pair["depth"][0, 0].numpy(), d.depth("front_left", [int(pair["index"])])[0])


def test_workers_give_the_same_dataset(demos, tmp_path):
    a = convert_demos(
        [str(demos)], tmp_path / "a", cameras=["wrist"], size=(32, 32), workers=1, progress=False
    )
    b = convert_demos(
        [str(demos)], tmp_path / "b", cameras=["wrist"], size=(32, 32), workers=2, progress=False
    )
    from gafdata.reader import GafDataset
    from gafdata.validate import validate_dataset

    assert validate_dataset(a) == [] and validate_dataset(b) == []
    da, db = GafDataset(a), GafDataset(b)
    assert len(da.episodes) == 2
    np.testing.assert_array_equal(da.state, db.state)
    np.testing.assert_array_equal(da.calibration, db.calibration)
    np.testing.assert_array_equal(da.episode_index, db.episode_index)


def test_truncated_log_is_a_one_line_error(demos, tmp_path, capsys):
    bad = tmp_path / "bad"
    shutil.copytree(demos, bad)
    log = bad / "episode_000001" / "state.log"
    data = log.read_bytes()
    log.write_bytes(data[:-50])
    with pytest.raises(
        RecordingError, match=r"state\.log: truncated at byte \d+: record \d+ has \d+ of 166 bytes"
    ):
        read_generic_robot_log(log)
    out = tmp_path / "ds"
    assert gafdata_main(["convert", str(bad), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "episode_000001/state.log: truncated at byte" in err[0]
    assert not out.exists() and not any(p.name.startswith(".ds") for p in tmp_path.iterdir())
    # A log cut at a record boundary is caught against the manifest's frame count.
    rec = 166
    header = data.index(b"\n", data.index(b"\n") + 1) + 1
    log.write_bytes(data[: header + rec * 500])
    with pytest.raises(RecordingError, match="cut short"):
        replay_episode(bad / "episode_000001" / "scene.json", cameras=["wrist"], size=(16, 16))


def test_missing_urdf_is_a_clear_error(demos, tmp_path, capsys):
    bad = tmp_path / "bad"
    shutil.copytree(demos, bad)
    (bad / "episode_000000" / "urdf" / "button.urdf").unlink()
    with pytest.raises(
        ConversionError, match=r"scene\.json: body 'button': URDF 'urdf/button\.urdf' not found"
    ):
        convert_demos([str(bad)], tmp_path / "x", progress=False)
    assert gafdata_main(["convert", str(bad), "--out", str(tmp_path / "y")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "button.urdf" in err[0] and not (tmp_path / "y").exists()


def test_bad_manifest_and_options(demos, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(demos / "episode_000000", bad / "episode_000000")
    m = json.loads((bad / "episode_000000" / "scene.json").read_text())
    del m["bodies"][0]["log_object_id"]
    (bad / "episode_000000" / "scene.json").write_text(json.dumps(m))
    with pytest.raises(ConversionError, match=r"bodies\[0\] lacks field 'log_object_id'"):
        convert_demos([str(bad)], tmp_path / "x", progress=False)
    with pytest.raises(ConversionError, match="not in the manifest's rig"):
        replay_episode(demos / "episode_000000" / "scene.json", cameras=["top"])
    with pytest.raises(Exception, match="not empty"):
        record_demos("push_button", 1, demos)


def test_no_masks_leaves_out_the_depth_maps(demos, tmp_path):
    from gafdata.errors import GafDataError
    from gafdata.reader import GafDataset

    ds = convert_demos(
        [str(demos / "episode_000000")], tmp_path / "ds", video=False, cameras=["front_left", "wrist"],
        size=(32, 32), progress=False, masks=False,
    )  # fmt: skip
    d = GafDataset(ds)
    assert not d.meta.has_masks and d.depth_cameras == []
    assert not any(k.startswith("depth.") for k in d.features)
    with pytest.raises(GafDataError, match="camera 'wrist' has no depth map"):
        d.depth("wrist", [0])
