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
