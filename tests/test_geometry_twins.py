"""Each numpy function against its torch twin, op by op, on random and edge inputs.

The numpy side is :mod:`gafdata.geometry` and the profile's pose8 helpers (:mod:`gafdata.profile`), the
torch side :mod:`gafmodel.geometry`; the profile's calibration unpacking and ``K`` resizing take both
kinds of array and are held numpy against torch too. The one deliberate difference (a zero quaternion,
norm below ``QUAT_EPS``, raises in numpy and stays finite in torch) has its own test; a quaternion
just above it (``near_zero``) normalises alike.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import torch

from gafdata import geometry as npg
from gafdata import profile
from gafmodel import geometry as tg

ATOL = 1e-10


def _quats(rng: np.random.Generator, n: int = 16) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _rotvecs(rng: np.random.Generator, n: int = 16, max_angle: float = 3.0) -> np.ndarray:
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return axis * rng.uniform(0.0, max_angle, size=(n, 1))


def _transforms(rng: np.random.Generator, n: int = 16) -> np.ndarray:
    return npg.pose_to_matrix(rng.normal(size=(n, 3)), _quats(rng, n))


def _turn(q: np.ndarray, angle: float, rng: np.random.Generator) -> np.ndarray:
    """``q`` turned by ``angle`` (rad) about a random axis."""
    axis = rng.normal(size=3)
    dq = np.concatenate([axis / np.linalg.norm(axis) * np.sin(angle / 2), [np.cos(angle / 2)]])
    return npg.quat_multiply(dq, q)


IDENTITY_Q = np.array([[0.0, 0.0, 0.0, 1.0]])
#: Rotations by pi about x, y, z and a diagonal axis (w = 0: the quaternion sign is a convention).
HALF_TURNS = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0.5, 0.5, np.sqrt(0.5), 0]])


def _slerp_cases(rng: np.random.Generator) -> dict[str, tuple[Any, ...]]:
    q0 = _quats(rng, 8)
    f = rng.uniform(size=8)
    return {
        "random": (q0, _quats(rng, 8), f),
        "identical": (q0, q0.copy(), f),
        "antipodal": (q0, -q0, f),  # the same rotation, opposite hemisphere
        "half_turn_apart": (q0, npg.quat_multiply(HALF_TURNS[[0, 1, 2, 3, 0, 1, 2, 3]], q0), f),
        "tiny_1e-9": (q0, np.stack([_turn(q, 1e-9, rng) for q in q0]), f),
        "tiny_1e-7": (q0, np.stack([_turn(q, 1e-7, rng) for q in q0]), f),
        "tiny_1e-5": (q0, np.stack([_turn(q, 1e-5, rng) for q in q0]), f),
        "ends": (q0[:2], _quats(rng, 2), np.array([0.0, 1.0])),
    }


def _cases(rng: np.random.Generator) -> dict[str, dict[str, tuple[Any, ...]]]:
    """Per twin name, named argument tuples (numpy arrays; turned into float64 tensors for torch)."""
    T = _transforms(rng)
    rotvec_edges = np.array([[0.0, 0, 0], [1e-13, 0, 0], [0, 1e-10, 0], [0, 0, 1e-7], [1e-5, -1e-5, 0]])
    return {
        "normalize_quat": {
            "random": (rng.normal(size=(16, 4)),),
            "unit": (_quats(rng),),
            "near_zero": (rng.normal(size=(4, 4)) * 1e-9,),
            "identity": (IDENTITY_Q,),
        },
        "quat_to_matrix": {
            "random": (_quats(rng),),
            "unnormalised": (rng.normal(size=(16, 4)) * 3.0,),
            "near_zero": (rng.normal(size=(4, 4)) * 1e-9,),
            "identity": (IDENTITY_Q,),
            "half_turns": (HALF_TURNS,),
        },
        "matrix_to_quat": {
            "random": (npg.quat_to_matrix(_quats(rng)),),
            "identity": (np.eye(3)[None],),
            "half_turns": (npg.quat_to_matrix(HALF_TURNS),),
            "near_half_turn": (npg.rotvec_to_matrix(_near_pi(rng)),),
            "tiny": (npg.rotvec_to_matrix(rotvec_edges),),
        },
        "quat_multiply": {
            "random": (rng.normal(size=(16, 4)), rng.normal(size=(16, 4))),
            "broadcast": (rng.normal(size=(1, 4)), rng.normal(size=(16, 4))),
            "identity": (IDENTITY_Q, _quats(rng)),
        },
        "quat_slerp": _slerp_cases(rng),
        "rotvec_to_matrix": {
            "random": (_rotvecs(rng),),
            "edges": (rotvec_edges,),
            "near_pi": (_near_pi(rng),),
        },
        "matrix_to_rotvec": {
            "random": (npg.rotvec_to_matrix(_rotvecs(rng)),),
            "identity": (np.eye(3)[None],),
            "tiny": (npg.rotvec_to_matrix(rotvec_edges),),
        },
        "make_transform": {
            "random": (npg.quat_to_matrix(_quats(rng)), rng.normal(size=(16, 3))),
            "broadcast": (npg.quat_to_matrix(_quats(rng, 1))[0], rng.normal(size=(16, 3))),
        },
        "pose_to_matrix": {"random": (rng.normal(size=(16, 3)), _quats(rng))},
        "matrix_to_pose": {"random": (T,), "identity": (np.eye(4)[None],)},
        "invert_transform": {"random": (T,), "identity": (np.eye(4)[None],)},
        "transform_points": {"random": (T, rng.normal(size=(16, 5, 3))), "shared": (T[0], rng.normal(size=(7, 3)))},
        "pose8_to_matrix": {"random": (_pose8(rng),)},
        "pose8_from_matrix": {"random": (T, rng.uniform(size=16)), "identity": (np.eye(4)[None], np.ones(1))},
    }


def _near_pi(rng: np.random.Generator, n: int = 8) -> np.ndarray:
    """Rotation vectors of angle pi - 1e-6 (rad) about random axes."""
    axis = rng.normal(size=(n, 3))
    return axis / np.linalg.norm(axis, axis=-1, keepdims=True) * (np.pi - 1e-6)


def _pose8(rng: np.random.Generator, n: int = 16) -> np.ndarray:
    return np.concatenate([rng.normal(size=(n, 3)), _quats(rng, n), rng.uniform(size=(n, 1))], axis=1)


#: Twin name -> (numpy function, torch function).
TWINS: dict[str, tuple[Callable[..., Any], Callable[..., Any]]] = {
    name: (getattr(npg, name), getattr(tg, name))
    for name in (
        "normalize_quat",
        "quat_to_matrix",
        "matrix_to_quat",
        "quat_multiply",
        "quat_slerp",
        "rotvec_to_matrix",
        "matrix_to_rotvec",
        "make_transform",
        "pose_to_matrix",
        "matrix_to_pose",
        "invert_transform",
        "transform_points",
    )
}
TWINS["pose8_to_matrix"] = (profile.pose8_to_matrix, tg.pose8_to_matrix)
TWINS["pose8_from_matrix"] = (profile.pose8_from_matrix, tg.pose8_from_matrix)

CASE_IDS = [(name, case) for name, cases in _cases(np.random.default_rng(0)).items() for case in cases]


def _as_numpy(x: Any) -> Any:
    if isinstance(x, tuple):
        return tuple(_as_numpy(v) for v in x)
    return x.detach().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def _same_rotation_sign(name: str, case: str, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """For half turns (w = 0) a quaternion and its negation are both ``w >= 0``: compare up to sign."""
    if name == "matrix_to_quat" and case == "half_turns":
        return np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -b, b)
    return b


def test_every_shared_name_is_a_twin():
    """A function both geometry modules define is held here (new twins get a case)."""
    shared = {n for n in dir(npg) if callable(getattr(npg, n)) and not n.startswith("_") and hasattr(tg, n)}
    shared -= {"annotations"}
    assert shared <= set(TWINS), sorted(shared - set(TWINS))
    assert set(TWINS) == {name for name, _ in CASE_IDS}


def test_shared_thresholds():
    assert tg.QUAT_EPS == npg.QUAT_EPS and tg.SLERP_EPS == npg.SLERP_EPS


@pytest.mark.parametrize(("name", "case"), CASE_IDS, ids=[f"{n}-{c}" for n, c in CASE_IDS])
def test_numpy_and_torch_twins_agree(name: str, case: str):
    args = _cases(np.random.default_rng(0))[name][case]
    np_fn, torch_fn = TWINS[name]
    expected = np_fn(*args)
    got = torch_fn(*(torch.as_tensor(np.asarray(a, dtype=np.float64)) for a in args))
    expected, got = _as_numpy(expected), _as_numpy(got)
    if not isinstance(expected, tuple):
        expected, got = (expected,), (got,)
    assert len(expected) == len(got)
    for e, g in zip(expected, got, strict=True):
        assert e.shape == g.shape
        atol = 1e-6 if e.dtype == np.float32 else ATOL
        np.testing.assert_allclose(_same_rotation_sign(name, case, e, g), e, atol=atol, rtol=0)


def test_zero_quaternion():
    """The deliberate difference: numpy refuses a zero quaternion; torch stays finite (no device sync)."""
    with pytest.raises(ValueError, match="zero-length quaternion"):
        npg.normalize_quat(np.zeros((2, 4)))
    out = tg.normalize_quat(torch.zeros(2, 4, dtype=torch.float64))
    assert torch.all(out == 0)
    small = np.full((1, 4), 1e-13)  # below QUAT_EPS: zero for both
    with pytest.raises(ValueError):
        npg.normalize_quat(small)
    assert torch.allclose(tg.normalize_quat(torch.from_numpy(small)), torch.from_numpy(small) / tg.QUAT_EPS)


# ── the profile's functions that take numpy arrays and torch tensors alike ──────────────────────────
CAMERAS = ["front_left", "wrist", "novel_0"]


def _calibration(rng: np.random.Generator, frames: int = 5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    K = np.tile(npg.intrinsics(100.0, 90.0, 63.5, 60.0, skew=0.25), (frames, len(CAMERAS), 1, 1))
    K[..., :2, :] *= rng.uniform(0.5, 2.0, size=(frames, len(CAMERAS), 1, 1))
    K[..., 2, :] = [0.0, 0.0, 1.0]
    T = npg.pose_to_matrix(
        rng.normal(size=(frames, len(CAMERAS), 3)), _quats(rng, frames * len(CAMERAS)).reshape(frames, len(CAMERAS), 4)
    )
    calib = np.stack([profile.pack_calibration(K[i], T[i]) for i in range(frames)])
    return calib, K, T


def test_pack_unpack_numpy_and_torch():
    calib, K, T = _calibration(np.random.default_rng(2))
    for arr in (calib, torch.from_numpy(calib)):
        K2, T2 = profile.unpack_calibration(arr, len(CAMERAS))
        assert type(K2) is type(arr) and K2.dtype == arr.dtype
        np.testing.assert_allclose(_as_numpy(K2), K.astype(np.float32), rtol=0, atol=0)
        np.testing.assert_allclose(_as_numpy(T2), T.astype(np.float32), rtol=0, atol=0)


def test_unpack_by_name_numpy_and_torch():
    """By element names: any order of the vector's elements and any subset of its cameras."""
    calib, K, T = _calibration(np.random.default_rng(3))
    names = profile.calibration_names(CAMERAS)
    order = np.random.default_rng(4).permutation(len(names))
    shuffled, shuffled_names = calib[:, order], [names[i] for i in order]
    layout = profile.calibration_layout(shuffled_names)
    want = ["wrist", "front_left"]
    idx = [CAMERAS.index(c) for c in want]
    for arr in (shuffled, torch.from_numpy(shuffled)):
        K2, T2 = profile.unpack_calibration_by_name(arr, layout, want)
        assert type(K2) is type(arr)
        np.testing.assert_array_equal(_as_numpy(K2), K[:, idx].astype(np.float32))
        np.testing.assert_array_equal(_as_numpy(T2), T[:, idx].astype(np.float32))


@pytest.mark.parametrize(
    ("in_hw", "out_hw"), [((120, 128), (60, 64)), ((480, 640), (224, 224)), ((100, 100), (100, 100))]
)
def test_resize_K_numpy_and_torch(in_hw: tuple[int, int], out_hw: tuple[int, int]):
    _, K, _ = _calibration(np.random.default_rng(5))
    got_np = profile.resize_K(K, in_hw, out_hw)
    got_t = profile.resize_K(torch.from_numpy(K), in_hw, out_hw)
    assert isinstance(got_t, torch.Tensor) and got_t.dtype == torch.float64
    np.testing.assert_allclose(got_t.numpy(), got_np, rtol=0, atol=1e-12)
    if in_hw == out_hw:
        np.testing.assert_allclose(got_np, K, rtol=0, atol=1e-12)


def test_split_pose8_numpy_and_torch():
    pose = _pose8(np.random.default_rng(6))
    for arr in (pose, torch.from_numpy(pose)):
        position, quat, opening = profile.split_pose8(arr)
        np.testing.assert_array_equal(_as_numpy(position), pose[:, :3])
        np.testing.assert_array_equal(_as_numpy(quat), pose[:, 3:7])
        np.testing.assert_array_equal(_as_numpy(opening), pose[:, 7])
    T, opening = profile.pose8_to_matrix(pose)
    np.testing.assert_allclose(
        profile.pose8_from_matrix(T, opening), pose.astype(np.float32) * _w_sign(pose), atol=1e-6
    )


def _w_sign(pose: np.ndarray) -> np.ndarray:
    """The pose8 round trip returns the quaternion with ``w >= 0``: flip the others to compare."""
    sign = np.where(pose[:, 6:7] < 0, -1.0, 1.0)
    return np.concatenate([np.ones((len(pose), 3)), np.repeat(sign, 4, axis=1), np.ones((len(pose), 1))], axis=1)
