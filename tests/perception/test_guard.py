"""perception.guard: what a detector returns is checked before it reaches fusion or the planner;
fusion uses the detections' covariances when every observation has one."""

from __future__ import annotations

import numpy as np
import pytest
from grape_scenes import cam_pose, default_camera

from perception.fusion import fuse_detections
from perception.guard import DetectorOutputError, check_detections
from perception.types import BunchDetection, CutPointDetection, RgbdFrame

RANGE = {"min_range_m": 0.1, "max_range_m": 3.0}


@pytest.fixture(scope="module")
def frame() -> RgbdFrame:
    k = default_camera(160, 120)
    return RgbdFrame(rgb=np.zeros((120, 160, 3), np.uint8), depth=np.full((120, 160), 1.0),
                     intrinsics=k, cam_to_world=cam_pose())


def _bunch(frame: RgbdFrame, p_cam: np.ndarray, **changes) -> BunchDetection:
    t = frame.cam_to_world
    fields = dict(mask=np.ones(frame.shape, bool), peduncle_px=(80.0, 60.0), peduncle_cam=p_cam,
                  peduncle_world=t[:3, :3] @ p_cam + t[:3, 3], centroid_world=np.zeros(3),
                  size_m=(0.1, 0.15), confidence=0.8, variety="white")
    fields.update(changes)
    return BunchDetection(**fields)


def test_valid_detections_pass_unchanged(frame: RgbdFrame) -> None:
    det = _bunch(frame, np.array([0.02, -0.01, 0.9]))
    kept, rejected = check_detections([det], frame, **RANGE)
    assert kept == [det] and rejected == []


def test_bad_detections_are_refused_with_their_reason(frame: RgbdFrame) -> None:
    good = CutPointDetection(peduncle_cam=[0.0, 0.0, 1.0], confidence=0.7)
    raw = [
        {"peduncle_cam": [0, 0, 1]},                                  # 0 wrong type
        CutPointDetection(peduncle_cam=[0.0, np.nan, 1.0]),           # 1 NaN
        CutPointDetection(peduncle_cam=[0.0, 0.0, np.inf]),           # 2 inf
        CutPointDetection(peduncle_cam=[0.0, 0.0, 5.0]),              # 3 beyond the range
        CutPointDetection(peduncle_cam=[0.0, 0.0, -1.0]),             # 4 behind the camera
        CutPointDetection(peduncle_cam=[3.0, 0.0, 1.0]),              # 5 far outside the view
        _bunch(frame, np.array([0.0, 0.0, 1.0]),                      # 6 world != cam_to_world·cam
               peduncle_world=np.array([9.0, 9.0, 9.0])),
        _bunch(frame, np.array([0.0, 0.0, 1.0]), mask=np.ones((4, 4), bool)),  # 7 mask shape
        CutPointDetection(peduncle_cam=[0.0, 0.0, 1.0], confidence=1.5),       # 8 confidence
        CutPointDetection(peduncle_cam=[0.0, 0.0, 1.0],                        # 9 not PSD
                          covariance_cam=-np.eye(3)),
        "a string",                                                   # 10 wrong type
        good,                                                         # 11 kept
    ]
    kept, rejected = check_detections(raw, frame, **RANGE)
    assert len(kept) == 1
    assert [(r.index, r.reason) for r in rejected] == [
        (0, "wrong_type"), (1, "not_finite"), (2, "not_finite"), (3, "out_of_range"),
        (4, "out_of_range"), (5, "outside_view"), (6, "frame_mismatch"), (7, "bad_mask"),
        (8, "bad_value"), (9, "bad_value"), (10, "wrong_type")]
    assert "dict" in rejected[0].message and "5.000 m" in rejected[3].message


def test_a_result_that_is_not_a_list_is_an_output_error(frame: RgbdFrame) -> None:
    for raw in (None, 3, "dets", np.zeros(3)):
        with pytest.raises(DetectorOutputError, match="expected a list"):
            check_detections(raw, frame, **RANGE)


def test_cut_point_detection_is_completed_from_the_frame(frame: RgbdFrame) -> None:
    p_cam = np.array([0.05, -0.02, 0.8])
    cov_cam = np.diag([1e-6, 4e-6, 9e-6])
    kept, rejected = check_detections(
        [CutPointDetection(peduncle_cam=p_cam, confidence=0.6, covariance_cam=cov_cam)], frame,
        **RANGE)
    assert rejected == []
    det = kept[0]
    t = frame.cam_to_world
    np.testing.assert_allclose(det.peduncle_world, t[:3, :3] @ p_cam + t[:3, 3])
    k = frame.intrinsics
    assert det.peduncle_px == pytest.approx((k.fx * 0.05 / 0.8 + k.cx, k.fy * -0.02 / 0.8 + k.cy))
    # the covariance is turned into the world frame: C_w = R C_c R^T
    np.testing.assert_allclose(det.covariance, t[:3, :3] @ cov_cam @ t[:3, :3].T, atol=1e-15)
    # a box a mid-size bunch fills, hanging below the cut point
    u0, v0, u1, v1 = det.bbox_px
    assert u0 < det.peduncle_px[0] < u1 and v0 <= det.peduncle_px[1] < v1
    assert det.mask.sum() == (u1 - u0) * (v1 - v0)


def _world_det(p: np.ndarray, cov: np.ndarray | None, conf: float = 0.9) -> BunchDetection:
    return BunchDetection(mask=np.zeros((4, 4), bool), peduncle_px=(1.0, 1.0),
                          peduncle_cam=np.zeros(3), peduncle_world=p, centroid_world=p,
                          size_m=(0.1, 0.18), confidence=conf, variety="white", stem_found=True,
                          covariance=cov)


def test_fusion_weights_by_inverse_covariance_when_every_view_has_one() -> None:
    a, b = np.array([1.0, 0.0, 1.5]), np.array([1.02, 0.01, 1.5])
    # view a is sure along x, unsure along y; view b the other way round
    ca, cb = np.diag([1e-6, 1e-4, 1e-5]), np.diag([1e-4, 1e-6, 1e-5])
    fused = fuse_detections([[_world_det(a, ca, 0.9)], [_world_det(b, cb, 0.1)]])
    assert len(fused) == 1
    ia, ib = np.linalg.inv(ca + 1e-8 * np.eye(3)), np.linalg.inv(cb + 1e-8 * np.eye(3))
    expected = np.linalg.solve(ia + ib, ia @ a + ib @ b)
    np.testing.assert_allclose(fused[0].peduncle_world, expected, atol=1e-12)
    assert fused[0].peduncle_world[0] == pytest.approx(1.0, abs=5e-4)   # x from view a
    assert fused[0].peduncle_world[1] == pytest.approx(0.01, abs=5e-4)  # y from view b
    np.testing.assert_allclose(fused[0].covariance, np.linalg.inv(ia + ib), atol=1e-15)
    # one view without a covariance: back to the confidence weights, no fused covariance
    mixed = fuse_detections([[_world_det(a, ca, 0.9)], [_world_det(b, None, 0.1)]])
    np.testing.assert_allclose(mixed[0].peduncle_world, 0.9 * a + 0.1 * b)
    assert mixed[0].covariance is None
