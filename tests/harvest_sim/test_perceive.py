"""`harvest-sim perceive`: scan, detect, fuse and score against ground truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from harvest_sim.cli import main
from harvest_sim.commands.perceive import perceive
from harvest_sim.perception_eval import match_points
from harvest_sim.scenario import load_scenario


def test_matching_is_one_to_one_nearest_first_within_the_radius() -> None:
    truth = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    det = np.array([[0.01, 0.0, 0.0], [0.005, 0.0, 0.0], [0.1, 0.0, 0.04], [0.5, 0.0, 0.0]])
    matches = match_points(det, truth, radius=0.03)
    # Detection 1 is nearest to bunch 0 and takes it; detection 0 is left over; detection 2 is
    # 4 cm from bunch 1 (outside 3 cm); detection 3 is far from everything.
    assert matches == [(1, 0, pytest.approx(0.005))]


def _small(tmp_path: Path) -> object:
    scenario = load_scenario("harvest_single_arm")
    camera = scenario.camera.model_copy(update={"width": 320, "height": 240})
    return scenario.model_copy(update={"camera": camera})


def test_perceive_small_scene_meets_recall_and_error_bounds(tmp_path: Path) -> None:
    scenario = _small(tmp_path)
    report = perceive(scenario, seed=3, out_dir=tmp_path)
    res = report["perception"]
    assert res["bunches_visible"] >= 3
    assert res["recall"] >= 0.75
    assert res["precision"] >= 0.6
    assert res["localization_error_m"]["median"] <= 0.010
    assert res["renderer"] == "tiny" and res["depth_noise"] is True
    assert len(res["views"]) == scenario.camera.scan.views
    on_disk = json.loads((tmp_path / "report.json").read_text())
    assert on_disk["kind"] == "perceive" and on_disk["outcome"] in ("ok", "failed")
    assert on_disk["perception"]["bunches"][0]["gt_id"] == 0
    for rel in res["overlays"]:
        assert (tmp_path / rel).stat().st_size > 1000


def test_cli_perceive_bad_scenario_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["perceive", "no_such_scenario"]) == 2
    assert "no such scenario" in capsys.readouterr().err


def test_perception_section_builds_the_detector_config() -> None:
    from pydantic import ValidationError

    from harvest_sim.config.perception import PerceptionConfig

    cfg = PerceptionConfig(varieties=["red", "black"], max_range_m=1.5, cut_fraction=0.4)
    det = cfg.to_detector_config()
    assert [v.name for v in det.varieties] == ["red", "black"]
    assert det.max_range_m == 1.5 and det.stem.cut_fraction == 0.4
    assert [v.name for v in cfg.to_detector_config(["white"]).varieties] == ["white"]
    assert [v.name for v in PerceptionConfig().to_detector_config().varieties] == [
        "white", "red", "black"]
    with pytest.raises(ValidationError, match="min_range_m .* must be < max_range_m"):
        PerceptionConfig(min_range_m=2.0, max_range_m=1.0)
    with pytest.raises(ValidationError, match="varieties"):
        PerceptionConfig(varieties=["green"])
    with pytest.raises(ValidationError, match="Extra inputs are not permitted"):
        PerceptionConfig(colour="red")


def test_perceive_full_resolution_leaf_hidden_stems() -> None:
    # Seed 19 has two bunches whose stems meet the berries behind a leaf (missed by the
    # per-variety detector of the first version); all three varieties are configured.
    report = perceive(load_scenario("harvest_single_arm"), seed=19, out_dir=None)
    res = report["perception"]
    assert res["bunches_visible"] >= 5
    assert res["recall"] == 1.0 and res["false_positives"] == 0
    assert res["localization_error_m"]["max"] <= 0.015
