"""harvest-sim bench: schema, every entry measured or skipped with a reason, ratios."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

from harvest_sim import bench
from harvest_sim.cli import main as cli_main

EXPECTED = {
    ("hqp_step_per_level_calls", None), ("daqp_hierarchical", None),
    ("daqp_hierarchical_incl_matrices", None), ("hqp_step", "hqp_step_per_level_calls"),
    ("hqp_step", "daqp_hierarchical"), ("hqp_step", "daqp_hierarchical_incl_matrices"),
    ("hqp_step", None), ("hqp_step_native", "hqp_step"), ("hqp_step_native", None),
    ("hqp_step_native_step", "hqp_step_native"), ("hqp_step_native_step", "hqp_step"),
    ("hqp_step_harvest_native", "hqp_step_harvest_interpreted"),
    ("pybullet_calculate_jacobian", None),
    ("kinematics_both_tools", "pybullet_calculate_jacobian"), ("render_frame", None),
    ("detect_frame", "render_frame"), ("render_frame_field", "render_frame"),
    ("episode_realtime_factor", None),
    ("episode_realtime_factor_video", None), ("sweep_1_worker", None),
    ("sweep_2_workers", "sweep_1_worker"), ("sweep_parallel_efficiency", None),
    ("overview_frame", None), ("overview_frame_ground_fill", None),
    ("overview_frame_fast", "overview_frame"), ("overview_frame_fast", "overview_frame_ground_fill"),
    ("overview_frame_fast_pixels_differ", None), ("encode_frame_x264_medium", None),
    ("encode_frame", "encode_frame_x264_medium"), ("video_inline", None),
    ("video_render_1_worker", "video_inline"), ("video_render_2_workers", "video_inline"),
    ("render_head_camera", None), ("video_frames_mean_abs_diff", None),
}


def check_entry(entry: dict, by_key: dict) -> None:
    assert isinstance(entry["name"], str) and "vs" in entry
    if entry.get("skipped"):
        assert isinstance(entry["reason"], str) and entry["reason"]
        return
    if "value" in entry:
        assert isinstance(entry["unit"], str) and entry["unit"]
        assert entry["value"] is None or math.isfinite(entry["value"])
        assert "median_us" not in entry
        return
    assert entry["median_us"] > 0 and entry["p99_us"] >= entry["median_us"]
    if entry["vs"] is not None:
        base = by_key[(entry["vs"], None)]
        if not base.get("skipped"):
            assert entry["ratio"] == pytest.approx(base["median_us"] / entry["median_us"])


def test_bench_quick_writes_every_entry_measured_or_skipped(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert cli_main(["bench", "--quick", "--out", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert payload["schema"] == "harvest-sim/bench/1" and payload["quick"] is True
    by_key = {(e["name"], e["vs"]): e for e in payload["results"]}
    assert set(by_key) == EXPECTED
    for entry in payload["results"]:
        check_entry(entry, by_key)
    # --quick runs no real episode, and says why
    assert "--quick" in by_key[("episode_realtime_factor", None)]["reason"]
    growth = payload["hqp_growth"]
    if not by_key[("hqp_step", "hqp_step_per_level_calls")].get("skipped"):
        rows = [r["rows"] for r in growth["self_collision_rows"]]
        assert rows == sorted(rows) and len(rows) == 2
        assert [r["levels"] for r in growth["levels"]] == [4, 6]
    table = capsys.readouterr().out
    assert "hqp_step" in table and "skipped" in table and str(out) in table


def test_missing_module_is_skipped_with_the_reason(monkeypatch):
    monkeypatch.setitem(sys.modules, "daqp", None)
    payload = bench.run_bench(quick=True, sections=["hqp"])
    assert {(e["name"], e["vs"]) for e in payload["results"]} == \
        {k for k in EXPECTED if k[0].startswith(("hqp", "daqp"))
         and not k[0].startswith("hqp_step_harvest")}  # (from the episode section)
    for entry in payload["results"]:
        assert entry["skipped"] and "daqp" in entry["reason"]


def test_entries_and_ratio():
    base = bench.time_entry("slow", [2e-3, 4e-3, 3e-3])
    fast = bench.time_entry("fast", [1e-3, 1e-3, 1e-3], "slow", [2e-3, 4e-3, 3e-3])
    assert base["median_us"] == pytest.approx(3000.0) and base["ratio"] is None
    assert fast["ratio"] == pytest.approx(3.0)  # above 1: faster than its reference
    value = bench.value_entry("rtf", 4.5, "x real time")
    assert value["value"] == 4.5 and "median_us" not in value
    times = bench.round_robin({"a": lambda i: None, "b": lambda i: sum(range(100))}, 5)
    assert set(times) == {"a", "b"} and all(np.all(t >= 0) and t.size == 5
                                            for t in times.values())
    with pytest.raises(Exception, match="allowed: hqp, kinematics"):
        bench.run_bench(quick=True, sections=["nope"])
