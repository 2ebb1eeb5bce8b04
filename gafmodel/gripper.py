"""The Franka Panda hand and fingers as a triangle mesh, and a batched pure-torch z-buffer rasterizer.

Meshes come from ``pybullet_data/franka_panda/meshes/{collision,visual}/{hand,finger}.obj`` (parsed here,
no mesh library) and are posed as in ``panda.urdf``:

- ``panda_hand``: the hand mesh in the hand link frame.
- ``panda_leftfinger``: the finger mesh at ``(0, +d, 0.0584)`` in the hand frame.
- ``panda_rightfinger``: the finger mesh rotated by pi about z, at ``(0, -d, 0.0584)``.

with ``d = opening * 0.04`` m (each prismatic finger joint ranges over [0, 0.04] m, so ``opening`` in
[0, 1] is the fraction of the full 0.08 m stroke).

End-effector (EE) frame: the hand frame translated by ``HAND_TO_EE_Z = 0.105`` m along the hand's +z
axis, same orientation (``panda_grasptarget`` in panda.urdf: the TCP between the fingertips). This is the
frame of the dataset's ``state``/``action`` poses written by ``converters/pybullet`` (its
``EE_LINK_NAME``); :func:`T_hand_from_ee` is the constant transform. Axes: z points from the wrist out
between the fingers, y along the finger stroke (left finger on +y), x completes the right-handed frame.

Cameras follow ``docs/architecture.md``: OpenCV axes, pixel intrinsics ``K`` with pixel centres at
integer coordinates.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

HAND_TO_EE_Z = 0.105
"""Distance (m) from the ``panda_hand`` link frame to the EE/TCP frame along the hand's +z axis."""
FINGER_JOINT_Z = 0.0584
"""Height (m) of both finger joints above the hand frame (panda.urdf)."""
FINGER_MAX_TRAVEL = 0.04
"""Travel (m) of each finger at ``opening = 1`` (panda.urdf joint limit)."""
NEAR_PLANE = 0.01
"""Triangles with a vertex closer than this (m, camera z) are culled."""
MESH_KINDS = ("collision", "visual")
"""The pybullet_data mesh sets :func:`load_gripper_mesh` reads."""

PART_NONE, PART_HAND, PART_LEFT, PART_RIGHT = 0, 1, 2, 3
PART_COLORS = torch.tensor([[0.0, 0.0, 0.0], [0.85, 0.85, 0.85], [0.95, 0.25, 0.15], [0.15, 0.35, 0.95]])
"""RGB in [0, 1] per part id (none, hand, left finger, right finger): the fingers are coloured apart."""

_TRI_BITS = 16
_SMALL_BOX = 4  # bboxes up to this side (px) share one bucket
_DEPTH_SCALE = float(2**22)  # depth quantisation for the z-buffer key: ~0.24 um


def T_hand_from_ee() -> Tensor:
    """The constant ``T_hand_from_ee`` (4, 4) float64."""
    T = torch.eye(4, dtype=torch.float64)
    T[2, 3] = HAND_TO_EE_Z
    return T


def pybullet_meshes_dir() -> Path:
    """``pybullet_data/franka_panda/meshes`` of the installed pybullet."""
    try:
        import pybullet_data
    except ImportError as e:  # pragma: no cover - pybullet is a dependency
        raise RuntimeError("pybullet_data is missing: `pip install pybullet` ships the Panda meshes") from e
    return Path(pybullet_data.getDataPath()) / "franka_panda" / "meshes"


def load_obj(path: str | Path) -> tuple[Tensor, Tensor]:
    """Vertices ``(V, 3)`` float64 (m) and triangles ``(F, 3)`` int64 of a Wavefront OBJ file.

    Reads ``v`` and ``f`` records only; polygons are fan-triangulated, ``v/vt/vn`` and negative
    (relative) indices are handled.
    """
    path = Path(path)
    verts: list[list[float]] = []
    faces: list[list[int]] = []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            idx = []
            for tok in line.split()[1:]:
                i = int(tok.split("/")[0])
                idx.append(i - 1 if i > 0 else len(verts) + i)
            for k in range(1, len(idx) - 1):
                faces.append([idx[0], idx[k], idx[k + 1]])
    if not verts or not faces:
        raise ValueError(f"{path}: no vertices or faces found; expected a Wavefront OBJ mesh")
    return torch.tensor(verts, dtype=torch.float64), torch.tensor(faces, dtype=torch.int64)


@dataclass(frozen=True)
class GripperMesh:
    """The three parts of the Panda gripper in their own link frames (float64, m).

    Attributes:
        hand_verts, hand_faces: ``(Vh, 3)``, ``(Fh, 3)`` in the hand frame.
        finger_verts, finger_faces: ``(Vf, 3)``, ``(Ff, 3)`` of the left finger in its link frame (the
            right finger is the same mesh rotated by pi about z).
    """

    hand_verts: Tensor
    hand_faces: Tensor
    finger_verts: Tensor
    finger_faces: Tensor

    @property
    def num_faces(self) -> int:
        """Triangles of the whole gripper (hand + two fingers)."""
        return int(self.hand_faces.shape[0] + 2 * self.finger_faces.shape[0])


@functools.cache
def load_gripper_mesh(kind: str = "collision") -> GripperMesh:
    """The Panda hand and finger meshes from pybullet_data; ``kind`` is ``collision`` (264 triangles, fast)
    or ``visual`` (8.3k triangles, detailed)."""
    if kind not in MESH_KINDS:
        raise ValueError(f"mesh kind must be 'collision' or 'visual', got {kind!r}")
    root = pybullet_meshes_dir() / kind
    hv, hf = load_obj(root / "hand.obj")
    fv, ff = load_obj(root / "finger.obj")
    return GripperMesh(hv, hf, fv, ff)


def gripper_vertices_ee(mesh: GripperMesh, opening: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """All gripper vertices posed in the EE frame for each opening.

    Args:
        mesh: the part meshes.
        opening: ``(...)`` in [0, 1] (fraction of the full stroke).

    Returns:
        ``verts_ee (..., V, 3)`` (m, dtype of ``opening``), ``faces (F, 3)`` int64 into V, ``part (F,)``
        int64 part id (1 hand, 2 left finger, 3 right finger) of every triangle.
    """
    dtype, device = opening.dtype, opening.device
    hv = mesh.hand_verts.to(device, dtype)
    fv = mesh.finger_verts.to(device, dtype)
    d = opening.clamp(0.0, 1.0)[..., None] * FINGER_MAX_TRAVEL  # (..., 1)
    batch = opening.shape
    zero = torch.zeros_like(d)
    z_joint = torch.full_like(d, FINGER_JOINT_Z)
    left_off = torch.cat([zero, d, z_joint], -1)[..., None, :]  # (..., 1, 3)
    right_off = torch.cat([zero, -d, z_joint], -1)[..., None, :]
    fv_right = fv * torch.tensor([-1.0, -1.0, 1.0], dtype=dtype, device=device)  # Rz(pi)
    verts_hand = torch.cat(
        [hv.expand(*batch, *hv.shape), fv + left_off, fv_right + right_off], dim=-2
    )  # (..., V, 3) in the hand frame
    verts_ee = verts_hand - torch.tensor([0.0, 0.0, HAND_TO_EE_Z], dtype=dtype, device=device)
    nh, nf = hv.shape[0], fv.shape[0]
    faces = torch.cat([mesh.hand_faces, mesh.finger_faces + nh, mesh.finger_faces + nh + nf], 0).to(device)
    part = torch.cat(
        [
            torch.full((mesh.hand_faces.shape[0],), PART_HAND),
            torch.full((mesh.finger_faces.shape[0],), PART_LEFT),
            torch.full((mesh.finger_faces.shape[0],), PART_RIGHT),
        ]
    ).to(device)
    return verts_ee, faces, part


@dataclass
class GripperRender:
    """Renders of the gripper; leading shape ``(..., C)`` as given to :func:`render_gripper`.

    Attributes:
        rgb: ``(..., C, H, W, 3)`` float in [0, 1], part colour with simple view-dependent shading, 0 off
            the gripper.
        mask: ``(..., C, H, W)`` bool, pixels covered by the gripper.
        depth: ``(..., C, H, W)`` camera z (m) of the nearest surface, 0 off the gripper.
        part: ``(..., C, H, W)`` int64, 0 none, 1 hand, 2 left finger, 3 right finger.
        points_ee: ``(..., C, H, W, 3)`` the 3D surface point under each pixel centre in the EE frame
            (m), 0 off the gripper.
    """

    rgb: Tensor
    mask: Tensor
    depth: Tensor
    part: Tensor
    points_ee: Tensor


@torch.no_grad()
def render_gripper(
    T_cam_from_ee: Tensor,
    K: Tensor,
    width: int,
    height: int,
    opening: Tensor | float = 1.0,
    mesh: str | GripperMesh = "collision",
    cull_backfaces: bool = True,
) -> GripperRender:
    """Rasterize the Panda gripper at end-effector poses into pinhole cameras (z-buffer, no anti-aliasing).

    Args:
        T_cam_from_ee: ``(B, C, 4, 4)`` or ``(C, 4, 4)`` EE frame -> camera (OpenCV axes).
        K: ``(..., C, 3, 3)`` pixel intrinsics, broadcast against ``T_cam_from_ee``'s leading shape.
        width, height: image size (px).
        opening: ``(B,)`` (or a float / 0-d tensor) finger opening in [0, 1], one per batch element.
        mesh: ``"collision"`` (fast), ``"visual"`` or a :class:`GripperMesh`.
        cull_backfaces: skip triangles facing away from the camera (exact for the closed, outward-wound
            pybullet meshes; halves the work).

    Returns:
        :class:`GripperRender` with leading shape ``T_cam_from_ee.shape[:-2]``. A pixel is covered when its
        centre lies inside a projected triangle; the nearest triangle wins.

    Stages: :func:`_check_inputs`, :func:`_camera_triangles` (pose and project), :func:`_triangle_setup`
    (edge functions, bboxes, culling), :func:`_zbuffer` (nearest triangle per pixel) and :func:`_shade`
    (exact depth, EE-frame points, colour of the covered pixels).
    """
    squeeze = T_cam_from_ee.dim() == 3
    T, Kn, op = _check_inputs(T_cam_from_ee, K, opening)
    B, C = T.shape[:2]
    gm = load_gripper_mesh(mesh) if isinstance(mesh, str) else mesh
    verts_ee, faces, part_of_tri = gripper_vertices_ee(gm, op)  # (B, V, 3), (F, 3), (F,)
    tris = _camera_triangles(T, Kn, verts_ee, faces)
    view_idx, tri_idx, params, box = _triangle_setup(tris, width, height, cull_backfaces)
    zbuf = _zbuffer(view_idx, tri_idx, params, box, B * C, width, height)
    rgb, covered, depth, part, p_ee = _shade(zbuf, tris, Kn, T, part_of_tri, width, height)
    out_shape = (B, C) if not squeeze else (C,)
    return GripperRender(
        rgb=rgb.reshape(*out_shape, height, width, 3),
        mask=covered.reshape(*out_shape, height, width),
        depth=depth.reshape(*out_shape, height, width),
        part=part.reshape(*out_shape, height, width),
        points_ee=p_ee.reshape(*out_shape, height, width, 3),
    )


def _check_inputs(T_cam_from_ee: Tensor, K: Tensor, opening: Tensor | float) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`render_gripper`'s arguments checked and batched: ``T (B, C, 4, 4)``, ``K (B * C, 3, 3)`` and
    ``opening (B,)``, all float32 or float64 (float32 unless ``T_cam_from_ee`` is float64)."""
    if T_cam_from_ee.shape[-2:] != (4, 4) or T_cam_from_ee.dim() not in (3, 4):
        raise ValueError(f"T_cam_from_ee must be (B, C, 4, 4) or (C, 4, 4), got {tuple(T_cam_from_ee.shape)}")
    T = T_cam_from_ee[None] if T_cam_from_ee.dim() == 3 else T_cam_from_ee
    B, C = T.shape[:2]
    device = T.device
    dtype = T.dtype if T.dtype in (torch.float32, torch.float64) else torch.float32
    T = T.to(dtype)
    Kb = torch.as_tensor(K, dtype=dtype, device=device)
    if Kb.shape[-2:] != (3, 3):
        raise ValueError(f"K must be (..., C, 3, 3), got {tuple(Kb.shape)}")
    Kn = Kb.expand(B, C, 3, 3).reshape(B * C, 3, 3)
    op = torch.as_tensor(opening, dtype=dtype, device=device).reshape(-1)
    if op.numel() == 1:
        op = op.expand(B)
    if op.numel() != B:
        raise ValueError(f"opening must have one value per batch element ({B}), got {op.numel()}")
    return T, Kn, op


@dataclass
class _Triangles:
    """Every gripper triangle in every view ``n = b * C + c`` (``NV = B * C`` views, ``F`` triangles).

    Attributes:
        tri: ``(NV, F, 3, 3)`` camera-frame vertices (m), one row per vertex.
        uv: ``(NV, F, 3, 2)`` their pixel coordinates.
        normal: ``(NV, F, 3)`` unnormalised camera-frame normals ``(v1 - v0) x (v2 - v0)``.
    """

    tri: Tensor
    uv: Tensor
    normal: Tensor


def _camera_triangles(T: Tensor, Kn: Tensor, verts_ee: Tensor, faces: Tensor) -> _Triangles:
    """Pose the EE-frame vertices ``(B, V, 3)`` into the cameras ``T (B, C, 4, 4)``, ``Kn (B * C, 3, 3)``
    and gather the triangles ``faces (F, 3)``."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    v_cam = torch.einsum("bcij,bvj->bcvi", R, verts_ee) + t[:, :, None, :]  # (B, C, V, 3)
    v_cam = v_cam.reshape(Kn.shape[0], -1, 3)
    tri = v_cam[:, faces]  # (NV, F, 3 verts, 3)
    z = tri[..., 2]
    uvw = torch.einsum("nij,nfkj->nfki", Kn, tri)
    uv = uvw[..., :2] / z.clamp_min(1e-9)[..., None]  # (NV, F, 3, 2)
    normal = torch.linalg.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0])  # (NV, F, 3)
    return _Triangles(tri, uv, normal)


def _triangle_setup(
    tris: _Triangles, width: int, height: int, cull_backfaces: bool
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The triangles to rasterize and their screen-space set-up.

    Returns ``view_idx (M,)``, ``tri_idx (M,)`` of the kept (view, triangle) pairs, their ``params
    (M, 16)``: bbox ``(umin, vmin, umax, vmax)`` (inclusive, px), the edge functions' ``a (3)``, ``b (3)``,
    ``c (3)`` (``e_k(p) = a_k x + b_k y + c_k``, >= 0 inside, edge k opposite vertex k) and the vertices'
    ``1/z (3)``; and ``box (M, 2)`` int64 bbox width and height (px). Triangles closer than
    :data:`NEAR_PLANE`, degenerate, off screen or (with ``cull_backfaces``) facing away are dropped.
    """
    uv, z = tris.uv, tris.tri[..., 2]
    x0, y0 = uv[..., 0, 0], uv[..., 0, 1]
    x1, y1 = uv[..., 1, 0], uv[..., 1, 1]
    x2, y2 = uv[..., 2, 0], uv[..., 2, 1]
    area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    sign = torch.where(area >= 0, 1.0, -1.0).to(uv.dtype)
    ea = torch.stack([y1 - y2, y2 - y0, y0 - y1], -1) * sign[..., None]  # edge opposite vertex k
    eb = torch.stack([x2 - x1, x0 - x2, x1 - x0], -1) * sign[..., None]
    ec = torch.stack([x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0], -1) * sign[..., None]
    inv_z = 1.0 / z.clamp_min(1e-9)  # (NV, F, 3): 1/z is affine in screen space

    umin = uv[..., 0].amin(-1).ceil().clamp(0, width - 1)
    umax = uv[..., 0].amax(-1).floor().clamp(-1, width - 1)
    vmin = uv[..., 1].amin(-1).ceil().clamp(0, height - 1)
    vmax = uv[..., 1].amax(-1).floor().clamp(-1, height - 1)
    bw = (umax - umin + 1).clamp_min(0)
    bh = (vmax - vmin + 1).clamp_min(0)
    ok = (z.amin(-1) > NEAR_PLANE) & (area.abs() > 1e-12) & (bw > 0) & (bh > 0)
    if cull_backfaces:
        ok &= (tris.normal * tris.tri[:, :, 0]).sum(-1) < 0
    view_idx, tri_idx = ok.nonzero(as_tuple=True)
    # Per (view, triangle) parameters gathered once: bbox origin and end, 3 edge functions, 1/z.
    params = torch.cat([torch.stack([umin, vmin, umax, vmax], -1), ea, eb, ec, inv_z], dim=-1)[view_idx, tri_idx]
    box = torch.stack([bw[view_idx, tri_idx].long(), bh[view_idx, tri_idx].long()], -1)
    return view_idx, tri_idx, params, box


def _zbuffer(
    view_idx: Tensor, tri_idx: Tensor, params: Tensor, box: Tensor, n_views: int, width: int, height: int
) -> Tensor:
    """The z-buffer ``(n_views * H * W,)`` int64 of the set-up triangles (:func:`_triangle_setup`).

    Each covered pixel holds ``quantised depth << 16 | triangle index`` of its nearest triangle (the depth
    from the screen-space interpolated 1/z), the others ``iinfo(int64).max``.
    """
    device, dtype = params.device, params.dtype
    zbuf = torch.full((n_views * height * width,), torch.iinfo(torch.int64).max, dtype=torch.int64, device=device)
    if not view_idx.numel():
        return zbuf
    flat_view = view_idx * (height * width)
    # Bucket triangles by bbox size and test every pixel of the bucket's box: all boxes up to 4x4 in one
    # bucket (most triangles), larger ones by their power-of-two width and height.
    bwi, bhi = box[:, 0], box[:, 1]
    lw = torch.ceil(torch.log2(bwi.to(torch.float32))).long()
    lh = torch.ceil(torch.log2(bhi.to(torch.float32))).long()
    small = (bwi <= _SMALL_BOX) & (bhi <= _SMALL_BOX)
    lsmall = max(_SMALL_BOX - 1, 0).bit_length()
    code = torch.where(small, lsmall * 32 + lsmall, lw * 32 + lh)
    for ck in torch.unique(code).tolist():
        sel = (code == ck).nonzero(as_tuple=True)[0]
        sw, sh = 1 << (ck // 32), 1 << (ck % 32)
        ry, rx = torch.meshgrid(
            torch.arange(sh, device=device, dtype=dtype),
            torch.arange(sw, device=device, dtype=dtype),
            indexing="ij",
        )
        P = params[sel]
        px = P[:, 0:1] + rx.reshape(1, -1)  # (M, sw*sh) integer-valued pixel coordinates
        py = P[:, 1:2] + ry.reshape(1, -1)
        e0 = P[:, 4:5] * px + P[:, 7:8] * py + P[:, 10:11]
        e1 = P[:, 5:6] * px + P[:, 8:9] * py + P[:, 11:12]
        e2 = P[:, 6:7] * px + P[:, 9:10] * py + P[:, 12:13]
        inside = (e0 >= 0) & (e1 >= 0) & (e2 >= 0) & (px <= P[:, 2:3]) & (py <= P[:, 3:4])
        m_i, p_i = inside.nonzero(as_tuple=True)
        if m_i.numel() == 0:
            continue
        # screen-space barycentrics -> interpolated 1/z (affine in screen space) -> depth
        w0, w1, w2 = e0[m_i, p_i], e1[m_i, p_i], e2[m_i, p_i]
        Pm = P[m_i]
        inv_depth = (w0 * Pm[:, 13] + w1 * Pm[:, 14] + w2 * Pm[:, 15]).clamp_min(1e-12)
        depth = (w0 + w1 + w2).clamp_min(1e-12) / inv_depth
        s_m = sel[m_i]
        key = (depth * _DEPTH_SCALE).long() * (1 << _TRI_BITS) + tri_idx[s_m]
        flat = flat_view[s_m] + py[m_i, p_i].long() * width + px[m_i, p_i].long()
        zbuf.scatter_reduce_(0, flat, key, reduce="amin")
    return zbuf


def _shade(
    zbuf: Tensor, tris: _Triangles, Kn: Tensor, T: Tensor, part_of_tri: Tensor, width: int, height: int
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Flat per-pixel outputs ``(NV * H * W, ...)`` of the z-buffer: ``rgb (., 3)``, ``covered`` bool,
    ``depth`` (m, exact, from the winning triangle's plane along the pixel ray), ``part`` int64 and
    ``points_ee (., 3)`` (m); 0 off the gripper."""
    dtype, device = tris.tri.dtype, tris.tri.device
    covered = zbuf != torch.iinfo(torch.int64).max
    flat_idx = covered.nonzero(as_tuple=True)[0]  # only covered pixels get the per-pixel work
    tri_win = zbuf[flat_idx] % (1 << _TRI_BITS)
    n_win = flat_idx // (height * width)
    rem = flat_idx % (height * width)
    pv = (rem // width).to(dtype)
    pu = (rem % width).to(dtype)

    # Exact depth from the winning triangle's plane along each pixel ray; points back into the EE frame.
    pix = torch.stack([pu, pv, torch.ones_like(pu)], -1)  # (P, 3)
    rays = torch.einsum("pij,pj->pi", torch.linalg.inv(Kn)[n_win], pix)  # (P, 3), z = 1
    n_pix = tris.normal[n_win, tri_win]  # (P, 3)
    v0_pix = tris.tri[n_win, tri_win, 0]
    denom = (n_pix * rays).sum(-1)
    depth_p = (n_pix * v0_pix).sum(-1) / torch.where(denom.abs() < 1e-12, 1e-12, denom)
    p_cam = rays * depth_p[..., None]
    Tn = T.reshape(-1, 4, 4)[n_win]
    p_ee_p = torch.einsum("pji,pj->pi", Tn[:, :3, :3], p_cam - Tn[:, :3, 3])
    part_p = part_of_tri[tri_win]
    cos = denom.abs() / (n_pix.norm(dim=-1) * rays.norm(dim=-1)).clamp_min(1e-12)
    rgb_p = PART_COLORS.to(device, dtype)[part_p] * (0.45 + 0.55 * cos)[..., None]

    npx = zbuf.shape[0]
    depth = torch.zeros(npx, dtype=dtype, device=device).index_put_((flat_idx,), depth_p)
    p_ee = torch.zeros(npx, 3, dtype=dtype, device=device).index_put_((flat_idx,), p_ee_p)
    rgb = torch.zeros(npx, 3, dtype=dtype, device=device).index_put_((flat_idx,), rgb_p)
    part = torch.zeros(npx, dtype=torch.int64, device=device).index_put_((flat_idx,), part_p)
    return rgb, covered, depth, part, p_ee


def render_gripper_in_views(
    K: Tensor,
    T_cam_from_world: Tensor,
    T_world_from_ee: Tensor,
    opening: Tensor,
    width: int,
    height: int,
    mesh: str | GripperMesh = "collision",
) -> GripperRender:
    """:func:`render_gripper` at world-frame poses ``T_world_from_ee (B, 4, 4)`` with openings ``(B,)``
    into the views ``K (B, V, 3, 3)``, ``T_cam_from_world (B, V, 4, 4)``, without gradients."""
    with torch.no_grad():
        T_cam_from_ee = T_cam_from_world.float() @ T_world_from_ee.float()[:, None]
        return render_gripper(T_cam_from_ee, K.float(), width, height, opening, mesh)


def composite(images: Tensor, render: GripperRender) -> Tensor:
    """Paint the gripper over images: ``images (..., C, H, W, 3)`` in [0, 1] -> same shape."""
    return torch.where(render.mask[..., None], render.rgb.to(images.dtype), images)
