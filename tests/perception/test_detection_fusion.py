"""fuse_detections: several views of the same bunches become one estimate per bunch."""

from __future__ import annotations

import numpy as np
import pytest

from perception.exceptions import PerceptionError
from perception.fusion import fuse_detections
from perception.types import BunchDetection


def _det(p: np.ndarray, conf: float = 0.9, stem: bool = True) -> BunchDetection:
    return BunchDetection(mask=np.zeros((4, 4), bool), peduncle_px=(1.0, 1.0),
                          peduncle_cam=np.zeros(3), peduncle_world=p,
                          centroid_world=p - [0, 0, 0.1],
                          size_m=(0.1, 0.18), confidence=conf, variety="white", stem_found=stem)


def test_same_bunches_seen_in_three_views_fuse(rng: np.random.Generator) -> None:
    truth = np.array([[1.0, 0.0, 1.2], [1.0, 0.2, 1.25], [1.05, -0.25, 1.2]])
    views = []
    for v in range(3):
        seen = truth if v != 1 else truth[:2]  # the third bunch is out of view 1
        noisy = seen + rng.normal(0.0, 0.004, seen.shape)
        views.append([_det(p) for p in noisy[rng.permutation(len(seen))]])
    fused = fuse_detections(views, merge_radius_m=0.05)
    assert len(fused) == 3
    by_truth = sorted(fused, key=lambda f: f.peduncle_world[1])
    err_fused = [np.linalg.norm(f.peduncle_world - t) for f, t in zip(by_truth, truth[[2, 0, 1]])]
    assert max(err_fused) < 0.006
    assert sorted(f.n_views for f in fused) == [2, 3, 3]
    assert all(f.spread_m < 0.01 and f.confidence > 0.9 for f in fused)
    # Every observation is kept with its view index.
    assert sorted(o.view_index for f in fused for o in f.observations) == [0, 0, 0, 1, 1, 2, 2, 2]


def test_confidence_weighting_and_stem_preference() -> None:
    a, b = np.array([0.0, 0.0, 1.0]), np.array([0.02, 0.0, 1.0])
    fused = fuse_detections([[_det(a, 0.9)], [_det(b, 0.3)]])
    np.testing.assert_allclose(fused[0].peduncle_world, 0.75 * a + 0.25 * b)
    fused = fuse_detections([[_det(a, 0.9, stem=False)], [_det(b, 0.5, stem=True)]])
    assert fused[0].stem_found and fused[0].peduncle_world[0] == pytest.approx(0.02 * 0.5 / 0.59)


def test_two_bunches_in_one_view_are_never_merged() -> None:
    a, b = np.array([0.0, 0.0, 1.0]), np.array([0.03, 0.0, 1.0])
    fused = fuse_detections([[_det(a), _det(b)], [_det(a + 0.001)]], merge_radius_m=0.05)
    assert len(fused) == 2 and sorted(f.n_views for f in fused) == [1, 2]


def test_far_detections_stay_apart_and_empty_views_are_fine() -> None:
    fused = fuse_detections([[], [_det(np.zeros(3))], [], [_det(np.array([0.2, 0, 0]))]])
    assert len(fused) == 2 and fuse_detections([]) == [] and fuse_detections([[], []]) == []


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (([[]], 0.0), "merge_radius_m must be a finite number > 0"),
        (([[]], float("nan")), "merge_radius_m must be a finite number > 0"),
        (([5], 0.05), r"views\[0\] must be a list of BunchDetection"),
        (([[1.0]], 0.05), r"views\[0\]\[0\] must be a BunchDetection"),
    ],
)
def test_bad_arguments(args: tuple, match: str) -> None:
    with pytest.raises(PerceptionError, match=match):
        fuse_detections(*args)


def test_stemless_fragment_below_a_bunch_is_absorbed_without_moving_it() -> None:
    top = np.array([0.5, 0.0, 1.2])
    host = _det(top)  # size 0.1 x 0.18 m, stem seen
    fragment = _det(top + [0.01, 0.0, -0.11], conf=0.6, stem=False)  # lower part under a leaf
    beside = _det(top + [0.2, 0.0, -0.11], conf=0.6, stem=False)  # another bunch, 20 cm away
    fused = fuse_detections([[host], [fragment, beside]])
    assert len(fused) == 2
    np.testing.assert_allclose(fused[0].peduncle_world, top)
    assert fused[0].n_views == 2 and fused[1].n_views == 1
    assert len(fuse_detections([[host], [fragment]], absorb_fragments=False)) == 2
