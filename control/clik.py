"""Set-Based CLIK: recursive task priority with set-based scalar tasks (math.md §B.5–B.7).

Recursive task priority (Siciliano & Slotine, ICAR 1991; math.md Eq. 8), ζ₀ = 0, N₀ = I:

    ζ_i = ζ_{i−1} + (J_i N_{i−1})^# (b_i − J_i ζ_{i−1}),  N_i = I − (J_i^A)† J_i^A,

with the singular-value-dependent DLS inverse ^# of math.md §B.10 (piecewise law,
:func:`control.dls.damped_pinv`) and b_i the task's right-hand side σ̇_d + K σ̃ (the same rows the
HQP uses). Each level of the :class:`~control.hqp.Hierarchy` is one priority task (its rows
stacked).

Set-based scalar tasks (Moe et al. 2016; Di Lillo et al. IROS 2018): every inequality task
describes each of its rows as σ(q) in a valid set [σ_m, σ_M] (``TaskOutput.set_based``). Inside
it we place safety thresholds σ_s = σ_m + safety (σ_M − safety) and activation thresholds
σ_a = σ_s + activation (σ_M side mirrored). A row is inserted at its level as the equality
J_σ ζ = K_s (σ_s − σ) when σ reaches its activation threshold, and removed when the solution
computed without it, ζ̄, already moves σ back into the set (J_σ ζ̄ >= 0 at the lower bound,
<= 0 at the upper). The rows are tested one after the other; a removed row that the final
solution (without the rows removed after it) drives outward again is put back. When that
leaves rows active, the modes with fewer active rows among those inside their activation bands
are searched (Moe et al. 2016's enumeration, math.md §B.7, by size then priority) for one in
which every row left out moves inward; the first one found is taken. Bounds tasks
without a set-based view act as follows: entries with lower = upper = 0 (DoF switching) zero
the ζ columns; velocity limits scale ζ uniformly.

Numerics are numpy; task rows come from one compiled CasADi Function of (q, parameters).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from control.dls import DEFAULT_EPSILON, DEFAULT_LAMBDA_MAX, damped_pinv
from control.exceptions import ControlError, TaskDefinitionError
from control.hqp import Hierarchy
from control.solution import HqpResult
from control.tasks.base import Bounds, BuildContext, Equality, Inequality

__all__ = ["SetBasedClik", "Thresholds"]

DEFAULT_SET_GAIN = 5.0  # K_s [1/s] pulling an active set task to its safety threshold; our choice
_PINV_RCOND = 1e-10  # rank cut of the exact pseudo-inverse used for null-space projectors
#: Largest number of set rows in their activation bands whose modes are searched for one with
#: fewer active rows (2^n hierarchy solves at most; our choice, ~30 at five rows)
MODE_SEARCH_MAX_ROWS = 5


@dataclass(frozen=True)
class Thresholds:
    """Safety and activation margins [task units] inside a set task's valid set (our choice)."""

    safety: float = 0.02
    activation: float = 0.03

    def __post_init__(self) -> None:
        if not (self.safety >= 0 and self.activation > 0):
            raise TaskDefinitionError(
                f"thresholds need safety >= 0 and activation > 0, got {self.safety}, "
                f"{self.activation}"
            )


class SetBasedClik:
    """The Set-Based CLIK controller on the same hierarchies and parameters as the HQP.

    Args:
        model: :class:`control.RobotModel`.
        hierarchy: :class:`~control.hqp.Hierarchy` of equality tasks, set-based inequality tasks
            (limits, walls, self-collision) and bounds (velocity limits, DoF switching).
        thresholds: task name → :class:`Thresholds` (default ``Thresholds()`` for every task).
        set_gain: K_s [1/s]; epsilon, lambda_max: DLS parameters (math.md §B.10).
    """

    def __init__(
        self,
        model,
        hierarchy,
        *,
        dt: float = 0.01,
        thresholds: dict | None = None,
        set_gain: float = DEFAULT_SET_GAIN,
        epsilon: float = DEFAULT_EPSILON,
        lambda_max: float = DEFAULT_LAMBDA_MAX,
    ) -> None:
        self.hierarchy = hierarchy if isinstance(hierarchy, Hierarchy) else Hierarchy(hierarchy)
        self.model = model
        self.ctx = BuildContext.create(model, None, dt)
        self.nzeta = self.ctx.nzeta
        self.set_gain, self.epsilon, self.lambda_max = float(set_gain), epsilon, lambda_max
        self.thresholds = dict(thresholds or {})
        outputs, self._layout = [], []
        for k, level in enumerate(self.hierarchy.levels):
            items = []
            for task in level.tasks:
                out = task.build(self.ctx)
                th = self.thresholds.get(task.name, Thresholds())
                if out.set_based is not None:
                    sb = out.set_based
                    items.append(("set", task.name, len(outputs), sb.sigma.shape[0], th))
                    outputs += [sb.sigma, sb.J, sb.lower, sb.upper]
                    continue
                for row in out.rows:
                    if isinstance(row, Equality):
                        items.append(("eq", task.name, len(outputs), row.m, None))
                        outputs += [row.A, row.b]
                    elif isinstance(row, Bounds):
                        items.append(("bounds", task.name, len(outputs), list(row.index), None))
                        outputs += [row.lower, row.upper]
                    elif isinstance(row, Inequality):
                        raise TaskDefinitionError(
                            f"task {task.name!r} (level {k}) has inequality rows without a "
                            "set-based description; the CLIK accepts equality tasks, set-based "
                            "scalar tasks and bounds"
                        )
            self._layout.append(items)
        self.ctx.params.freeze()
        self._fun = ca.Function(
            "clik_rows", [self.ctx.q, self.ctx.params.vector()],
            [ca.densify(o) for o in outputs], {"cse": True},
        )
        self._p = self.ctx.params.defaults()
        # set-task state per (task, row): 0 inactive, -1 active at lower, +1 active at upper
        self.state: dict[tuple[str, int], int] = {}

    # parameters: same API as the HQP
    @property
    def param_names(self) -> list[str]:
        return self.ctx.params.names

    def set_params(self, params: dict | None = None, **kwargs) -> None:
        vals = dict(params or {})
        vals.update({k.replace("__", "."): v for k, v in kwargs.items()})
        self.ctx.params.pack(vals, self._p)

    def reset(self) -> None:
        """Deactivate every set-based task."""
        self.state.clear()

    # ------------------------------------------------------------------------------ algebra

    def _tpik(self, levels: list[tuple[np.ndarray, np.ndarray]], cols: np.ndarray) -> np.ndarray:
        """Recursive task priority with DLS; ``cols`` masks locked ζ columns."""
        n = self.nzeta
        zeta = np.zeros(n)
        null = np.diag(cols.astype(float))
        aug = np.zeros((0, n))
        for jac, b in levels:
            if jac.shape[0] == 0:
                continue
            jac = jac * cols
            jt = jac @ null
            zeta = zeta + damped_pinv(jt, self.epsilon, self.lambda_max) @ (b - jac @ zeta)
            aug = np.vstack([aug, jac])
            null = (np.eye(n) - np.linalg.pinv(aug, rcond=_PINV_RCOND) @ aug) * cols
        return zeta

    def _levels(self, vals, skip=None):
        levels = []
        for items in self._layout:
            js, bs = [], []
            for kind, name, slot, m, th in items:
                if kind == "eq":
                    js.append(vals[slot])
                    bs.append(vals[slot + 1].ravel())
                elif kind == "set":
                    sigma, jac = vals[slot].ravel(), vals[slot + 1]
                    lo, hi = vals[slot + 2].ravel(), vals[slot + 3].ravel()
                    for r in range(m):
                        st = self.state.get((name, r), 0)
                        if st == 0 or (name, r) == skip:
                            continue
                        target = lo[r] + th.safety if st < 0 else hi[r] - th.safety
                        js.append(jac[r : r + 1])
                        bs.append(np.array([self.set_gain * (target - sigma[r])]))
            if js:
                levels.append((np.vstack(js), np.concatenate(bs)))
        return levels

    def _fewer_active(self, vals, cols: np.ndarray, slots: dict, in_band: dict,
                      zeta: np.ndarray) -> np.ndarray:
        """The solution of the smallest mode of the set rows in their activation bands
        (``in_band``: row → side, from this step's activation pass) in which
        every row left out moves inward (Moe et al. 2016, math.md §B.7, "Alternative"), when it
        has fewer active rows than the one-by-one deactivation tests found; else ``zeta``.

        The tests remove rows one at a time against the others still active, so an active row
        pulling its σ down to its safety threshold can keep another one active that the
        solution without both would move inward (MOVO coordinated ready move: the posture held
        still for 12 s, 0.29 rad short, where the solution with no set row active moved all
        five of them inward). Modes are tried by size, then in priority order; only bands of at
        most ``MODE_SEARCH_MAX_ROWS`` rows are searched (2^n solves)."""
        band = [key for key in self.state if self.state[key] != 0 or key in in_band]
        chosen = [key for key in band if self.state[key] != 0]
        if not chosen or len(band) > MODE_SEARCH_MAX_ROWS:
            return zeta
        sides = {key: self.state[key] or in_band[key] for key in band}
        keep = dict(self.state)
        for size in range(len(chosen)):
            for mode in itertools.combinations(band, size):
                for key in band:
                    self.state[key] = sides[key] if key in mode else 0
                trial = self._tpik(self._levels(vals), cols)
                if all(sides[key] * float(vals[slots[key[0]] + 1][key[1]] @ trial) <= 0.0
                       for key in band if key not in mode):
                    return trial
        self.state.update(keep)
        return zeta

    # --------------------------------------------------------------------------------- step

    def step(self, q_d, params: dict | None = None, **kwargs) -> HqpResult:
        """One CLIK step at ``q_d`` (nq,): returns ζ and the set tasks active (as active rows)."""
        q = np.asarray(q_d, dtype=float).reshape(-1)
        if q.shape != (self.model.nq,):
            raise ControlError(f"q_d must have {self.model.nq} entries, got {np.shape(q_d)}")
        if params or kwargs:
            self.set_params(params, **kwargs)
        t0 = time.perf_counter()
        vals = [np.asarray(v) for v in self._fun.call([q, self._p])]
        n = self.nzeta
        cols = np.ones(n, dtype=bool)
        vlo, vhi = np.full(n, -np.inf), np.full(n, np.inf)
        for items in self._layout:
            for kind, _name, slot, m, _th in items:
                if kind != "bounds":
                    continue
                lo, hi = vals[slot].ravel(), vals[slot + 1].ravel()
                for r, i in enumerate(m):
                    if lo[r] == 0.0 and hi[r] == 0.0:
                        cols[i] = False
                    vlo[i], vhi[i] = max(vlo[i], lo[r]), min(vhi[i], hi[r])
        # activation; in_band: every row inside its activation band, with its side
        in_band: dict[tuple[str, int], int] = {}
        for items in self._layout:
            for kind, name, slot, m, th in items:
                if kind != "set":
                    continue
                sigma = vals[slot].ravel()
                lo, hi = vals[slot + 2].ravel(), vals[slot + 3].ravel()
                for r in range(m):
                    if np.isfinite(lo[r]) and sigma[r] <= lo[r] + th.safety + th.activation:
                        in_band[(name, r)] = -1
                    elif np.isfinite(hi[r]) and sigma[r] >= hi[r] - th.safety - th.activation:
                        in_band[(name, r)] = 1
                    else:
                        continue
                    if self.state.get((name, r), 0) == 0:
                        self.state[(name, r)] = in_band[(name, r)]
        # deactivation: the solution without the task already moves σ back inside
        slots = {
            name: slot for items in self._layout for kind, name, slot, _m, _t in items
            if kind == "set"
        }
        removed: dict[tuple[str, int], int] = {}
        for key, st in list(self.state.items()):
            if st == 0:
                continue
            zbar = self._tpik(self._levels(vals, skip=key), cols)
            rate = float(vals[slots[key[0]] + 1][key[1]] @ zbar)
            if (st < 0 and rate >= 0.0) or (st > 0 and rate <= 0.0):
                self.state[key] = 0
                removed[key] = st
        zeta = self._tpik(self._levels(vals), cols)
        # a row tested while a row removed after it was still active can be driven outward by
        # the final solution: put such rows back and solve again (each row at most once)
        for _ in range(len(removed)):
            back = [key for key, st in removed.items() if self.state[key] == 0
                    and st * float(vals[slots[key[0]] + 1][key[1]] @ zeta) > 0.0]
            if not back:
                break
            for key in back:
                self.state[key] = removed[key]
            zeta = self._tpik(self._levels(vals), cols)
        zeta = self._fewer_active(vals, cols, slots, in_band, zeta)
        # velocity limits: uniform scaling keeps the direction
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(zeta > 0, zeta / vhi, np.where(zeta < 0, zeta / vlo, 0.0))
        ratio = np.nan_to_num(ratio, nan=0.0, posinf=0.0)
        scale = max(1.0, float(ratio.max(initial=0.0)))
        zeta = zeta / scale
        elapsed = time.perf_counter() - t0
        norms = []
        for items in self._layout:
            res = []
            for kind, _name, slot, _m, _th in items:
                if kind == "eq":
                    res.append(vals[slot] @ zeta - vals[slot + 1].ravel())
            norms.append(float(np.linalg.norm(np.concatenate(res))) if res else 0.0)
        active: dict[str, np.ndarray] = {}
        for (name, r), st in sorted(self.state.items()):
            if st != 0:
                active[name] = np.append(active.get(name, np.zeros(0, int)), r).astype(int)
        ok = bool(np.all(np.isfinite(zeta)))
        status = "ok" if ok else "non-finite CLIK solution; safe stop (zeta = 0)"
        if not ok:
            zeta = np.zeros(n)
        return HqpResult(zeta, np.asarray(norms), active, status, ok, elapsed,
                         [lv.name for lv in self.hierarchy.levels])
