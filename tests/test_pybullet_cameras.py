"""The camera rig's K and T_cam_from_world: known 3D points land where PyBullet renders them."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
from gaf_testing import opengl_projection_from_K

from gafdata.geometry import is_rigid, project_points
from gafsim.cameras import CameraConfig, default_rig, render
from gafsim.opengl import K_from_opengl_projection
from gafsim.sim import TaskSim


def _marker(bc, radius: float = 0.012) -> int:
    vis = bc.createVisualShape(p.GEOM_SPHERE, radius=radius, rgbaColor=[1, 0, 1, 1])
    return bc.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, basePosition=[0, 0, -5])


def _centroid(bc, cam: CameraConfig, uid: int, T_link=None) -> np.ndarray | None:
    V, P = cam.view_gl(T_link), cam.projection_gl()
    _, _, _, _, seg = bc.getCameraImage(
        cam.width, cam.height, V.T.reshape(-1).tolist(), P.T.reshape(-1).tolist(), renderer=p.ER_TINY_RENDERER
    )
    seg = np.asarray(seg).reshape(cam.height, cam.width)
    vs, us = np.nonzero(seg == uid)
    if len(us) < 4:
        return None
    return np.array([us.mean(), vs.mean()])


@pytest.fixture(scope="module")
def sim():
    s = TaskSim("push_button", seed=0)
    yield s
    s.close()


def _check_points(sim, cam: CameraConfig, points: np.ndarray, T_link=None) -> int:
    """Render a marker at each point in an empty world (no occluders) and compare with the projection."""
    from gafsim.scene import connect, disconnect

    bc = connect()
    uid = _marker(bc)
    K = cam.K()
    T = cam.T_cam_from_world(T_link)
    assert is_rigid(T)
    checked = 0
    diffs: list[np.ndarray] = []
    for pt in points:
        bc.resetBasePositionAndOrientation(uid, pt.tolist(), [0, 0, 0, 1])
        got = _centroid(bc, cam, uid, T_link)
        uv, z = project_points(K, T, pt[None])
        m = 4.0  # whole marker inside the image
        inside = z[0] > 0 and m < uv[0, 0] < cam.width - 1 - m and m < uv[0, 1] < cam.height - 1 - m
        if not inside:
            continue
        if got is None:  # too far away to cover enough pixels for a centroid
            continue
        assert z[0] > 0
        # A few rendered pixels: the centroid of one marker is within a pixel of its true centre ...
        np.testing.assert_allclose(got, uv[0], atol=0.75, err_msg=f"{cam.name}: point {pt}")
        diffs.append(got - uv[0])
        checked += 1
    disconnect(bc)
    # ... and over many markers the discretisation averages out: no systematic (half-pixel) shift.
    if checked:
        mean = np.mean(diffs, axis=0)
        assert np.all(np.abs(mean) < 0.2), f"{cam.name}: mean pixel offset {mean}"
    return checked


def test_static_and_novel_cameras_project_points_where_they_are_rendered(sim):
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0.3, 0.8, 24), rng.uniform(-0.3, 0.3, 24), rng.uniform(0.0, 0.35, 24)])
    for cam in default_rig():
        if cam.attach_link is None:
            assert _check_points(sim, cam, pts) >= 10, cam.name


def test_wrist_camera_projects_points_where_they_are_rendered(sim):
    cam = next(c for c in default_rig() if c.role == "wrist")
    T_hand = sim.panda.T_world_from_link(sim.panda.hand_link)
    # Points in front of the hand, along its z axis (the fingers' direction), converted to the world.
    rng = np.random.default_rng(1)
    p_hand = np.column_stack(
        [rng.uniform(-0.08, 0.08, 24), rng.uniform(-0.08, 0.08, 24), rng.uniform(0.15, 0.35, 24)]
    )
    pts = p_hand @ T_hand[:3, :3].T + T_hand[:3, 3]
    assert _check_points(sim, cam, pts, T_hand) >= 10


def test_non_square_image_and_off_centre_projection(sim):
    cam = CameraConfig("odd", "static", (1.1, 0.3, 0.5), (0.5, 0.0, 0.1), fov_deg=40.0, width=96, height=64)
    rng = np.random.default_rng(2)
    pts = np.column_stack(
        [rng.uniform(0.35, 0.7, 24), rng.uniform(-0.2, 0.2, 24), rng.uniform(0.0, 0.25, 24)]
    )
    assert _check_points(sim, cam, pts) >= 10


def test_K_roundtrips_through_the_opengl_projection():
    cam = default_rig()[0]
    P = cam.projection_gl()
    K = K_from_opengl_projection(P, cam.width, cam.height)
    assert K[0, 0] > 0 and K[1, 1] > 0 and abs(K[0, 1]) < 1e-9
    np.testing.assert_allclose(K[:2, 2], [(cam.width - 1) / 2, (cam.height - 1) / 2])
    np.testing.assert_allclose(
        opengl_projection_from_K(K, cam.width, cam.height, cam.near, cam.far), P, atol=1e-6
    )
    K_tiny = K_from_opengl_projection(P, cam.width, cam.height, renderer="tiny")
    np.testing.assert_allclose(K_tiny[:2, 2] - K[:2, 2], [0.5, -0.5])
    np.testing.assert_allclose(
        opengl_projection_from_K(K_tiny, cam.width, cam.height, cam.near, cam.far, renderer="tiny"),
        P,
        atol=1e-6,
    )
    np.testing.assert_allclose(cam.K(), K_tiny)


def test_render_returns_calibration_and_gripper_masks(sim):
    out = render(sim.bc, default_rig(), sim.panda)
    assert list(out) == ["front_left", "front_right", "wrist", "novel_0", "novel_1", "novel_2", "novel_3"]
    rig = {c.name: c for c in default_rig()}
    T_hand = sim.panda.T_world_from_link(sim.panda.hand_link)
    for name, e in out.items():
        assert e["image"].shape == (128, 128, 3) and e["image"].dtype == np.uint8
        assert e["mask"].shape == (128, 128) and e["mask"].dtype == bool
        assert is_rigid(e["T_cam_from_world"])
        np.testing.assert_allclose(e["K"], rig[name].K())
        T_link = T_hand if rig[name].attach_link else None
        np.testing.assert_allclose(e["T_cam_from_world"], rig[name].T_cam_from_world(T_link), atol=1e-9)
    # OpenCV axes: the camera looks along +z at its target, and world up points to image up (-y).
    T = out["front_left"]["T_cam_from_world"]
    p_target = T[:3, :3] @ np.asarray(rig["front_left"].target) + T[:3, 3]
    assert p_target[2] > 0 and abs(p_target[0]) < 1e-6 and abs(p_target[1]) < 1e-6  # float32 matrices
    assert (T[:3, :3] @ [0.0, 0.0, 1.0])[1] < 0
    # The fingers are in the wrist image and the hand is visible from the front cameras.
    assert out["wrist"]["mask"].sum() > 50
    assert out["front_left"]["mask"].sum() > 5 and out["front_right"]["mask"].sum() > 5
    # The robot mask holds the gripper's pixels and, from the front, the arm's links besides.
    for name in ("front_left", "front_right"):
        grip, robot = out[name]["mask"], out[name]["robot_mask"]
        assert robot.dtype == bool and not (grip & ~robot).any() and (robot & ~grip).sum() > grip.sum()
    # Gripper mask pixels project near the projected TCP in a static view.
    cam = out["front_left"]
    uv, _ = project_points(cam["K"], cam["T_cam_from_world"], sim.state()[None, :3])
    vs, us = np.nonzero(cam["mask"])
    assert np.min(np.hypot(us - uv[0, 0], vs - uv[0, 1])) < 6
