"""The oracle detector: true cut points of the visible bunches, with its noise model."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from harvest_sim.config.perception import OracleConfig
from harvest_sim.detectors import build_detector
from harvest_sim.oracle import OracleDetector
from harvest_sim.perception_eval import frame_truths
from harvest_sim.scenario import load_scenario
from harvest_sim.world import World


@pytest.fixture(scope="module")
def scanned():
    scenario = load_scenario("harvest_single_arm")
    camera = scenario.camera.model_copy(update={"width": 320, "height": 240})
    scenario = scenario.model_copy(update={"camera": camera})
    client = p.connect(p.DIRECT)
    world = World.build(client, scenario.world, scenario.camera, seed=2, robot=scenario.robot)
    frames = world.scan()
    yield scenario, world, frames
    p.disconnect(client)


def _oracle(world, seed: int = 0, **noise) -> OracleDetector:
    return OracleDetector(world, OracleConfig(**noise), seed, ("white", "red"))


def _visible_truth(world, frame) -> dict[int, np.ndarray]:
    truths = world.ground_truth()
    return {t.index: t.cut_point for t, v in zip(truths, frame_truths(truths, frame))
            if v.visible}


def test_perfect_oracle_gives_the_true_cut_points_of_the_visible_bunches(scanned) -> None:
    scenario, world, frames = scanned
    guarded = build_detector(scenario.model_copy(update={"perception": scenario.perception
                                                         .model_copy(update={"detector":
                                                                             "oracle"})}),
                             world, seed=2)
    assert guarded.oracle and guarded.stats()["oracle"] is True
    total = 0
    for frame in frames:
        truth = _visible_truth(world, frame)
        dets = guarded.detect(frame.to_rgbd())
        assert len(dets) == len(truth)
        points = np.array([d.peduncle_world for d in dets]).reshape(-1, 3)
        for cut in truth.values():
            assert np.min(np.linalg.norm(points - cut, axis=1)) < 1e-9
        total += len(truth)
    assert total >= 3
    inner = guarded.stats()["inner"]
    assert inner["detected"] == total and inner["rerendered_views"] == 0


def test_bias_and_depth_dependent_noise_along_the_camera_axes(scanned) -> None:
    _, world, frames = scanned
    frame = frames[len(frames) // 2]
    rgbd = frame.to_rgbd()
    rot, t = frame.cam_to_world[:3, :3], frame.cam_to_world[:3, 3]
    truth = _visible_truth(world, frame)
    bias = (0.01, 0.0, -0.02)
    dets = _oracle(world, bias_m=bias).detect(rgbd)
    for d in dets:
        true_cam = min((rot.T @ (c - t) for c in truth.values()),
                       key=lambda c: np.linalg.norm(c + bias - d.peduncle_cam))
        np.testing.assert_allclose(d.peduncle_cam - true_cam, bias, atol=1e-12)
    sigma = (0.002, 0.003, 0.004)
    noisy = _oracle(world, seed=7, sigma_m=sigma)
    errors, depths = [], []
    for _ in range(150):
        for d in noisy.detect(rgbd):
            true_cam = min((rot.T @ (c - t) for c in truth.values()),
                           key=lambda c: np.linalg.norm(c - d.peduncle_cam))
            errors.append(d.peduncle_cam - true_cam)
            depths.append(true_cam[2])
            z = true_cam[2]
            # the reported covariance is the noise model's: sigma_i (z / 1 m) ** (1, 1, 2)
            expected = np.array(sigma) * np.array([z, z, z * z])
            np.testing.assert_allclose(np.sqrt(np.diag(rot.T @ d.covariance @ rot)), expected,
                                       rtol=1e-9)
    errors, depths = np.array(errors), np.array(depths)
    normalized = errors / (np.array(sigma) * np.column_stack([depths, depths, depths ** 2]))
    assert len(errors) >= 300
    np.testing.assert_allclose(normalized.std(axis=0), 1.0, atol=0.12)
    np.testing.assert_allclose(normalized.mean(axis=0), 0.0, atol=0.12)
    # the same seed gives the same draws; another seed does not
    again = _oracle(world, seed=7, sigma_m=sigma).detect(rgbd)
    first = _oracle(world, seed=7, sigma_m=sigma).detect(rgbd)
    other = _oracle(world, seed=8, sigma_m=sigma).detect(rgbd)
    key = np.array([d.peduncle_world for d in first])
    assert np.array_equal(key, np.array([d.peduncle_world for d in again]))
    assert not np.allclose(key, np.array([d.peduncle_world for d in other]))


def test_misses_grow_with_occlusion_and_false_positives_sit_on_leaves(scanned) -> None:
    _, world, frames = scanned
    rgbd = frames[0].to_rgbd()
    assert _oracle(world, miss_base=1.0).detect(rgbd) == []
    truths = world.ground_truth()
    views = {v.index: v for v in frame_truths(truths, frames[0]) if v.visible}
    oracle = _oracle(world, seed=3, miss_per_occlusion=1.0)
    seen = {i: 0 for i in views}
    calls = 300
    for _ in range(calls):
        for d in oracle.detect(rgbd):
            i = min(views, key=lambda j: np.linalg.norm(truths[j].cut_point - d.peduncle_world))
            seen[i] += 1
    for i, v in views.items():  # detected with probability 1 - occluded fraction
        assert seen[i] / calls == pytest.approx(1.0 - v.occluded_fraction, abs=0.09)
    fp = _oracle(world, seed=4, false_positives_per_view=4.0, false_positive_sources=["leaf"])
    cuts = np.array([t.cut_point for t in truths])
    count = 0
    for _ in range(20):
        for d in fp.detect(rgbd):
            if np.min(np.linalg.norm(cuts - d.peduncle_world, axis=1)) < 1e-9:
                continue  # a true detection
            u, v = (int(x) for x in d.peduncle_px)
            assert frames[0].seg_body[v, u] == world.leaves
            assert d.variety in ("white", "red")
            count += 1
    assert count == fp.counts["false_positives"] and 40 <= count <= 130
