"""GrapeDetector on synthetic ray-cast scenes with exact ground truth (see grape_scenes.py)."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from grape_scenes import Leaf, Renderer, cam_pose, default_camera, make_scene, world_truth

from perception.config import VARIETIES, ColorRange, DetectorConfig, StemModel, VarietyModel
from perception.detector import GrapeDetector
from perception.exceptions import InvalidFrameError, PerceptionError
from perception.types import RgbdFrame

TOPS = [(-0.2, -0.1, 0.9), (0.0, -0.12, 0.85), (0.13, -0.1, 0.95)]  # camera frame [m]


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(default_camera(), cam_pose())


def _match(dets, truth: np.ndarray) -> np.ndarray:
    """Distance [m] from each truth point to the nearest detection (inf if none)."""
    if not dets:
        return np.full(len(truth), np.inf)
    pts = np.array([d.peduncle_world for d in dets])
    return np.min(np.linalg.norm(truth[:, None] - pts[None], axis=2), axis=1)


@pytest.mark.parametrize("variety", ["white", "red", "black"])
def test_bunches_found_and_localized(renderer: Renderer, variety: str) -> None:
    rng = np.random.default_rng(11)
    leaves = [Leaf(np.array([0.05, 0.05, 0.7]), (0.05, 0.035)),
              Leaf(np.array([-0.3, -0.05, 0.75]), (0.05, 0.05))]
    scene = make_scene(rng, TOPS, variety=variety, leaves=leaves)
    frame = renderer.render(scene, rng, depth_noise=0.001, rgb_noise=2.0)
    dets = GrapeDetector(DetectorConfig.for_variety(variety)).detect(frame)
    truth = world_truth(frame, scene)
    assert len(dets) == len(truth)
    err = _match(dets, truth)
    assert np.all(err < 0.008), err
    assert all(d.stem_found and d.variety == variety and d.confidence > 0.8 for d in dets)
    # Output is sorted left to right; masks, sizes and centroids are consistent.
    us = [d.peduncle_px[0] for d in dets]
    assert us == sorted(us)
    for d in dets:
        assert d.mask.shape == frame.shape and d.mask.any()
        assert 0.06 < d.size_m[0] < 0.16 and 0.10 < d.size_m[1] < 0.22
        # The centroid lies below the cut point (world z up) by roughly half a bunch.
        assert 0.05 < d.peduncle_world[2] - d.centroid_world[2] < 0.2


def test_multi_variety_config_and_no_duplicates(renderer: Renderer) -> None:
    rng = np.random.default_rng(12)
    scene = make_scene(rng, TOPS[:2], variety="red")
    frame = renderer.render(scene, rng)
    cfg = DetectorConfig.for_varieties(["white", "red", "black"])
    assert [v.name for v in cfg.varieties] == ["white", "red", "black"]
    dets = GrapeDetector(cfg).detect(frame)
    assert [d.variety for d in dets] == ["red", "red"]
    assert np.all(_match(dets, world_truth(frame, scene)) < 0.008)


def test_touching_bunches_are_split(renderer: Renderer) -> None:
    rng = np.random.default_rng(1)
    scene = make_scene(rng, [(-0.06, -0.1, 0.8), (0.055, -0.1, 0.82)], width=0.12)
    frame = renderer.render(scene, rng, depth_noise=0.001)
    dets = GrapeDetector(DetectorConfig.for_variety("white")).detect(frame)
    assert len(dets) == 2
    assert np.all(_match(dets, world_truth(frame, scene)) < 0.015)


def test_leaf_across_a_bunch_keeps_one_bunch(renderer: Renderer) -> None:
    rng = np.random.default_rng(2)
    scene = make_scene(rng, [(0.0, -0.1, 0.8)],
                       leaves=[Leaf(np.array([0.0, -0.01, 0.7]), (0.09, 0.02))])
    frame = renderer.render(scene, rng)
    dets = GrapeDetector(DetectorConfig.for_variety("white")).detect(frame)
    assert len(dets) == 1
    assert _match(dets, world_truth(frame, scene))[0] < 0.008


def test_bunch_behind_a_bunch_is_split_in_depth(renderer: Renderer) -> None:
    rng = np.random.default_rng(3)
    scene = make_scene(rng, [(0.0, -0.1, 0.7), (0.07, -0.05, 1.0)])
    frame = renderer.render(scene, rng)
    dets = GrapeDetector(DetectorConfig.for_variety("white")).detect(frame)
    assert len(dets) == 2
    assert np.all(_match(dets, world_truth(frame, scene)) < 0.01)


def test_hidden_stem_uses_fallback_with_lower_confidence(renderer: Renderer) -> None:
    rng = np.random.default_rng(4)
    scene = make_scene(rng, [(0.0, -0.1, 0.8)], stem_length=0.045, shoot_length=0.05)
    # A leaf in front of the whole peduncle and the top of the bunch.
    scene.leaves = [Leaf(np.array([0.0, -0.125 * 0.7 / 0.8, 0.7]), (0.035, 0.03))]
    frame = renderer.render(scene, rng)
    dets = GrapeDetector(DetectorConfig.for_variety("white", min_confidence=0.0)).detect(frame)
    assert len(dets) == 1
    assert not dets[0].stem_found and dets[0].confidence < 0.5
    assert _match(dets, world_truth(frame, scene))[0] < 0.04


def test_no_grapes_gives_empty_list(renderer: Renderer) -> None:
    rng = np.random.default_rng(5)
    scene = make_scene(rng, [])
    scene.leaves = [Leaf(np.array([0.0, 0.0, 0.8]), (0.1, 0.08)),
                    Leaf(np.array([0.2, -0.1, 0.9]), (0.08, 0.06))]
    frame = renderer.render(scene, rng, depth_noise=0.001)
    for name in VARIETIES:
        assert GrapeDetector(DetectorConfig.for_variety(name)).detect(frame) == []


def test_bunches_beyond_the_depth_gate_are_ignored(renderer: Renderer) -> None:
    rng = np.random.default_rng(6)
    scene = make_scene(rng, [(0.0, -0.1, 0.9)])
    frame = renderer.render(scene, rng)
    assert len(GrapeDetector(DetectorConfig.for_variety("white")).detect(frame)) == 1
    gated = DetectorConfig.for_variety("white", max_range_m=0.6)
    assert GrapeDetector(gated).detect(frame) == []


def test_all_missing_depth_gives_empty_list(caplog: pytest.LogCaptureFixture) -> None:
    k = default_camera(64, 48)
    frame = RgbdFrame(rgb=np.full((48, 64, 3), 200, np.uint8),
                      depth=np.full((48, 64), np.nan, np.float32), intrinsics=k)
    assert GrapeDetector().detect(frame) == []
    assert "no valid depth" in caplog.text


def test_deterministic(renderer: Renderer) -> None:
    rng = np.random.default_rng(7)
    scene = make_scene(rng, TOPS)
    frame = renderer.render(scene, rng, depth_noise=0.002, rgb_noise=3.0)
    det = GrapeDetector(DetectorConfig.for_variety("white"))
    a, b = det.detect(frame), det.detect(frame)
    assert len(a) == len(b) == 3
    for x, y in zip(a, b):
        assert np.array_equal(x.peduncle_world, y.peduncle_world)
        assert np.array_equal(x.mask, y.mask) and x.confidence == y.confidence


def test_bad_inputs_raise() -> None:
    det = GrapeDetector()
    with pytest.raises(InvalidFrameError, match="frame must be an RgbdFrame; got ndarray"):
        det.detect(np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(InvalidFrameError, match="config must be a DetectorConfig"):
        GrapeDetector({"variety": "white"})
    with pytest.raises(PerceptionError, match="unknown grape variety 'green'; allowed: black, red"):
        DetectorConfig.for_variety("green")
    with pytest.raises(PerceptionError, match="min_range_m < max_range_m"):
        DetectorConfig(min_range_m=2.0, max_range_m=1.0)
    with pytest.raises(PerceptionError, match="confidence_weights must be 4 weights"):
        DetectorConfig(confidence_weights=(0.5, 0.5, 0.5, 0.5))
    with pytest.raises(PerceptionError, match=r"hue_deg = \(0.0, 400.0\) must lie in"):
        ColorRange(lightness=(0.0, 50.0), chroma=(0.0, 10.0), hue_deg=(0.0, 400.0))
    with pytest.raises(PerceptionError, match="cut_fraction in"):
        dataclasses.replace(StemModel(colors=VARIETIES["red"].colors), cut_fraction=1.5)


@pytest.mark.parametrize("leaf_dy", [0.0, 0.02])
def test_leaf_over_the_stem_foot_still_finds_the_stem(renderer: Renderer, leaf_dy: float) -> None:
    # A leaf across the bunch's shoulders hides where the stem meets the berries; the stem above
    # the leaf must still be taken (the old detector fell back to a guess 3-5 cm off).
    rng = np.random.default_rng(4)
    scene = make_scene(rng, [(0.0, -0.1, 0.8)], stem_length=0.045, shoot_length=0.05)
    scene.leaves = [Leaf(np.array([0.02, (-0.1 + leaf_dy) * 0.7 / 0.8, 0.7]), (0.05, 0.02))]
    frame = renderer.render(scene, rng, depth_noise=0.001)
    dets = GrapeDetector(DetectorConfig.for_varieties(["white", "red", "black"])).detect(frame)
    assert len(dets) == 1 and dets[0].stem_found and dets[0].variety == "white"
    assert _match(dets, world_truth(frame, scene))[0] < 0.005


def _lch_reference(lab: np.ndarray, ranges: tuple[ColorRange, ...]) -> np.ndarray:
    """Direct L*C*h test of 8-bit Lab pixels (the definition the lookup tables implement)."""
    lum = lab[..., 0].astype(np.float32) * np.float32(100.0 / 255.0)
    a = lab[..., 1].astype(np.float32) - 128.0
    b = lab[..., 2].astype(np.float32) - 128.0
    chroma, hue = cv2.cartToPolar(a, b, angleInDegrees=True)
    out = np.zeros(lum.shape, dtype=bool)
    for c in ranges:
        m = (lum >= c.lightness[0]) & (lum <= c.lightness[1])
        m &= (chroma >= c.chroma[0]) & (chroma <= c.chroma[1])
        h0, h1 = c.hue_deg
        mh = (hue >= h0) & (hue <= h1) if h0 <= h1 else (hue >= h0) | (hue <= h1)
        if c.achromatic_below > 0.0:
            mh |= chroma < c.achromatic_below
        out |= m & mh
    return out


def test_colour_lookup_tables_match_the_lch_definition(rng: np.random.Generator) -> None:
    lab = rng.integers(0, 256, size=(200, 300, 3), dtype=np.uint8)
    wrap = VarietyModel("wrap", (ColorRange((10.0, 60.0), (5.0, 40.0), (330.0, 40.0), 8.0),))
    varieties = (*VARIETIES.values(), wrap)
    det = GrapeDetector(DetectorConfig(variety=varieties[0], extra_varieties=varieties[1:]))
    classes = det._lut.classify(lab)
    for i, v in enumerate(varieties):
        np.testing.assert_array_equal((classes & (1 << i)) > 0, _lch_reference(lab, v.colors))
    stem = (classes & 128) > 0
    np.testing.assert_array_equal(stem, _lch_reference(lab, det.config.stem.colors))
    too_many = tuple(dataclasses.replace(VARIETIES["red"], name=f"v{i}") for i in range(8))
    with pytest.raises(PerceptionError, match="at most 7 varieties"):
        GrapeDetector(DetectorConfig(variety=too_many[0], extra_varieties=too_many[1:]))


def test_red_and_black_bunches_side_by_side_keep_their_varieties(renderer: Renderer) -> None:
    rng = np.random.default_rng(13)
    red = make_scene(rng, [(-0.06, -0.1, 0.8)], variety="red")
    black = make_scene(rng, [(0.06, -0.1, 0.82)], variety="black")
    scene = make_scene(rng, [])
    scene.bunches = red.bunches + black.bunches
    frame = renderer.render(scene, rng, depth_noise=0.001)
    dets = GrapeDetector(DetectorConfig.for_varieties(["white", "red", "black"])).detect(frame)
    assert [d.variety for d in dets] == ["red", "black"]
    assert np.all(_match(dets, world_truth(frame, scene)) < 0.01)


@pytest.mark.parametrize("variety", ["white", "red", "black"])
def test_bunch_behind_a_leaf_found_by_its_shoulders_and_stem(
    renderer: Renderer, variety: str
) -> None:
    # A leaf hides all but a 2.5 cm band of the bunch's shoulders: the berry area is below
    # min_bunch_area_m2, but the stem on top of it vouches for the bunch (stem_area_fraction).
    rng = np.random.default_rng(7)
    scene = make_scene(rng, [(0.0, -0.1, 0.8)], variety=variety, width=0.09)
    leaf_top = (-0.1 + 0.025) * 0.7 / 0.8
    scene.leaves = [Leaf(np.array([0.0, leaf_top + 0.12, 0.7]), (0.4, 0.12))]
    frame = renderer.render(scene, rng, depth_noise=0.001)
    cfg = DetectorConfig.for_varieties(["white", "red", "black"])
    dets = GrapeDetector(cfg).detect(frame)
    assert len(dets) == 1 and dets[0].stem_found and dets[0].variety == variety
    assert _match(dets, world_truth(frame, scene))[0] < 0.005
    # The same blob without the stem allowance is too small to be a bunch.
    assert GrapeDetector(dataclasses.replace(cfg, stem_area_fraction=1.0)).detect(frame) == []
    # ... and with its stem hidden too, it stays noise (no stemless guess from a sliver).
    scene.leaves.append(Leaf(np.array([0.0, -0.13 * 0.7 / 0.8, 0.7]), (0.02, 0.025)))
    frame = renderer.render(scene, rng, depth_noise=0.001)
    assert GrapeDetector(dataclasses.replace(cfg, min_confidence=0.0)).detect(frame) == []
    with pytest.raises(PerceptionError, match=r"stem_area_fraction must be in \(0, 1\]"):
        DetectorConfig(stem_area_fraction=0.0)


@pytest.mark.parametrize("leaf_half_height", [0.045, 0.055])
def test_stem_is_claimed_once_by_a_bunch_split_by_a_leaf(
    renderer: Renderer, leaf_half_height: float
) -> None:
    # A leaf too tall to bridge cuts a long bunch into an upper part (with the stem) and a lower
    # part. The lower part must not take the same stem through the gap (that gave two detections
    # with one cut point in one view, one of them a false positive after fusion).
    rng = np.random.default_rng(8)
    scene = make_scene(rng, [(0.0, -0.1, 0.8)], width=0.10, length=0.24)
    hy = leaf_half_height
    scene.leaves = [Leaf(np.array([0.0, (-0.065 + hy) * 0.7 / 0.8, 0.7]), (0.4, hy * 0.7 / 0.8))]
    frame = renderer.render(scene, rng, depth_noise=0.001)
    dets = GrapeDetector(DetectorConfig.for_varieties(["white", "red", "black"])).detect(frame)
    assert sum(d.stem_found for d in dets) == 1
    stem_det = next(d for d in dets if d.stem_found)
    assert _match([stem_det], world_truth(frame, scene))[0] < 0.005
