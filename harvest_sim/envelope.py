"""The tolerance envelope: harvest success against an injected localization error, per axis.

``harvest-sim envelope SCENARIO --seeds 0:20 --error-mm 0,5,10,15,20,30 --axis approach,lateral,
vertical`` runs the oracle detector (the simulator's true cut points, :mod:`harvest_sim.oracle`)
with a constant error of each magnitude along each axis, on the sweep machinery
(:mod:`harvest_sim.sweep`: local worker processes or a Dask cluster), and pools the episodes'
per-bunch rows into success rates over the truly reachable bunches with 95 % Wilson score
intervals (Wilson 1927; :func:`harvest_sim.sweep.wilson_interval`) and the failure causes per
level. The curve answers "how much localization error can the picking take?": it measures the
end effector's *picking volume* (the region of cut-point error inside which a pick still
succeeds), and it reports the indicators of Bac et al. (2014, "Harvesting robots for high-value
crops: state-of-the-art review and challenges ahead", J. Field Robotics 31(6):888-911):
localization (the measured error), detachment (``cut``), harvest success (``in_box``), damage
(drops and knocked bunches) and cycle time.

The axes (``OracleConfig.bias_sight_m``, :func:`harvest_sim.oracle.sight_axes`), per bunch and
view, from the head camera's position to the bunch's true cut point:

- ``approach``: horizontal, camera → cut point (+: the estimate lies beyond the true point, deeper
  in the canopy). The tool approaches along the horizontal line shoulder → cut point, turned by
  the planner's yaw offsets (0, ±25°) and tilted to the cut point's elevation, so this is the
  tool's approach axis to within those angles;
- ``lateral``: horizontal, up × approach (+: to the left seen from the robot); the fingers'
  closing direction of a tool approaching along ``approach``;
- ``vertical``: world up (+: up, along the hanging peduncle).

One episode per (level, axis, seed): the 0 mm level is one set of runs shared by every axis.
Every level's scenario is the given one with ``perception.detector: oracle`` and
``perception.oracle.bias_sight_m`` set, written to ``DIR/scenarios/<cell>.yaml`` and validated
like any scenario file, so each episode's report.json holds the resolved level; the scenario's
own oracle noise model (default: none) stays on. With ``--builtin`` (the default) one more set
of runs uses the built-in detector, and the envelope adds its recall and success against the
bunches' occluded fraction and the episode's light level (both drawn from the seed; the report's
``bunches[].occluded_fraction`` and ``scene.light_level``).

The directory ``DIR``: ``cells/<cell>/episodes/seed-N/`` (run directories, as in a sweep),
``cells/<cell>/summary.json`` (a sweep summary per cell), ``envelope.json`` (schema
``harvest-sim/envelope/1``, docs/CONTRACTS.md §9) and ``envelope.png``. Like a sweep it is
resumable (finished episodes are not run again), locked while it runs, and an interrupted or
failed envelope still writes ``envelope.json`` with ``status`` and what is ``missing``.
"""

from __future__ import annotations

import copy
import logging
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from harvest_sim.exceptions import ScenarioError
from harvest_sim.report import atomic_write_bytes, write_figure_png, write_json
from harvest_sim.sweep import (
    SWEEP_SCHEMA,
    EpisodeFn,
    Job,
    bunch_rows,
    check_scheduler_address,
    default_episode,
    distribution,
    episode_dir,
    load_finished,
    lock_out_dir,
    rate,
    run_jobs_dask,
    run_jobs_local,
    summarize,
)
from harvest_sim.sweep import _store as store_record

log = logging.getLogger(__name__)

ENVELOPE_SCHEMA = "harvest-sim/envelope/1"
#: The axes of the injected error, in the order of ``OracleConfig.bias_sight_m``.
AXES = ("approach", "lateral", "vertical")
AXIS_DEFINITIONS = {
    "approach": "horizontal unit vector from the head camera to the bunch's true cut point "
                "(+: beyond it, into the canopy); the tool's approach axis to within its yaw "
                "turn (0, ±25°), the shoulder's offset from the head and its tilt",
    "lateral": "horizontal, up × approach (+: to the left seen from the robot); the closing "
               "direction of fingers that approach along `approach`",
    "vertical": "world up (+: up, along the hanging peduncle)",
}
#: Largest error level accepted [mm] (the oracle's bias bound is 1 m).
MAX_ERROR_MM = 1000.0
#: Success rate the tolerance is read at (project's choice, the brief's 90 %).
TOLERANCE_THRESHOLD = 0.9
#: Bins of the occluded fraction for the built-in detector's recall and success (project's choice).
OCCLUSION_BINS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
#: Number of equal-width light-level bins between the lowest and highest seen (project's choice).
LIGHT_BINS = 4
BUILTIN_CELL = "builtin"
CITATIONS = {
    "indicators": "Bac, C.W., van Henten, E.J., Hemming, J., Edan, Y. (2014). Harvesting robots "
                  "for high-value crops: state-of-the-art review and challenges ahead. Journal of "
                  "Field Robotics 31(6), 888-911. doi:10.1002/rob.21525 (indicators: "
                  "localization, detachment, harvest success, damage, cycle time)",
    "picking_volume": "the end effector's picking volume: the region of cut-point (localization) "
                      "error inside which a pick still succeeds; this envelope measures it along "
                      "three axes",
    "interval": "Wilson, E.B. (1927). Probable inference, the law of succession, and statistical "
                "inference. Journal of the American Statistical Association 22(158), 209-212 "
                "(95 % score interval)",
}


# ------------------------------------------------------------------------------------------------
# options
# ------------------------------------------------------------------------------------------------
def parse_error_levels(spec: str) -> list[float]:
    """Error magnitudes [mm] from ``"0,5,10"``: non-negative, finite, at most MAX_ERROR_MM,
    not repeated; returned sorted."""
    allowed = (f"allowed: a comma list of error magnitudes in mm, each >= 0 and <= "
               f"{MAX_ERROR_MM:g}, such as 0,5,10,15,20,30")
    items = [p.strip() for p in str(spec).split(",")]
    if not any(items):
        raise ScenarioError(f"--error-mm {spec!r}: empty; {allowed}")
    levels: list[float] = []
    for item in items:
        try:
            value = float(item)
        except ValueError:
            raise ScenarioError(f"--error-mm {spec!r}: {item!r} is not a number; "
                                f"{allowed}") from None
        if not math.isfinite(value) or value < 0.0 or value > MAX_ERROR_MM:
            raise ScenarioError(f"--error-mm {spec!r}: {item!r} is out of range; {allowed}")
        if value in levels:
            raise ScenarioError(f"--error-mm {spec!r}: {item!r} listed twice; {allowed}")
        levels.append(value)
    return sorted(levels)


def parse_axes(spec: str) -> list[str]:
    """Axes from ``"approach,lateral"`` (in the given order, not repeated)."""
    allowed = f"allowed: a comma list of {', '.join(AXES)}"
    items = [p.strip().lower() for p in str(spec).split(",")]
    if not any(items):
        raise ScenarioError(f"--axis {spec!r}: empty; {allowed}")
    out: list[str] = []
    for item in items:
        if item not in AXES:
            raise ScenarioError(f"--axis {spec!r}: unknown axis {item!r}; {allowed}")
        if item in out:
            raise ScenarioError(f"--axis {spec!r}: {item!r} listed twice; {allowed}")
        out.append(item)
    return out


# ------------------------------------------------------------------------------------------------
# cells: one scenario variant each
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Cell:
    """One set of runs: the oracle with an error along an axis (``axis`` None at 0 mm, shared by
    every axis), or the built-in detector (``detector="builtin"``)."""

    name: str
    detector: str
    axis: str | None = None
    error_mm: float = 0.0

    @property
    def bias_sight_m(self) -> list[float]:
        bias = [0.0, 0.0, 0.0]
        if self.axis is not None:
            bias[AXES.index(self.axis)] = self.error_mm / 1000.0
        return bias


def _mm_text(value: float) -> str:
    return f"{value:g}".replace(".", "p")


def make_cells(levels: Sequence[float], axes: Sequence[str], builtin: bool) -> list[Cell]:
    """The cells of an envelope: 0 mm once (if asked for), each other level per axis, then the
    built-in detector."""
    cells = []
    if 0.0 in levels:
        cells.append(Cell("oracle-0mm", "oracle"))
    for axis in axes:
        for level in levels:
            if level > 0.0:
                cells.append(Cell(f"oracle-{axis}-{_mm_text(level)}mm", "oracle", axis,
                                  float(level)))
    if builtin:
        cells.append(Cell(BUILTIN_CELL, "builtin"))
    return cells


def cell_scenario(base: dict[str, Any], cell: Cell) -> dict[str, Any]:
    """The scenario data of ``cell``: the base file's data with the detector and the error set."""
    data = copy.deepcopy(base)
    perception = dict(data.get("perception") or {})
    perception["detector"] = cell.detector
    if cell.detector == "oracle":
        oracle = dict(perception.get("oracle") or {})
        oracle["bias_sight_m"] = cell.bias_sight_m
        perception["oracle"] = oracle
    data["perception"] = perception
    what = (f"the oracle, {cell.error_mm:g} mm along {cell.axis}" if cell.axis else
            "the oracle, no injected error" if cell.detector == "oracle" else
            f"the {cell.detector} detector")
    data["description"] = f"{data.get('description', '')} [envelope cell {cell.name}: {what}]"
    return data


def write_cell_scenarios(scenario: str, cells: Sequence[Cell], out_dir: Path) -> dict[str, Path]:
    """Write and validate every cell's scenario file; returns their paths by cell name.

    Raises:
        ScenarioError: the base scenario is bad, has no harvest section, or a variant does not
            validate (one line, naming the file and field).
    """
    from harvest_sim.scenario import load_scenario, read_yaml, resolve_scenario_path

    base_scenario = load_scenario(scenario)  # bad input before anything is written
    if base_scenario.harvest is None:
        raise ScenarioError(f"{base_scenario.source_path}: harvest: required for `envelope`; "
                            "allowed: a harvesting scenario such as harvest_single_arm")
    base = read_yaml(resolve_scenario_path(scenario))
    folder = Path(out_dir) / "scenarios"
    paths = {}
    for cell in cells:
        path = folder / f"{cell.name}.yaml"
        text = ("# written by harvest-sim envelope: the scenario "
                f"{base_scenario.name!r} for the cell {cell.name}\n" +
                yaml.safe_dump(cell_scenario(base, cell), sort_keys=False))
        if not path.is_file() or path.read_text(encoding="utf-8") != text:
            atomic_write_bytes(path, text.encode("utf-8"))
        load_scenario(path)  # validated like any scenario file
        paths[cell.name] = path.resolve()
    return paths


def cell_dir(out_dir: Path, cell: Cell | str) -> Path:
    """The sweep-like directory of one cell."""
    return Path(out_dir) / "cells" / (cell if isinstance(cell, str) else cell.name)


# ------------------------------------------------------------------------------------------------
# pooled numbers
# ------------------------------------------------------------------------------------------------
def _count_rate(rows: Sequence[dict], hit: Callable[[dict], bool]) -> dict[str, Any]:
    return rate(sum(bool(hit(r)) for r in rows), len(rows))


def level_entry(cell: Cell, error_mm: float, records: dict[int, dict],
                seeds: Sequence[int]) -> dict[str, Any]:
    """One point of a curve: success (reachable and all), detection, failures, measured
    localization error, cycle time, damage, and which seeds are missing."""
    rows = [row for rec in records.values() for row in bunch_rows(rec["report"])]
    reach = [r for r in rows if r.get("reachable")]
    failures: dict[str, int] = {}
    failures_all: dict[str, int] = {}
    for r in rows:
        if r.get("failure"):
            failures_all[str(r["failure"])] = failures_all.get(str(r["failure"]), 0) + 1
            if r.get("reachable"):
                failures[str(r["failure"])] = failures.get(str(r["failure"]), 0) + 1
    errors = [s for s, rec in records.items() if rec.get("outcome") == "error"]
    damage = {"dropped": 0, "knocked": 0, "wrong_bunch_cuts": 0}
    for rec in records.values():
        summ = rec["report"].get("summary")
        if isinstance(summ, dict):
            for key in damage:
                value = summ.get(key)
                if isinstance(value, (int, float)) and not isinstance(value, bool):
                    damage[key] += int(value)
    return {
        "error_mm": float(error_mm), "cell": cell.name,
        "episodes": {"requested": len(seeds), "finished": len(records),
                     "with_error": sorted(errors),
                     "missing": [s for s in seeds if s not in records]},
        "bunches": len(rows), "reachable": len(reach),
        "success_rate_reachable": _count_rate(reach, lambda r: r.get("in_box")),
        "success_rate_all": _count_rate(rows, lambda r: r.get("in_box")),
        "detachment_rate_reachable": _count_rate(reach, lambda r: r.get("cut")),
        "detection_rate": _count_rate(rows, lambda r: r.get("detected")),
        "failures_reachable": dict(sorted(failures.items())),
        "failures_all": dict(sorted(failures_all.items())),
        "damage": damage,
        "localization_error_m": distribution(r.get("localization_error_m") for r in rows),
        "cycle_time_s": distribution(r.get("cycle_time_s") for r in rows if r.get("in_box")),
    }


def tolerance(curve: Sequence[dict], threshold: float = TOLERANCE_THRESHOLD) -> dict[str, Any]:
    """The largest error level up to which success over the reachable bunches stays at or above
    ``threshold`` at every level (point estimate; and, stricter, its Wilson lower bound)."""

    def largest(ok: Callable[[dict], bool]) -> float | None:
        best = None
        for point in sorted(curve, key=lambda p: p["error_mm"]):
            if point["success_rate_reachable"]["value"] is None or not ok(point):
                break
            best = point["error_mm"]
        return best

    def point_ok(p: dict) -> bool:
        return p["success_rate_reachable"]["value"] >= threshold

    def ci_ok(p: dict) -> bool:
        return p["success_rate_reachable"]["ci95"][0] >= threshold

    first_below = next((p["error_mm"] for p in sorted(curve, key=lambda p: p["error_mm"])
                        if p["success_rate_reachable"]["value"] is not None
                        and not point_ok(p)), None)
    return {"threshold": threshold, "largest_error_mm": largest(point_ok),
            "first_level_below_mm": first_below,
            "largest_error_mm_ci_low": largest(ci_ok),
            "note": "largest_error_mm: success (in crate / truly reachable) >= threshold at it "
                    "and at every smaller level; largest_error_mm_ci_low: the same for the 95 % "
                    "Wilson lower bound (null when too few bunches to show it); null when the "
                    "smallest level is already below"}


def _binned(rows: Sequence[tuple[float, dict]], edges: Sequence[float]) -> list[dict]:
    out = []
    bins = [(float(edges[i]), float(edges[i + 1])) for i in range(len(edges) - 1)]
    for i, (lo, hi) in enumerate(bins):
        last = i == len(bins) - 1
        inside = [r for v, r in rows if lo <= v < hi or (last and v == hi)]
        reach = [r for r in inside if r.get("reachable")]
        out.append({"range": [lo, hi], "bunches": len(inside), "reachable": len(reach),
                    "recall": _count_rate(inside, lambda r: r.get("detected")),
                    "success_rate_reachable": _count_rate(reach, lambda r: r.get("in_box")),
                    "success_rate_all": _count_rate(inside, lambda r: r.get("in_box"))})
    return out


def builtin_entry(records: dict[int, dict], seeds: Sequence[int]) -> dict[str, Any]:
    """Recall and success of the built-in detector against occluded fraction and light level."""
    rows = [row for rec in records.values() for row in bunch_rows(rec["report"])]
    occl = [(float(r["occluded_fraction"]), r) for r in rows
            if isinstance(r.get("occluded_fraction"), (int, float))]
    never = [r for r in rows if not isinstance(r.get("occluded_fraction"), (int, float))]
    per_seed = []
    light_rows = []
    for seed, rec in records.items():
        scene = rec["report"].get("scene") if isinstance(rec["report"].get("scene"), dict) else {}
        level = scene.get("light_level")
        brs = bunch_rows(rec["report"])
        reach = [r for r in brs if r.get("reachable")]
        per_seed.append({"seed": seed, "light_level": level,
                         "sun_elevation_deg": (scene.get("lighting") or {}).get(
                             "sun_elevation_deg"),
                         "mean_view_luminance": scene.get("mean_view_luminance"),
                         "bunches": len(brs), "detected": sum(bool(r.get("detected"))
                                                              for r in brs),
                         "reachable": len(reach),
                         "in_box_reachable": sum(bool(r.get("in_box")) for r in reach)})
        if isinstance(level, (int, float)):
            light_rows += [(float(level), r) for r in brs]
    levels = [v for v, _ in light_rows]
    if levels:
        lo, hi = min(levels), max(levels)
        edges = list(np.linspace(lo, hi, LIGHT_BINS + 1)) if hi > lo else [lo, hi]
    else:
        edges = []
    reach_all = [r for r in rows if r.get("reachable")]
    return {
        "cell": BUILTIN_CELL,
        "episodes": {"requested": len(seeds), "finished": len(records),
                     "missing": [s for s in seeds if s not in records]},
        "bunches": len(rows),
        "recall": _count_rate(rows, lambda r: r.get("detected")),
        "success_rate_reachable": _count_rate(reach_all, lambda r: r.get("in_box")),
        "by_occluded_fraction": _binned(occl, OCCLUSION_BINS),
        "never_in_view": {"bunches": len(never),
                          "recall": _count_rate(never, lambda r: r.get("detected"))},
        "occluded_fraction_note": "per bunch, the smallest occluded fraction over the head views "
                                  "the robot took that held part of its silhouette (report "
                                  "bunches[].occluded_fraction; perceive's rule)",
        "by_light_level": _binned(light_rows, edges) if len(edges) > 1 else [],
        "light_level_note": "per episode (drawn from the seed): ambient + diffuse * max(0, "
                            "sin(sun elevation)) (report scene.light_level); bins of equal "
                            "width between the lowest and the highest seen",
        "per_seed": per_seed,
    }


def build_envelope(cells: Sequence[Cell], records: dict[str, dict[int, dict]],
                   seeds: Sequence[int], levels: Sequence[float],
                   axes: Sequence[str]) -> dict[str, Any]:
    """The numbers of envelope.json from the records of every cell (``records[cell][seed]``)."""
    by_name = {c.name: c for c in cells}
    curves: dict[str, list[dict]] = {}
    for axis in axes:
        points = []
        for level in levels:
            name = "oracle-0mm" if level == 0.0 else f"oracle-{axis}-{_mm_text(level)}mm"
            points.append(level_entry(by_name[name], level, records.get(name, {}), seeds))
        curves[axis] = points
    missing = [{"cell": c.name, "seed": s} for c in cells for s in seeds
               if s not in records.get(c.name, {})]
    out: dict[str, Any] = {
        "curves": curves,
        "tolerance": {axis: tolerance(curves[axis]) for axis in axes},
        "missing": missing,
        "complete": not missing,
    }
    if BUILTIN_CELL in by_name:
        out["builtin"] = builtin_entry(records.get(BUILTIN_CELL, {}), seeds)
    return out


# ------------------------------------------------------------------------------------------------
# the run
# ------------------------------------------------------------------------------------------------
@dataclass
class EnvelopeResult:
    """What :func:`run_envelope` did."""

    out_dir: Path
    envelope: dict[str, Any]
    ran: int
    skipped: int


def run_envelope(
    scenario: str,
    seeds: Sequence[int],
    levels: Sequence[float],
    axes: Sequence[str],
    out_dir: Path,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    builtin: bool = True,
    episode: EpisodeFn | None = None,
    retry_errors: bool = False,
    progress: bool = True,
    plot: bool = True,
    start_method: str = "spawn",
) -> EnvelopeResult:
    """Run every (cell, seed) episode not yet finished in ``out_dir`` and write envelope.json.

    Episodes run seed by seed across the cells (every level gets seed 0 first), so an envelope
    stopped early has comparable levels. Ctrl-C / SIGTERM stops the workers, writes envelope.json
    with ``"status": "interrupted"`` and the ``missing`` episodes, and re-raises.
    """
    seeds = [int(s) for s in seeds]
    levels = [float(v) for v in levels]
    axes = list(axes)
    if not seeds:
        raise ScenarioError("--seeds: no seeds to run; allowed: at least one seed")
    if scheduler is not None:
        check_scheduler_address(scheduler)
    if int(workers) < 1:
        raise ScenarioError(f"--workers {workers}: allowed: 1 or more")
    episode = episode or default_episode
    out_dir = Path(out_dir)
    cells = make_cells(levels, axes, builtin)
    with lock_out_dir(out_dir):
        _check_same_scenario(out_dir, scenario)
        paths = write_cell_scenarios(scenario, cells, out_dir)
        return _run_locked(scenario, seeds, levels, axes, cells, paths, out_dir, episode,
                           int(workers), scheduler, retry_errors, progress, plot, start_method)


def _check_same_scenario(out_dir: Path, scenario: str) -> None:
    """Refuse a directory that holds the envelope of another scenario (its runs would be
    resumed as this one's)."""
    import json

    from harvest_sim.scenario import load_scenario

    try:
        old = json.loads((Path(out_dir) / "envelope.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return
    name = load_scenario(scenario).name
    if isinstance(old, dict) and old.get("scenario") not in (None, name):
        raise ScenarioError(f"--out {out_dir}: holds the envelope of scenario "
                            f"{old['scenario']!r}, not {name!r}; allowed: a new directory or the "
                            "same scenario")


def _run_locked(scenario, seeds, levels, axes, cells, paths, out_dir, episode, workers,
                scheduler, retry_errors, progress, plot, start_method) -> EnvelopeResult:
    from harvest_sim.scenario import load_scenario

    base = load_scenario(scenario)
    records: dict[str, dict[int, dict]] = {}
    jobs: list[Job] = []
    for cell in cells:
        records[cell.name] = load_finished(cell_dir(out_dir, cell), seeds, retry_errors)
    for seed in seeds:  # seed-major: every level gets this seed before the next seed starts
        for cell in cells:
            if seed not in records[cell.name]:
                jobs.append(Job((cell.name, seed), str(paths[cell.name]), seed,
                                episode_dir(cell_dir(out_dir, cell), seed)))
    skipped = sum(len(r) for r in records.values())
    if skipped:
        log.warning("resume: %d of %d episodes already finished in %s; running %d", skipped,
                    skipped + len(jobs), out_dir, len(jobs))
    executor = ({"kind": "dask", "scheduler": scheduler} if scheduler else
                {"kind": "local", "workers": min(workers, max(1, len(jobs))),
                 "start_method": start_method})
    meta = {
        "schema": ENVELOPE_SCHEMA, "scenario": base.name, "scenario_ref": str(scenario),
        "seeds": seeds, "error_mm": levels, "axes": axes,
        "axis_definitions": {a: AXIS_DEFINITIONS[a] for a in axes},
        "injected_as": "perception.oracle.bias_sight_m (approach, lateral, vertical) [m], on top "
                       "of the scenario's own oracle noise model (recorded in oracle_noise_model)",
        "oracle_noise_model": base.perception.oracle.model_dump(mode="json"),
        "success_definition": "in crate / truly reachable bunches (report.json summary "
                              "success_rate_reachable, docs/CONTRACTS.md §8), bunches pooled "
                              "over the seeds",
        "interval": "95 % Wilson score interval",
        "failure_labels_note": "failures are the evaluator's per-bunch labels (docs/CONTRACTS.md "
                               "§8); `not_detected` means no candidate's scan estimate within "
                               "the 3 cm matching radius of the true cut point, so near and "
                               "above 30 mm of injected error it also counts bunches the oracle "
                               "did report, 3 cm or more away",
        "citations": CITATIONS, "executor": executor,
        "cells": {c.name: {"detector": c.detector, "axis": c.axis, "error_mm": c.error_mm,
                           "scenario_file": str(paths[c.name].relative_to(out_dir.resolve()))
                           if paths[c.name].is_relative_to(out_dir.resolve())
                           else str(paths[c.name])} for c in cells},
    }
    write_json(out_dir / "envelope.json", {**meta, "status": "running",
                                          "episodes": {"total": skipped + len(jobs),
                                                       "finished": skipped}})
    t0 = time.perf_counter()
    status = "complete"
    bar = _bar(len(jobs), progress)
    stream = None
    ran = 0
    try:
        if jobs:
            stream = run_jobs_dask(episode, jobs, scheduler) if scheduler else \
                run_jobs_local(episode, jobs, executor["workers"], start_method)
            for record in stream:
                name, seed = record["key"]
                store_record(cell_dir(out_dir, name), record)
                records[name][seed] = record
                ran += 1
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix_str(f"{name} seed {seed}: {record.get('outcome')}")
                else:
                    log.info("envelope: %d/%d %s seed %d: %s", ran, len(jobs), name, seed,
                             record.get("outcome"))
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    except BaseException:
        status = "error"
        raise
    finally:
        from harvest_sim.commands.signals import shield

        shield()
        if stream is not None:
            stream.close()
        if bar is not None:
            bar.close()
        wall = time.perf_counter() - t0
        for cell in cells:
            cell_summary = summarize(records[cell.name], seeds, wall_time_s=wall, ran=0)
            write_json(cell_dir(out_dir, cell) / "summary.json",
                       {"schema": SWEEP_SCHEMA, "status": status, "scenario": base.name,
                        "scenario_ref": meta["cells"][cell.name]["scenario_file"],
                        "seeds": seeds, "detector": {"spec": cell.detector, "from": "envelope"},
                        "envelope_cell": cell.name, **cell_summary})
        numbers = build_envelope(cells, records, seeds, levels, axes)
        envelope = {**meta, "status": status,
                    "episodes": {"total": len(cells) * len(seeds),
                                 "finished": sum(len(r) for r in records.values()),
                                 "run": ran, "resumed": skipped},
                    "wall_time_s": wall, **numbers}
        files = {"envelope_json": "envelope.json"}
        if plot:
            try:
                write_plot(out_dir / "envelope.png", envelope)
                files["envelope_png"] = "envelope.png"
            except Exception as exc:  # the numbers are what matters
                log.warning("envelope plot failed: %s: %s", type(exc).__name__, exc)
        envelope["files"] = files
        write_json(out_dir / "envelope.json", envelope)
    return EnvelopeResult(out_dir, envelope, ran, skipped)


def _bar(total: int, enabled: bool) -> Any:
    if not enabled or total == 0 or sys.stderr is None:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc="envelope", unit="episode", file=sys.stderr,
                dynamic_ncols=True)


# ------------------------------------------------------------------------------------------------
# the figure and the terminal table
# ------------------------------------------------------------------------------------------------
AXIS_COLORS = {"approach": "tab:blue", "lateral": "tab:orange", "vertical": "tab:green"}


def write_plot(path: Path, env: dict[str, Any]) -> Path:
    """envelope.png: success against error per axis (95 % Wilson bars), failure causes per
    level and axis, and the built-in detector against occlusion and light."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes = env["axes"]
    fig, grid = plt.subplots(2, max(3, len(axes)), figsize=(5.0 * max(3, len(axes)), 8.2))
    ax = grid[0, 0]
    for i, axis in enumerate(axes):
        pts = [p for p in env["curves"][axis] if p["success_rate_reachable"]["value"] is not None]
        x = np.array([p["error_mm"] for p in pts]) + (i - 1) * 0.25
        y = np.array([p["success_rate_reachable"]["value"] for p in pts])
        lo = np.array([p["success_rate_reachable"]["ci95"][0] for p in pts])
        hi = np.array([p["success_rate_reachable"]["ci95"][1] for p in pts])
        ax.errorbar(x, y, yerr=[y - lo, hi - y], marker="o", capsize=3, label=axis,
                    color=AXIS_COLORS.get(axis))
    ax.axhline(TOLERANCE_THRESHOLD, color="gray", linestyle=":", label="90 %")
    ax.set_ylim(-0.03, 1.05)
    ax.set_xlabel("injected cut-point error [mm]")
    ax.set_ylabel("success (in crate / truly reachable)")
    ax.set_title(f"{env['scenario']}: oracle + error, {len(env['seeds'])} seeds (95 % Wilson)",
                 fontsize=9)
    ax.legend(fontsize=8)
    builtin = env.get("builtin")
    for col, key, label in ((1, "by_occluded_fraction", "occluded fraction (best view)"),
                            (2, "by_light_level", "light level (ambient + diffuse sin(elev.))")):
        ax = grid[0, col]
        if not builtin or not builtin.get(key):
            ax.text(0.5, 0.5, "no built-in runs", ha="center", va="center",
                    transform=ax.transAxes)
            ax.set_axis_off()
            continue
        bins = builtin[key]
        centres = [0.5 * (b["range"][0] + b["range"][1]) for b in bins]
        width = 0.8 * (bins[0]["range"][1] - bins[0]["range"][0]) or 0.05
        for offset, metric, color, name in ((-0.25, "recall", "tab:purple", "recall"),
                                            (0.25, "success_rate_reachable", "tab:green",
                                             "success (reachable)")):
            vals = [b[metric]["value"] for b in bins]
            xs = [c + offset * width for c, v in zip(centres, vals) if v is not None]
            ys = [v for v in vals if v is not None]
            ax.bar(xs, ys, width=0.45 * width, color=color, label=name)
        for c, b in zip(centres, bins):
            ax.text(c, 1.02, f"n={b['bunches']}", ha="center", fontsize=7)
        ax.set_ylim(0, 1.1)
        ax.set_xlabel(label)
        ax.set_title("built-in detector", fontsize=9)
        ax.legend(fontsize=8)
    causes = sorted({k for axis in axes for p in env["curves"][axis]
                     for k in p["failures_reachable"]})
    cmap = plt.get_cmap("tab10")
    # one scale for the three axes, with headroom for the legend above the tallest bar
    tallest = max((sum(p["failures_reachable"].values()) for axis in axes
                   for p in env["curves"][axis]), default=0)
    for i, axis in enumerate(axes):
        ax = grid[1, i]
        pts = env["curves"][axis]
        labels = [f"{p['error_mm']:g}" for p in pts]
        bottom = np.zeros(len(pts))
        for j, cause in enumerate(causes):
            vals = np.array([p["failures_reachable"].get(cause, 0) for p in pts], float)
            ax.bar(labels, vals, bottom=bottom, color=cmap(j % 10), label=cause)
            bottom += vals
        ax.set_xlabel(f"{axis} error [mm]")
        ax.set_ylabel("failed reachable bunches")
        ax.set_title(f"failure causes, {axis}", fontsize=9)
        ax.set_ylim(0, 1.45 * max(tallest, 1))
        if causes:
            ax.legend(fontsize=7)
    for j in range(len(axes), grid.shape[1]):
        grid[1, j].set_axis_off()
    fig.tight_layout()
    return write_figure_png(fig, path, dpi=100)


def format_table(env: dict[str, Any]) -> str:
    """Success per level and axis (and the tolerance) as plain text."""
    axes = env["axes"]
    lines = [f"{env['scenario']}: {env['status']}, {env['episodes']['finished']}/"
             f"{env['episodes']['total']} episodes, seeds {env['seeds'][0]}..{env['seeds'][-1]}"
             f" ({len(env['seeds'])})",
             "error [mm]  " + "  ".join(f"{a:>28}" for a in axes)]
    for k, level in enumerate(env["error_mm"]):
        cells = []
        for axis in axes:
            r = env["curves"][axis][k]["success_rate_reachable"]
            cells.append("n/a".rjust(28) if r["value"] is None else
                         f"{100 * r['value']:5.1f} % {r['successes']:>3}/{r['trials']:<3} "
                         f"[{100 * r['ci95'][0]:4.0f}-{100 * r['ci95'][1]:3.0f}]".rjust(28))
        lines.append(f"{level:>10g}  " + "  ".join(cells))
    tol = ", ".join(
        f"{a} {env['tolerance'][a]['largest_error_mm']:g} mm"
        if env["tolerance"][a]["largest_error_mm"] is not None else f"{a} < smallest level"
        for a in axes)
    lines.append(f"tolerance (success >= {100 * TOLERANCE_THRESHOLD:.0f} %): {tol}")
    b = env.get("builtin")
    if b and b["recall"]["value"] is not None:
        lines.append(f"built-in detector: recall {100 * b['recall']['value']:.1f} % "
                     f"({b['recall']['successes']}/{b['recall']['trials']})" +
                     ("" if b["success_rate_reachable"]["value"] is None else
                      f", success {100 * b['success_rate_reachable']['value']:.1f} % of "
                      f"{b['success_rate_reachable']['trials']} reachable"))
    if env["missing"]:
        lines.append(f"missing: {len(env['missing'])} episodes (see envelope.json missing)")
    return "\n".join(lines)

