"""Issue 14: distortion in the profile (1.1), the reading of 1.0 datasets, and the one owner of the
calibration layout and of K under resizing (``gafdata.profile``)."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
import yaml
from ros_recordings import Scene, write_rosbag2

from converters.ros.conversion import _camera_specs, plan_input
from gafdata.errors import GafDataError, ProfileError
from gafdata.profile import (
    PROFILE_VERSION,
    CameraSpec,
    calibration_layout,
    calibration_names,
    pack_calibration,
    resize_K,
    unpack_calibration,
)
from gafdata.reader import GafDataset
from gafdata.validate import validate_dataset

D_FRONT = [-0.2, 0.05, 0.001, -0.001, 0.0]


def _edit_meta(root, edit) -> None:
    path = root / "meta" / "gaf.json"
    d = json.loads(path.read_text())
    edit(d)
    path.write_text(json.dumps(d))


def test_new_datasets_record_distortion(tiny_png_dataset):
    d = json.loads((tiny_png_dataset / "meta" / "gaf.json").read_text())
    assert d["profile_version"] == PROFILE_VERSION == "1.1"
    for cam in d["cameras"]:
        assert (cam["distortion_model"], cam["distortion_coeffs"], cam["undistorted"]) == ("none", [], False)


def test_profile_1_0_dataset_reads_validates_and_loads(tiny_copy):
    def to_1_0(d):
        d["profile_version"] = "1.0"
        for cam in d["cameras"]:
            for key in ("distortion_model", "distortion_coeffs", "undistorted"):
                del cam[key]

    _edit_meta(tiny_copy, to_1_0)
    assert validate_dataset(tiny_copy) == []
    ds = GafDataset(tiny_copy)
    assert ds.meta.profile_version == "1.0"
    assert [(c.distortion_model, c.distortion_coeffs, c.undistorted) for c in ds.meta.cameras] == [(None,) * 3] * 2
    assert "distortion_model" not in ds.meta.to_json()["cameras"][0]  # a 1.0 record stays 1.0
    from gafdata.pairs import FramePairs

    pair = FramePairs(tiny_copy)[0]
    assert tuple(pair["images"].shape) == (2, 2, 3, 24, 32) and tuple(pair["K"].shape) == (2, 2, 3, 3)


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        ({"distortion_model": "kannala"}, "distortion_model 'kannala' is unknown"),
        ({"distortion_model": "plumb_bob", "distortion_coeffs": [0.1, 0.0]}, "takes 5 distortion_coeffs, got 2"),
        ({"distortion_coeffs": [0.1]}, "'none' takes 0 distortion_coeffs, got 1"),
        (
            {"distortion_model": "plumb_bob", "distortion_coeffs": D_FRONT, "undistorted": True},
            "undistorted is true but distortion_coeffs are non-zero",
        ),
        ({"distortion_model": None}, "lacks distortion_model; re-convert"),
    ],
)
def test_validate_rejects_bad_distortion(tiny_copy, edit, needle):
    def apply(d):
        d["cameras"][1].update(edit)
        d["cameras"][1] = {k: v for k, v in d["cameras"][1].items() if v is not None}

    _edit_meta(tiny_copy, apply)
    problems = validate_dataset(tiny_copy)
    assert len(problems) == 1 and needle in problems[0] and "camera 'wrist'" in problems[0], problems


def test_validate_accepts_kept_distortion_and_rejects_unknown_versions(tiny_copy):
    _edit_meta(tiny_copy, lambda d: d["cameras"][0].update(distortion_model="plumb_bob", distortion_coeffs=D_FRONT))
    assert validate_dataset(tiny_copy) == []
    assert GafDataset(tiny_copy).meta.cameras[0].distorted
    from gafdata.summary import dataset_summary, format_summary

    assert "distorted (plumb_bob" in format_summary(dataset_summary(tiny_copy))  # gafdata info says it
    _edit_meta(tiny_copy, lambda d: d.update(profile_version="7.0"))
    (line,) = validate_dataset(tiny_copy)
    assert "profile_version '7.0' is not one of ['1.0', '1.1']" in line
    _edit_meta(tiny_copy, lambda d: d["cameras"][0].update(undistorted="no"))
    (line,) = validate_dataset(tiny_copy)
    assert "meta/gaf.json: malformed" in line and "undistorted" in line


def test_writer_refuses_a_bad_distortion_record(tmp_path):
    from gafdata.writer import FramePairWriter

    cam = CameraSpec("a", "static", 8, 8, "equidistant", (0.1, 0.0))
    with pytest.raises(GafDataError, match="'equidistant' takes 4 distortion_coeffs, got 2"):
        FramePairWriter.create(tmp_path / "ds", fps=10, cameras=[cam], video=False)
    assert not (tmp_path / "ds").exists()


def _plan(tmp_path, name, undistort):
    scene = Scene(n_frames=8, distortion={"front": D_FRONT})
    rec = write_rosbag2(scene, tmp_path / name)
    m = scene.mapping()
    if undistort is not None:
        m["cameras"]["front"]["undistort"] = undistort
    (tmp_path / f"{name}.yaml").write_text(yaml.safe_dump(m))
    return plan_input(str(rec), str(tmp_path / f"{name}.yaml"), {})


def test_ros_kept_distortion_is_recorded_and_warned_once(tmp_path, caplog):
    kept = _plan(tmp_path, "kept", undistort=False)
    with caplog.at_level(logging.WARNING, logger="converters.ros.conversion"):
        specs = {c.name: c for c in _camera_specs([kept, kept])}
    front = specs["front"]
    assert (front.distortion_model, front.distortion_coeffs, front.undistorted) == ("plumb_bob", tuple(D_FRONT), False)
    assert (specs["side"].distortion_model, specs["side"].undistorted) == ("none", False)
    warned = [r.getMessage() for r in caplog.records if "kept distorted" in r.getMessage()]
    assert len(warned) == 1 and "camera front" in warned[0] and "plumb_bob" in warned[0]
    assert front.distortion_problems() == []
    undistorted = _plan(tmp_path, "undistorted", undistort=None)  # default: undistort non-zero D
    spec = _camera_specs([undistorted])[0]
    assert (spec.name, spec.distortion_model, spec.distortion_coeffs, spec.undistorted) == ("front", "none", (), True)
    with pytest.raises(GafDataError, match=r"camera front: distortion .* differs from"):
        _camera_specs([kept, undistorted])


def test_pack_unpack_and_layout_agree():
    rng = np.random.default_rng(0)
    K = rng.normal(size=(3, 3, 3))
    T = rng.normal(size=(3, 4, 4))
    vec = pack_calibration(K, T)
    assert vec.dtype == np.float32 and vec.shape == (75,)
    k, t = unpack_calibration(vec[None], 3)
    np.testing.assert_array_equal(k[0], K.astype(np.float32))
    np.testing.assert_array_equal(t[0], T.astype(np.float32))
    names = calibration_names(["a", "b", "c"])
    lay = calibration_layout(names)
    np.testing.assert_array_equal(vec[lay["b"][0]].reshape(3, 3), K[1].astype(np.float32))
    np.testing.assert_array_equal(vec[lay["c"][1]].reshape(4, 4), T[2].astype(np.float32))
    with pytest.raises(ProfileError, match="50 values per frame, expected 75"):
        unpack_calibration(np.zeros((1, 50), np.float32), 3)


def test_resize_K_is_one_formula_for_numpy_and_torch():
    import torch

    K = np.array([[100.0, 0.5, 63.5], [0.0, 90.0, 60.0], [0.0, 0.0, 1.0]])
    out = resize_K(K, (480, 640), (120, 320))
    sx, sy = 320 / 640, 120 / 480
    expect = [[100 * sx, 0.5 * sx, (63.5 + 0.5) * sx - 0.5], [0, 90 * sy, (60 + 0.5) * sy - 0.5], [0, 0, 1]]
    np.testing.assert_array_equal(out, expect)
    assert out is not K and K[0, 0] == 100.0  # a new array
    t = resize_K(torch.tensor(np.stack([K, K]), dtype=torch.float32), (480, 640), (120, 320))
    assert t.dtype == torch.float32 and tuple(t.shape) == (2, 3, 3)
    np.testing.assert_array_equal(t[1].numpy(), resize_K(K.astype(np.float32), (480, 640), (120, 320)))
