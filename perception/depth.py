"""Depth images, pinhole projection and rigid transforms.

Pixel convention (see :mod:`perception.types`): continuous ``(u, v)`` with the image's top-left
corner at ``(0, 0)``; the centre of ``image[j, i]`` is ``(i + 0.5, j + 0.5)``. Camera optical
frame: z forward, x right, y down (REP-103). Depth is planar (z along the optical axis) in metres.
"""

from __future__ import annotations

import numpy as np

from perception.exceptions import InvalidFrameError
from perception.types import CameraIntrinsics, check_rigid_transform

__all__ = [
    "deproject",
    "depth_to_points",
    "invert_transform",
    "linearize_depth",
    "pixel_grid",
    "project",
    "transform_points",
]


def _k_params(k: CameraIntrinsics | np.ndarray) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) from intrinsics or a 3x3 K (no skew)."""
    if isinstance(k, CameraIntrinsics):
        return k.fx, k.fy, k.cx, k.cy
    m = np.asarray(k, dtype=np.float64)
    if m.shape != (3, 3):
        raise InvalidFrameError(f"K must be a CameraIntrinsics or a (3, 3) matrix; got {m.shape}")
    if m[0, 0] <= 0.0 or m[1, 1] <= 0.0:
        raise InvalidFrameError(f"K focal lengths must be > 0; got fx={m[0, 0]}, fy={m[1, 1]}")
    return float(m[0, 0]), float(m[1, 1]), float(m[0, 2]), float(m[1, 2])


def _finite_range(d: np.ndarray) -> tuple[float, float]:
    """(min, max) of the finite values of ``d`` ((inf, -inf) when there is none)."""
    finite = d[np.isfinite(d)]
    return (float(finite.min()), float(finite.max())) if finite.size else (np.inf, -np.inf)


def linearize_depth(zbuffer: np.ndarray | float, near: float, far: float) -> np.ndarray:
    """Metric planar depth from an OpenGL / PyBullet z-buffer.

    ``z = far * near / (far - (far - near) * d)`` (bullet3#1932,
    ``examples/pybullet/examples/pointCloudFromCameraImage.py``). The result is the distance along
    the optical axis, not the ray length (divide by cos of the ray angle for that).

    Args:
        zbuffer: non-linear depth buffer values in [0, 1] (``getCameraImage``'s depth output).
        near, far: clip distances [m] used for the projection matrix, ``0 < near < far``.

    Returns:
        float32 array of the input's shape, depth in metres, in [near, far]. NaN inputs stay NaN.
    """
    near_f, far_f = float(near), float(far)
    if not (np.isfinite(near_f) and np.isfinite(far_f) and 0.0 < near_f < far_f):
        raise InvalidFrameError(
            f"need finite 0 < near < far [m]; got near={near!r}, far={far!r} "
            "(near = 0 makes the z-buffer degenerate, bullet3#4394)"
        )
    d = np.asarray(zbuffer, dtype=np.float64)
    # min and max ignore NaN only when there is one (a rendered z-buffer has none)
    low, high = (np.min(d, initial=np.inf), np.max(d, initial=-np.inf)) \
        if np.isfinite(d).all() else _finite_range(d)
    if low < 0.0 or high > 1.0:
        raise InvalidFrameError(
            f"z-buffer values must be in [0, 1]; got range [{low}, {high}] "
            "(is this already metric depth?)"
        )
    z = far_f * near_f / (far_f - (far_f - near_f) * d)
    return np.asarray(z, dtype=np.float32)


def deproject(
    u: np.ndarray | float, v: np.ndarray | float, z: np.ndarray | float,
    k: CameraIntrinsics | np.ndarray,
) -> np.ndarray:
    """Camera-frame points from continuous pixel coordinates and planar depth.

    Args:
        u, v: pixel coordinates [px] (broadcastable with each other and with ``z``).
        z: planar depth [m].
        k: intrinsics or 3x3 K.

    Returns:
        float64 array of shape ``broadcast_shape + (3,)``: ``[x, y, z]`` in the optical frame [m].
    """
    fx, fy, cx, cy = _k_params(k)
    u_a, v_a, z_a = np.broadcast_arrays(
        np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64),
        np.asarray(z, dtype=np.float64),
    )
    return np.stack([(u_a - cx) * z_a / fx, (v_a - cy) * z_a / fy, z_a], axis=-1)


def project(points_cam: np.ndarray, k: CameraIntrinsics | np.ndarray) -> np.ndarray:
    """Continuous pixel coordinates of camera-frame points.

    Args:
        points_cam: (..., 3) points in the optical frame [m].
        k: intrinsics or 3x3 K.

    Returns:
        (..., 2) float64 ``(u, v)`` [px]. Points with z <= 0 (behind the camera) give NaN.
    """
    fx, fy, cx, cy = _k_params(k)
    p = np.asarray(points_cam, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise InvalidFrameError(f"points_cam must have shape (..., 3); got {p.shape}")
    z = p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_z = np.where(z > 0.0, 1.0 / np.where(z > 0.0, z, 1.0), np.nan)
    return np.stack([fx * p[..., 0] * inv_z + cx, fy * p[..., 1] * inv_z + cy], axis=-1)


def pixel_grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre coordinates ``(u, v)`` of an image, each (H, W) float64 (i + 0.5, j + 0.5)."""
    u = np.arange(width, dtype=np.float64) + 0.5
    v = np.arange(height, dtype=np.float64) + 0.5
    shape = (height, width)
    return np.broadcast_to(u[None, :], shape), np.broadcast_to(v[:, None], shape)


def depth_to_points(
    depth: np.ndarray, k: CameraIntrinsics | np.ndarray, mask: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project the valid pixels of a depth image into the camera frame.

    Args:
        depth: (H, W) planar depth [m], NaN = missing.
        k: intrinsics or 3x3 K.
        mask: optional (H, W) bool selection; pixels must also have a valid depth.

    Returns:
        ``(points, pixels)``: (N, 3) float64 camera-frame points [m] and the (N, 2) int
        ``(row, col)`` indices they came from, in row-major order.
    """
    d = np.asarray(depth)
    if d.ndim != 2:
        raise InvalidFrameError(f"depth must have shape (H, W); got {d.shape}")
    sel = np.isfinite(d) & (d > 0)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != d.shape:
            raise InvalidFrameError(f"mask shape {m.shape} must equal depth shape {d.shape}")
        sel &= m
    rows, cols = np.nonzero(sel)
    pts = deproject(cols + 0.5, rows + 0.5, d[rows, cols], k)
    return pts, np.stack([rows, cols], axis=1)


def transform_points(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) rigid transform ``a_to_b`` to (..., 3) points in frame a; returns frame b."""
    t = np.asarray(transform, dtype=np.float64)
    if t.shape != (4, 4):
        raise InvalidFrameError(f"transform must have shape (4, 4); got {t.shape}")
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise InvalidFrameError(f"points must have shape (..., 3); got {p.shape}")
    return p @ t[:3, :3].T + t[:3, 3]


def invert_transform(transform: np.ndarray) -> np.ndarray:
    """Inverse of a (4, 4) rigid transform (validated): ``a_to_b`` -> ``b_to_a``."""
    t = check_rigid_transform(transform, name="transform")
    inv = np.eye(4)
    inv[:3, :3] = t[:3, :3].T
    inv[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return inv
