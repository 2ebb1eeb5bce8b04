"""Tests of gafmodel.gripper: OBJ loading, posing, the z-buffer rasterizer, and PyBullet agreement."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gafmodel.geometry import invert_transform, make_transform, transform_points
from gafmodel.gripper import (
    FINGER_MAX_TRAVEL,
    HAND_TO_EE_Z,
    PART_HAND,
    PART_LEFT,
    PART_RIGHT,
    composite,
    gripper_vertices_ee,
    load_gripper_mesh,
    load_obj,
    render_gripper,
)


def _K(f: float = 110.0, size: int = 128) -> torch.Tensor:
    c = (size - 1) / 2
    return torch.tensor([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])


def _look_at_T_cam_from_ee(eye_ee: torch.Tensor, up: torch.Tensor | None = None) -> torch.Tensor:
    """``T_cam_from_ee`` of an OpenCV camera at ``eye_ee`` looking at the EE origin."""
    z = -eye_ee / eye_ee.norm()
    up = torch.tensor([0.0, 0.0, 1.0]) if up is None else up
    x = torch.linalg.cross(z, up)
    if x.norm() < 1e-6:
        x = torch.linalg.cross(z, torch.tensor([1.0, 0.0, 0.0]))
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    R_ee_from_cam = torch.stack([x, y, z], dim=1)
    return invert_transform(make_transform(R_ee_from_cam, eye_ee))


def test_load_obj_parses_faces(tmp_path):
    p = tmp_path / "quad.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1/1/1 2/2/2 3/3/3 4/4/4\nf -4 -3 -2\n")
    v, f = load_obj(p)
    assert v.shape == (4, 3)
    assert f.tolist() == [[0, 1, 2], [0, 2, 3], [0, 1, 2]]
    bad = tmp_path / "empty.obj"
    bad.write_text("# nothing\n")
    with pytest.raises(ValueError, match=r"empty\.obj"):
        load_obj(bad)


def test_fingers_open_along_hand_y():
    mesh = load_gripper_mesh("collision")
    op = torch.tensor([0.0, 1.0], dtype=torch.float64)
    verts, faces, part = gripper_vertices_ee(mesh, op)
    nh = mesh.hand_verts.shape[0]
    nf = mesh.finger_verts.shape[0]
    left, right = verts[:, nh : nh + nf], verts[:, nh + nf :]
    # opening 1 moves each finger by FINGER_MAX_TRAVEL along +y / -y
    step = torch.tensor([0.0, FINGER_MAX_TRAVEL, 0.0], dtype=torch.float64)
    assert torch.allclose(left[1] - left[0], step)
    assert torch.allclose(right[1] - right[0], -step)
    # the fingers are mirror images about the hand's xz plane and their tips straddle the EE origin
    assert torch.allclose(left[1, :, 1].mean(), -right[1, :, 1].mean())
    tip_z = left[0, :, 2].max().item()
    assert 0.0 < tip_z < 0.02, "fingertips end just past the TCP (0.105 m from the hand frame)"
    assert verts[0, :nh, 2].max().item() < -HAND_TO_EE_Z + 0.07
    assert faces.shape[0] == mesh.num_faces == part.shape[0]
    assert set(part.unique().tolist()) == {PART_HAND, PART_LEFT, PART_RIGHT}


def test_mask_matches_projected_vertices():
    """Every covered pixel lies in the projected vertex hull's bbox; vertex projections land near the mask."""
    torch.manual_seed(0)
    B, C, S = 4, 3, 128
    T = torch.stack(
        [
            torch.stack(
                [
                    _look_at_T_cam_from_ee(torch.randn(3) * 0.2 + torch.tensor([0.0, 0.0, 0.45]))
                    for _ in range(C)
                ]
            )
            for _ in range(B)
        ]
    )
    K = _K().expand(B, C, 3, 3)
    op = torch.rand(B)
    r = render_gripper(T, K, S, S, op)
    assert r.mask.shape == (B, C, S, S) and r.rgb.shape == (B, C, S, S, 3)
    assert r.points_ee.shape == (B, C, S, S, 3) and r.depth.shape == (B, C, S, S)
    verts, faces, _ = gripper_vertices_ee(load_gripper_mesh(), op)
    for b in range(B):
        for c in range(C):
            p = transform_points(T[b, c], verts[b])
            uv = (p @ K[b, c].T)[:, :2] / p[:, 2:3]
            m = r.mask[b, c]
            assert m.sum() > 50
            vs, us = m.nonzero(as_tuple=True)
            assert us.min() >= uv[:, 0].min().floor() - 1 and us.max() <= uv[:, 0].max().ceil() + 1
            assert vs.min() >= uv[:, 1].min().floor() - 1 and vs.max() <= uv[:, 1].max().ceil() + 1
            # the centroid of each triangle projects onto a covered pixel (or its neighbour), except where
            # the triangle is degenerate on screen
            cen = p[faces].mean(1)
            uvc = (cen @ K[b, c].T)[:, :2] / cen[:, 2:3]
            ui = uvc[:, 0].round().long().clamp(1, S - 2)
            vi = uvc[:, 1].round().long().clamp(1, S - 2)
            dil = torch.nn.functional.max_pool2d(m[None, None].float(), 3, 1, 1)[0, 0] > 0
            assert dil[vi, ui].float().mean() > 0.97


def test_depth_and_points_are_consistent():
    torch.manual_seed(1)
    T = torch.stack(
        [
            _look_at_T_cam_from_ee(torch.tensor([0.3, -0.2, 0.3])),
            _look_at_T_cam_from_ee(torch.tensor([0.0, 0.05, -0.4])),
        ]
    )
    K = _K(100.0)
    r = render_gripper(T.double(), K.double(), 128, 128, torch.tensor(0.5, dtype=torch.float64))
    for c in range(2):
        m = r.mask[c]
        p_cam = transform_points(T[c].double(), r.points_ee[c][m])
        assert torch.allclose(p_cam[:, 2], r.depth[c][m], atol=1e-6)
        uv = (p_cam @ K.double().T)[:, :2] / p_cam[:, 2:3]
        vs, us = m.nonzero(as_tuple=True)
        assert torch.allclose(uv[:, 0], us.double(), atol=1e-5)
        assert torch.allclose(uv[:, 1], vs.double(), atol=1e-5)
    # off-gripper pixels are empty
    assert (r.rgb[~r.mask] == 0).all() and (r.part[~r.mask] == 0).all() and (r.depth[~r.mask] == 0).all()
    # composite paints exactly the mask over an image
    img = torch.full((2, 128, 128, 3), 0.5, dtype=torch.float64)
    out = composite(img, r)
    assert torch.equal(out[~r.mask], img[~r.mask]) and torch.equal(out[r.mask], r.rgb[r.mask])


def test_z_buffer_keeps_the_nearest_part_and_fingers_differ():
    # Camera on +y looking at the gripper side: the left finger (+y) hides the right one.
    T = _look_at_T_cam_from_ee(torch.tensor([0.0, 0.4, 0.0]), up=torch.tensor([1.0, 0.0, 0.0]))
    r = render_gripper(T[None], _K()[None], 128, 128, 1.0)
    parts = set(r.part[0].unique().tolist())
    assert PART_LEFT in parts and PART_RIGHT not in parts
    # Camera on -x: both fingers visible, with different colours.
    T2 = _look_at_T_cam_from_ee(torch.tensor([-0.4, 0.0, 0.0]), up=torch.tensor([0.0, 0.0, 1.0]))
    r2 = render_gripper(T2[None], _K()[None], 128, 128, 1.0)
    left = r2.rgb[0][r2.part[0] == PART_LEFT].mean(0)
    right = r2.rgb[0][r2.part[0] == PART_RIGHT].mean(0)
    assert (left - right).abs().max() > 0.3


def test_backface_culling_is_exact_for_the_closed_meshes():
    torch.manual_seed(2)
    T = torch.stack(
        [_look_at_T_cam_from_ee(torch.randn(3) * 0.3 + torch.tensor([0.0, 0.0, 0.3])) for _ in range(4)]
    )
    a = render_gripper(T, _K(), 96, 96, 0.7, cull_backfaces=True)
    b = render_gripper(T, _K(), 96, 96, 0.7, cull_backfaces=False)
    assert (a.mask == b.mask).float().mean() > 0.999
    assert (a.part == b.part).float().mean() > 0.999


def test_batch_broadcast_and_errors():
    T = _look_at_T_cam_from_ee(torch.tensor([0.0, 0.0, 0.5]))
    TB = T.expand(2, 3, 4, 4)
    r = render_gripper(TB, _K(), 64, 48, torch.tensor([0.0, 1.0]))
    assert r.mask.shape == (2, 3, 48, 64)
    assert torch.equal(r.mask[0, 0], r.mask[0, 2])
    with pytest.raises(ValueError, match="opening"):
        render_gripper(TB, _K(), 64, 48, torch.tensor([0.0, 1.0, 0.5]))
    with pytest.raises(ValueError, match="T_cam_from_ee"):
        render_gripper(T, _K(), 64, 48)


def _pybullet_segmentation(T_cam_from_world: np.ndarray, K: np.ndarray, size: int, opening: float):
    pb = pytest.importorskip("pybullet")
    import pybullet_data
    from gaf_testing import opengl_projection_from_K, opengl_view_from_T_cam_from_world

    from gafdata.geometry import pose_to_matrix

    cid = pb.connect(pb.DIRECT)
    try:
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=cid)
        robot = pb.loadURDF("franka_panda/panda.urdf", useFixedBase=True, physicsClientId=cid)
        links = {}
        for j in range(pb.getNumJoints(robot, physicsClientId=cid)):
            info = pb.getJointInfo(robot, j, physicsClientId=cid)
            links[info[12].decode()] = j
            if info[1].decode() in ("panda_finger_joint1", "panda_finger_joint2"):
                pb.resetJointState(robot, j, opening * FINGER_MAX_TRAVEL, physicsClientId=cid)
        for j, q in enumerate([0.0, -0.4, 0.0, -2.2, 0.0, 1.9, 0.8]):
            pb.resetJointState(robot, j, q, physicsClientId=cid)
        st = pb.getLinkState(robot, links["panda_hand"], computeForwardKinematics=True, physicsClientId=cid)
        T_world_from_hand = pose_to_matrix(np.array(st[4]), np.array(st[5]))
        V = opengl_view_from_T_cam_from_world(T_cam_from_world)
        P = opengl_projection_from_K(K, size, size, 0.01, 10.0)
        _, _, _, _, seg = pb.getCameraImage(
            size,
            size,
            viewMatrix=V.T.reshape(-1).tolist(),
            projectionMatrix=P.T.reshape(-1).tolist(),
            renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
            physicsClientId=cid,
        )
        seg = np.asarray(seg).reshape(size, size)
        link = (seg >> 24) - 1
        part = np.zeros_like(seg)
        part[(seg & 0xFFFFFF) == robot] = -1  # other robot links
        names = (
            ("panda_hand", PART_HAND),
            ("panda_leftfinger", PART_LEFT),
            ("panda_rightfinger", PART_RIGHT),
        )
        for name, pid in names:
            part[((seg & 0xFFFFFF) == robot) & (link == links[name])] = pid
        return T_world_from_hand, part
    finally:
        pb.disconnect(cid)


@pytest.mark.parametrize("mesh,min_iou", [("visual", 0.9), ("collision", 0.75)])
def test_agrees_with_pybullet_segmentation(mesh, min_iou):
    """Our render of the hand at PyBullet's own ``panda_hand`` pose matches its segmentation mask."""
    size, opening = 128, 0.6
    K = _K(140.0, size).double().numpy()
    # camera below and in front of the hand, looking up at the fingers (the arm stays behind the hand)
    eye, target = np.array([0.85, 0.25, 0.05]), np.array([0.5, 0.0, 0.45])
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T_world_from_cam = np.eye(4)
    T_world_from_cam[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T_world_from_cam[:3, 3] = eye
    T_cam_from_world = np.linalg.inv(T_world_from_cam)
    T_world_from_hand, pb_part = _pybullet_segmentation(T_cam_from_world, K, size, opening)
    T_hand_from_ee = np.eye(4)
    T_hand_from_ee[2, 3] = HAND_TO_EE_Z
    T_cam_from_ee = torch.from_numpy(T_cam_from_world @ T_world_from_hand @ T_hand_from_ee)
    r = render_gripper(T_cam_from_ee[None], torch.from_numpy(K)[None], size, size, opening, mesh=mesh)
    ours = r.mask[0].numpy()
    theirs = pb_part > 0
    assert theirs.sum() > 200, "the hand must be in view for this test to mean anything"
    visible = pb_part >= 0  # ignore pixels where another robot link is in front in PyBullet's image
    inter = (ours & theirs & visible).sum()
    union = ((ours | theirs) & visible).sum()
    assert inter / union > min_iou
    # part labels agree where both see the gripper
    both = ours & theirs
    agree = (r.part[0].numpy()[both] == pb_part[both]).mean()
    assert agree > 0.9
    assert math.isfinite(float(r.points_ee[0][r.mask[0]].abs().max()))
