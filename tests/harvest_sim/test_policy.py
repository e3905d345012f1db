"""The policy acts on its detections, not on the truth: false, biased and bad detections."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from test_episode import _scenario

from harvest_sim.api import run_episode
from harvest_sim.scenario import load_scenario
from perception.detector import GrapeDetector


class ShiftingDetector:
    """The built-in detector with every cut point moved by ``bias`` and, optionally, one made-up
    detection at a fixed world point added to every frame that sees something."""

    def __init__(self, scenario_path: Path, bias=(0.0, 0.0, 0.0), fake_at=None) -> None:
        scenario = load_scenario(scenario_path)
        self.inner = GrapeDetector(scenario.perception.to_detector_config())
        self.bias = np.asarray(bias, float)
        self.fake_at = None if fake_at is None else np.asarray(fake_at, float)

    @staticmethod
    def _moved(frame, d, p_world, **extra):
        """``d`` with its cut point at ``p_world`` (world), in every frame it is given in."""
        rot, t = frame.cam_to_world[:3, :3], frame.cam_to_world[:3, 3]
        k = frame.intrinsics
        p_cam = rot.T @ (p_world - t)
        px = (k.fx * p_cam[0] / p_cam[2] + k.cx, k.fy * p_cam[1] / p_cam[2] + k.cy)
        return dataclasses.replace(d, peduncle_world=p_world, peduncle_cam=p_cam, peduncle_px=px,
                                   centroid_world=d.centroid_world + (p_world - d.peduncle_world),
                                   **extra)

    def detect(self, frame):
        out = []
        for d in self.inner.detect(frame):
            out.append(self._moved(frame, d, d.peduncle_world + self.bias))
            if self.fake_at is not None:
                out.append(self._moved(frame, d, self.fake_at, confidence=0.9 * d.confidence))
        return out


def _truth_cut_point(path: Path) -> np.ndarray:
    import pybullet as p

    from harvest_sim.world import World

    scenario = load_scenario(path)
    client = p.connect(p.DIRECT)
    try:
        world = World.build(client, scenario.world, scenario.camera, seed=0, robot=scenario.robot)
        return world.ground_truth()[0].cut_point
    finally:
        p.disconnect(client)


@pytest.mark.slow
def test_an_injected_false_detection_is_attempted_sensed_and_reported(tmp_path: Path) -> None:
    path = _scenario(tmp_path)
    cut = _truth_cut_point(path)
    fake = cut + np.array([0.12, 0.0, 0.0])  # along the row, where no stem hangs
    detector = ShiftingDetector(path, fake_at=fake)
    status, report = run_episode(path, 0, tmp_path / "fp", detector=detector)
    cands = {c["matched_bunch"]: c for c in report["candidates"]}
    assert set(cands) == {0, None}, report["candidates"]
    false = cands[None]
    np.testing.assert_allclose(false["estimate"], fake, atol=0.01)
    # attempted: the robot went there, closed on nothing, and said so
    assert false["grasp_attempts"] >= 1 and false["time_s"] > 2.0
    assert false["outcome"] in ("grasp_missed", "not_confirmed"), false
    assert false["reason"]
    assert false["bunches_held"] == [] and false["bunches_cut"] == []
    summary = report["summary"]
    assert summary["false_positives"] == 1 and summary["false_positive_attempts"] == 1
    assert summary["false_positive_time_s"] == pytest.approx(false["time_s"])
    # the real bunch is still harvested
    assert report["bunches"][0]["in_box"] and cands[0]["outcome"] == "released"
    assert status == 0


@pytest.mark.slow
def test_a_uniform_12_cm_bias_gives_failed_attempts_not_an_idle_robot(tmp_path: Path) -> None:
    path = _scenario(tmp_path)
    detector = ShiftingDetector(path, bias=(0.0, 0.12, 0.0))  # 12 cm off, towards the robot
    status, report = run_episode(path, 0, tmp_path / "bias", detector=detector)
    assert status == 1 and report["outcome"] == "failed"
    (cand,) = report["candidates"]
    assert cand["matched_bunch"] is None  # 12 cm from the truth: a false positive
    assert cand["outcome"] not in ("pending", "released") and cand["reason"]
    assert cand["grasp_attempts"] >= 1 and cand["time_s"] > 2.0  # the robot tried
    (row,) = report["bunches"]
    assert not row["in_box"] and row["reachable"] and row["failure"] == "not_detected"
    assert report["summary"]["false_positive_attempts"] == 1
    assert any("not in the crate" in why for why in report["outcome_reasons"])


def test_non_finite_and_far_detections_are_refused_before_planning(tmp_path: Path) -> None:
    import pybullet as p

    from harvest_sim.harvest.episode import HarvestEpisode

    client = p.connect(p.DIRECT)
    try:
        episode = HarvestEpisode(load_scenario(_scenario(tmp_path)), 0, client)
        policy = episode.policy

        def fused(point, confidence=0.9):
            return SimpleNamespace(peduncle_world=np.asarray(point, float), size_m=(0.1, 0.2),
                                   confidence=confidence, n_views=1)

        good = episode.world.ground_truth()[0].cut_point + 0.002
        cands = policy.make_candidates([fused([np.nan, 0.0, 1.5]), fused([np.inf, 1.0, 1.0]),
                                        fused(good + [0.0, 0.0, 50.0]), fused(good),
                                        fused(good + 0.01, 0.5),
                                        # 8 cm under the stem, inside its bunch: a part of it
                                        fused(good + [0.01, 0.0, -0.08], 0.95)])
        assert len(cands) == 1
        np.testing.assert_allclose(cands[0].estimate, good)
        reasons = [r["reason"] for r in policy.refused]
        assert sum("non-finite" in r for r in reasons) == 2
        assert any("from the camera" in r for r in reasons)
        assert any("duplicate" in r for r in reasons)
        assert any("inside the estimated body" in r for r in reasons)
    finally:
        p.disconnect(client)


def test_a_new_estimate_near_a_candidate_that_failed_uncut_is_a_new_candidate(
        tmp_path: Path) -> None:
    """A later scan's detection near a candidate that missed before its blade closed is tried
    again when it is a new estimate (farther than retry_radius_m from what was tried), and only
    ``new_estimate_retries`` times; near a released or cut candidate it is that bunch again."""
    import pybullet as p

    from harvest_sim.harvest.episode import HarvestEpisode
    from harvest_sim.harvest.policy import Candidate

    client = p.connect(p.DIRECT)
    try:
        episode = HarvestEpisode(load_scenario(_scenario(tmp_path)), 0, client)
        policy = episode.policy
        rec = policy.cfg.recovery

        def fused(point):
            return SimpleNamespace(peduncle_world=np.asarray(point, float), size_m=(0.1, 0.2),
                                   confidence=0.9, n_views=1)

        stem = episode.world.ground_truth()[0].cut_point
        missed = Candidate(0, stem + [0.0, 0.033, 0.0], 0.9, 0.2, outcome="grasp_missed")
        better, same = fused(stem + 0.001), fused(missed.estimate + 0.004)
        # without retries (the default) both are the failed candidate's bunch again
        assert rec.new_estimate_retries == 0
        assert policy.make_candidates([better], 1, earlier=[missed]) == []
        assert "seen again" in policy.refused[-1]["reason"]
        policy.cfg = policy.cfg.model_copy(
            update={"recovery": rec.model_copy(update={"new_estimate_retries": 1})})
        assert policy.make_candidates([same], 1, earlier=[missed]) == []
        assert "where an earlier candidate failed" in policy.refused[-1]["reason"]
        (new,) = policy.make_candidates([better], 1, earlier=[missed])
        np.testing.assert_allclose(new.estimate, better.peduncle_world)
        # a second failure there uses up the one retry
        new.outcome = "not_confirmed"
        third = fused(stem + [0.015, 0.015, 0.0])  # 2 cm from both: near both failures
        assert policy.make_candidates([third], 2, earlier=[missed, new]) == []
        assert "2 earlier candidates failed there" in policy.refused[-1]["reason"]
        # the blade closed on it (cut_failed, dropped): its bunch may be gone; released: taken
        for outcome, cut in (("cut_failed", True), ("released", False)):
            tried = Candidate(0, missed.estimate, 0.9, 0.2, outcome=outcome, cut_tried=cut)
            assert policy.make_candidates([better], 1, earlier=[tried]) == []
            assert "an earlier candidate's bunch" in policy.refused[-1]["reason"]
    finally:
        p.disconnect(client)
