"""Depth linearization, projection / back-projection round trips and rigid transforms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.depth import (
    deproject,
    depth_to_points,
    invert_transform,
    linearize_depth,
    pixel_grid,
    project,
    transform_points,
)
from perception.exceptions import InvalidFrameError
from perception.types import CameraIntrinsics


def _zbuffer_of(z: np.ndarray, near: float, far: float) -> np.ndarray:
    """OpenGL window depth in [0, 1] of planar eye depth z (gluPerspective, glDepthRange 0..1)."""
    ndc = (far + near) / (far - near) - 2.0 * far * near / ((far - near) * z)
    return 0.5 * (ndc + 1.0)


def test_linearize_inverts_the_opengl_depth_buffer(rng: np.random.Generator) -> None:
    near, far = 0.05, 5.0
    z = rng.uniform(near, far, 1000)
    np.testing.assert_allclose(linearize_depth(_zbuffer_of(z, near, far), near, far), z,
                               rtol=1e-5)
    assert linearize_depth(0.0, near, far) == pytest.approx(near)
    assert linearize_depth(1.0, near, far) == pytest.approx(far)
    out = linearize_depth(np.array([[0.5, np.nan]], np.float32), near, far)
    assert out.dtype == np.float32 and out.shape == (1, 2) and np.isnan(out[0, 1])


def test_pybullet_plane_at_known_distance_is_planar_depth() -> None:
    """A wall 1.2 m in front of a PyBullet camera: the linearized depth is 1.2 m everywhere
    (planar z, not ray length), and back-projection with K from the FOV puts it on the wall."""
    p = pytest.importorskip("pybullet")
    cid = p.connect(p.DIRECT)
    try:
        wall_x, half = 1.2, 3.0
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.01, half, half],
                                  physicsClientId=cid)
        p.createMultiBody(0.0, -1, vis, basePosition=[wall_x + 0.01, 0.0, 1.0],
                          physicsClientId=cid)
        w, h, fov_deg, near, far = 80, 60, 58.0, 0.05, 5.0
        view = p.computeViewMatrix([0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 0.0, 1.0],
                                   physicsClientId=cid)
        proj = p.computeProjectionMatrixFOV(fov_deg, w / h, near, far, physicsClientId=cid)
        _, _, _, zbuf, _ = p.getCameraImage(w, h, view, proj, renderer=p.ER_TINY_RENDERER,
                                            physicsClientId=cid)
    finally:
        p.disconnect(cid)
    z = linearize_depth(np.reshape(zbuf, (h, w)), near, far)
    np.testing.assert_allclose(z, wall_x, atol=2e-3)
    k = CameraIntrinsics.from_vertical_fov(math.radians(fov_deg), w, h)
    pts, _ = depth_to_points(z, k)
    # Optical frame: z forward = world x, so every point's z is the wall distance; the corner
    # rays spread to +-z*tan(fov/2) vertically.
    np.testing.assert_allclose(pts[:, 2], wall_x, atol=2e-3)
    y_extent = np.max(np.abs(pts[:, 1]))
    assert y_extent == pytest.approx(wall_x * math.tan(math.radians(fov_deg) / 2) * (h - 1) / h,
                                     rel=1e-2)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((0.5, 0.0, 5.0), r"0 < near < far.*bullet3#4394"),
        ((0.5, 2.0, 1.0), "0 < near < far"),
        ((0.5, 0.1, float("inf")), "0 < near < far"),
        ((np.array([1.5]), 0.1, 5.0), r"z-buffer values must be in \[0, 1\]"),
    ],
)
def test_linearize_bad_input(args: tuple, match: str) -> None:
    with pytest.raises(InvalidFrameError, match=match):
        linearize_depth(*args)


def test_pixel_to_3d_to_pixel_round_trip(rng: np.random.Generator) -> None:
    k = CameraIntrinsics(fx=610.0, fy=605.0, cx=318.2, cy=243.7, width=640, height=480)
    u, v = rng.uniform(0, 640, 200), rng.uniform(0, 480, 200)
    z = rng.uniform(0.2, 4.0, 200)
    pts = deproject(u, v, z, k)
    assert pts.shape == (200, 3)
    np.testing.assert_allclose(pts[:, 2], z)
    np.testing.assert_allclose(project(pts, k), np.column_stack([u, v]), atol=1e-9)
    np.testing.assert_allclose(project(pts, k.matrix), np.column_stack([u, v]), atol=1e-9)


def test_principal_point_ray_and_pixel_centres() -> None:
    k = CameraIntrinsics.from_vertical_fov(math.radians(60.0), 4, 2)
    np.testing.assert_allclose(deproject(k.cx, k.cy, 2.0, k), [0.0, 0.0, 2.0])
    u, v = pixel_grid(2, 4)
    assert u[0, 0] == 0.5 and v[1, 0] == 1.5  # centre of image[j, i] is (i + 0.5, j + 0.5)
    depth = np.array([[1.0, np.nan, 2.0, 3.0], [1.0, 1.0, -1.0, 1.0]], np.float32)
    pts, pix = depth_to_points(depth, k)
    assert len(pts) == 6 and pix.tolist()[0] == [0, 0]
    np.testing.assert_allclose(pts[1], deproject(2.5, 0.5, 2.0, k))


def test_project_behind_camera_is_nan() -> None:
    k = CameraIntrinsics.from_vertical_fov(1.0, 64, 48)
    uv = project(np.array([[0.1, 0.0, -1.0], [0.1, 0.0, 0.0], [0.1, 0.0, 1.0]]), k)
    assert np.all(np.isnan(uv[:2])) and np.all(np.isfinite(uv[2]))
    with pytest.raises(InvalidFrameError, match=r"points_cam must have shape \(\.\.\., 3\)"):
        project(np.zeros((4, 2)), k)
    with pytest.raises(InvalidFrameError, match=r"\(3, 3\) matrix"):
        deproject(1.0, 1.0, 1.0, np.eye(4))


def test_transform_and_inverse(rng: np.random.Generator) -> None:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = q, rng.normal(size=3)
    pts = rng.normal(size=(10, 3))
    back = transform_points(invert_transform(t), transform_points(t, pts))
    np.testing.assert_allclose(back, pts, atol=1e-12)
    with pytest.raises(InvalidFrameError, match="orthonormal"):
        invert_transform(np.diag([1.0, 1.0, 3.0, 1.0]))
