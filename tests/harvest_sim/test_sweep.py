"""Sweep machinery with stand-in episodes: parallel = serial = Dask, crashes, resume, statistics."""

from __future__ import annotations

import csv
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from harvest_sim import sweep
from harvest_sim.cli import main as cli_main
from harvest_sim.exceptions import HarvestSimError, ScenarioError
from harvest_sim.report import REPORT_SCHEMA, write_json

SCENARIO = "harvest_single_arm"


# --- stand-in episodes (module level: pickled by reference into the worker processes) ---------
def fake_episode(scenario: str, seed: int, out_dir: Path) -> dict:
    """A deterministic report shaped like the real one; appends its pid to ``ran.txt``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / "ran.txt", "a", encoding="utf-8") as handle:
        handle.write(f"{os.getpid()}\n")
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(3):
        detected = bool(rng.random() < 0.9)
        reachable = bool(detected and rng.random() < 0.8)
        in_box = bool(reachable and rng.random() < 0.7)
        rows.append({"id": i, "detected": detected, "reachable": reachable, "grasped": in_box,
                     "cut": in_box, "in_box": in_box,
                     "cycle_time_s": float(rng.uniform(10, 20)) if reachable else None,
                     "localization_error_m": float(rng.uniform(0, 0.02)) if detected else None,
                     "failure": None if in_box else ("unreachable" if detected and not reachable
                                                     else "not_detected" if not detected
                                                     else "grasp_missed")})
    report = {"schema": REPORT_SCHEMA, "kind": "run", "scenario_name": Path(scenario).stem,
              "seed": seed, "outcome": "success" if all(r["in_box"] for r in rows) else "failed",
              "error": None, "bunches": rows,
              "summary": {"real_time_factor": 5.0 + seed, "real_time_factor_cpu": 6.0 + seed},
              "safety": {"min_joint_limit_margin": 0.01 * (seed + 1),
                         "min_wall_distance_m": 0.2 - 0.01 * seed,
                         "violations": {"joint_limits": seed % 2, "walls": 0},
                         "violations_count": seed % 2},
              "controller": {"hqp_steps": 1000, "zeta_step_max_abs": 0.1 * (seed + 1),
                             "zeta_step_max_norm": 0.2 * (seed + 1),
                             "hqp_level_failures": {"operational": 0, "swivel": seed,
                                                    "posture": 1}},
              "threads": os.environ.get("OMP_NUM_THREADS")}
    write_json(out_dir / "report.json", report)
    return report


def raising_episode(scenario: str, seed: int, out_dir: Path) -> dict:
    if seed == 2:
        raise RuntimeError("stand-in failure on seed 2")
    return fake_episode(scenario, seed, out_dir)


def dying_episode(scenario: str, seed: int, out_dir: Path) -> dict:
    if seed == 1:
        os._exit(3)  # the worker process dies without a word, like a segfault
    return fake_episode(scenario, seed, out_dir)


def per_seed(result: sweep.SweepResult) -> dict:
    return {s: sweep.episode_result(r["report"]) for s, r in result.records.items()}


def expected(seeds, tmp_path: Path) -> dict:
    """Per-seed results of the stand-in run in this process (the reference)."""
    return {s: sweep.episode_result(fake_episode(SCENARIO, s, tmp_path / "reference" / str(s)))
            for s in seeds}


def ran_count(out: Path, seed: int) -> int:
    path = sweep.episode_dir(out, seed) / "ran.txt"
    return len(path.read_text().split()) if path.exists() else 0


# --- seeds and statistics -------------------------------------------------------------------
@pytest.mark.parametrize(("spec", "seeds"), [
    ("0:4", [0, 1, 2, 3]), ("7", [7]), ("1,4,7", [1, 4, 7]), ("0:2, 10, 12:14", [0, 1, 10, 12, 13]),
])
def test_parse_seeds(spec, seeds):
    assert sweep.parse_seeds(spec) == seeds


@pytest.mark.parametrize(("spec", "match"), [
    ("5:2", "range '5:2' is empty"), ("a:b", "'a:b' is not a seed or range"),
    ("-1", "seeds must be >= 0"), ("1,1", "seed 1 listed twice"), ("", "empty"),
    ("1:2:3", "not a seed or range"), ("0:3,2", "seed 2 listed twice"),
])
def test_parse_seeds_rejects_bad_specs(spec, match):
    with pytest.raises(ScenarioError, match=match):
        sweep.parse_seeds(spec)


def test_bad_seeds_on_the_command_line_exit_2_with_one_line(capsys):
    assert cli_main(["sweep", SCENARIO, "--seeds", "5:2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--seeds '5:2'" in err[0] and "allowed: A:B" in err[0]
    assert cli_main(["sweep", SCENARIO, "--seeds", "0:2", "--scheduler", "localhost"]) == 2
    assert "allowed: tcp://HOST:PORT" in capsys.readouterr().err


def test_wilson_interval_known_values_and_scipy():
    stats = pytest.importorskip("scipy.stats")
    lo, hi = sweep.wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.27753, abs=1e-5)  # Wilson 1927, z = 1.96
    lo, hi = sweep.wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(0.72247, abs=1e-5)
    lo, hi = sweep.wilson_interval(5, 10)
    assert (lo, hi) == pytest.approx((0.23659, 0.76341), abs=1e-5)
    assert sweep.wilson_interval(0, 0) is None
    rng = np.random.default_rng(0)
    for _ in range(50):
        n = int(rng.integers(1, 500))
        k = int(rng.integers(0, n + 1))
        lo, hi = sweep.wilson_interval(k, n)
        assert lo <= k / n <= hi
        ref = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert (lo, hi) == pytest.approx((ref.low, ref.high), abs=1e-9)
    with pytest.raises(ValueError, match="successes <= trials"):
        sweep.wilson_interval(3, 2)


def test_summary_records_the_detector(tmp_path, monkeypatch):
    """summary.json names the detector the episodes ran (and where it came from), and counts
    the detectors the episode reports name; `sweep --detector` passes it through."""
    res = sweep.run_sweep(SCENARIO, range(2), tmp_path / "a", workers=1, episode=fake_episode,
                          progress=False, plots=False, detector="oracle",
                          detector_from="--detector")
    assert res.summary["detector"] == {"spec": "oracle", "from": "--detector"}
    assert res.summary["detectors_reported"] == {"none (no detector stats)": 2}
    assert "oracle (from --detector)" in sweep.format_table(res.summary)
    seen = {}

    def fake_run_sweep(*args, **kwargs):
        seen.update(kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr("harvest_sim.commands.sweep.run_sweep", fake_run_sweep)
    assert cli_main(["sweep", SCENARIO, "--seeds", "0:1", "--detector", "oracle",
                     "--out", str(tmp_path / "b")]) == 130
    assert (seen["detector"], seen["detector_from"]) == ("oracle", "--detector")
    assert cli_main(["sweep", SCENARIO, "--seeds", "0:1", "--out", str(tmp_path / "b")]) == 130
    assert (seen["detector"], seen["detector_from"]) == ("builtin", "scenario")
    assert seen["episode"] is None  # the default episode: no per-episode plots
    assert cli_main(["sweep", SCENARIO, "--seeds", "0:1", "--episode-plots",
                     "--out", str(tmp_path / "b")]) == 130
    assert seen["episode"].func is sweep.default_episode and seen["episode"].keywords == \
        {"plots": True}
    assert cli_main(["sweep", SCENARIO, "--seeds", "0:1", "--episode-plots", "--detector",
                     "oracle", "--out", str(tmp_path / "b")]) == 130
    assert seen["episode"].keywords == {"detector": "oracle", "plots": True}


# --- executors ------------------------------------------------------------------------------
def test_two_workers_equal_one_worker_and_summary_fields(tmp_path):
    two = sweep.run_sweep(SCENARIO, range(4), tmp_path / "two", workers=2, episode=fake_episode,
                          progress=False)
    one = sweep.run_sweep(SCENARIO, range(4), tmp_path / "one", workers=1, episode=fake_episode,
                          progress=False, plots=False, fresh_process=False)
    assert per_seed(two) == per_seed(one) == expected(range(4), tmp_path)
    assert list(two.records) == [0, 1, 2, 3]
    # each episode in its own process, with one BLAS/OpenMP thread
    pids = {r["pid"] for r in two.records.values()}
    assert len(pids) == 4 and os.getpid() not in pids
    assert all(r["report"]["threads"] == "1" for r in two.records.values())

    summary = json.loads((tmp_path / "two" / "summary.json").read_text())
    assert summary["schema"] == "harvest-sim/sweep/1" and summary["status"] == "complete"
    rows = [row for s in range(4) for row in fake_episode(SCENARIO, s, tmp_path / "x")["bunches"]]
    in_box = sum(r["in_box"] for r in rows)
    reach = [r for r in rows if r["detected"] and r["reachable"]]
    sra = summary["success_rate_all"]
    assert (sra["successes"], sra["trials"]) == (in_box, 12)
    assert sra["ci95"][0] <= sra["value"] <= sra["ci95"][1]
    assert sra["ci95"] == pytest.approx(list(sweep.wilson_interval(in_box, 12)))
    srr = summary["success_rate_reachable"]
    assert (srr["successes"], srr["trials"]) == (sum(r["in_box"] for r in reach), len(reach))
    errors = [r["localization_error_m"] for r in rows if r["localization_error_m"] is not None]
    loc = summary["localization_error_m"]
    assert loc["median"] == pytest.approx(np.median(errors))
    assert loc["p95"] == pytest.approx(np.percentile(errors, 95))
    assert loc["max"] == pytest.approx(max(errors))
    fails = [r["failure"] for r in rows if r["failure"]]
    assert summary["failures"] == {f: fails.count(f) for f in set(fails)}
    assert summary["safety"]["violations_total"] == 2  # seeds 1 and 3
    assert summary["safety"]["minimum"]["min_joint_limit_margin"] == pytest.approx(0.01)
    assert summary["safety"]["minimum"]["min_wall_distance_m"] == pytest.approx(0.17)
    assert summary["episodes"]["finished"] == 4 and summary["episodes_per_hour"] > 0
    assert summary["wall_time_s"] > 0 and summary["cycle_time_s"]["n"] == in_box
    assert summary["real_time_factor"]["median"] == pytest.approx(6.5)       # 5 + seed
    assert summary["real_time_factor_cpu"]["min"] == pytest.approx(6.0)      # 6 + seed
    assert "CPU: median 7.50 (6.00-9.00)" in sweep.format_table(summary)
    # the HQP's failed levels pooled: swivel 0+1+2+3, posture 1 per episode, over 4,000 steps
    ctl = summary["controller"]
    assert ctl["hqp_steps"] == 4000 and ctl["level_failures"] == {
        "operational": 0, "swivel": 6, "posture": 4}
    assert ctl["level_failure_share"] == pytest.approx(10 / 4000)
    assert ctl["zeta_step_max_abs"]["max"] == pytest.approx(0.4)
    assert "10/4000 steps (0.250 %)" in sweep.format_table(summary)

    with open(tmp_path / "two" / "episodes.csv", newline="") as handle:
        table = list(csv.DictReader(handle))
    assert len(table) == 12 and table[0]["seed"] == "0" and "localization_error_m" in table[0]
    for name in ("localization_error.png", "cycle_time.png", "success_per_seed.png"):
        assert (tmp_path / "two" / "plots" / name).read_bytes()[:4] == b"\x89PNG"
    for s in range(4):
        report = json.loads((sweep.episode_dir(tmp_path / "two", s) / "report.json").read_text())
        assert report["seed"] == s and report["sweep"]["pid"] in pids


def test_raising_and_dying_episodes_are_recorded_and_the_others_finish(tmp_path):
    res = sweep.run_sweep(SCENARIO, range(4), tmp_path / "raise", workers=2,
                          episode=raising_episode, progress=False, plots=False,
                          fresh_process=False)
    assert [res.records[s]["outcome"] for s in range(4)] == ["success" if all(
        r["in_box"] for r in fake_episode(SCENARIO, s, tmp_path / "y")["bunches"]) else "failed"
        if s != 2 else "error" for s in range(4)]
    assert "RuntimeError: stand-in failure on seed 2" in res.records[2]["error"]
    assert "Traceback" in res.records[2]["report"]["traceback"]
    assert res.summary["failures"]["episode_error"] == 1

    res = sweep.run_sweep(SCENARIO, range(4), tmp_path / "die", workers=2, episode=dying_episode,
                          progress=False, plots=False, fresh_process=False)
    assert res.records[1]["outcome"] == "error" and res.records[1]["report"]["worker_died"]
    assert "worker process died" in res.records[1]["error"]
    assert all(res.records[s]["outcome"] != "error" for s in (0, 2, 3))
    assert res.summary["failures"]["worker_died"] == 1
    saved = json.loads((sweep.episode_dir(tmp_path / "die", 1) / "report.json").read_text())
    assert saved["outcome"] == "error" and saved["seed"] == 1
    # the healthy seeds give what they give alone
    assert {s: v for s, v in per_seed(res).items() if s != 1} == expected([0, 2, 3], tmp_path)


def test_resume_skips_finished_seeds_and_reruns_interrupted_ones(tmp_path, caplog):
    out = tmp_path / "sweep"
    sweep.run_sweep(SCENARIO, range(2), out, workers=2, episode=fake_episode, progress=False,
                    plots=False, fresh_process=False)
    # seed 2 was cut short: its report says so (what an interrupted episode leaves)
    write_json(sweep.episode_dir(out, 2) / "report.json",
               {"schema": REPORT_SCHEMA, "seed": 2, "outcome": "interrupted"})
    caplog.set_level("WARNING", logger="harvest_sim.sweep")
    res = sweep.run_sweep(SCENARIO, range(4), out, workers=2, episode=fake_episode,
                          progress=False, plots=False, fresh_process=False)
    assert res.skipped == [0, 1]
    assert "resume: 2 of 4 seeds already finished" in caplog.text
    assert [ran_count(out, s) for s in range(4)] == [1, 1, 1, 1]
    assert res.summary["episodes"]["resumed"] == 2 and res.summary["episodes"]["run"] == 2
    assert res.summary["success_rate_all"]["trials"] == 12
    assert per_seed(res) == expected(range(4), tmp_path)
    # errors are final unless asked
    bad = sweep.run_sweep(SCENARIO, [2], tmp_path / "err", workers=1, episode=raising_episode,
                          progress=False, plots=False)
    assert bad.records[2]["outcome"] == "error"
    again = sweep.run_sweep(SCENARIO, [2], tmp_path / "err", workers=1, episode=fake_episode,
                            progress=False, plots=False)
    assert again.skipped == [2]
    again = sweep.run_sweep(SCENARIO, [2], tmp_path / "err", workers=1, episode=fake_episode,
                            progress=False, plots=False, retry_errors=True)
    assert again.skipped == [] and again.records[2]["outcome"] != "error"
    with pytest.raises(ScenarioError, match="holds a sweep of scenario 'harvest_single_arm'"):
        sweep.run_sweep("other", [0], out, episode=fake_episode, progress=False)


def test_interrupted_sweep_keeps_finished_episodes(tmp_path, monkeypatch):
    out = tmp_path / "sweep"
    store = sweep._store
    calls = []

    def store_then_interrupt(out_dir, record):
        if calls:  # Ctrl-C while the second episode arrives
            raise KeyboardInterrupt
        store(out_dir, record)
        calls.append(record["seed"])

    monkeypatch.setattr(sweep, "_store", store_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(SCENARIO, range(4), out, workers=1, episode=fake_episode,
                        progress=False, plots=False)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["episodes"]["finished"] == 1
    monkeypatch.setattr(sweep, "_store", store)
    res = sweep.run_sweep(SCENARIO, range(4), out, workers=2, episode=fake_episode,
                          progress=False, plots=False, fresh_process=False)
    # seed 0 was stored by the sweep; seed 1 had written its own final report before Ctrl-C
    assert res.skipped == [0, 1] and res.summary["status"] == "complete"
    assert [ran_count(out, s) for s in range(4)] == [1, 1, 1, 1]


def test_dask_local_cluster_gives_the_local_results(tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        res = sweep.run_sweep(SCENARIO, range(3), tmp_path / "dask",
                              scheduler=cluster.scheduler_address, episode=fake_episode,
                              progress=False, plots=False)
        bad = sweep.run_sweep(SCENARIO, range(3), tmp_path / "dask-bad",
                              scheduler=cluster.scheduler_address, episode=raising_episode,
                              progress=False, plots=False)
    assert per_seed(res) == expected(range(3), tmp_path)
    assert res.summary["executor"]["kind"] == "dask"
    assert bad.records[2]["outcome"] == "error" and "seed 2" in bad.records[2]["error"]
    assert bad.records[0]["outcome"] != "error"


def test_missing_dask_gives_the_install_hint(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    with pytest.raises(HarvestSimError, match=r"pip install 'harvest-sim\[dask\]'"):
        sweep.run_sweep(SCENARIO, [0], tmp_path, scheduler="tcp://127.0.0.1:1",
                        episode=fake_episode, progress=False)


def test_unreachable_scheduler_is_a_clear_error(tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setattr(sweep, "DASK_CONNECT_TIMEOUT_S", 1.0)
    with pytest.raises(HarvestSimError, match="cannot connect to the Dask scheduler"):
        sweep.run_sweep(SCENARIO, [0], tmp_path, scheduler="tcp://127.0.0.1:9",
                        episode=fake_episode, progress=False)
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "error"


# --- the real episode -------------------------------------------------------------------------
@pytest.mark.slow
def test_tiny_real_sweep_writes_reports_and_resumes(tmp_path, caplog):
    """Two real episodes of a one-bunch, one-view variant of the shipped scenario (~10 s)."""
    yaml = pytest.importorskip("yaml")
    from control.resources import scenarios_dir

    data = yaml.safe_load((scenarios_dir() / f"{SCENARIO}.yaml").read_text())
    data["name"] = "tiny_harvest"
    data["world"]["bunches"]["count"] = [1, 1]
    data["camera"]["scan"]["views"] = 1
    path = tmp_path / "tiny_harvest.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "sweep"
    res = sweep.run_sweep(str(path), [0, 1], out, workers=2, progress=False)
    assert res.summary["episodes"]["finished"] == 2
    for seed in (0, 1):
        report = json.loads((sweep.episode_dir(out, seed) / "report.json").read_text())
        assert report["schema"] == REPORT_SCHEMA and report["seed"] == seed
        assert report["outcome"] in ("success", "failed"), report.get("error")
        assert len(report["bunches"]) == 1 and "min_joint_limit_margin" in report["safety"]
        assert (sweep.episode_dir(out, seed) / "episode.log").exists()
        # a sweep's episodes keep their data but draw no plots (--episode-plots does)
        assert (sweep.episode_dir(out, seed) / "timeseries.npz").exists()
        assert not (sweep.episode_dir(out, seed) / "plots").exists()
        assert not any(o.startswith("plots") for o in report["outputs"])
    assert res.summary["success_rate_all"]["trials"] == 2
    assert res.summary["scenario"] == "tiny_harvest"
    caplog.set_level("WARNING", logger="harvest_sim.sweep")
    again = sweep.run_sweep(str(path), [0, 1], out, workers=2, progress=False, plots=False)
    assert again.skipped == [0, 1] and "resume: 2 of 2 seeds" in caplog.text
    assert [sweep.episode_result(r["report"]) for r in again.records.values()] == \
        [sweep.episode_result(r["report"]) for r in res.records.values()]
