"""Running validation cases on the shared runner, recorder and report: load, simulate, check,
plot, write ``DIR/<case>/`` and print the table."""

from __future__ import annotations

import logging
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from harvest_sim.exceptions import HarvestSimError, ScenarioError
from harvest_sim.recording import Recorder
from harvest_sim.report import base_report, write_json
from harvest_sim.sim.runner import Runner
from harvest_sim.validation.base import GRAVITY, CaseResult, ValidationCase
from harvest_sim.validation.registry import VALIDATION_CASES

log = logging.getLogger(__name__)


def load_case_scenario(name_or_path: str) -> Any:
    """Load a validation scenario; ScenarioError if it has no ``validation:`` section."""
    from harvest_sim.scenario import load_scenario

    scenario = load_scenario(name_or_path)
    if scenario.validation is None:
        raise ScenarioError(
            f"{scenario.source_path}: validation: section missing; allowed cases: "
            f"{', '.join(VALIDATION_CASES)}"
        )
    if scenario.validation.case not in VALIDATION_CASES:
        raise ScenarioError(
            f"{scenario.source_path}: validation.case: {scenario.validation.case!r} is not "
            f"implemented; allowed: {', '.join(VALIDATION_CASES)}"
        )
    return scenario


def _simulate(case: ValidationCase, client: int) -> tuple[Runner, dict[str, np.ndarray]]:
    """Set the case up in ``client``, run it for ``case.duration_s``; returns runner and arrays."""
    import pybullet as pb

    pb.setGravity(*GRAVITY, physicsClientId=client)
    case.setup(client)
    controller = case.controller()
    recorder = Recorder(case.model.q_names, case.model.zeta_names)
    runner = Runner(case.sim, case.model, case.scenario.control, controller, recorder=recorder,
                    safety=case.safety, on_tick=case.on_tick)
    case.runner = runner
    runner.reset(case.q0)
    case.start()
    runner.run(case.duration_s)
    return runner, recorder.arrays()


def simulate_case(scenario: Any, duration_s: float | None = None, short: bool = False,
                  case_cls: type[ValidationCase] | None = None,
                  ) -> tuple[ValidationCase, dict[str, np.ndarray]]:
    """Run a case without writing anything (for tests and scripts); returns (case, arrays).

    ``case_cls`` replaces the implementation of ``scenario.validation.case`` (e.g. a subclass
    with another hierarchy). Checks are available afterwards as ``case.checks(arrays)``.
    """
    import pybullet as pb

    cls = case_cls or VALIDATION_CASES[scenario.validation.case]
    case = cls(scenario, short=short)
    if duration_s is not None:
        case.duration_s = float(duration_s)
    client = pb.connect(pb.DIRECT)
    try:
        _, arrays = _simulate(case, client)
    finally:
        pb.disconnect(physicsClientId=client)
    return case, arrays


def run_case(scenario: Any, out_dir: Path, *, short: bool = False) -> CaseResult:
    """Run one validation case in its own PyBullet DIRECT client and write ``out_dir/<name>/``.

    A crash inside the run still leaves a valid ``report.json`` (outcome ``error``); bad input
    found while setting up (a :class:`HarvestSimError`) is re-raised after the report says so.
    """
    import pybullet as pb

    name = scenario.name
    run_dir = Path(out_dir) / name
    plot_dir = run_dir / "plots"
    result = CaseResult(name=name, run_dir=run_dir)
    report = base_report("validate", scenario, scenario.seed)
    report.update({"case": scenario.validation.case, "short": short, "checks": []})
    write_json(run_dir / "report.json", report)
    case = VALIDATION_CASES[scenario.validation.case](scenario, short=short)
    client = pb.connect(pb.DIRECT)
    start = time.perf_counter()
    try:
        runner, arrays = _simulate(case, client)
        runner.recorder.write(run_dir)
        result.checks = case.checks(arrays)
        plot_paths = case.plots(arrays, plot_dir)
        strip, instants = case.write_snapshots(arrays, plot_dir / "snapshots.png")
        plot_paths.append(strip)
        result.sim_time_s = float(arrays["t"][-1] + runner.dt) if arrays["t"].size else 0.0
        result.outcome = "passed" if all(c.passed for c in result.checks) else "failed"
        summary = case.case_summary(arrays)
        report.update({
            "outcome": result.outcome,
            "checks": [c.as_dict() for c in result.checks],
            "duration_s": case.duration_s,
            "control": {"rate_hz": scenario.control.rate_hz, "physics_substeps": runner.substeps,
                        "physics_dt_s": runner.physics_dt},
            "controller_timing": runner.stats.summary(),
            "summary": summary,
            "plots": [str(p.relative_to(run_dir)) for p in plot_paths],
            "snapshots": instants,
        })
        result.notes = case.notes(summary)
    except HarvestSimError as exc:
        report.update({"outcome": "error", "error": str(exc)})
        raise
    except Exception as exc:  # a crash is a failed case with a report, not a traceback
        log.exception("validation case %s crashed", name)
        result.outcome = "error"
        result.error = f"{type(exc).__name__}: {exc}"
        report.update({"outcome": "error", "error": result.error,
                       "traceback": traceback.format_exc()})
    finally:
        pb.disconnect(physicsClientId=client)
        result.wall_time_s = time.perf_counter() - start
        report["wall_time_s"] = result.wall_time_s
        write_json(run_dir / "report.json", report)
    return result


def run_validation(names: Sequence[str], out_dir: Path, *, short: bool = False) -> list[CaseResult]:
    """Load every scenario first (bad input fails before any run), then run them in order."""
    scenarios = [load_case_scenario(n) for n in names]
    return [run_case(s, Path(out_dir), short=short) for s in scenarios]


def format_table(results: Sequence[CaseResult]) -> str:
    """Plain-text table: one line per check, a summary line per case."""
    lines = [f"{'case':<22} {'check':<28} {'result':<6} {'value':>12} {'limit':>12}  unit"]
    lines.append("-" * len(lines[0]))
    for r in results:
        if r.error:
            lines.append(f"{r.name:<22} {'(run)':<28} {'ERROR':<6} {r.error}")
        for c in r.checks:
            value = "n/a" if c.value is None else f"{c.value:.4g}"
            limit = "n/a" if c.limit is None else f"{c.limit:.4g}"
            lines.append(f"{r.name:<22} {c.name:<28} {'pass' if c.passed else 'FAIL':<6} "
                         f"{value:>12} {limit:>12}  {c.unit}")
        if r.notes:
            lines.append(f"{r.name:<22} {'notes':<28} {'':<6} {r.notes}")
        lines.append(f"{r.name:<22} {'=> ' + r.outcome:<28} {'':<6} "
                     f"sim {r.sim_time_s:.1f} s in {r.wall_time_s:.1f} s wall")
    passed = sum(r.passed for r in results)
    lines.append(f"{passed}/{len(results)} cases passed")
    return "\n".join(lines)
