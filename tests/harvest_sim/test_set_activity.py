"""Issue 16: the Set-Based CLIK's set-based tasks over a sweep (seed Fig. 11): per-phase shares
pooled over the episodes, a timeline per episode, written by ``sweep`` into its plots."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from harvest_sim import sweep
from harvest_sim.report import REPORT_SCHEMA, write_json
from harvest_sim.set_activity import episode_kinds, load_episode, sweep_activity

NAMES = np.array(["limit:arm_right_2_joint:lo", "limit:arm_right_2_joint:hi",
                  "wall:arm_right_elbow_link", "self:arm_left_6_link|upper_arm_right"])


def clik_episode(scenario: str, seed: int, out_dir: Path) -> dict:
    """A stand-in CLIK episode: 100 ticks, 60 ``ready`` then 40 ``grasp``; joint limit 2 active
    on ticks 0-29 (lo) and 40-49 (hi), the wall on ticks 50-79, self-collision only with seed 1
    on ticks 90-99."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    active = np.zeros((100, len(NAMES)))
    active[0:30, 0] = 1.0
    active[40:50, 1] = 1.0
    active[50:80, 2] = 1.0
    if seed == 1:
        active[90:100, 3] = 1.0
    np.savez(out_dir / "timeseries.npz", t=0.01 * np.arange(100),
             phase=np.array(["ready"] * 60 + ["grasp"] * 40), set_active=active,
             set_active_names=NAMES)
    report = {"schema": REPORT_SCHEMA, "kind": "run", "scenario_name": scenario, "seed": seed,
              "outcome": "success", "error": None, "bunches": [], "summary": {},
              "safety": {"violations": {}, "violations_count": 0}}
    write_json(out_dir / "report.json", report)
    return report


def test_kinds_group_the_rows_of_each_task() -> None:
    active = np.zeros((3, len(NAMES)))
    active[0, 1] = active[1, 2] = active[2, 3] = 1.0
    kinds = episode_kinds({"set_active": active, "set_active_names": NAMES})
    assert kinds["joint_limits"].tolist() == [True, False, False]
    assert kinds["walls"].tolist() == [False, True, False]
    assert kinds["self_collision"].tolist() == [False, False, True]
    assert episode_kinds({"t": np.zeros(3)}) is None  # an HQP episode has no set-based rows


def test_shares_per_phase_are_pooled_over_episodes(tmp_path) -> None:
    episodes = {}
    for seed in (0, 1):
        clik_episode("movo", seed, tmp_path / str(seed))
        episodes[seed] = load_episode(tmp_path / str(seed))
    stats = sweep_activity(episodes)
    ready, grasp = stats["phases"]["ready"], stats["phases"]["grasp"]
    assert (ready["ticks"], grasp["ticks"]) == (120, 80)
    assert ready["joint_limits"] == pytest.approx(80 / 120)   # ticks 0-29 and 40-49 of 60
    assert ready["walls"] == pytest.approx(20 / 120)          # ticks 50-59
    assert grasp["walls"] == pytest.approx(40 / 80)           # ticks 60-79
    assert grasp["joint_limits"] == 0.0 and ready["self_collision"] == 0.0
    assert grasp["self_collision"] == pytest.approx(10 / 80)  # seed 1 only
    assert stats["all"]["ticks"] == 200 and stats["all"]["walls"] == pytest.approx(60 / 200)
    assert sweep_activity({}) is None


def test_sweep_writes_the_figure_and_the_numbers(tmp_path) -> None:
    out = tmp_path / "sweep"
    sweep.run_sweep("movo_harvest_coordinated", range(3), out, workers=1, episode=clik_episode,
                    progress=False, fresh_process=False)
    summary = json.loads((out / "summary.json").read_text())
    activity = summary["set_based_activity"]
    assert activity["episodes"] == 3
    assert activity["phases"]["grasp"]["self_collision"] == pytest.approx(10 / 120)
    png = out / "plots" / "set_based_active.png"
    assert png.read_bytes()[:4] == b"\x89PNG" and summary["files"]["set_based_active_png"]


def hqp_episode(scenario: str, seed: int, out_dir: Path) -> dict:
    """A stand-in HQP episode: a time series without set-based rows."""
    report = clik_episode(scenario, seed, out_dir)
    np.savez(Path(out_dir) / "timeseries.npz", t=np.zeros(2), phase=np.array(["a", "b"]))
    return report


def test_a_sweep_without_set_based_tasks_draws_none(tmp_path) -> None:
    out = tmp_path / "hqp"
    sweep.run_sweep("harvest_single_arm", range(2), out, workers=1, episode=hqp_episode,
                    progress=False, fresh_process=False)
    summary = json.loads((out / "summary.json").read_text())
    assert "set_based_activity" not in summary
    assert not (out / "plots" / "set_based_active.png").exists()
