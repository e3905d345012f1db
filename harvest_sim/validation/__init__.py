"""The seed's five validation simulations (CANOPIES D5.1 §3.1, Figs. 10–23) on the simulated robot.

Each case builds its controller (Set-Based CLIK for MOVO, HQP for the farming robot), runs the
closed loop of :mod:`harvest_sim.sim.runner` in its own PyBullet DIRECT client, measures every pass
criterion on the SIMULATED robot (PyBullet encoders and link poses, never the controller state q_d)
and writes ``DIR/<case>/`` with ``report.json``, ``timeseries.npz`` and ``plots/*.png``.

Pass criteria (the seed's, with thresholds that are the project's choices, see
:mod:`harvest_sim.config.validation`): joints inside their URDF limits, joint speeds inside their
limits, every wall and self-collision distance above its minimum for the whole run, no QP failure,
and the case's errors converged below their thresholds over the last ``final_window_s``.

Layout: :mod:`~harvest_sim.validation.base` (checks, results, the base class), one module per
case, :mod:`~harvest_sim.validation.registry` (case kind → class) and
:mod:`~harvest_sim.validation.run_cases` (running, writing, the table).
"""

from control.spatial import wrap_angle
from harvest_sim.validation.base import (
    GRAVITY,
    ROUNDING,
    SIDES,
    CaseResult,
    Check,
    ValidationCase,
    check_at_least,
    check_at_most,
    convergence_check,
    final_window,
    quintic,
    ramp,
    rotation_error,
    safety_checks,
)
from harvest_sim.validation.coordinated_motion import CoordinatedCase
from harvest_sim.validation.movo_tray_clik import MovoTrayCase
from harvest_sim.validation.registry import VALIDATION_CASES
from harvest_sim.validation.run_cases import (
    format_table,
    load_case_scenario,
    run_case,
    run_validation,
    simulate_case,
)
from harvest_sim.validation.safety_tasks_hqp import SafetyTasksCase
from harvest_sim.validation.self_collision_labels import pair_label, seed_pair_groups
from harvest_sim.validation.swivel_angle import SwivelCase
from harvest_sim.validation.uncoordinated_motion import UncoordinatedCase

__all__ = [
    "GRAVITY", "ROUNDING", "SIDES", "VALIDATION_CASES", "CaseResult", "Check", "CoordinatedCase",
    "MovoTrayCase", "SafetyTasksCase", "SwivelCase", "UncoordinatedCase", "ValidationCase",
    "check_at_least", "check_at_most", "convergence_check", "final_window", "format_table",
    "load_case_scenario", "pair_label", "quintic", "ramp", "rotation_error", "run_case",
    "run_validation", "safety_checks", "seed_pair_groups", "simulate_case", "wrap_angle",
]
