"""The tolerance envelope: options, the Wilson interval, envelope.json from stand-in episodes
(structure, resume, interruption), the line-of-sight axes of the oracle's bias, and one real
behaviour check (a large lateral error picks less than none)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from harvest_sim import envelope
from harvest_sim.cli import main as cli_main
from harvest_sim.exceptions import ScenarioError
from harvest_sim.oracle import sight_axes
from harvest_sim.report import REPORT_SCHEMA, write_json
from harvest_sim.sweep import wilson_interval

SCENARIO = "harvest_single_arm"


# --- stand-in episode (module level: pickled by reference into the worker processes) ---------
def fake_episode(scenario: str, seed: int, out_dir: Path) -> dict:
    """Reads its cell's scenario file: success falls with the injected error (|bias| > 12 mm
    misses); the built-in cell misses bunches more than 60 % hidden."""
    data = yaml.safe_load(Path(scenario).read_text(encoding="utf-8"))
    perception = data["perception"]
    bias = perception.get("oracle", {}).get("bias_sight_m", [0.0, 0.0, 0.0])
    err = math.hypot(*bias)
    rows = []
    for i in range(4):
        occluded = 0.25 * i
        detected = perception["detector"] == "oracle" or occluded <= 0.6
        reachable = i != 3 or seed % 2 == 0
        in_box = bool(detected and reachable and err <= 0.012)
        rows.append({"id": i, "detected": detected, "reachable": reachable, "grasped": in_box,
                     "cut": in_box, "in_box": in_box, "cycle_time_s": 12.0 if in_box else None,
                     "localization_error_m": err if detected else None,
                     "occluded_fraction": occluded,
                     "failure": None if in_box else "unreachable" if not reachable
                     else "not_detected" if not detected else "grasp_missed"})
    report = {"schema": REPORT_SCHEMA, "kind": "run", "scenario_name": data["name"],
              "seed": seed, "outcome": "success" if all(r["in_box"] for r in rows) else "failed",
              "error": None, "bunches": rows, "summary": {"dropped": 0, "knocked": 0},
              "safety": {}, "detector": {"source": perception["detector"]},
              "scene": {"light_level": 0.8 + 0.1 * seed, "lighting": {"sun_elevation_deg": 40}}}
    write_json(Path(out_dir) / "report.json", report)
    return report


def interrupting_episode(scenario: str, seed: int, out_dir: Path) -> dict:
    if "lateral-20mm" in str(scenario):
        raise KeyboardInterrupt
    return fake_episode(scenario, seed, out_dir)


# --- options -----------------------------------------------------------------------------------
def test_error_levels_and_axes_parse_and_refuse_bad_input():
    assert envelope.parse_error_levels("10, 0,5") == [0.0, 5.0, 10.0]
    assert envelope.parse_axes("lateral,approach") == ["lateral", "approach"]
    for bad in ("-5", "5,x", "", "5,5", "nan", "2000"):
        with pytest.raises(ScenarioError, match=r"^--error-mm .*allowed: "):
            envelope.parse_error_levels(bad)
    for bad in ("sideways", "", "lateral,lateral"):
        with pytest.raises(ScenarioError, match=r"^--axis .*allowed: .*approach, lateral"):
            envelope.parse_axes(bad)


@pytest.mark.parametrize("argv, option", [
    (["--error-mm", "-5"], "--error-mm"),
    (["--axis", "diagonal"], "--axis"),
    (["--seeds", "4:2"], "--seeds"),
    (["--workers", "0"], "--workers"),
])
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, option):
    args = ["envelope", SCENARIO, "--seeds", "0:1", "--out", str(tmp_path / "env"), *argv]
    assert cli_main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and option in err and "allowed" in err
    assert not (tmp_path / "env").exists()


# --- the interval ------------------------------------------------------------------------------
def test_wilson_interval_known_values():
    # Wilson (1927) / Newcombe (1998, Stat. Med. 17:857) method 3: 81/263 -> 0.2553-0.3662,
    # 15/148 -> 0.0624-0.1605, 0/10 -> 0-0.2775, 10/10 -> 0.7225-1
    for k, n, lo, hi in ((81, 263, 0.2553, 0.3662), (15, 148, 0.0624, 0.1605),
                         (0, 10, 0.0, 0.2775), (10, 10, 0.7225, 1.0), (5, 10, 0.2366, 0.7634)):
        got = wilson_interval(k, n)
        assert got == pytest.approx((lo, hi), abs=1e-4), (k, n, got)
    assert wilson_interval(0, 0) is None


# --- the axes ----------------------------------------------------------------------------------
def test_sight_axes_are_orthonormal_and_point_from_the_camera():
    cam = np.array([0.1, -0.9, 1.3])
    point = np.array([0.4, -0.2, 1.6])
    s = sight_axes(point, cam)
    assert s.T @ s == pytest.approx(np.eye(3), abs=1e-12)
    approach, lateral, vertical = s.T
    horizontal = (point - cam) * [1, 1, 0]
    assert approach == pytest.approx(horizontal / np.linalg.norm(horizontal))
    assert vertical == pytest.approx([0, 0, 1])
    assert lateral[2] == 0.0 and np.cross(approach, lateral)[2] == pytest.approx(1.0)


def test_oracle_adds_the_sight_bias(monkeypatch):
    """The oracle's bias_sight_m moves each detection by that vector in the sight axes."""
    from harvest_sim.config.perception import OracleConfig
    from harvest_sim.oracle import OracleDetector

    class Truth:
        index, body, variety, width, length = 0, 7, "white", 0.1, 0.2
        cut_point = np.array([0.3, 0.0, 1.5])
        centroid = np.array([0.3, 0.0, 1.4])

    class View:
        visible, occluded_fraction = True, 0.0

    monkeypatch.setattr("harvest_sim.oracle.view_truth", lambda *a, **k: View())
    pose = np.eye(4)
    pose[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # optical z along world +y
    pose[:3, 3] = [0.0, -0.8, 1.3]

    class Rendered:
        rgb = np.zeros((4, 4, 3), np.uint8)
        cam_to_world = pose
        seg_body = np.full((4, 4), 7)
        seg_link = np.full((4, 4), -1)
        depth_clean = np.ones((4, 4))

    class Camera:
        recent_frames = [Rendered()]

    class World:
        camera, leaves, trellis, bunches = Camera(), None, 99, []

        def ground_truth(self):
            return [Truth()]

    from perception.types import CameraIntrinsics, RgbdFrame

    k = CameraIntrinsics(fx=4.0, fy=4.0, cx=2.0, cy=2.0, width=4, height=4)
    frame = RgbdFrame(rgb=Rendered.rgb, depth=np.ones((4, 4), np.float32), intrinsics=k,
                      cam_to_world=pose)
    bias = (0.0, 0.03, 0.0)
    det = OracleDetector(World(), OracleConfig(bias_sight_m=bias), seed=0).detect(frame)[0]
    expected = Truth.cut_point + sight_axes(Truth.cut_point, pose[:3, 3]) @ np.array(bias)
    assert det.peduncle_world == pytest.approx(expected, abs=1e-12)
    assert np.linalg.norm(det.peduncle_world - Truth.cut_point) == pytest.approx(0.03)


# --- envelope.json from stand-in episodes ------------------------------------------------------
def test_tiny_envelope_json_structure_resume_and_plot(tmp_path):
    out = tmp_path / "env"
    res = envelope.run_envelope(SCENARIO, [0, 1], [0.0, 20.0], ["lateral"], out, workers=2,
                                episode=fake_episode, progress=False)
    env = json.loads((out / "envelope.json").read_text())
    assert env == json.loads(json.dumps(res.envelope))
    assert env["schema"] == "harvest-sim/envelope/1" and env["status"] == "complete"
    assert env["complete"] and env["missing"] == []
    assert env["episodes"] == {"total": 6, "finished": 6, "run": 6, "resumed": 0}
    assert set(env["cells"]) == {"oracle-0mm", "oracle-lateral-20mm", "builtin"}
    assert env["axes"] == ["lateral"] and env["error_mm"] == [0.0, 20.0]
    assert "lateral" in env["axis_definitions"] and "Bac" in env["citations"]["indicators"]
    # the level's error went through a validated scenario file
    cell = yaml.safe_load((out / env["cells"]["oracle-lateral-20mm"]["scenario_file"])
                          .read_text())
    assert cell["perception"] == {**cell["perception"], "detector": "oracle"}
    assert cell["perception"]["oracle"]["bias_sight_m"] == [0.0, 0.02, 0.0]
    zero, twenty = env["curves"]["lateral"]
    # 2 seeds x 4 bunches, bunch 3 unreachable on seed 1: 7 reachable
    assert zero["success_rate_reachable"]["trials"] == 7
    assert zero["success_rate_reachable"]["value"] == 1.0
    assert zero["success_rate_reachable"]["ci95"] == pytest.approx(list(wilson_interval(7, 7)))
    assert twenty["success_rate_reachable"]["value"] == 0.0
    assert twenty["failures_reachable"] == {"grasp_missed": 7}
    assert twenty["localization_error_m"]["median"] == pytest.approx(0.02)
    assert env["tolerance"]["lateral"]["largest_error_mm"] == 0.0
    assert env["tolerance"]["lateral"]["first_level_below_mm"] == 20.0
    b = env["builtin"]
    assert b["recall"]["successes"] == 6 and b["recall"]["trials"] == 8
    assert [x["bunches"] for x in b["by_occluded_fraction"]] == [2, 2, 2, 2, 0]
    assert b["by_occluded_fraction"][3]["recall"]["value"] == 0.0
    assert len(b["by_light_level"]) == envelope.LIGHT_BINS
    assert (out / "envelope.png").stat().st_size > 10_000
    summary = json.loads((out / "cells" / "builtin" / "summary.json").read_text())
    assert summary["detector"]["spec"] == "builtin"
    assert summary["detectors_reported"] == {"builtin": 2}
    # resume: nothing runs again
    again = envelope.run_envelope(SCENARIO, [0, 1], [0.0, 20.0], ["lateral"], out, workers=1,
                                  episode=fake_episode, progress=False)
    assert again.ran == 0 and again.skipped == 6
    assert again.envelope["curves"] == env["curves"]
    with pytest.raises(ScenarioError, match="holds the envelope of scenario"):
        envelope.run_envelope("harvest_dual_arm", [0], [0.0], ["lateral"], out,
                              episode=fake_episode, progress=False)


def test_interrupted_envelope_still_writes_what_is_missing(tmp_path):
    out = tmp_path / "env"
    with pytest.raises(KeyboardInterrupt):
        envelope.run_envelope(SCENARIO, [0], [0.0, 10.0, 20.0], ["lateral"], out, workers=1,
                              builtin=False, episode=interrupting_episode, progress=False)
    env = json.loads((out / "envelope.json").read_text())
    assert env["status"] == "interrupted" and not env["complete"]
    assert {"cell": "oracle-lateral-20mm", "seed": 0} in env["missing"]
    assert env["curves"]["lateral"][2]["episodes"]["missing"] == [0]
    assert env["curves"]["lateral"][2]["success_rate_reachable"]["value"] is None
    assert env["curves"]["lateral"][0]["success_rate_reachable"]["value"] == 1.0


# --- behaviour: a real episode ----------------------------------------------------------------
@pytest.mark.slow
def test_large_lateral_error_picks_less_than_none(tmp_path):
    """Seed 0 of the default scenario cut to two bunches (two real episodes, about 30 s each):
    40 mm across the fingers' closing direction (a 3 cm opening) loses picks that 0 mm makes,
    and the level reaches the episode through its scenario file."""
    from harvest_sim.scenario import read_yaml, resolve_scenario_path

    data = read_yaml(resolve_scenario_path(SCENARIO))
    data["world"]["bunches"] = {**data["world"]["bunches"], "count": [2, 2], "span_m": 0.5}
    small = tmp_path / "two_bunches.yaml"
    small.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    out = tmp_path / "env"
    res = envelope.run_envelope(str(small), [0], [0.0, 40.0], ["lateral"], out, workers=1,
                                builtin=False, progress=False)
    zero, forty = res.envelope["curves"]["lateral"]
    assert res.envelope["complete"], res.envelope["missing"]
    assert zero["success_rate_reachable"]["trials"] > 0
    assert zero["success_rate_reachable"]["value"] == 1.0
    assert forty["success_rate_reachable"]["value"] < zero["success_rate_reachable"]["value"]
    report = json.loads((out / "cells" / "oracle-lateral-40mm" / "episodes" / "seed-0" /
                         "report.json").read_text())
    # the oracle reported the bunches (40 mm off: beyond the scorer's 3 cm matching radius)
    assert report["detector"]["oracle"] is True and report["detector"]["inner"]["detected"] > 0
    assert report["scenario"]["perception"]["oracle"]["bias_sight_m"] == [0.0, 0.04, 0.0]
