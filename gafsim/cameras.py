"""The camera rig: two static front cameras, a wrist camera on the hand and M novel views.

Each camera is a pinhole given by a vertical field of view and its pose: static and novel cameras by
an eye point, a target point and an up vector in the world; the wrist camera by the same three in the
``panda_hand`` link frame. PyBullet renders with OpenGL view/projection matrices; K and
``T_cam_from_world`` (OpenCV axes) are derived from exactly those matrices with
:func:`gafsim.opengl.K_from_opengl_projection` (``renderer="tiny"``: the TinyRenderer draws half a
pixel off the OpenGL convention) and
:func:`gafsim.opengl.T_cam_from_world_from_opengl_view`, so projecting a world point with them lands
on the pixel where the renderer drew it (tested in ``tests/test_pybullet_cameras.py``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pybullet as p

from gafdata.geometry import transform_points
from gafsim.opengl import K_from_opengl_projection, T_cam_from_world_from_opengl_view

DEFAULT_SIZE = 128
DEFAULT_NOVEL = 4
#: Centre of the workspace the cameras look at (m, world).
WORKSPACE_CENTRE = (0.55, 0.0, 0.1)


@dataclass
class CameraConfig:
    """One camera of the rig (see the module docstring); ``eye``, ``target``, ``up`` in m.

    ``attach_link`` names the Panda link the camera rides on (``None`` for a world-fixed camera);
    then eye/target/up are in that link's URDF frame.
    """

    name: str
    role: str
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    fov_deg: float = 50.0
    width: int = DEFAULT_SIZE
    height: int = DEFAULT_SIZE
    near: float = 0.02
    far: float = 4.0
    attach_link: str | None = None

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("eye", "target", "up"):
            d[k] = [float(v) for v in d[k]]
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> CameraConfig:
        return cls(
            name=str(d["name"]),
            role=str(d["role"]),
            eye=tuple(d["eye"]),
            target=tuple(d["target"]),
            up=tuple(d.get("up", (0.0, 0.0, 1.0))),
            fov_deg=float(d.get("fov_deg", 50.0)),
            width=int(d.get("width", DEFAULT_SIZE)),
            height=int(d.get("height", DEFAULT_SIZE)),
            near=float(d.get("near", 0.02)),
            far=float(d.get("far", 4.0)),
            attach_link=d.get("attach_link"),
        )

    def projection_gl(self) -> np.ndarray:
        """The OpenGL projection matrix (4, 4), column-vector form, as PyBullet builds it."""
        P = p.computeProjectionMatrixFOV(self.fov_deg, self.width / self.height, self.near, self.far)
        return np.asarray(P, dtype=np.float64).reshape(4, 4).T

    def K(self) -> np.ndarray:
        """Pixel intrinsics (3, 3)."""
        return K_from_opengl_projection(self.projection_gl(), self.width, self.height, renderer="tiny")

    def view_gl(self, T_world_from_link: np.ndarray | None = None) -> np.ndarray:
        """The OpenGL view matrix (4, 4) (world to GL eye); wrist cameras need their link's pose."""
        eye, target, up = np.array(self.eye), np.array(self.target), np.array(self.up)
        if self.attach_link is not None:
            if T_world_from_link is None:
                raise ValueError(f"camera {self.name!r} rides on {self.attach_link!r}: pass its pose")
            eye, target = transform_points(T_world_from_link, np.stack([eye, target]))
            up = T_world_from_link[:3, :3] @ up
        V = p.computeViewMatrix(eye.tolist(), target.tolist(), up.tolist())
        return np.asarray(V, dtype=np.float64).reshape(4, 4).T

    def T_cam_from_world(self, T_world_from_link: np.ndarray | None = None) -> np.ndarray:
        """World-to-camera extrinsics (4, 4), OpenCV axes."""
        return T_cam_from_world_from_opengl_view(self.view_gl(T_world_from_link))


def default_rig(
    width: int = DEFAULT_SIZE,
    height: int = DEFAULT_SIZE,
    n_novel: int = DEFAULT_NOVEL,
    include_novel: bool = True,
) -> list[CameraConfig]:
    """front_left, front_right (static), wrist, novel_0 .. novel_{M-1}, in the dataset's camera order.

    The front cameras stand opposite the robot, left and right of the workspace; the novel cameras
    are spread on a circle around the workspace (azimuths 60-300 deg from +x, alternating heights).
    """
    c = WORKSPACE_CENTRE
    size = {"width": width, "height": height}
    rig = [
        CameraConfig("front_left", "static", (1.25, 0.45, 0.62), c, fov_deg=48.0, **size),
        CameraConfig("front_right", "static", (1.25, -0.45, 0.62), c, fov_deg=48.0, **size),
        # In the panda_hand frame: z points along the fingers, x away from the finger plane.
        CameraConfig(
            "wrist",
            "wrist",
            (0.065, 0.0, 0.02),
            (-0.02, 0.0, 0.30),
            (1.0, 0.0, 0.0),
            fov_deg=75.0,
            near=0.01,
            far=3.0,
            attach_link="panda_hand",
            **size,
        ),
    ]
    if include_novel:
        for i in range(n_novel):
            az = math.radians(60.0 + (240.0 * i / max(1, n_novel - 1) if n_novel > 1 else 120.0))
            rad, z = (0.75, 0.55) if i % 2 == 0 else (0.6, 0.85)
            eye = (c[0] + rad * math.cos(az), c[1] + rad * math.sin(az), z)
            rig.append(CameraConfig(f"novel_{i}", "novel", eye, c, fov_deg=55.0, **size))
    return rig


def metric_depth(zbuf: np.ndarray, near: float, far: float) -> np.ndarray:
    """Camera z (m) ``float32`` of a PyBullet depth buffer ``zbuf`` (OpenGL window depth in [0, 1] of the
    projection with ``near``/``far`` planes), 0 where the buffer is at the far plane (no surface)."""
    z = far * near / (far - (far - near) * zbuf)
    return np.where(zbuf < 1.0 - 1e-6, z, 0.0).astype(np.float32)


def render(
    bc, cams: list[CameraConfig], panda: Any, with_masks: bool = True
) -> dict[str, dict[str, np.ndarray]]:
    """Render every camera with the TinyRenderer.

    Returns per camera ``{"image": uint8 (H, W, 3), "depth": float32 (H, W), "K": (3, 3),
    "T_cam_from_world": (4, 4), "mask": bool (H, W), "robot_mask": bool (H, W)}``; ``depth`` is the
    OpenCV camera z (m) of each pixel's surface, 0 where nothing is hit before the far plane;
    ``mask`` marks the pixels of the Panda's hand and finger links, ``robot_mask`` those of every Panda
    link (arm, hand and fingers).
    """
    out: dict[str, dict[str, np.ndarray]] = {}
    T_links: dict[str, np.ndarray] = {}
    for cam in cams:
        T_link = None
        if cam.attach_link is not None:
            if cam.attach_link not in T_links:
                from gafsim.scene import link_index

                T_links[cam.attach_link] = panda.T_world_from_link(
                    link_index(bc, panda.body)[cam.attach_link]
                )
            T_link = T_links[cam.attach_link]
        V = cam.view_gl(T_link)
        P = cam.projection_gl()
        flags = p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX if with_masks else p.ER_NO_SEGMENTATION_MASK
        _, _, rgba, zbuf, seg = bc.getCameraImage(
            cam.width,
            cam.height,
            viewMatrix=V.T.reshape(-1).tolist(),
            projectionMatrix=P.T.reshape(-1).tolist(),
            renderer=p.ER_TINY_RENDERER,
            flags=flags,
            shadow=0,
            lightDirection=[0.4, -0.3, 1.0],
        )
        img = np.asarray(rgba, dtype=np.uint8).reshape(cam.height, cam.width, 4)[..., :3].copy()
        entry = {
            "image": img,
            "depth": metric_depth(np.asarray(zbuf, np.float64).reshape(cam.height, cam.width), cam.near, cam.far),
            "K": K_from_opengl_projection(P, cam.width, cam.height, renderer="tiny"),
            "T_cam_from_world": T_cam_from_world_from_opengl_view(V),
        }
        if with_masks:
            seg = np.asarray(seg, dtype=np.int64).reshape(cam.height, cam.width)
            body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
            link = np.where(seg >= 0, (seg >> 24) - 1, -2)
            entry["mask"] = (body == panda.body) & np.isin(link, panda.gripper_links)
            entry["robot_mask"] = body == panda.body
        out[cam.name] = entry
    return out
