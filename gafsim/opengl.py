"""OpenGL view/projection matrices (as PyBullet hands them out) into our camera convention.

The one place where OpenGL's camera axes (x right, y up, z backward) and PyBullet's TinyRenderer pixel
convention meet ours (OpenCV axes, ``K`` 3x3 in pixels, ``T_cam_from_world`` 4x4; see
:mod:`gafdata.geometry`). Matrices are 4x4 in column-vector form: PyBullet's 16 column-major floats
``M`` become ``np.asarray(M).reshape(4, 4).T``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from gafdata.geometry import Array, intrinsics

#: Maps OpenGL camera axes (x right, y up, z backward) to OpenCV axes (x right, y down, z forward).
T_CV_FROM_GL = np.diag([1.0, -1.0, -1.0, 1.0])


#: Pixel shift (du, dv) of PyBullet's TinyRenderer (``ER_TINY_RENDERER``) against OpenGL: it samples
#: each pixel at its corner, so a point drawn by it lands 0.5 px right of and 0.5 px above where the
#: OpenGL convention puts it (measured in tests/test_pybullet_cameras.py).
TINY_RENDERER_PIXEL_SHIFT = (0.5, -0.5)


def K_from_opengl_projection(P_gl: ArrayLike, width: int, height: int, renderer: str = "opengl") -> Array:
    """Pixel intrinsics from a 4x4 OpenGL projection matrix (column-vector form, as a 4x4 array).

    PyBullet returns ``computeProjectionMatrixFOV`` as 16 floats in column-major order:
    ``np.asarray(P).reshape(4, 4).T`` gives the matrix expected here. The returned ``K`` places pixel
    centres at integer coordinates with row 0 at the top of the image (OpenCV), matching images from
    ``getCameraImage``. ``renderer="opengl"`` (``ER_BULLET_HARDWARE_OPENGL``) samples pixel centres;
    ``renderer="tiny"`` (``ER_TINY_RENDERER``, the headless default) is shifted by
    :data:`TINY_RENDERER_PIXEL_SHIFT`, which this adds to the principal point.
    """
    P = np.asarray(P_gl, dtype=np.float64)
    fx = P[0, 0] * width / 2.0
    fy = P[1, 1] * height / 2.0
    # NDC x = P00 * x/(-z) + P02 (z negative in front), pixel u = (x_ndc + 1) * W/2 - 0.5.
    cx = (1.0 - P[0, 2]) * width / 2.0 - 0.5
    cy = (1.0 + P[1, 2]) * height / 2.0 - 0.5
    if renderer == "tiny":
        cx += TINY_RENDERER_PIXEL_SHIFT[0]
        cy += TINY_RENDERER_PIXEL_SHIFT[1]
    elif renderer != "opengl":
        raise ValueError(f"renderer {renderer!r}: use 'opengl' or 'tiny'")
    return intrinsics(fx, fy, cx, cy, skew=-P[0, 1] * width / 2.0)


def T_cam_from_world_from_opengl_view(V_gl: ArrayLike) -> Array:
    """``T_cam_from_world`` (OpenCV axes) from a 4x4 OpenGL view matrix (world to GL eye).

    PyBullet returns ``computeViewMatrix`` as 16 floats in column-major order:
    ``np.asarray(V).reshape(4, 4).T`` gives the matrix expected here.
    """
    return T_CV_FROM_GL @ np.asarray(V_gl, dtype=np.float64)
