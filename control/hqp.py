"""Hierarchical QP (math.md §B.8; Escande, Mansard, Wieber, IJRR 33(7), 2014), compiled once.

A :class:`Hierarchy` is a list of priority levels, each a list of tasks (any mix of equalities,
inequalities and bounds at any level). Level k solves

    min_{ζ, w}  ½‖A_e ζ − b_e‖² + ½‖w‖² + ½ ζᵀ W_k ζ + ½ μ ‖ζ‖²
    s.t.        A_i ζ − b_i <= w,  w >= 0                    (the level's own inequalities)
                A_j^e ζ = A_j^e ζ_j*  (± band)                (equalities of every level j < k)
                A_j^i ζ <= b_j^i + max(A_j^i ζ_j* − b_j^i, 0)   (inequalities, j < k)

so every higher level keeps its optimal slack w_j* (a feasible inequality stays A ζ <= b, an
infeasible one keeps its least violation). The frozen values are computed from the solution ζ_j*
itself, so ζ_j* is always feasible for level j + 1. The tolerance ``band`` (project's choice) turns
the frozen equalities into thin two-sided inequalities, which keeps the active-set solvers well
posed when a frozen equality is linearly dependent on active inequalities (control-anchors §3,
finding 3). Lower levels may use the band, so it bounds how far a higher level's residual can
drift: with 1e-7 the per-level residuals differed from a quadprog cascade of the same
hierarchy by up to 7e-6 (300 random hierarchies, qpOASES and DAQP alike); 1e-9 brings qpOASES
to 3e-8, while a band of 0 makes the DAQP plugin fail on degenerate frozen rows.

Accuracy limit of the default backend: casadi 3.8.2 bundles an older DAQP (no refactorisation
settings) that, on the ill-conditioned level QPs (H has eigenvalues μ), returns points violating
active rows by up to ~6e-7 with the right active set and multipliers; ``primal_tol``,
``pivot_tol``, ``zero_tol`` and iterative refinement do not change it, while the ``daqp``
Python package 0.11 solves the same QPs to 1e-15. With μ = 1e-6 this leaves 2 of 300 random
hierarchies with a residual difference of 1.4e-6 to 1.8e-6 (median 1e-9); smaller μ makes it
worse (μ = 1e-8: 2e-5 and safe stops). The residuals themselves depend on μ by O(μ‖b‖/σ²),
so cross-checks must use the same μ.

Speed-ups that keep the same solution:

* Top levels made only of :class:`~control.tasks.base.Bounds` (joint position/velocity limits,
  DoF switching) are solved in closed form: per variable, the least-squares slack of an interval
  constraint inside the box left by higher levels, which becomes the box of every later QP.
* Equality-only levels need no slack variables (the slack is eliminated into the objective).
* An inequality-only level whose box's least-norm point z0 meets all its rows and every frozen
  row is solved without a QP: (z0, w = 0) is its lexicographic optimum (the regularized QP's
  optimum is within O(μ) of it: ≤ 2e-6 relative in ζ over a dual-arm harvest). The usual case:
  the safety rows hold with margin and the joint-acceleration box is reachable. The QP is in a
  short-circuit ``if_else``, so it runs only when needed (dual-arm step 365 → 255 µs).
* A level made only of bounds below a general level (the joint acceleration limits) is frozen
  as bounds of ζ for the levels below (``l ∧ ζ* <= ζ <= u ∨ ζ*``, the same set as its relaxed
  rows), not as constraint rows.

Singularity handling (math.md §B.10): a level with a :class:`Damping` adds ½ ζᵀ W ζ to its
objective, W = Σ_i λ_i² v_i v_iᵀ of the seed's singular-value-dependent law over the singular
directions of the level's equality Jacobian A_e (λ_i² = 0 at σ_i >= ε, (1 − (σ_i/ε)²) λ_max²
below; :func:`control.dls.damping_matrix`). A_e is taken on the ζ entries that the top
bounds-only levels (limits, DoF switching) leave free: a locked DoF's column is zero, as the
CLIK zeroes it, so a task that is singular for the DoFs that may move is damped even when a
locked one (the base) would have kept it regular. The compiled
problem function tests whether surely every σ_i >= ε (the inertia of A_eᵀA_e − ε² I from its
LDLᵀ pivots: then W = 0); only when not does the step take the exact SVD of the numeric A_e, in
a callback (:func:`control.dls.damping_matrix_function`). ε and λ_max are
parameters ``<level>.damping_epsilon`` and ``<level>.damping_lambda_max`` (λ_max = 0: off).

Three details keep the lower levels solvable. Measured on harvest_single_arm and
harvest_dual_arm seeds 0-4: before them DAQP failed the swivel or posture level on 4.3 % and
6.4 % of the ticks (each such tick kept the operational level's answer, with a median
‖Δζ‖ of 0.14-0.19 against 0.03-0.10 elsewhere); with them on 0.015 % and 0.057 %:

* Fixed variables leave the frozen rows. Where the box leaves a ζ entry no freedom (lo = hi: a
  locked DoF), its column is removed from every frozen row (its constant contribution moves into
  the row's bounds), and a row left without free columns (e.g. the swivel row of a locked arm)
  is dropped. Such rows are linearly dependent on the active bounds, a degenerate active set.
* Nested bands. A level's solution is accepted when it meets its constraints within the
  solver's accuracy (``fail_tol``), which can exceed ``band``; the frozen equality bands are
  widened to contain every accepted solution, so each level's solution is feasible for the next
  (otherwise a solution 1e-5 outside a 1e-7 band leaves the next level no feasible point).
* Proximal regularisation. Every equality level below the first one adds ½ ρ ‖ζ − ζ*_{k−1}‖²
  (ρ = ``prox``; ζ*_{k−1}: the solution of the level above): among the motions the levels above
  leave, prefer the one closest to their solution. The Hessian AᵀA + μI of a low-rank task (the
  swivel: rank 2 in 17 variables) has eigenvalues μ = 1e-6 beside σ² ~ 1-20; a dual active-set
  solver (DAQP) works with its inverse and, at the near-degenerate vertices that the frozen
  rows and active bounds make, reported feasible QPs as infeasible. ρ lifts those eigenvalues.
  Like μ, it costs the level some optimality, O(ρ/σ²) of its correction for a singular value σ
  of its task restricted to what the levels above leave (the harvest's swivel and posture
  residuals: at most 1.3e-4 rad/s more); it never changes a level above, and leaves inequality
  levels and the levels down to the first equality level (limits, safety, the first task
  level) exactly as before. ``prox = 0`` turns it off.

The whole step — kinematics from q_d, every task, every level, all QP solves — is ONE
``casadi.Function`` (``casadi.conic`` plugins called inside an MX graph), built once, called once
per tick with preallocated buffers. A level whose solution is non-finite or violates its own
constraints by more than ``fail_tol`` makes the step a safe stop (ζ = 0) and the status names it,
unless the fallback backend (``fallback_solver``, qpOASES by default: a primal active-set method
that does not work with the inverse Hessian) takes the whole step again and solves it; a
best-effort level (``best_effort_from``) that the fallback cannot solve either keeps the answer of
the level above. On the unseen harvest_dual_arm seeds 1300-1319, DAQP alone failed the swivel or
posture level on 156 of 141,085 ticks (0.11 %); qpOASES solved each of the 24 such steps of
seed 1304.
:meth:`HqpController.step_per_level_calls` runs the same math with one conic call per level from
Python (for the benchmark and as a cross-check).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from control.dls import (
    DEFAULT_EPSILON,
    DEFAULT_LAMBDA_MAX,
    damping_matrix,
    damping_matrix_function,
)
from control.exceptions import ControlError, TaskDefinitionError
from control.kinematics import _FastFunction
from control.native import STEP_COMPILE_FLAGS, compile_function, native_step_enabled
from control.solution import HqpResult
from control.tasks.base import Bounds, BuildContext, Equality, Inequality, Task

__all__ = [
    "SOLVERS",
    "Damping",
    "Hierarchy",
    "HqpController",
    "Level",
    "check_quaternion",
]

log = logging.getLogger(__name__)

SOLVERS = ("daqp", "qpoases", "osqp", "proxqp")

# Numerical settings: all the project's own choices, kept here.
DEFAULT_MU = 1e-6  # Tikhonov weight μ on ‖ζ‖² (strict convexity)
#: Proximal weight ρ of the equality levels below the first one (module docstring). With the
#: three details and ρ = 1e-4, DAQP solved 246 of the 247 failing steps captured on
#: harvest_single_arm seed 0 and all 308 of harvest_dual_arm seed 0 (ρ = 1e-5: 237 of 247) and
#: the swivel and posture residuals grew by at most 1.3e-4 [task units/s] (ρ = 1e-3: 1.3e-3).
#: Project's choice.
DEFAULT_PROX = 1e-4
DEFAULT_BAND = 1e-9  # tolerance band on frozen higher-level equality rows [task units/s]
# (1e-7 before: see the module docstring for the measured effect of the band)
DEFAULT_ACTIVE_TOL = 1e-6  # A ζ − b >= −tol counts as an active inequality row
DEFAULT_FAIL_TOL = 1e-4  # own-constraint violation above this marks a level failed
_ZERO_ROW_NORM2 = 1e-18  # squared row norm below which a frozen row is a switched-off task
_FINITE_LIMIT = 1e12  # |sum(x)| above this (or NaN) marks a level failed
# a quaternion target shorter than this has no direction to normalise to (a zero quaternion)
_MIN_QUATERNION_NORM = 1e-6

# Per-plugin options so that failures never throw and nothing prints.
_PLUGIN_OPTIONS: dict[str, dict] = {
    "daqp": {"daqp": {"primal_tol": 1e-9, "iter_limit": 2000}},
    # printLevel "none" silences qpOASES's iterations, not its licence banner: qpOASES prints
    # that in its constructor, before casadi applies options, once per solver memory.
    "qpoases": {"printLevel": "none", "sparse": False, "schur": False},
    "osqp": {
        "osqp": {
            "verbose": False,
            "eps_abs": 1e-9,
            "eps_rel": 1e-9,
            "max_iter": 20000,
            "polishing": True,
        },
    },
    "proxqp": {"proxqp": {"eps_abs": 1e-10, "max_iter": 10000}},
}


@dataclass(frozen=True)
class Damping:
    """Selective damping of a level's equality rows (math.md §B.10): threshold ε, λ_max.

    Defaults are seed-scenarios.md's suggestions (the seed's values were lost): project's choice.
    """

    epsilon: float = DEFAULT_EPSILON
    lambda_max: float = DEFAULT_LAMBDA_MAX

    def __post_init__(self) -> None:
        if not self.epsilon > 0 or not self.lambda_max >= 0:
            raise TaskDefinitionError(
                f"Damping needs epsilon > 0 and lambda_max >= 0, got {self.epsilon}, "
                f"{self.lambda_max}"
            )


@dataclass
class Level:
    """One priority level: tasks solved together, optional :class:`Damping` of its equalities."""

    tasks: list
    name: str = ""
    damping: Damping | None = None

    def __post_init__(self) -> None:
        if isinstance(self.tasks, Task):
            self.tasks = [self.tasks]
        self.tasks = list(self.tasks)
        if not self.tasks:
            raise TaskDefinitionError(f"level {self.name!r} has no tasks")
        for t in self.tasks:
            if not isinstance(t, Task):
                raise TaskDefinitionError(
                    f"level {self.name!r}: {t!r} is not a Task (allowed: control.tasks classes)"
                )
        if not self.name:
            self.name = "+".join(t.name for t in self.tasks)


@dataclass
class Hierarchy:
    """Priority levels, highest first. Items may be :class:`Level`, a task, or a list of tasks."""

    levels: list = field(default_factory=list)

    def __post_init__(self) -> None:
        levels = []
        for item in self.levels:
            levels.append(item if isinstance(item, Level) else Level(item))
        if not levels:
            raise TaskDefinitionError("a Hierarchy needs at least one level")
        names = [t.name for lv in levels for t in lv.tasks]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise TaskDefinitionError(f"task names must be unique; repeated: {', '.join(dup)}")
        self.levels = levels

    @property
    def tasks(self) -> list[Task]:
        return [t for lv in self.levels for t in lv.tasks]


# --------------------------------------------------------------------------- level layout


@dataclass
class _RowBlock:
    task: str
    kind: str  # "eq" | "ineq" | "bounds"
    m: int
    offset: int  # offset among the level's rows of this kind (ineq count bounds converted)


@dataclass
class _LevelPlan:
    index: int
    name: str
    closed_form: bool
    n_eq: int = 0
    n_ineq: int = 0
    n_frozen: int = 0  # frozen rows of higher general levels, in the QP constraint matrix
    # every row of the level is a bound on ζ (e.g. the joint acceleration limits): it is
    # solved in closed form when it can be met, and frozen as bounds for the levels below
    bound_level: bool = False
    # an equality level below the first one: the proximal term ½ρ‖ζ − ζ*_{k−1}‖² is added
    prox: bool = False
    # the seed's damping on the level's equality rows; parameter slices of ε and λ_max
    damped: bool = False
    damping_slices: tuple = ()
    blocks: list = field(default_factory=list)
    out_slot: dict = field(default_factory=dict)  # SX output name -> index


def _evaluate(evaluate) -> None:
    """Run a compiled step; a backend that rejects its input (casadi raises on NaN bounds fed
    to a lower level) leaves the NaN-filled output, which reads as a failed step."""
    try:
        evaluate()
    except RuntimeError as exc:
        log.debug("HQP evaluation raised: %s", exc)


def _bounds_box(bounds: list[tuple[str, Bounds]], n: int) -> tuple[ca.SX, ca.SX]:
    """(lower, upper) (n × 1) of ζ: the intersection of the level's bounds, ±inf where none."""
    lo = ca.SX(np.full((n, 1), -np.inf))
    hi = ca.SX(np.full((n, 1), np.inf))
    for _task_name, b in bounds:
        for r, i in enumerate(b.index):
            lo[i] = ca.fmax(lo[i], b.lower[r])
            hi[i] = ca.fmin(hi[i], b.upper[r])
    return lo, hi


def _stack(parts, ncol):
    parts = [p for p in parts if p.shape[0] > 0]
    return ca.vertcat(*parts) if parts else ca.SX.zeros(0, ncol)


class HqpController:
    """The compiled hierarchical QP: ``step(q_d, **params) -> HqpResult``.

    Args:
        model: a :class:`control.RobotModel`, or ``None`` for synthetic problems (then give
            ``nzeta``; ``q_d`` is an empty array).
        hierarchy: :class:`Hierarchy` (or a list of levels).
        solver: casadi conic plugin: ``"daqp"`` (default), ``"qpoases"``, ``"osqp"``, ``"proxqp"``.
        mu: Tikhonov weight μ on ‖ζ‖² in every level.
        band: tolerance band on the frozen rows of higher levels.
        prox: proximal weight ρ of the equality levels below the first one (module docstring;
            0 turns it off).
        damping: level name → :class:`Damping`, set on those levels (overrides
            ``Level.damping``): how an application switches the seed's damping on for a level
            of a hierarchy it did not build.
        dt: control period [s] (tasks check their discrete-time gains against it).
        solver_options: extra options merged into the plugin options.
        best_effort_from: index of the first level that is best effort: when it or a level
            below it fails (and every level above is solved), the step returns the solution of
            the last solved level (it meets every task above) instead of a safe stop. The
            fallback solver is tried first: when it solves every level, its solution is taken.
            ``None`` (default): every level must be solved.
        native: compile the problem function (kinematics and every task: most of the step's
            arithmetic) and :meth:`task_value_and_jacobian`'s functions to native code, cached on
            disk (:mod:`control.native`; ~5 s once per machine and hierarchy, then ~5× faster
            per call, same results). Without a C compiler they stay interpreted. With DAQP the
            whole step graph is compiled too (~3 s more, ~15-20 % faster per step, the same
            output bit for bit; a step whose C code stops or whose level fails is taken again
            by the interpreted graph, :attr:`native_step_declined`; ``$HARVEST_SIM_NATIVE_STEP=0``
            switches it off).

    Parameters are named ``"<task>.<field>"`` (see :attr:`param_names`); ``step`` and
    :meth:`set_params` accept a dict of them or keywords ``<task>__<field>=value``. Values persist
    between steps.
    """

    def __init__(
        self,
        model,
        hierarchy,
        *,
        nzeta: int | None = None,
        solver: str = "daqp",
        mu: float = DEFAULT_MU,
        band: float = DEFAULT_BAND,
        prox: float = DEFAULT_PROX,
        damping: dict[str, Damping] | None = None,
        dt: float = 0.01,
        active_tol: float = DEFAULT_ACTIVE_TOL,
        fail_tol: float = DEFAULT_FAIL_TOL,
        solver_options: dict | None = None,
        fallback_solver: str | None = "qpoases",
        best_effort_from: int | None = None,
        native: bool = False,
    ) -> None:
        if solver not in SOLVERS:
            raise ControlError(f"unknown QP solver {solver!r}; allowed: {', '.join(SOLVERS)}")
        if fallback_solver is not None and fallback_solver not in SOLVERS:
            raise ControlError(
                f"unknown fallback QP solver {fallback_solver!r}; allowed: {', '.join(SOLVERS)}"
            )
        if not mu > 0:
            raise ControlError(f"mu must be > 0 (strict convexity), got {mu}")
        if band < 0:
            raise ControlError(f"band must be >= 0, got {band}")
        if not (math.isfinite(dt) and dt > 0):
            raise ControlError(f"dt must be a finite period > 0 [s], got {dt}")
        if not prox >= 0:
            raise ControlError(f"prox must be >= 0, got {prox}")
        self.hierarchy = hierarchy if isinstance(hierarchy, Hierarchy) else Hierarchy(hierarchy)
        self._apply_damping(damping)
        n_levels = len(self.hierarchy.levels)
        if best_effort_from is not None and not 1 <= best_effort_from < n_levels:
            raise ControlError(f"best_effort_from must be a level index in 1..{n_levels - 1} "
                               f"(level 0 is never best effort), got {best_effort_from}")
        self.best_effort_from = best_effort_from
        self.best_effort_steps = 0
        #: per level: steps whose returned ζ skipped that level (the first level that failed,
        #: best effort or safe stop), over every :meth:`step` call (and replayed ones)
        self.level_failures = np.zeros(n_levels, dtype=int)
        #: False: :attr:`HqpResult.active_rows` stays empty (a caller that never reads it saves
        #: the per-step bookkeeping)
        self.track_active_rows = True
        self.model = model
        self.solver = solver
        self.mu, self.band, self.prox = float(mu), float(band), float(prox)
        self.active_tol, self.fail_tol = float(active_tol), float(fail_tol)
        self.dt = float(dt)
        self._opts = {"error_on_fail": False, **_PLUGIN_OPTIONS[solver], **(solver_options or {})}
        self.ctx = BuildContext.create(model, nzeta, dt)
        self.nzeta = self.ctx.nzeta
        self.nq = 0 if model is None else int(model.nq)
        self.native = bool(native)
        self._level_names = tuple(lv.name for lv in self.hierarchy.levels)
        self._build_problem()
        # targets checked on the way in (set_params): "<task>.<...>quaternion" parameters
        self._quaternion_params = frozenset(
            name for name in self.ctx.params.names
            if name.rsplit(".", 1)[-1].endswith("quaternion"))
        problem = self._problem
        if self.native:
            self._problem = compile_function(self._problem)
        # the damping callbacks of every step graph built (primary and fallback): Python objects
        # that the graphs call, so they must live as long as the controller
        self._damping_funs: list = []
        with _quiet_stdout():  # qpOASES prints its licence banner when a solver is made
            self._build_step()
        #: the primary step runs as compiled C (:meth:`_compile_step`)
        self.native_step = False
        #: steps the compiled C answered but the interpreted graph took (:meth:`_native_step_declined`)
        self.native_step_declined = 0
        if self.native and self._problem is not problem:
            self._compile_step()
        self._p = self.ctx.params.defaults()
        self._q_buf = np.zeros(self.nq)
        self._out_buf = np.zeros(self._n_out)
        self._buf, self._eval = self._bind(self._step_fun, self._out_buf)
        if self.native_step:  # the same step interpreted, for the steps the C code cannot take
            self._interp_buf, self._interp_eval = self._bind(self._step_interpreted,
                                                             self._out_buf)
        self._level_solvers: dict[int, ca.Function] = {}
        # compiled task values (and Jacobians) by task name(s), built on first use
        self._value_funs: dict[str, ca.Function] = {}
        self._value_jac_funs: dict[tuple[str, ...], _FastFunction] = {}
        self._prob_fast = None
        # the same cascade with another backend, tried only when the primary one fails a level
        # (the DAQP build inside casadi can fail on degenerate frozen rows that qpOASES solves)
        self.fallback_solver = fallback_solver if fallback_solver != solver else None
        self.fallback_steps = 0
        self._fallback_eval = None
        if self.fallback_solver is not None:
            primary = (self.solver, self._opts, self._step_fun)
            self.solver = self.fallback_solver
            self._opts = {"error_on_fail": False, **_PLUGIN_OPTIONS[self.solver]}
            with _quiet_stdout():
                self._build_step()
            self._fallback_out = np.zeros(self._n_out)
            self._fallback_fun = self._step_fun  # the buffer needs its Function kept alive
            self._fallback_buf, self._fallback_eval = self._bind(self._fallback_fun,
                                                                 self._fallback_out)
            with _quiet_stdout():  # first call sets qpOASES up (banner again)
                self._fallback_eval()
            self.solver, self._opts, self._step_fun = primary

    def _compile_step(self) -> None:
        """The primary step graph as native code (``native`` with DAQP, no damping callback,
        ``$HARVEST_SIM_NATIVE_STEP`` not ``0``); otherwise it stays interpreted."""
        if self.solver != "daqp" or self._damping_funs or not native_step_enabled():
            log.debug("HQP step stays interpreted (solver %s, %d damping callbacks)",
                      self.solver, len(self._damping_funs))
            return
        step = compile_function(self._step_fun, flags=STEP_COMPILE_FLAGS, link=(self._problem,),
                                daqp=True)
        self.native_step = step is not self._step_fun
        self._step_interpreted = self._step_fun
        self._step_fun = step

    def _bind(self, fun: ca.Function, out: np.ndarray):
        buf, evaluate = fun.buffer()
        buf.set_arg(0, memoryview(self._q_buf))
        buf.set_arg(1, memoryview(self._p))
        buf.set_res(0, memoryview(out))
        return buf, evaluate

    # ----------------------------------------------------------------------- parameters

    @property
    def param_names(self) -> list[str]:
        return self.ctx.params.names

    @property
    def level_names(self) -> list[str]:
        return list(self._level_names)

    def set_params(self, params: dict | None = None, **kwargs) -> None:
        """Store parameter values (kept until changed): keys ``"task.field"`` or ``task__field``."""
        vals = dict(params or {})
        vals.update({k.replace("__", "."): v for k, v in kwargs.items()})
        for name in self._quaternion_params.intersection(vals):
            check_quaternion(name, vals[name])
        self.ctx.params.pack(vals, self._p)

    def param_index(self, names: Sequence[str]) -> np.ndarray:
        """The positions of parameters ``names`` in the stored vector, one after the other (for
        :meth:`set_param_values`)."""
        reg = self.ctx.params
        slices = [reg.slice(name) for name in names]
        return np.concatenate([np.arange(sl.start, sl.stop) for sl in slices]) if slices \
            else np.zeros(0, dtype=int)

    def set_param_values(self, index: np.ndarray, values) -> None:
        """Store ``values`` (floats, as many as ``index`` has) at :meth:`param_index` positions:
        :meth:`set_params` in one assignment, for a caller that sets the same parameters every
        tick, without the lookups by name and the checks (the caller checks its quaternions
        with :func:`check_quaternion`)."""
        self._p[index] = values

    def get_param(self, name: str) -> np.ndarray:
        return self._p[self.ctx.params.slice(name)].copy()

    @property
    def param_vector(self) -> np.ndarray:
        return self._p.copy()

    @contextlib.contextmanager
    def scratch(self):
        """Steps taken inside leave no trace: the stored parameters and the best-effort and
        fallback counters are restored on exit (a look-ahead rollout of the controller)."""
        saved = self._p.copy()
        counters = (self.best_effort_steps, self.fallback_steps, self.level_failures.copy())
        try:
            yield self
        finally:
            self._p[:] = saved
            self.best_effort_steps, self.fallback_steps, self.level_failures = counters

    def count_replayed(self, best_effort: int, fallback: int,
                       failed_level: int | None = None) -> None:
        """Add the best-effort and fallback counts of a step computed inside :meth:`scratch`
        and used now as this tick's step, and its :attr:`HqpResult.failed_level`."""
        self.best_effort_steps += int(best_effort)
        self.fallback_steps += int(fallback)
        if failed_level is not None:
            self.level_failures[int(failed_level)] += 1

    def level_failure_counts(self) -> dict[str, int]:
        """Level name → steps whose returned ζ skipped that level (:attr:`level_failures`)."""
        return {name: int(c) for name, c in zip(self.level_names, self.level_failures)}

    def set_damping(self, level: str, epsilon: float | None = None,
                    lambda_max: float | None = None) -> None:
        """Change the damping ε and λ_max of a damped level (λ_max = 0 switches it off)."""
        plan = next((pl for pl in self._plans if pl.name == level and pl.damped), None)
        if plan is None:
            damped = [pl.name for pl in self._plans if pl.damped]
            raise ControlError(f"level {level!r} has no damping; damped levels: "
                               f"{', '.join(damped) or 'none'} (give Level.damping or the "
                               "damping= argument when building the controller)")
        values = {}
        if epsilon is not None:
            values[f"{level}.damping_epsilon"] = epsilon
        if lambda_max is not None:
            values[f"{level}.damping_lambda_max"] = lambda_max
        vals = np.array([epsilon if epsilon is not None else 1.0,
                         lambda_max if lambda_max is not None else 0.0], dtype=float)
        if not (np.all(np.isfinite(vals)) and vals[0] > 0 and vals[1] >= 0):
            raise ControlError(f"damping of level {level!r} needs finite epsilon > 0 and "
                               f"lambda_max >= 0, got {epsilon}, {lambda_max}")
        self.set_params(values)

    def _apply_damping(self, damping: dict | None) -> None:
        if not damping:
            return
        names = [lv.name for lv in self.hierarchy.levels]
        for name, value in damping.items():
            if name not in names:
                raise ControlError(f"damping for unknown level {name!r}; levels: "
                                   f"{', '.join(names)}")
            if not isinstance(value, Damping):
                raise ControlError(f"damping of level {name!r} must be a control.Damping, "
                                   f"got {type(value).__name__}")
        for lv in self.hierarchy.levels:
            if lv.name in damping:
                lv.damping = damping[lv.name]

    # --------------------------------------------------------------------- problem build

    def _build_problem(self) -> None:
        """Build every task (SX), the per-level matrices, one SX Function ``problem(q, p)``."""
        ctx, n = self.ctx, self.nzeta
        outputs: list = []
        names: list[str] = []
        self._plans: list[_LevelPlan] = []
        self._ineq_blocks: list[tuple[str, int, int]] = []  # (task, offset in active vec, m)
        n_active = 0
        general_seen = False
        eq_seen = False
        n_frozen = 0
        # the box of the top bounds-only levels, combined as the step does (SX): the damping
        # takes its free ζ entries
        top_lo = ca.SX(np.full((n, 1), -np.inf))
        top_hi = ca.SX(np.full((n, 1), np.inf))

        def add(name, expr):
            names.append(name)
            outputs.append(ca.densify(expr))
            return len(outputs) - 1

        for k, level in enumerate(self.hierarchy.levels):
            eq_a, eq_b, in_a, in_b = [], [], [], []
            bnd: list[tuple[str, Bounds]] = []
            blocks = []
            for task in level.tasks:
                out = task.build(ctx)
                for row in out.rows:
                    if isinstance(row, Equality):
                        off = sum(a.shape[0] for a in eq_a)
                        blocks.append(_RowBlock(task.name, "eq", row.m, off))
                        eq_a.append(row.A)
                        eq_b.append(row.b)
                    elif isinstance(row, Bounds):
                        bnd.append((task.name, row))
                    elif isinstance(row, Inequality):
                        blocks.append(
                            _RowBlock(task.name, "ineq", row.m, sum(a.shape[0] for a in in_a))
                        )
                        in_a.append(row.A)
                        in_b.append(row.b)
                    self._check_shape(task, row)
            closed = not general_seen and not eq_a and not in_a
            plan = _LevelPlan(k, level.name, closed)
            if closed:
                lo, hi = _bounds_box(bnd, n)
                for j, (tname, b) in enumerate(bnd):
                    blocks.append(_RowBlock(tname, "bounds", b.m, 0))
                    plan.out_slot.setdefault("bounds", []).append(
                        (tname, list(b.index), add(f"L{k}_{tname}_{j}_lo", b.lower),
                         add(f"L{k}_{tname}_{j}_hi", b.upper))
                    )
                plan.out_slot["lo"] = add(f"L{k}_lo", lo)
                plan.out_slot["hi"] = add(f"L{k}_hi", hi)
                a_lo, a_hi = ca.fmax(lo, top_lo), ca.fmin(hi, top_hi)
                point = ca.fmin(ca.fmax(0.5 * (lo + hi), top_lo), top_hi)
                feasible = a_lo <= a_hi
                top_lo = ca.if_else(feasible, a_lo, point)
                top_hi = ca.if_else(feasible, a_hi, point)
            else:
                general_seen = True
                if bnd and not eq_a and not in_a:
                    plan.bound_level = True
                    lo_k, hi_k = _bounds_box(bnd, n)
                    plan.out_slot["blo"] = add(f"L{k}_blo", lo_k)
                    plan.out_slot["bhi"] = add(f"L{k}_bhi", hi_k)
                for tname, b in bnd:  # bounds inside a general level: plain inequality rows
                    row = b.as_inequality(n)
                    blocks.append(_RowBlock(tname, "ineq", row.m, sum(a.shape[0] for a in in_a)))
                    in_a.append(row.A)
                    in_b.append(row.b)
                ae, be = _stack(eq_a, n), _stack(eq_b, 1)
                ai, bi = _stack(in_a, n), _stack(in_b, 1)
                plan.n_eq, plan.n_ineq, plan.n_frozen = ae.shape[0], ai.shape[0], n_frozen
                plan.prox = eq_seen and plan.n_eq > 0 and self.prox > 0
                eq_seen = eq_seen or plan.n_eq > 0
                h = ae.T @ ae + (self.mu + (self.prox if plan.prox else 0.0)) * ca.SX.eye(n)
                if level.damping is not None and plan.n_eq > 0:
                    plan.damped = True
                    eps, lam = (ctx.params.add(f"{level.name}.damping_{fld}", 1, value)[0]
                                for fld, value in (("epsilon", level.damping.epsilon),
                                                   ("lambda_max", level.damping.lambda_max)))
                    plan.damping_slices = tuple(ctx.params.slice(f"{level.name}.damping_{f}")
                                                for f in ("epsilon", "lambda_max"))
                    free = 1 - (top_hi - top_lo <= 0)
                    a_free = ae * ca.repmat(free.T, ae.shape[0], 1)
                    n_live = ca.sum1(ca.sum2(a_free * a_free) > _ZERO_ROW_NORM2)
                    ata = (ae.T @ ae) * (free @ free.T)  # (A diag(free))ᵀ (A diag(free))
                    plan.out_slot["dfree"] = add(f"L{k}_damping_free", free)
                    # 1 when the damping is surely zero: every σ_i >= ε, or λ_max = 0
                    plan.out_slot["dzero"] = add(f"L{k}_damping_zero", ca.logic_or(
                        _no_singular_value_below(ata, n_live, eps), lam <= 0))
                plan.out_slot["H"] = add(f"L{k}_H", h)
                plan.out_slot["g"] = add(f"L{k}_g", -(ae.T @ be) if ae.shape[0] else ca.SX.zeros(n))
                plan.out_slot["Ae"] = add(f"L{k}_Ae", ae)
                plan.out_slot["be"] = add(f"L{k}_be", be)
                plan.out_slot["Ai"] = add(f"L{k}_Ai", ai)
                plan.out_slot["bi"] = add(f"L{k}_bi", bi)
                n_frozen += ae.shape[0] + (0 if plan.bound_level else ai.shape[0])
            for blk in blocks:
                if blk.kind in ("ineq", "bounds"):
                    self._ineq_blocks.append((blk.task, n_active, blk.m))
                    n_active += blk.m
            plan.blocks = blocks
            self._plans.append(plan)
        self.ctx.params.freeze()
        self._n_active = n_active
        # the block of every entry of the active vector (a step then maps its few active
        # entries instead of looping over every block)
        self._active_block = np.zeros(n_active, dtype=int)
        for b, (_task, off, m) in enumerate(self._ineq_blocks):
            self._active_block[off:off + m] = b
        p = self.ctx.params.vector()
        self._problem = ca.Function(
            "hqp_problem", [self.ctx.q, p], outputs, ["q", "p"], names, {"cse": True}
        )

    def _check_shape(self, task: Task, row) -> None:
        n = self.nzeta
        if isinstance(row, Bounds):
            k = len(row.index)
            if row.lower.shape[0] != k or row.upper.shape[0] != k:
                raise TaskDefinitionError(f"task {task.name!r}: bounds need {k} lower/upper values")
            if any(not 0 <= i < n for i in row.index):
                raise TaskDefinitionError(f"task {task.name!r}: bound index outside 0..{n - 1}")
            return
        if row.A.shape[1] != n or row.b.shape != (row.A.shape[0], 1):
            raise TaskDefinitionError(
                f"task {task.name!r}: rows must be A (m x {n}) and b (m x 1), got A "
                f"{row.A.shape}, b {row.b.shape}"
            )

    # ------------------------------------------------------------------------ step graph

    def _qp_solver(self, k: int, plan: _LevelPlan) -> ca.Function:
        n = self.nzeta
        nv = n + plan.n_ineq
        nc = plan.n_frozen + plan.n_ineq
        return ca.conic(
            f"hqp_level{k}",
            self.solver,
            {"h": ca.Sparsity.dense(nv, nv), "a": ca.Sparsity.dense(nc, nv)},
            dict(self._opts),
        )

    def _build_step(self) -> None:
        n = self.nzeta
        q = ca.MX.sym("q", self.nq)
        p = ca.MX.sym("p", self.ctx.params.size)
        outs = self._problem(q, p)
        lo = ca.MX(ca.DM(np.full((n, 1), -np.inf)))
        hi = ca.MX(ca.DM(np.full((n, 1), np.inf)))
        # every frozen block: [A, lb, ub, is_equality, (box, rows of A without the fixed ζ)]
        frozen: list[list] = []
        box = object()  # identity of the current (lo, hi): a new one whenever they change
        oks, viols = [], []
        level_rows = []  # per level: callable(z) -> slack vector
        z = None
        level_z = []  # per level: its solution (every level above it met), for best effort
        self._solvers = []
        for k, plan in enumerate(self._plans):
            if plan.closed_form:
                l_k, u_k = outs[plan.out_slot["lo"]], outs[plan.out_slot["hi"]]
                a_lo, a_hi = ca.fmax(l_k, lo), ca.fmin(u_k, hi)
                mid = 0.5 * (l_k + u_k)
                point = ca.fmin(ca.fmax(mid, lo), hi)
                feasible = a_lo <= a_hi
                lo = ca.if_else(feasible, a_lo, point)
                hi = ca.if_else(feasible, a_hi, point)
                box = object()
                level_rows.append((k, l_k, u_k))
                oks.append(ca.MX(1))
                viols.append(ca.MX(0))
                level_z.append(ca.fmin(ca.fmax(ca.MX.zeros(n, 1), lo), hi) if z is None
                               else ca.fmin(ca.fmax(z, lo), hi))
                continue
            solver = self._qp_solver(k, plan)
            self._solvers.append(solver)
            mi = plan.n_ineq
            h_z, g_z = outs[plan.out_slot["H"]], outs[plan.out_slot["g"]]
            ae, be = outs[plan.out_slot["Ae"]], outs[plan.out_slot["be"]]
            ai, bi = outs[plan.out_slot["Ai"]], outs[plan.out_slot["bi"]]
            if plan.damped:  # the singular values of the rows on the ζ entries free to move
                damp = damping_matrix_function(f"hqp_damping{k}", plan.n_eq, n)
                self._damping_funs.append(damp)
                eps_s, lam_s = plan.damping_slices
                free = ca.repmat(outs[plan.out_slot["dfree"]].T, plan.n_eq, 1)
                # the callback (an SVD) runs only when some σ_i < ε: the graph tested it
                w = ca.if_else(outs[plan.out_slot["dzero"]], ca.MX.zeros(n, n),
                               damp(ae * free, p[eps_s], p[lam_s]), True)
                h_z = h_z + w
            if plan.prox:  # ½ρ‖ζ − z‖²: ρI is in h_z already
                g_z = g_z - self.prox * z
            h = ca.diagcat(h_z, ca.MX.eye(mi)) if mi else h_z
            g = ca.vertcat(g_z, ca.MX.zeros(mi, 1))
            rows_a, rows_lb, rows_ub = [], [], []
            for block in frozen:
                if block[4] is None or block[4][0] is not box:  # the box changed: eliminate anew
                    block[4] = (box, *_eliminate_fixed(block[0], lo, hi))
                _, a_safe, shift, live = block[4]
                rows_a.append(a_safe)
                rows_lb.append(ca.if_else(live, block[1] - shift, -ca.inf))
                rows_ub.append(ca.if_else(live, block[2] - shift, ca.inf))
            if mi:
                rows_a = [ca.horzcat(a, ca.MX.zeros(a.shape[0], mi)) for a in rows_a]
                rows_a.append(ca.horzcat(ai, -ca.MX.eye(mi)))
                rows_lb.append(ca.MX(ca.DM(np.full((mi, 1), -np.inf))))
                rows_ub.append(bi)
            nv = n + mi
            a_con = ca.vertcat(*rows_a) if rows_a else ca.MX(0, nv)
            lba = ca.vertcat(*rows_lb) if rows_lb else ca.MX(0, 1)
            uba = ca.vertcat(*rows_ub) if rows_ub else ca.MX(0, 1)
            lbx = ca.vertcat(lo, ca.MX.zeros(mi, 1))
            ubx = ca.vertcat(hi, ca.MX(ca.DM(np.full((mi, 1), np.inf))))
            x = solver(h=h, g=g, a=a_con, lba=lba, uba=uba, lbx=lbx, ubx=ubx)["x"]
            if plan.n_eq == 0:
                # An inequality-only level minimizes ‖w‖² + μ‖z‖²: when the least-norm point z0
                # of its box meets every row with w = 0, (z0, 0) is the level's lexicographic
                # optimum (the regularized QP's is within O(μ) of it) and the solve is skipped:
                # the usual case (the safety rows hold with margin, the acceleration box is
                # reachable). A bound level's box includes its own bounds.
                b_lo, b_hi = lo, hi
                if plan.bound_level:
                    b_lo = ca.fmax(lo, outs[plan.out_slot["blo"]])
                    b_hi = ca.fmin(hi, outs[plan.out_slot["bhi"]])
                z0 = ca.fmin(ca.fmax(ca.MX.zeros(n, 1), b_lo), b_hi)
                x0 = ca.vertcat(z0, ca.MX.zeros(mi, 1))
                trivial = ca.mmin(b_hi - b_lo) >= 0
                if a_con.shape[0]:
                    ax0 = a_con @ x0
                    trivial = ca.logic_and(trivial, ca.logic_and(ca.mmin(ax0 - lba) >= 0,
                                                                 ca.mmin(uba - ax0) >= 0))
                x = ca.if_else(trivial, x0, x, True)
            # NaN in the level's data (a task fed a NaN target) must fail it, whatever the
            # backend returns; NaN compares false, so the sums below catch NaN and inf. An
            # inequality bound b = +inf is no constraint (a switched-off bounds task), not bad
            # data.
            bi_data = ca.if_else(bi == ca.inf, 0, bi) if mi else ca.MX(0)
            data = (ca.fabs(ca.sum1(g_z)) + ca.fabs(ca.sum1(ca.vertcat(be, bi_data, ca.MX(0))))
                    + ca.fabs(ca.sum1(ca.sum2(h_z))))
            finite = ca.logic_and(ca.fabs(ca.sum1(x)) < _FINITE_LIMIT, data < _FINITE_LIMIT)
            viol = ca.MX(0)
            if a_con.shape[0]:
                ax = a_con @ x
                viol = ca.fmax(viol, ca.mmax(ca.fmax(lba - ax, ax - uba)))
            viol = ca.fmax(viol, ca.mmax(ca.fmax(lbx - x, x - ubx)))
            oks.append(ca.logic_and(finite, viol < self.fail_tol))
            viols.append(ca.if_else(finite, viol, ca.inf))
            # freeze this level for the levels below, at the solution clipped to the bounds:
            # a locked DoF (lo = hi) solved to 1e-7 would otherwise freeze rows that the bounds
            # make unsatisfiable within the band
            z = ca.fmin(ca.fmax(x[:n], lo), hi)
            level_z.append(z)
            for block in frozen:  # nested bands: z stays feasible for the level below
                if block[3]:
                    az = block[0] @ z
                    block[1], block[2] = ca.fmin(block[1], az), ca.fmax(block[2], az)
            if plan.n_eq:
                aez = ae @ z
                frozen.append([ae, aez - self.band, aez + self.band, True, None])
            if plan.bound_level:
                # its rows relaxed by their slacks are bounds again: l ∧ z ≤ ζ ≤ u ∨ z
                lo = ca.fmax(lo, ca.fmin(outs[plan.out_slot["blo"]], z))
                hi = ca.fmin(hi, ca.fmax(outs[plan.out_slot["bhi"]], z))
                box = object()
            elif mi:
                frozen.append([ai, ca.MX(ca.DM(np.full((mi, 1), -np.inf))),
                               bi + ca.fmax(ai @ z - bi, 0), False, None])
            level_rows.append((k, ae, be, ai, bi))
        if z is None:  # only bound levels: the least-norm point of the box
            z = ca.fmin(ca.fmax(ca.MX.zeros(n, 1), lo), hi)
        all_ok = ca.MX(1)
        for ok in oks:
            all_ok = ca.logic_and(all_ok, ok)
        if self.best_effort_from is None:
            zeta = ca.if_else(all_ok, z, ca.MX.zeros(n, 1))
        else:
            # the deepest level whose levels above all solved, if it is at or below the level
            # above the first best-effort one (built from the top, so the deepest wins; the
            # last level's prefix is all_ok and its solution z)
            prefix_ok, prefix = ca.MX(1), []
            for ok in oks:
                prefix_ok = ca.logic_and(prefix_ok, ok)
                prefix.append(prefix_ok)
            zeta = ca.MX.zeros(n, 1)
            for k in range(self.best_effort_from - 1, len(oks)):
                zeta = ca.if_else(prefix[k], level_z[k], zeta)
        norms, active = [], []
        for item in level_rows:
            if len(item) == 3:
                _, l_k, u_k = item
                norms.append(ca.norm_2(ca.vertcat(ca.fmax(zeta - u_k, 0), ca.fmax(l_k - zeta, 0))))
            else:
                _, ae, be, ai, bi = item
                norms.append(ca.norm_2(ca.vertcat(ae @ zeta - be, ca.fmax(ai @ zeta - bi, 0))))
        for plan in self._plans:
            if plan.closed_form:
                for _tname, idx, s_lo, s_hi in plan.out_slot.get("bounds", []):
                    zi = ca.vertcat(*[zeta[i] for i in idx])
                    active.append(zi - outs[s_hi] >= -self.active_tol)
                    active.append(outs[s_lo] - zi >= -self.active_tol)
            else:
                ai, bi = outs[plan.out_slot["Ai"]], outs[plan.out_slot["bi"]]
                if ai.shape[0]:
                    active.append(ai @ zeta - bi >= -self.active_tol)
        packed = ca.vertcat(
            zeta, ca.vertcat(*norms), ca.vertcat(*oks), ca.vertcat(*viols),
            *(active or [ca.MX(0, 1)])
        )
        self._n_out = packed.shape[0]
        self._step_fun = ca.Function("hqp_step", [q, p], [packed], ["q", "p"], ["out"])

    # --------------------------------------------------------------------------- stepping

    def _check_q(self, q_d) -> np.ndarray:
        arr = np.asarray(q_d if q_d is not None else np.zeros(0), dtype=float).reshape(-1)
        if arr.shape != (self.nq,):
            raise ControlError(f"q_d must have {self.nq} entries, got shape {np.shape(q_d)}")
        # every joint, in a task or not: a NaN outside the hierarchy is still a broken state
        # (one dot product: finite unless an entry is NaN or infinite, or absurdly large)
        if not math.isfinite(arr.dot(arr)) and not np.isfinite(arr).all():
            bad = np.flatnonzero(~np.isfinite(arr))
            names = (self.model.q_names if self.model is not None
                     else [str(i) for i in range(self.nq)])
            raise ControlError(
                "q_d has non-finite entries: "
                + ", ".join(f"{names[i]} = {arr[i]}" for i in bad)
                + "; allowed: finite joint values [rad or m]")
        return arr

    def step(self, q_d, params: dict | None = None, **kwargs) -> HqpResult:
        """One compiled call: every task and level at ``q_d`` (nq,) with the stored parameters
        (a step whose ζ skips a level is counted in :attr:`level_failures`)."""
        result = self._step(q_d, params, **kwargs)
        if result.failed_level is not None:
            self.level_failures[result.failed_level] += 1
        return result

    def _step(self, q_d, params: dict | None = None, **kwargs) -> HqpResult:
        """One compiled call: every task and level at ``q_d`` (nq,) with the stored parameters."""
        q_arr = self._check_q(q_d)
        if params or kwargs:
            self.set_params(params, **kwargs)
        self._q_buf[:] = q_arr
        t0 = time.perf_counter()
        # a backend that throws inside the graph leaves the buffer untouched: start from NaN so
        # a failed evaluation reads as a failed step, never as the previous step's answer
        self._out_buf[:] = np.nan
        if self.solver == "qpoases":  # its banner, printed when a level's solver is first used
            with _quiet_stdout():
                _evaluate(self._eval)
        else:
            _evaluate(self._eval)
            if self.native_step and self._native_step_declined():
                self.native_step_declined += 1
                self._out_buf[:] = np.nan
                _evaluate(self._interp_eval)
        elapsed = time.perf_counter() - t0
        result = self._unpack(self._out_buf, elapsed, warn=self._fallback_eval is None)
        if result.failed_level is None or self._fallback_eval is None:
            return result
        # a level failed: the fallback backend takes the whole step again (qpOASES solves the
        # degenerate level QPs on which the bundled DAQP fails: every one of the 24 swivel-level
        # failures of harvest_dual_arm seed 1304). A best-effort step is replaced only when the
        # fallback solves every level; a safe stop whenever the fallback's step is usable.
        best_effort_steps = self.best_effort_steps
        self._fallback_out[:] = np.nan
        with _quiet_stdout():  # a level of the fallback may run for the first time
            _evaluate(self._fallback_eval)
        elapsed = time.perf_counter() - t0
        retry = self._unpack(self._fallback_out, elapsed, warn=False)
        if retry.ok and (retry.failed_level is None or not result.ok):
            self.fallback_steps += 1
            if result.ok:  # the best-effort answer is not used
                self.best_effort_steps = best_effort_steps - 1
            log.debug("HQP %s; solved with the fallback %s", result.status, self.fallback_solver)
            return HqpResult(retry.zeta, retry.level_slack_norms, retry.active_rows,
                             f"ok ({self.fallback_solver} fallback)", True, elapsed,
                             self.level_names, retry.failed_level)
        self.best_effort_steps = best_effort_steps
        if result.ok:  # best effort: the fallback did not solve every level either
            return result
        status = f"{result.status} (the {self.fallback_solver} fallback failed too)"
        log.warning("HQP %s", status)
        return HqpResult(result.zeta, result.level_slack_norms, result.active_rows, status, False,
                         elapsed, self.level_names, result.failed_level)

    def _native_step_declined(self) -> bool:
        """True when the compiled step's answer is not used and the interpreted step is taken
        instead, so that every step returns what the interpreted graph returns:

        * the C code stopped (non-zero return: a level's DAQP set-up failed, e.g. a Hessian
          DAQP cannot factor; the plugin instead reports that level failed and goes on);
        * some level failed (rare: the failure path is left to the graph the failure
          handling was measured on);
        * a parameter is NaN (the plugin refuses NaN bounds by raising; the C code has no such
          check)."""
        n, nl = self.nzeta, len(self._plans)
        if self._buf.ret() != 0:
            return True
        # every level's flag > 0.5 (a NaN flag makes the minimum NaN: not > 0.5)
        return not self._out_buf[n + nl : n + 2 * nl].min() > 0.5 or math.isnan(self._p.sum())

    def _unpack(self, out: np.ndarray, elapsed: float, warn: bool = True) -> HqpResult:
        n, nl = self.nzeta, len(self._plans)
        zeta = out[:n].copy()
        norms = out[n : n + nl].copy()
        active: dict[str, np.ndarray] = {}
        if self.track_active_rows:
            self._active_rows(out[n + 3 * nl :] > 0.5, active)
        # the usual step: every level solved, ζ finite (a finite sum, in Python floats that
        # overflow quietly, means every entry is finite)
        if out[n + nl : n + 2 * nl].min() > 0.5 and (math.isfinite(sum(zeta.tolist()))
                                                     or np.isfinite(zeta).all()):
            return HqpResult(zeta, norms, active, "ok", True, elapsed, list(self._level_names))
        oks = out[n + nl : n + 2 * nl] > 0.5
        viols = out[n + 2 * nl : n + 3 * nl]
        ok = bool(oks.all() and np.isfinite(zeta).all())
        status = "ok"
        if not ok:
            bad = int(np.flatnonzero(~oks)[0]) if (~oks).any() else nl - 1
            why = (
                "non-finite solution" if not np.isfinite(viols[bad])
                else f"constraint violation {viols[bad]:.3g} > {self.fail_tol:g}"
            )
            if (self.best_effort_from is not None and bad >= self.best_effort_from
                    and np.all(np.isfinite(zeta))):
                self.best_effort_steps += 1
                status = (f"ok (best effort: level {bad} ({self._plans[bad].name!r}) failed: "
                          f"{why}; the solution of level {bad - 1} used)")
                return HqpResult(zeta, norms, active, status, True, elapsed, self.level_names,
                                 bad)
            status = f"level {bad} ({self._plans[bad].name!r}) failed: {why}; safe stop (zeta = 0)"
            zeta = np.zeros(n)
            if warn:
                log.warning("HQP %s", status)
            return HqpResult(zeta, norms, active, status, ok, elapsed, self.level_names, bad)
        return HqpResult(zeta, norms, active, status, ok, elapsed, self.level_names)

    def _active_rows(self, act: np.ndarray, active: dict[str, np.ndarray]) -> None:
        """Task name → its active inequality rows, into ``active``, from the step's flags."""
        hits = np.flatnonzero(act)
        if hits.size:
            blocks = self._active_block[hits]
            for b in np.unique(blocks):
                task, off, _m = self._ineq_blocks[b]
                rows = hits[blocks == b] - off
                prev = active.get(task)
                active[task] = rows if prev is None else np.concatenate([prev, rows])

    # ----------------------------------------------------------------- per-level path

    def task_values(self, task_name: str, q) -> np.ndarray:
        """Numeric task value σ(q) of one task of the hierarchy at ``q`` (nq,) with the stored
        parameters, e.g. the distances of a wall or self-collision task [m] (compiled once)."""
        fun = self._value_funs.get(task_name)
        if fun is None:
            task = self._task(task_name)
            fun = ca.Function(f"value_{task_name}", [self.ctx.q, self.ctx.params.vector()],
                              [task.output.value])
            self._value_funs[task_name] = fun
        return np.asarray(fun(self._check_q(q), self._p)).ravel()

    def task_value_and_jacobian(self, task_names: str | Sequence[str],
                                q) -> tuple[np.ndarray, np.ndarray]:
        """σ(q) (m,) and its Jacobian dσ/dζ (m, nζ) of one task, or of several stacked in the
        given order, at ``q`` with the stored parameters (one compiled call), e.g. for inverse
        kinematics that respects the safety tasks."""
        names = (task_names,) if isinstance(task_names, str) else tuple(task_names)
        fun = self._value_jac_funs.get(names)
        if fun is None:
            tasks = [self._task(n) for n in names]
            missing = [t.name for t in tasks if t.output.jacobian is None]
            if missing:
                raise ControlError(f"tasks {missing} have no Jacobian")
            value = ca.densify(ca.vertcat(*[ca.vec(t.output.value) for t in tasks]))
            jac = ca.densify(ca.vertcat(*[ca.reshape(t.output.jacobian, -1, self.nzeta)
                                          for t in tasks]))
            # called through numpy buffers: an IK solve evaluates this thousands of times
            fun = ca.Function(f"value_jac_{'_'.join(names)}",
                              [self.ctx.q, self.ctx.params.vector()], [value, jac], {"cse": True})
            fun = _FastFunction(compile_function(fun) if self.native else fun)
            self._value_jac_funs[names] = fun
        value, jac = fun(self._check_q(q), self._p)
        return value.ravel(), jac

    def _task(self, task_name: str):
        task = next((t for lvl in self.hierarchy.levels for t in lvl.tasks
                     if t.name == task_name), None)
        if task is None or task.output is None or task.output.value is None:
            names = [t.name for lvl in self.hierarchy.levels for t in lvl.tasks]
            raise ControlError(f"no task value for {task_name!r}; tasks: {', '.join(names)}")
        return task

    def evaluate_problem(self, q_d) -> dict[str, np.ndarray]:
        """Numeric values of every per-level matrix at ``q_d`` and the stored parameters."""
        res = self._problem(self._check_q(q_d), self._p)
        return {name: np.array(v) for name, v in zip(self._problem.name_out(), res)}

    def step_per_level_calls(self, q_d, params: dict | None = None, **kwargs) -> HqpResult:
        """Same math as :meth:`step`, with one conic call per level from Python (benchmark path)."""
        q_arr = self._check_q(q_d)
        if params or kwargs:
            self.set_params(params, **kwargs)
        t0 = time.perf_counter()
        vals = self._problem.call([q_arr, self._p])
        vals = [np.asarray(v) for v in vals]
        n = self.nzeta
        lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
        frozen: list[list] = []  # [A, lb, ub, is_equality], as in the compiled step
        oks, viols = [], []
        z = None
        slack_fns = []
        for k, plan in enumerate(self._plans):
            s = plan.out_slot
            if plan.closed_form:
                l_k, u_k = vals[s["lo"]].ravel(), vals[s["hi"]].ravel()
                a_lo, a_hi = np.maximum(l_k, lo), np.minimum(u_k, hi)
                with np.errstate(invalid="ignore"):
                    point = np.clip(0.5 * (l_k + u_k), lo, hi)
                feas = a_lo <= a_hi
                lo, hi = np.where(feas, a_lo, point), np.where(feas, a_hi, point)
                oks.append(True)
                viols.append(0.0)
                slack_fns.append(("b", l_k, u_k))
                continue
            if k not in self._level_solvers:
                with _quiet_stdout():  # qpOASES prints its banner when a solver is made
                    self._level_solvers[k] = self._qp_solver(k, plan)
            mi = plan.n_ineq
            ae, be = vals[s["Ae"]], vals[s["be"]].ravel()
            ai, bi = vals[s["Ai"]], vals[s["bi"]].ravel()
            h = vals[s["H"]]
            g_z = vals[s["g"]].ravel()
            if plan.damped:
                eps_s, lam_s = plan.damping_slices
                a_free = ae * vals[s["dfree"]].ravel()[None, :]
                h = h + damping_matrix(a_free, float(self._p[eps_s][0]),
                                       float(self._p[lam_s][0]))
            if plan.prox:
                g_z = g_z - self.prox * z
            h_z = h
            if mi:
                h = np.block([[h, np.zeros((n, mi))], [np.zeros((mi, n)), np.eye(mi)]])
            g = np.concatenate([g_z, np.zeros(mi)])
            ra, rl, ru = [], [], []
            if frozen:
                fa, flb, fub = _eliminate_fixed_np(*(np.concatenate([f[i] for f in frozen])
                                                     for i in range(3)), lo, hi)
                ra, rl, ru = [np.hstack([fa, np.zeros((fa.shape[0], mi))])], [flb], [fub]
            if mi:
                ra.append(np.hstack([ai, -np.eye(mi)]))
                rl.append(np.full(mi, -np.inf))
                ru.append(bi)
            nv = n + mi
            a_con = np.vstack(ra) if ra else np.zeros((0, nv))
            lba = np.concatenate(rl) if rl else np.zeros(0)
            uba = np.concatenate(ru) if ru else np.zeros(0)
            lbx = np.concatenate([lo, np.zeros(mi)])
            ubx = np.concatenate([hi, np.full(mi, np.inf)])
            x = None
            if plan.n_eq == 0:  # the compiled step's shortcut (see _build_step)
                b_lo, b_hi = lo, hi
                if plan.bound_level:
                    b_lo = np.maximum(lo, vals[s["blo"]].ravel())
                    b_hi = np.minimum(hi, vals[s["bhi"]].ravel())
                with np.errstate(invalid="ignore"):
                    x0 = np.concatenate([np.minimum(np.maximum(np.zeros(n), b_lo), b_hi),
                                         np.zeros(mi)])
                ax0 = a_con @ x0
                if np.all(b_hi - b_lo >= 0) and np.all(ax0 - lba >= 0) and np.all(uba - ax0 >= 0):
                    x = x0
            if x is None:
                quiet = _quiet_stdout() if self.solver == "qpoases" else contextlib.nullcontext()
                with quiet:  # qpOASES's banner, when this level's solver is first used
                    sol = self._level_solvers[k](h=h, g=g, a=a_con, lba=lba, uba=uba, lbx=lbx,
                                                 ubx=ubx)
                x = np.asarray(sol["x"]).ravel()
            data_ok = (all(np.all(np.isfinite(v)) for v in (g_z, be, h_z))
                       and bool(np.all(np.isfinite(bi) | (bi == np.inf))))
            finite = bool(np.all(np.isfinite(x))) and data_ok
            viol = 0.0
            if finite:
                ax = a_con @ x
                viol = max(
                    float(np.max(np.maximum(lba - ax, ax - uba), initial=0.0)),
                    float(np.max(np.maximum(lbx - x, x - ubx), initial=0.0)),
                )
            oks.append(finite and viol < self.fail_tol)
            viols.append(viol if finite else np.inf)
            z = np.clip(x[:n], lo, hi)  # as in the compiled step: freeze at the clipped solution
            for block in frozen:
                if block[3]:
                    az = block[0] @ z
                    block[1], block[2] = np.minimum(block[1], az), np.maximum(block[2], az)
            if plan.n_eq:
                frozen.append([ae, ae @ z - self.band, ae @ z + self.band, True])
            if plan.bound_level:
                lo = np.maximum(lo, np.minimum(vals[s["blo"]].ravel(), z))
                hi = np.minimum(hi, np.maximum(vals[s["bhi"]].ravel(), z))
            elif mi:
                frozen.append([ai, np.full(mi, -np.inf), bi + np.maximum(ai @ z - bi, 0.0),
                               False])
            slack_fns.append(("g", ae, be, ai, bi))
        if z is None:
            z = np.clip(np.zeros(n), lo, hi)
        ok = all(oks)
        zeta = z if ok else np.zeros(n)
        norms = []
        for item in slack_fns:
            if item[0] == "b":
                _, l_k, u_k = item
                viol = np.r_[np.maximum(zeta - u_k, 0), np.maximum(l_k - zeta, 0)]
                norms.append(np.linalg.norm(viol))
            else:
                _, ae, be, ai, bi = item
                norms.append(np.linalg.norm(np.r_[ae @ zeta - be, np.maximum(ai @ zeta - bi, 0)]))
        elapsed = time.perf_counter() - t0
        out = np.concatenate([zeta, norms, np.asarray(oks, float), np.asarray(viols, float)])
        act = self._active_numpy(vals, zeta)
        return self._unpack(np.concatenate([out, act]), elapsed)

    def _active_numpy(self, vals, zeta) -> np.ndarray:
        parts = []
        for plan in self._plans:
            if plan.closed_form:
                for _t, idx, s_lo, s_hi in plan.out_slot.get("bounds", []):
                    zi = zeta[idx]
                    parts.append(zi - vals[s_hi].ravel() >= -self.active_tol)
                    parts.append(vals[s_lo].ravel() - zi >= -self.active_tol)
            elif plan.n_ineq:
                ai, bi = vals[plan.out_slot["Ai"]], vals[plan.out_slot["bi"]].ravel()
                parts.append(ai @ zeta - bi >= -self.active_tol)
        return np.concatenate(parts).astype(float) if parts else np.zeros(0)


def _no_singular_value_below(ata: ca.SX, n_live: ca.SX, epsilon) -> ca.SX:
    """1 when surely every singular value of A is >= ``epsilon``, from ``ata`` = AᵀA (SX, n × n)
    and the number ``n_live`` of A's nonzero rows; 0 when one may be below (the caller then
    takes the SVD, which decides exactly).

    AᵀA − ε² I has one negative eigenvalue per singular value below ε and per null direction
    (n − rank ones); with rank = n_live (independent rows) and none below ε, exactly n − n_live.
    The signs of the LDLᵀ pivots (no pivoting) count them (Sylvester's law of inertia); a pivot
    within 1e-3 ε² of zero (a σ near ε, or a breakdown) answers 0. n³/6 multiply-adds.
    """
    n = ata.shape[0]
    mat = [[ata[i, j] - (epsilon**2 if i == j else 0.0) for j in range(i + 1)] for i in range(n)]
    tiny = 1e-3 * epsilon**2
    sure, negative = ca.SX(1), ca.SX(0)
    low = [[None] * n for _ in range(n)]
    pivots = []
    for j in range(n):
        d_j = mat[j][j] - sum((low[j][k] * low[j][k] * pivots[k] for k in range(j)), ca.SX(0))
        sure = ca.logic_and(sure, ca.fabs(d_j) > tiny)
        negative = negative + (d_j < 0)
        pivots.append(d_j)
        for i in range(j + 1, n):
            acc = mat[i][j] - sum((low[i][k] * low[j][k] * pivots[k] for k in range(j)),
                                  ca.SX(0))
            low[i][j] = acc / d_j
    return ca.logic_and(sure, negative == n - n_live)


def _eliminate_fixed(a, lo, hi):
    """Frozen rows ``a`` (MX) without the fixed entries of ζ (box ``lo = hi``): the rows with the
    fixed columns zeroed (a row left with none gets a unit row), their constant ``shift`` (to
    subtract from the rows' bounds) and the mask of rows left with a free column.

    A fixed entry's column moves into the bounds (ζ_i = lo_i exactly); a row left with no free
    column (a switched-off task, or one that only involves locked DoFs) must get infinite bounds,
    so it constrains nothing: active-set solvers that normalise their rows (DAQP) divide by a
    zero norm, and a row that only restates active bounds is a degenerate active set.
    """
    fixed = hi - lo <= 0
    shift = a @ ca.if_else(fixed, lo, 0)
    a_free = a * ca.repmat((1 - fixed).T, a.shape[0], 1)
    live = ca.sum2(a_free * a_free) > _ZERO_ROW_NORM2
    first_column = ca.DM.zeros(1, a.shape[1])
    first_column[0, 0] = 1.0
    return a_free + (1 - live) @ ca.MX(first_column), shift, live


def _eliminate_fixed_np(a: np.ndarray, lb: np.ndarray, ub: np.ndarray, lo: np.ndarray,
                        hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Numpy twin of :func:`_eliminate_fixed` for the per-level path."""
    fixed = hi - lo <= 0
    shift = a[:, fixed] @ lo[fixed]
    a_free = a.copy()
    a_free[:, fixed] = 0.0
    live = np.sum(a_free * a_free, axis=1) > _ZERO_ROW_NORM2
    a_free[~live, 0] = 1.0
    return a_free, np.where(live, lb - shift, -np.inf), np.where(live, ub - shift, np.inf)


def check_quaternion(name: str, value) -> None:
    """Refuse a quaternion target [x, y, z, w] (parameter ``name``) that is not finite or has
    no length (:meth:`HqpController.set_params` checks every ``*quaternion`` parameter; a caller
    of :meth:`HqpController.set_param_values` checks its own)."""
    if type(value) is tuple and len(value) == 4:  # floats: the same test without numpy
        x, y, z, w = value
        try:
            if _MIN_QUATERNION_NORM ** 2 <= x * x + y * y + z * z + w * w < math.inf:
                return
        except TypeError:  # not numbers: numpy's conversion below says what is wrong
            pass
    quat = np.asarray(value, dtype=float).reshape(-1)
    # the squared norm is finite only if every entry is (NaN and inf propagate; no cancellation)
    if quat.size == 4 and _MIN_QUATERNION_NORM ** 2 <= quat.dot(quat) < math.inf:
        return
    raise ControlError(f"parameter {name!r}: {quat.tolist()} is not a rotation; allowed: a finite "
                       f"quaternion [x, y, z, w] of norm >= {_MIN_QUATERNION_NORM:g}")


_DEVNULL_FD: int | None = None
_LIBC = None


class _Sink:
    """A text stream that drops what is written (casadi's Python build sends the plugins'
    messages, qpOASES's banner among them, to ``sys.stdout``)."""

    def write(self, text: str) -> int:
        return len(text)

    def flush(self) -> None:
        pass


@contextlib.contextmanager
def _quiet_stdout():
    """Drop what the solvers print on stdout: ``sys.stdout`` (casadi's messages) and file
    descriptor 1 (a plugin's own C-level printf) both point at nothing meanwhile.

    Python's buffered output is flushed first, so only what is printed inside is dropped.
    """
    global _DEVNULL_FD, _LIBC
    with contextlib.suppress(AttributeError, OSError, ValueError):
        sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no file descriptor 1: only Python's stream to keep clean
        saved = None
    python_stdout = sys.stdout
    sys.stdout = _Sink()
    try:
        if saved is not None:
            if _DEVNULL_FD is None:
                _DEVNULL_FD = os.open(os.devnull, os.O_WRONLY)
            os.dup2(_DEVNULL_FD, 1)
        yield
    finally:
        sys.stdout = python_stdout
        if saved is not None:
            with contextlib.suppress(OSError, AttributeError):
                if _LIBC is None:
                    _LIBC = ctypes.CDLL(None)
                _LIBC.fflush(None)  # C stdio buffers go to /dev/null, not to the real stdout
            os.dup2(saved, 1)
            os.close(saved)
