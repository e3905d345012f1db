"""A whole row (issue 17): bad input, the drive's parts, the person guard, and short episodes with
a worker: base and torso still inside the freeze distance, arms stopped inside the stop
distance, the harvest resumed and finished after the worker leaves, a worker timeout."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from control.resources import scenarios_dir
from harvest_sim.cli import main
from harvest_sim.config.row import PersonSafetyConfig
from harvest_sim.exceptions import ScenarioError
from harvest_sim.harvest.drive import PurePursuit, turn_rate
from harvest_sim.harvest.policy import Candidate
from harvest_sim.harvest.row_policy import FREE, FREEZE, STOP, PersonGuard, RowPolicy, Station
from harvest_sim.scenario import load_scenario


def _row_dict() -> dict:
    return yaml.safe_load((scenarios_dir() / "harvest_row.yaml").read_text())


def _small(tmp_path: Path, name: str, worker: dict | None, end_x: float = 0.9,
           person: dict | None = None) -> Path:
    """Three bunches over 1.6 m, small images, one drive of about 0.9 m (end_x > 0)."""
    d = _row_dict()
    d["name"] = name
    w = d["world"]
    w["row"].update(length_m=4.0, centre_offset_m=0.8)
    w["bunches"].update(count=[3, 3], span_m=1.4, centre_offset_m=0.55)
    w["leaves"].update(canopy_density_per_m2=5.0, near_bunch=[0, 0])
    d["camera"].update(width=320, height=240)
    d["harvest"]["video"] = {"width": 320, "height": 180, "inset_width": 96}
    row = d["harvest"]["row"]
    row["end_x_m"] = end_x
    row["worker"] = worker
    row["person"] = {"freeze_distance_m": 1.5, "stop_distance_m": 0.6, "arm_speed_fraction": 0.4,
                     "timeout_s": 30.0, **(person or {})}
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


# ---- bad input ---------------------------------------------------------------------------------
def _bad(tmp_path: Path, edit) -> Path:
    d = _row_dict()
    edit(d)
    path = tmp_path / "bad_row.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


@pytest.mark.parametrize("edit, field, allowed", [
    (lambda d: d["harvest"]["row"].update(lateral_m=2.5), "harvest.row.lateral_m",
     "leaves the inter-row"),
    (lambda d: d["harvest"]["row"].update(path=[[0.0, -1.55], [5.0, -1.55], [9.0, -0.3]]),
     "harvest.row.path.2", "leaves the inter-row"),
    (lambda d: d["harvest"]["row"].update(end_x_m=30.0), "harvest.row.end_x_m", "built row"),
    (lambda d: d["harvest"]["row"]["worker"].update(path=[[5.0, -0.9], [-3.0, -0.9]]),
     "harvest.row.worker.path.0", "robot's start pose"),
    (lambda d: d["harvest"]["row"]["crate_capacity"].update(bunch_count=0),
     "harvest.row.crate_capacity.bunch_count", "allowed: an integer >= 1"),
    (lambda d: d["harvest"]["row"]["crate_capacity"].update(kg=0.0),
     "harvest.row.crate_capacity.kg", "allowed: > 0 kg"),
    (lambda d: (d["harvest"]["row"].update(rescan=True),
                d["harvest"]["recovery"].update(rescan_lift_m=None)),
     "harvest.row.rescan", "harvest.recovery.rescan_lift_m"),
])
def test_bad_row_input_exits_2_naming_file_and_field(tmp_path: Path, capsys, edit, field,
                                                       allowed) -> None:
    path = _bad(tmp_path, edit)
    with pytest.raises(ScenarioError, match="bad_row.yaml: " + field.replace(".", r"\.")):
        load_scenario(path)
    assert main(["run", str(path), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and field in err and allowed in err and "bad_row.yaml" in err


def test_the_row_scenario_loads() -> None:
    sc = load_scenario("harvest_row")
    assert sc.world.row.length_m >= 10.0 and sc.world.row.post_spacing_m == 2.5
    assert sc.world.bunches.count[0] >= 30 and sc.harvest.row.worker is not None


# ---- the drive and the guard, alone ---------------------------------------------------------
def test_pure_pursuit_brings_a_unicycle_to_the_stop() -> None:
    pp = PurePursuit([(0.0, -1.5), (4.0, -1.5)], 0.5, 0.3, 0.3, 0.5)
    x, y, yaw, dt = 0.0, -1.45, 0.1, 0.01  # off the line and turned a little
    for _ in range(3000):
        v, w, left = pp.command((x, y, yaw), 3.0, dt)
        if left < 0.01:
            break
        x, y, yaw = x + v * math.cos(yaw) * dt, y + v * math.sin(yaw) * dt, yaw + w * dt
    assert abs(x - 3.0) < 0.02 and abs(y + 1.5) < 0.01 and abs(yaw) < 0.05
    assert pp.v < 0.1  # the speed profile brakes to the goal
    assert abs(turn_rate(1.0, 0.0, 0.5, 0.8, dt)) == pytest.approx(0.008)  # ramps up


def test_a_candidate_out_of_reach_behind_the_window_sends_the_robot_back_once() -> None:
    """The stop logic alone (no world): an unreachable candidate behind the station's window is
    harvested from a stop behind (the nearest at the window's middle), then the row goes on
    where it was going, or to a pending candidate seen on the way if that is nearer; the same
    candidate never sends it back twice; candidates in the window or that failed otherwise
    stay as they are."""
    row = load_scenario("harvest_row").harvest.row
    lo, hi = row.stations.window_m
    policy = RowPolicy.__new__(RowPolicy)
    policy.row, policy.path = row, [(0.0, -1.55), (10.3, -1.55)]
    policy.pending, policy.behind, policy._went_back, policy._resume = [], [], set(), None
    ahead = []
    policy._stop_ahead = lambda x0: ahead.append(x0) or x0 + 1.2

    def cand(i, x, outcome):
        return Candidate(i, np.array([x, -0.2, 1.5]), 0.9, 0.2, outcome=outcome)

    behind = [cand(0, 2.2, "unreachable"), cand(1, 1.9, "unreachable")]
    others = [cand(2, 3.3, "unreachable"), cand(3, 2.0, "grasp_missed")]   # in the window; missed
    policy.hp = type("HP", (), {"candidates": behind + others})()
    st = Station(4, (3.6, -0.95, 1.57), 100.0, candidates=[0, 1, 2, 3])
    policy._collect_behind(st)
    assert policy.behind == behind and all(c.outcome == "pending" for c in behind)
    assert others[0].outcome == "unreachable" and others[1].outcome == "grasp_missed"
    assert policy._next_stop(3.6) == pytest.approx(2.2 - 0.5 * (lo + hi))
    assert ahead == [3.6] and policy.pending == behind       # where the row was going: 4.8
    # at the stop behind one of them fails again: it is not collected a second time
    behind[1].outcome = "unreachable"
    policy._collect_behind(Station(5, (2.05, -0.95, 1.57), 120.0, candidates=[0, 1]))
    assert policy.behind == []
    policy.pending = [cand(4, 4.0, "pending")]                # seen from the stop behind
    assert policy._next_stop(2.05) == pytest.approx(4.0 - lo - row.stations.margin_m)
    assert policy._next_stop(3.6) == pytest.approx(4.8)        # no candidate behind: ahead
    assert ahead == [3.6, 3.6]


def test_person_guard_freezes_stops_and_resumes_with_hysteresis() -> None:
    cfg = PersonSafetyConfig(freeze_distance_m=1.5, stop_distance_m=0.6, resume_hysteresis_m=0.1,
                             timeout_s=2.0)
    g = PersonGuard(cfg, 0.95)
    seq = [(3.0, FREE), (1.4, FREEZE), (0.5, STOP), (0.65, STOP), (0.75, FREEZE), (1.55, FREEZE),
           (1.7, FREE)]
    for k, (rng, want) in enumerate(seq):
        assert g.update(rng, 0.1 * k) == want, (rng, want)
    g.update(0.5, 10.0)
    assert not g.timed_out(11.0) and g.timed_out(12.5)
    assert g.params()["dof_switch.lock_arm_right"] == 1.0
    g.update(1.0, 13.0)
    p = g.params()
    assert p["dof_switch.lock_base"] == 1.0 and p["dof_switch.lock_torso_lift"] == 1.0
    assert p["dof_switch.lock_arm_right"] == 0.0  # set back: the compiled problem keeps values
    g.update(3.0, 14.0)
    assert g.params()["dof_switch.lock_torso_yaw"] == 0.0
    assert p["joint_velocity_limits.scale"] == pytest.approx(0.95 * 0.4)


# ---- episodes with a worker ---------------------------------------------------------------
@pytest.fixture(scope="module")
def worker_run(tmp_path_factory) -> tuple[dict, dict]:
    """A worker walks in from the far end at 1 m/s, stands 4 s beside the robot (inside the stop
    distance) while it works at its first station, then walks away."""
    tmp = tmp_path_factory.mktemp("row_worker")
    worker = {"path": [[4.0, -2.2], [-3.0, -2.2]], "speed_mps": 1.0, "start_s": 1.0,
              "pauses": [{"at_m": 3.7, "duration_s": 4.0}], "side": "aisle"}
    path = _small(tmp, "row_worker", worker)
    out = tmp / "run"
    status = main(["run", str(path), "--seed", "0", "--out", str(out)])
    report = json.loads((out / "report.json").read_text())
    arrays = dict(np.load(out / "timeseries.npz", allow_pickle=True))
    return {"status": status, "report": report}, arrays


@pytest.mark.slow
def test_base_and_torso_still_and_arms_stopped_near_the_worker(worker_run) -> None:
    run, a = worker_run
    rep = run["report"]
    assert rep["outcome"] in ("success", "failed"), rep.get("error")
    names = [str(n) for n in a["zeta_names"]]
    zeta = a["zeta"]
    person = a["person"]
    assert len(person) == len(zeta)
    state, rng = person[:, 1], person[:, 0]
    base_torso = [i for i, n in enumerate(names) if n.startswith(("base_", "torso_"))]
    arms = [i for i, n in enumerate(names) if n.startswith("arm_")]
    frozen, stopped = state >= 1, state >= 2
    assert frozen.sum() > 100 and stopped.sum() > 100  # > 1 s of each at 100 Hz
    assert float(np.max(np.abs(zeta[frozen][:, base_torso]))) < 1e-6
    assert float(np.max(np.abs(zeta[stopped][:, arms]))) < 1e-6
    # the guard acts on the range sensed at the end of the tick before
    inside = np.isfinite(rng[:-1]) & (rng[:-1] < 1.5)
    assert np.all(state[1:][inside] >= 1)
    inside_stop = np.isfinite(rng[:-1]) & (rng[:-1] < 0.6)
    assert np.all(state[1:][inside_stop] >= 2)
    w = rep["row"]["worker"]
    assert w["frozen_s"] > 1.0 and w["stopped_s"] > 1.0
    assert w["closest_approach_m"] < 0.6 and "stand-in for a person detector" in \
        w["person_range_source"]
    assert w["closest_approach_by_link_m"]["base_link"] >= w["closest_approach_m"]
    assert w["violations_arm_moving_inside_stop_distance_ticks"] == 0


@pytest.mark.slow
def test_the_harvest_resumes_and_finishes_after_the_worker_leaves(worker_run) -> None:
    run, a = worker_run
    rep = run["report"]
    state = a["person"][:, 1]
    last_stop = int(np.nonzero(state >= 2)[0][-1])
    t = a["t"]
    row = rep["row"]
    assert row["ended"] == "row_end", row["end_reason"]
    # candidates released after the worker left, and every truly reachable bunch in the crate
    released_after = [c for c in rep["candidates"] if c["outcome"] == "released"
                                    and c["t_start_s"] > t[last_stop]]
    assert released_after
    s = rep["summary"]
    assert s["in_box"] >= 2 and s["reachable"] == 3
    assert not [c for c in rep["candidates"] if c["outcome"] in ("pending", "not_attempted",
                                                                  "worker_timeout")]
    assert row["driven_m"] > 0.5 and len(row["stations"]) >= 2
    assert rep["safety"]["violations_count"] == 0
    g = row["grower"]
    assert g["bunches_per_h"] > 0 and g["time_share"]["waiting_for_worker"] > 0
    assert abs(sum(g["time_share"].values()) - 1.0) < 1e-6
    # while picking (not driving) the base is locked
    names = [str(n) for n in a["zeta_names"]]
    base = [i for i, n in enumerate(names) if n.startswith("base_")]
    phases = np.asarray(a["phase"]).astype(str)
    picking = ~np.isin(phases, ["drive", "turn", "wait_worker"])
    assert float(np.max(np.abs(a["zeta"][picking][:, base]))) < 1e-9
    assert float(np.max(np.abs(a["zeta"][phases == "drive"][:, base[0]]))) > 0.1


@pytest.mark.slow
def test_a_worker_standing_beside_the_robot_ends_the_station_with_a_reason(tmp_path) -> None:
    worker = {"path": [[3.0, -2.2], [-3.0, -2.2]], "speed_mps": 1.0, "start_s": 0.0,
              "pauses": [{"at_m": 2.7, "duration_s": 600.0}], "side": "aisle"}
    path = _small(tmp_path, "row_timeout", worker, end_x=0.0, person={"timeout_s": 3.0})
    out = tmp_path / "run"
    main(["run", str(path), "--seed", "0", "--out", str(out)])
    rep = json.loads((out / "report.json").read_text())
    assert rep["outcome"] in ("success", "failed"), rep.get("error")
    row = rep["row"]
    assert row["person_guard"]["timeouts"] >= 1
    st = row["stations"][0]
    reasons = {c["outcome"] for c in rep["candidates"]}
    assert st["ended"] == "worker_timeout" or row["ended"] == "worker_timeout" or \
        "worker_timeout" in reasons
    assert rep["summary"]["sim_time_s"] < 120.0  # ended, not hung


@pytest.mark.slow
def test_a_full_crate_ends_the_row_cleanly(tmp_path) -> None:
    path = _small(tmp_path, "row_crate", None, end_x=0.9)
    d = yaml.safe_load(path.read_text())
    d["harvest"]["row"]["crate_capacity"] = {"bunch_count": 1, "kg": None}
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    out = tmp_path / "run"
    main(["run", str(path), "--seed", "0", "--out", str(out)])
    rep = json.loads((out / "report.json").read_text())
    row = rep["row"]
    assert row["ended"] == "crate_full" and "crate is full" in row["end_reason"]
    assert row["crate"]["bunches"] == 1 and len(row["stations"]) == 1
    assert rep["summary"]["in_box"] == 1
    left = row["grower"]["left_on_vine_reasons"]
    assert left.get("crate_full", 0) + left.get("not_attempted", 0) >= 1


@pytest.mark.slow
def test_a_worker_exchanges_a_full_crate_and_the_harvest_goes_on(tmp_path) -> None:
    path = _small(tmp_path, "row_exchange", None, end_x=0.0)
    d = yaml.safe_load(path.read_text())
    d["harvest"]["row"]["crate_capacity"] = {"bunch_count": 1, "kg": None, "exchange_s": 2.0}
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    out = tmp_path / "run"
    main(["run", str(path), "--seed", "0", "--out", str(out)])
    rep = json.loads((out / "report.json").read_text())
    crate = rep["row"]["crate"]
    assert crate["exchanges"] and crate["collected_in_exchanges"]
    assert rep["row"]["ended"] != "crate_full"
    assert rep["summary"]["in_box"] >= len(crate["collected_in_exchanges"]) >= 1
    assert rep["row"]["grower"]["time_share"]["waiting_for_worker"] > 0


@pytest.mark.slow
def test_a_station_rescan_scans_again_lower_and_adds_no_known_bunch(tmp_path) -> None:
    """harvest.row.rescan: after each station's candidates the robot scans again with the torso
    lift 0.15 m lower (the views of the rescan's look phase), every station reports its new
    detections, and a bunch already a candidate does not become one again."""
    path = _small(tmp_path, "row_rescan", None, end_x=0.9)
    d = yaml.safe_load(path.read_text())
    d["harvest"]["row"]["rescan"] = True
    d["harvest"]["recovery"]["rescan_lift_m"] = -0.15
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    out = tmp_path / "run"
    main(["run", str(path), "--seed", "0", "--out", str(out)])
    rep = json.loads((out / "report.json").read_text())
    assert rep["outcome"] in ("success", "failed"), rep.get("error")
    stations = rep["row"]["stations"]
    assert stations and all(st["rescan_new_detections"] is not None for st in stations)
    assert rep["summary"]["phase_times_s"]["rescan_posture"] > 0.0
    data = np.load(out / "timeseries.npz")
    lift = list(data["q_names"]).index("torso_lift_joint")
    ready = float(load_scenario(path).harvest.ready_pose.get(
        "torso_lift_joint", data["q_d"][0, lift]))
    lows = data["q_d"][:, lift] < ready - 0.14
    assert lows.any()
    matched = [c["matched_bunch"] for c in rep["candidates"] if c["matched_bunch"] is not None]
    assert len(matched) == len(set(matched)), matched
