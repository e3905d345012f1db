"""CameraIntrinsics, RgbdFrame and BunchDetection: construction and validation messages."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.depth import project
from perception.exceptions import InvalidFrameError, PerceptionError
from perception.types import BunchDetection, CameraIntrinsics, RgbdFrame


def _gl_perspective(fov_rad: float, aspect: float, near: float, far: float) -> np.ndarray:
    """gluPerspective (= PyBullet computeProjectionMatrixFOV), as a 4x4 row-major matrix."""
    f = 1.0 / math.tan(fov_rad / 2.0)
    return np.array([
        [f / aspect, 0.0, 0.0, 0.0],
        [0.0, f, 0.0, 0.0],
        [0.0, 0.0, (far + near) / (near - far), 2.0 * far * near / (near - far)],
        [0.0, 0.0, -1.0, 0.0],
    ])


def _frame(h: int = 48, w: int = 64, **kw: object) -> dict:
    k = CameraIntrinsics.from_vertical_fov(math.radians(58.0), w, h)
    args = dict(rgb=np.zeros((h, w, 3), np.uint8), depth=np.ones((h, w), np.float32),
                intrinsics=k, cam_to_world=np.eye(4))
    args.update(kw)
    return args


def test_k_from_vertical_fov_matches_opengl_projection(rng: np.random.Generator) -> None:
    w, h, fov = 640, 480, math.radians(58.0)
    k = CameraIntrinsics.from_vertical_fov(fov, w, h)
    assert k.fx == pytest.approx((h / 2) / math.tan(fov / 2))
    assert k.fy == k.fx and (k.cx, k.cy) == (w / 2, h / 2)
    # Project random optical-frame points through the OpenGL pipeline: optical (x right, y down,
    # z forward) -> OpenGL eye (x right, y up, z backward) -> clip -> NDC -> window with the
    # image's top row first (PyBullet returns rows top to bottom). Window coordinates put pixel
    # centres at half-integers, the convention of perception.types.
    pts = np.column_stack([rng.uniform(-0.4, 0.4, 50), rng.uniform(-0.3, 0.3, 50),
                           rng.uniform(0.3, 3.0, 50)])
    eye = np.column_stack([pts[:, 0], -pts[:, 1], -pts[:, 2], np.ones(50)])
    clip = eye @ _gl_perspective(fov, w / h, 0.05, 5.0).T
    ndc = clip[:, :3] / clip[:, 3:4]
    u_gl = (ndc[:, 0] + 1.0) * 0.5 * w
    v_gl = (1.0 - ndc[:, 1]) * 0.5 * h
    np.testing.assert_allclose(project(pts, k), np.column_stack([u_gl, v_gl]), atol=1e-9)


def test_k_matrix_and_from_matrix_round_trip() -> None:
    k = CameraIntrinsics(fx=500.0, fy=510.0, cx=320.0, cy=240.0, width=640, height=480)
    k2 = CameraIntrinsics.from_matrix(k.matrix, 640, 480)
    assert k2 == k
    with pytest.raises(InvalidFrameError, match="no skew"):
        CameraIntrinsics.from_matrix([[500, 1, 320], [0, 500, 240], [0, 0, 1]], 640, 480)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(fx=0.0), "focal lengths must be > 0"),
        (dict(fy=-3.0), "focal lengths must be > 0"),
        (dict(width=640.0), "width must be a positive integer"),
        (dict(height=0), "height must be a positive integer"),
        (dict(cx=700.0), "principal point .* must lie inside"),
        (dict(cy=float("nan")), "cy must be finite"),
        (dict(fx="abc"), "fx must be a real number"),
    ],
)
def test_bad_intrinsics_raise(kwargs: dict, match: str) -> None:
    base = dict(fx=500.0, fy=500.0, cx=320.0, cy=240.0, width=640, height=480)
    base.update(kwargs)
    with pytest.raises(InvalidFrameError, match=match):
        CameraIntrinsics(**base)


def test_bad_fov_raises() -> None:
    with pytest.raises(InvalidFrameError, match=r"did you pass degrees"):
        CameraIntrinsics.from_vertical_fov(58.0, 640, 480)
    with pytest.raises(InvalidFrameError, match="width must be a positive integer"):
        CameraIntrinsics.from_vertical_fov(1.0, -640, 480)


def test_frame_is_validated_copied_and_read_only() -> None:
    args = _frame()
    depth64 = np.full((48, 64), 1.5)
    frame = RgbdFrame(**{**args, "depth": depth64})
    assert frame.depth.dtype == np.float32 and frame.shape == (48, 64)
    depth64[:] = 9.0  # the frame keeps its own copy
    assert float(frame.depth[0, 0]) == pytest.approx(1.5)
    with pytest.raises(ValueError, match="read-only"):
        frame.rgb[0, 0, 0] = 1
    with pytest.raises(AttributeError):
        frame.depth = np.zeros((48, 64), np.float32)  # frozen dataclass


@pytest.mark.parametrize(
    ("override", "match"),
    [
        (dict(rgb=np.zeros((48, 64, 4), np.uint8)), r"rgb must have shape \(H, W, 3\).*alpha"),
        (dict(rgb=np.zeros((0, 64, 3), np.uint8)), r"shape \(H, W, 3\) with H, W > 0"),
        (dict(rgb=np.zeros((48, 64, 3), np.float32)), "rgb must have dtype uint8; got float32"),
        (dict(rgb=[[0, 0, 0]]), "rgb must be a numpy array"),
        (dict(depth=np.ones((48, 63), np.float32)), r"depth must have shape \(H, W\) = \(48, 64\)"),
        (dict(depth=np.ones((48, 64), np.uint16)), "depth must be a floating array in metres"),
        (dict(depth=-np.ones((48, 64), np.float32)), r"NaN \(missing\) or finite and > 0"),
        (dict(depth=np.full((48, 64), np.inf, np.float32)), r"NaN \(missing\) or finite and > 0"),
        (dict(intrinsics=CameraIntrinsics.from_vertical_fov(1.0, 640, 480)),
         r"intrinsics describe a 640x480 \(W x H\) image but rgb is 64x48"),
        (dict(intrinsics=np.eye(3)), "intrinsics must be a CameraIntrinsics"),
        (dict(cam_to_world=np.eye(3)), r"cam_to_world must have shape \(4, 4\)"),
        (dict(cam_to_world=np.diag([2.0, 1.0, 1.0, 1.0])), "orthonormal with determinant"),
        (dict(cam_to_world=np.diag([-1.0, 1.0, 1.0, 1.0])), "orthonormal with determinant"),
    ],
)
def test_bad_frames_raise(override: dict, match: str) -> None:
    args = _frame()
    args.update(override)
    with pytest.raises(InvalidFrameError, match=match):
        RgbdFrame(**args)


def test_frame_errors_are_perception_errors() -> None:
    with pytest.raises(PerceptionError):
        RgbdFrame(**_frame(rgb=np.zeros((48, 64), np.uint8)))


def test_partly_missing_depth_is_allowed() -> None:
    depth = np.full((48, 64), np.nan, np.float32)
    depth[10, 10] = 1.0
    frame = RgbdFrame(**_frame(depth=depth))
    assert int(frame.valid_depth.sum()) == 1


def test_bunch_detection_validation() -> None:
    good = dict(mask=np.zeros((4, 4), bool), peduncle_px=(1.0, 2.0), peduncle_cam=np.zeros(3),
                peduncle_world=np.ones(3), centroid_world=np.ones(3), size_m=(0.1, 0.2),
                confidence=0.5, variety="white")
    det = BunchDetection(**good)
    assert det.peduncle_world.shape == (3,) and not det.stem_found
    with pytest.raises(InvalidFrameError, match=r"confidence must be in \[0, 1\]"):
        BunchDetection(**{**good, "confidence": 1.5})
    with pytest.raises(InvalidFrameError, match="peduncle_world must be a finite"):
        BunchDetection(**{**good, "peduncle_world": np.array([0.0, np.nan, 0.0])})
    with pytest.raises(InvalidFrameError, match="mask must be a 2-D bool"):
        BunchDetection(**{**good, "mask": np.zeros((4, 4), np.uint8)})
