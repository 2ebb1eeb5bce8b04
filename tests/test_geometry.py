"""The one camera/rotation convention module (gafdata.geometry)."""

from __future__ import annotations

import numpy as np
import pytest

from gafdata import geometry as g


def random_quats(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_quat_matrix_round_trip():
    q = random_quats(200)
    R = g.quat_to_matrix(q)
    assert np.allclose(np.einsum("nji,njk->nik", R, R), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)
    q2 = g.matrix_to_quat(R)
    assert np.allclose(np.abs(np.sum(q * q2, axis=1)), 1.0, atol=1e-10)
    assert np.all(q2[:, 3] >= 0)


def test_quat_order_is_xyzw():
    # 90 degrees about z: x axis goes to y axis.
    q = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    assert np.allclose(g.quat_to_matrix(q) @ [1, 0, 0], [0, 1, 0])


def test_multiply_matches_matrices():
    a, b = random_quats(50, 1), random_quats(50, 2)
    assert np.allclose(g.quat_to_matrix(g.quat_multiply(a, b)), g.quat_to_matrix(a) @ g.quat_to_matrix(b))


def test_slerp_ends_and_midpoint():
    a, b = random_quats(20, 3), random_quats(20, 4)
    assert np.allclose(np.abs(np.sum(g.quat_slerp(a, b, 0.0) * a, 1)), 1)
    assert np.allclose(np.abs(np.sum(g.quat_slerp(a, b, 1.0) * b, 1)), 1)
    m = g.quat_slerp(a, b, 0.5)
    # The midpoint is equally far (in angle) from both ends.
    da = np.abs(np.sum(m * a, 1))
    db = np.abs(np.sum(m * b, 1))
    assert np.allclose(da, db, atol=1e-9)


def test_rotvec_round_trip():
    r = np.random.default_rng(5).normal(size=(100, 3))
    r *= (np.random.default_rng(6).uniform(0, np.pi - 1e-3, 100) / np.linalg.norm(r, axis=1))[:, None]
    assert np.allclose(g.matrix_to_rotvec(g.rotvec_to_matrix(r)), r, atol=1e-9)
    assert np.allclose(g.rotvec_to_matrix(np.zeros(3)), np.eye(3))


def test_invert_and_transform_points():
    T = g.pose_to_matrix(np.array([0.1, -0.2, 0.3]), random_quats(1, 7)[0])
    p = np.random.default_rng(8).normal(size=(10, 3))
    assert np.allclose(g.transform_points(g.invert_transform(T), g.transform_points(T, p)), p)
    assert g.is_rigid(T) and not g.is_rigid(T * 1.1)


def test_opengl_round_trip_and_projection():
    """A point projected with the OpenGL pipeline lands where K and T_cam_from_world put it."""
    from gaf_testing import opengl_projection_from_K, opengl_view_from_T_cam_from_world

    from gafsim import opengl as gl

    W, H = 160, 120
    K = g.intrinsics(150.0, 150.0, 79.5, 59.5)
    P = opengl_projection_from_K(K, W, H, near=0.01, far=10.0)
    assert np.allclose(gl.K_from_opengl_projection(P, W, H), K)
    T = g.pose_to_matrix([0.2, 0.1, 1.5], random_quats(1, 9)[0])
    V = opengl_view_from_T_cam_from_world(T)
    assert np.allclose(gl.T_cam_from_world_from_opengl_view(V), T)
    # Points in front of the camera.
    p_cam = np.array([[0.1, -0.05, 1.0], [-0.3, 0.2, 2.0], [0.0, 0.0, 0.5]])
    p_world = g.transform_points(g.invert_transform(T), p_cam)
    uv, z = g.project_points(K, T, p_world)
    clip = (P @ V @ np.c_[p_world, np.ones(3)].T).T
    ndc = clip[:, :3] / clip[:, 3:]
    # Window coordinates: pixel edges at 0..W, y up; our pixel centres at integers, rows from the top.
    u = (ndc[:, 0] + 1) * W / 2 - 0.5
    v = (1 - ndc[:, 1]) * H / 2 - 0.5
    assert np.allclose(uv, np.c_[u, v]) and np.allclose(z, p_cam[:, 2])


def test_normalize_rejects_zero():
    with pytest.raises(ValueError):
        g.normalize_quat([0, 0, 0, 0])
