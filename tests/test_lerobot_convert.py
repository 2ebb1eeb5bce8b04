"""The LeRobot converter: joint-space and pose-space LeRobot datasets in, valid frame-pair datasets out."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from lerobot_source import (
    ARM_JOINTS,
    FINGER_JOINTS,
    Recording,
    panda_urdf,
    shared_conversion,
)

import converters.lerobot as lerobot_converter
from converters.lerobot import LeRobotOptions
from converters.lerobot.calibration import load_calibration_yaml
from gafdata.errors import ConversionError
from gafdata.geometry import invert_transform, make_transform, matrix_to_pose, pose_to_matrix


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    from gaf.cli import main

    capsys.readouterr()  # drop what earlier steps printed (LeRobot's progress bars)
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.fixture(scope="module")
def joint_source(tmp_path_factory) -> tuple[Recording, Path]:
    rec, cams, _ = shared_conversion(tmp_path_factory)
    return rec, cams


@pytest.fixture(scope="module")
def converted(tmp_path_factory) -> Path:
    """The joint-space source converted with --urdf (Panda FK), --calibration, --masks, --dt-frames 4."""
    return shared_conversion(tmp_path_factory)[2]


def test_detect():
    assert not lerobot_converter.detect(["a/b", "c/d"])
    assert lerobot_converter.detect(["lerobot/pusht"])  # a repo id that is no path
    assert not lerobot_converter.detect(["recording.mcap"])
    assert not lerobot_converter.detect(["/definitely/not/here/x.bag"])


@pytest.mark.slow
def test_detect_folders(joint_source, converted):
    rec, _ = joint_source
    assert lerobot_converter.detect([str(rec.root)])
    assert not lerobot_converter.detect([str(converted)])  # already a gaf dataset (meta/gaf.json)


@pytest.mark.slow
def test_joint_space_panda_converts_with_pybullet_fk(joint_source, converted):
    """Panda joint states + two cameras -> a valid dataset whose poses are PyBullet's own FK poses."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from gafdata.reader import GafDataset
    from gafdata.validate import validate_dataset

    rec, _ = joint_source
    assert validate_dataset(converted) == []
    ds = GafDataset(converted)
    assert [c.name for c in ds.meta.cameras] == ["front", "wrist"]
    assert [c.role for c in ds.meta.cameras] == ["static", "wrist"]
    assert [ep.length for ep in ds.episodes] == rec.lengths
    assert ds.fps == rec.fps
    # End-effector pose: PyBullet's getLinkState of panda_grasptarget while recording.
    p_ref, q_ref = matrix_to_pose(rec.T_world_from_ee)
    np.testing.assert_allclose(ds.state[:, :3], p_ref, atol=1e-5)
    assert np.all(np.abs(np.sum(ds.state[:, 3:7] * q_ref, axis=1)) > 1 - 1e-6)
    np.testing.assert_allclose(ds.state[:, 7], rec.opening, atol=1e-5)
    # Joint-space actions (same layout as the state) go through the same FK.
    np.testing.assert_allclose(ds.action, ds.state, atol=1e-6)
    # Calibration: fixed front camera, wrist camera chained with the EE pose every frame.
    K, T = ds.camera_calibration(np.arange(ds.num_frames))
    np.testing.assert_allclose(K[:, 0], np.broadcast_to(rec.K["front"], K[:, 0].shape), atol=1e-4)
    np.testing.assert_allclose(T[:, 0], rec.T_cam_from_world["front"], atol=1e-5)
    np.testing.assert_allclose(T[:, 1], rec.T_cam_from_world["wrist"], atol=1e-5)
    front_info = ds.features["observation.images.front"]["info"]
    np.testing.assert_allclose(
        front_info["gaf.T_cam_from_world"], rec.T_cam_from_world["front"][0], atol=1e-6
    )
    # Images and timing kept exactly (lossless storage on both sides).
    src = LeRobotDataset("local/src", root=rec.root, return_uint8=True)
    rows = np.arange(ds.num_frames)
    for cam in ("front", "wrist"):
        ours = ds.images(cam, rows)
        theirs = np.stack(
            [np.asarray(src[int(i)][f"observation.images.{cam}"]).transpose(1, 2, 0) for i in rows]
        )
        theirs = np.round(theirs * 255).astype(np.uint8)  # PNG features come back as float in [0, 1]
        np.testing.assert_array_equal(ours, theirs)
    np.testing.assert_allclose(ds.timestamp, np.asarray(src.hf_dataset["timestamp"]), atol=1e-6)
    assert ds.meta.source["kind"] == "lerobot"
    assert ds.meta.source["state"]["ee_pose"] == "forward kinematics"
    assert ds.meta.source["state"]["ee_link"] == "panda_grasptarget"
    assert str(rec.root.parent) not in json.dumps(ds.meta.source)  # no local folders in a shareable dataset


@pytest.mark.slow
def test_masks_cover_the_gripper_pybullet_sees(joint_source, converted):
    """Masks rendered from the calibration overlap PyBullet's own segmentation of hand and fingers."""
    from gafdata.reader import GafDataset

    rec, _ = joint_source
    ds = GafDataset(converted)
    assert ds.meta.has_masks
    for cam in ("front", "wrist"):
        m = ds.masks(cam, np.arange(ds.num_frames))
        s = rec.gripper_seg[cam]
        iou = (m & s).sum() / (m | s).sum()
        assert iou > 0.6, (cam, iou)  # 64x48 px: edges are a large share of the silhouette
        assert m.any(axis=(1, 2)).all()


def _fk_args(**kw) -> LeRobotOptions:
    return LeRobotOptions(**kw)


@pytest.mark.slow
def test_joint_names_option_and_gripper_range(joint_source):
    """Generic state names: --joint-names maps them to URDF joints; a raw gripper needs --gripper-range."""
    from converters.lerobot.kinematics import UrdfKinematics
    from converters.lerobot.pose import pose_reader

    rec, _ = joint_source
    names = [f"motor_{i}" for i in range(7)] + ["grip_width"]
    feature = {"dtype": "float32", "shape": (8,), "names": names}
    values = np.concatenate([rec.q[:, :7], 2000 * rec.q[:, 7:8]], axis=1)  # gripper: width in mm, 0..80
    with UrdfKinematics(panda_urdf()) as kin:
        with pytest.raises(ConversionError, match="--joint-names"):
            pose_reader(
                "observation.state",
                {**feature, "shape": (10,), "names": [*names, "a", "b"]},
                _fk_args(),
                kin,
                np.eye(4),
                "src",
            )
        reader = pose_reader(
            "observation.state", feature, _fk_args(joint_names=",".join(ARM_JOINTS)), kin, np.eye(4), "src"
        )
        with pytest.raises(ConversionError, match="--gripper-range"):
            reader(values, "src")
        reader = pose_reader(
            "observation.state",
            feature,
            _fk_args(joint_names=",".join(ARM_JOINTS), gripper_range="0,80"),
            kin,
            np.eye(4),
            "src",
        )
        T, opening = reader(values, "src")
    np.testing.assert_allclose(T[:, :3, 3], rec.T_world_from_ee[:, :3, 3], atol=1e-6)
    np.testing.assert_allclose(opening, rec.opening, atol=1e-6)


@pytest.mark.slow
def test_base_pose_moves_the_robot(joint_source):
    from converters.lerobot.kinematics import UrdfKinematics, parse_base_pose

    rec, _ = joint_source
    T_wb = parse_base_pose("0.5,-0.2,0.1,0,0,0.3826834,0.9238795")
    with UrdfKinematics(panda_urdf(), T_world_from_base=T_wb) as kin:
        T = kin.forward(ARM_JOINTS + FINGER_JOINTS, rec.q[:3])
    np.testing.assert_allclose(T, T_wb @ rec.T_world_from_ee[:3], atol=1e-6)


def test_calibration_yaml_forms(tmp_path):
    import yaml

    T_wc = make_transform(np.eye(3), [0.1, 0.2, 0.3])
    path = tmp_path / "cams.yaml"
    path.write_text(
        yaml.safe_dump(
            {
                "cameras": {
                    "top": {
                        "fx": 100,
                        "fy": 100,
                        "cx": 31.5,
                        "cy": 23.5,
                        "width": 64,
                        "height": 48,
                        "T_world_from_cam": T_wc.tolist(),
                    },
                    "hand": {"K": np.eye(3).tolist(), "T_cam_from_ee": np.eye(4).tolist()},
                }
            }
        )
    )
    cams = load_calibration_yaml(path)
    np.testing.assert_allclose(cams["top"].T_cam_from_world, invert_transform(T_wc))
    assert cams["top"].role is None and cams["hand"].role == "wrist"
    K2 = cams["top"].K_for(128, 96)  # twice the calibrated size: pixel centres stay centred
    np.testing.assert_allclose(K2[[0, 1, 0, 1], [0, 1, 2, 2]], [200, 200, 63.5, 47.5])
    path.write_text("cameras:\n  top:\n    K: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n")
    with pytest.raises(ConversionError, match="exactly one of T_cam_from_world"):
        load_calibration_yaml(path)
    path.write_text("cameras: [unclosed\n")
    with pytest.raises(ConversionError, match="not valid YAML"):
        load_calibration_yaml(path)


def _build_pose_dataset(root: Path, video: bool, with_images: bool = True) -> dict[str, np.ndarray]:
    """A pose-space LeRobot dataset (state = x y z qx qy qz qw gripper), calibration in the feature info."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    K = np.array([[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]])
    T = make_transform(np.eye(3), [0.0, 0.0, 1.0])
    names = ["ee.x", "ee.y", "ee.z", "ee.qx", "ee.qy", "ee.qz", "ee.qw", "gripper"]
    features = {
        "observation.state": {"dtype": "float32", "shape": (8,), "names": names},
        "action": {"dtype": "float32", "shape": (8,), "names": names},
    }
    if with_images:
        features["observation.images.cam_high"] = {
            "dtype": "video" if video else "image",
            "shape": (24, 32, 3),
            "names": ["height", "width", "channels"],
            "info": {"K": K.tolist(), "T_cam_from_world": T.tolist(), "role": "static"},
        }
    ds = LeRobotDataset.create("local/pose", fps=15, features=features, root=root, use_videos=video)
    rng = np.random.default_rng(0)
    states = []
    for n in (6, 5):
        for f in range(n):
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            s = np.concatenate([[0.1 * f, 0.0, 0.5], q, [f / 10]]).astype(np.float32)
            frame = {"observation.state": s, "action": s, "task": "push"}
            if with_images:
                frame["observation.images.cam_high"] = np.full((24, 32, 3), 40 + 20 * f, np.uint8)
            ds.add_frame(frame)
            states.append(s)
        ds.save_episode()
    ds.finalize()
    return {"state": np.stack(states), "K": K, "T": T}


@pytest.mark.slow
def test_pose_state_and_info_calibration_video(tmp_path, capsys):
    """A state that already is a pose + calibration in features[...]['info']: no URDF, no YAML needed."""
    from gafdata.reader import GafDataset
    from gafdata.validate import validate_dataset

    ref = _build_pose_dataset(tmp_path / "pose_src", video=True)
    out = tmp_path / "pose_pairs"
    rc, _, err = run_cli(
        [
            "convert",
            str(tmp_path / "pose_src"),
            "--out",
            str(out),
            "--images",
            "--camera-map",
            "observation.images.cam_high=top",
            "--dt-frames",
            "2",
            "--lerobot-episodes",
            "1",
            "--action",
            "next-state",
        ],
        capsys,
    )
    assert rc == 0, err
    assert validate_dataset(out) == []
    ref = {**ref, "state": ref["state"][6:]}  # source episode 1 only (frames 6..10)
    ds = GafDataset(out)
    assert [(c.name, c.role, c.width, c.height) for c in ds.meta.cameras] == [("top", "static", 32, 24)]
    T_ref = pose_to_matrix(ref["state"][:, :3], ref["state"][:, 3:7])
    np.testing.assert_allclose(pose_to_matrix(ds.state[:, :3], ds.state[:, 3:7]), T_ref, atol=1e-5)
    np.testing.assert_allclose(ds.state[:, 7], ref["state"][:, 7], atol=1e-6)
    K, _ = ds.camera_calibration(np.arange(ds.num_frames))
    np.testing.assert_allclose(K[:, 0], np.broadcast_to(ref["K"], (ds.num_frames, 3, 3)), atol=1e-5)
    imgs = ds.images("top", np.arange(ds.num_frames)).astype(int)
    expected = np.array([40 + 20 * f for f in range(5)])
    assert np.abs(imgs.mean(axis=(1, 2, 3)) - expected).max() < 3  # AV1-decoded source frames
    np.testing.assert_array_equal(ds.action[:-1], ds.state[1:])  # --action next-state
    np.testing.assert_array_equal(ds.action[-1], ds.state[-1])
    assert ds.meta.source["state"]["ee_pose"] == "source pose"
    assert ds.meta.source["episodes"] == [1] and ds.meta.source["action"] == "next frame's end-effector pose"
    np.testing.assert_allclose(ds.timestamp, np.arange(5) / 15, atol=1e-6)


def _one_line_error(rc: int, err: str, *needles: str) -> None:
    assert rc == 1
    lines = [
        ln for ln in err.splitlines()
        if ln.strip() and not ln.startswith(("Map:", "Svt[", "[mp4", "gafdata convert: note: "))
    ]
    assert len(lines) == 1 and lines[0].startswith("gafdata convert: error: "), err
    for n in needles:
        assert n in lines[0], (n, lines[0])


@pytest.mark.slow
def test_missing_calibration_ee_pose_and_images_are_one_line_errors(joint_source, tmp_path, capsys):
    rec, cams = joint_source
    out = tmp_path / "out"
    rc, _, err = run_cli(["convert", str(rec.root), "--out", str(out), "--urdf", str(panda_urdf())], capsys)
    _one_line_error(
        rc,
        err,
        "no calibration for camera(s) observation.images.front, observation.images.wrist",
        "--calibration",
    )
    rc, _, err = run_cli(["convert", str(rec.root), "--out", str(out), "--calibration", str(cams)], capsys)
    _one_line_error(rc, err, "is not an end-effector pose", "--urdf", "--state-is-pose")
    rc, _, err = run_cli(
        [
            "convert",
            str(rec.root),
            "--out",
            str(out),
            "--calibration",
            str(cams),
            "--urdf",
            str(panda_urdf()),
            "--ee-link",
            "panda_nose",
        ],
        capsys,
    )
    _one_line_error(rc, err, "no link 'panda_nose'", "--ee-link")
    rc, _, err = run_cli(
        [
            "convert",
            str(rec.root),
            "--out",
            str(out),
            "--calibration",
            str(cams),
            "--urdf",
            str(panda_urdf()),
            "--camera-map",
            "observation.images.top=front",
        ],
        capsys,
    )
    _one_line_error(rc, err, "--camera-map 'observation.images.top'", "observation.images.front")
    old = tmp_path / "old_v21"
    (old / "meta").mkdir(parents=True)
    (old / "meta" / "info.json").write_text('{"codebase_version": "v2.1", "fps": 30}')
    rc, _, err = run_cli(["convert", str(old), "--out", str(out)], capsys)
    _one_line_error(rc, err, "LeRobot dataset version v2.1", "convert_dataset_v21_to_v30")
    no_images = tmp_path / "no_images"
    _build_pose_dataset(no_images, video=False, with_images=False)
    rc, _, err = run_cli(["convert", str(no_images), "--out", str(out)], capsys)
    _one_line_error(rc, err, "no camera streams", "GAF needs calibrated images")
    assert not out.exists() and not (tmp_path / ".out.partial").exists()


@pytest.mark.slow
def test_gaf_dataset_is_not_reconverted(converted, tmp_path):
    with pytest.raises(ConversionError, match="already a gaf frame-pair dataset") as e:
        lerobot_converter.convert([str(converted)], tmp_path / "x", LeRobotOptions())
    assert "\n" not in str(e.value) and not (tmp_path / "x").exists()


@pytest.mark.slow
def test_failed_conversion_leaves_nothing(joint_source, tmp_path, capsys):
    """An error found while writing (a gripper element that is no opening) publishes nothing."""
    rec, cams = joint_source
    bad = tmp_path / "bad_src"
    shutil.copytree(rec.root, bad)
    out = tmp_path / "out"
    rc, _, err = run_cli(
        [
            "convert",
            str(bad),
            "--out",
            str(out),
            "--calibration",
            str(cams),
            "--urdf",
            str(panda_urdf()),
            "--images",
            "--gripper",
            "panda_joint4",
        ],
        capsys,
    )
    _one_line_error(rc, err, "--gripper-range")
    assert not out.exists() and not (tmp_path / ".out.partial").exists()
