"""Task rows, named parameters and control points shared by every task (math.md §B.2, §B.9).

A task turns a :class:`BuildContext` (robot model, symbolic ``q``, parameter registry) into
:class:`TaskOutput`: CasADi expressions of rows ``A ζ = b`` (:class:`Equality`), ``A ζ <= b``
(:class:`Inequality`) or per-variable bounds ``l <= ζ[i] <= u`` (:class:`Bounds`), plus the task
value σ and its Jacobian ∂σ/∂ζ (for logging and tests) and, for inequality tasks, the scalar
set-based description used by the Set-Based CLIK (:class:`SetBased`).

Targets, feed-forward twists, gains, on/off flags and time are named CasADi symbols registered in
one :class:`ParameterRegistry`, packed into one parameter vector, so that a hierarchy compiles once
and targets change every tick. Parameter names are ``"<task name>.<field>"``.

All rows are expressed with ζ as the decision variable (docs/CONTRACTS.md §2: ``ζ`` = base
velocities, torso, left arm, right arm). Every task also registers ``"<name>.enabled"`` (1 = on):
a disabled task gives rows ``0 ζ = 0`` / ``0 ζ <= 0`` / infinite bounds, so it can be switched
online without rebuilding.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from control.exceptions import TaskDefinitionError

__all__ = [
    "Bounds",
    "BuildContext",
    "Equality",
    "Inequality",
    "LinearTask",
    "Midpoint",
    "ParameterRegistry",
    "Point",
    "SegmentPoint",
    "SetBased",
    "Task",
    "TaskOutput",
    "point_expr",
    "scalar_jacobian",
]

_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


# ----------------------------------------------------------------------------------- rows


@dataclass
class Equality:
    """Rows ``A ζ = b``; ``A`` is m × nζ, ``b`` m × 1 (CasADi expressions)."""

    A: Any
    b: Any

    @property
    def m(self) -> int:
        return int(self.A.shape[0])


@dataclass
class Inequality:
    """Rows ``A ζ <= b``; ``A`` is m × nζ, ``b`` m × 1 (CasADi expressions, ``b`` may be inf)."""

    A: Any
    b: Any

    @property
    def m(self) -> int:
        return int(self.A.shape[0])


@dataclass
class Bounds:
    """Per-variable bounds ``lower <= ζ[index] <= upper`` (expressions, ±inf allowed).

    Equivalent to the inequality rows ``[I; -I] ζ[index] <= [upper; -lower]`` (see
    :meth:`as_inequality`, the row order used for "active rows"); the HQP solves top levels made
    only of bounds in closed form.
    """

    index: list[int]
    lower: Any
    upper: Any

    @property
    def m(self) -> int:
        return 2 * len(self.index)

    def as_inequality(self, nzeta: int) -> Inequality:
        k = len(self.index)
        sel = ca.DM.zeros(k, nzeta)
        for r, i in enumerate(self.index):
            sel[r, i] = 1.0
        return Inequality(ca.vertcat(sel, -sel), ca.vertcat(self.upper, -self.lower))


@dataclass
class SetBased:
    """Scalar set-based description of inequality rows (math.md §B.7), one entry per row.

    σ (m × 1), J = ∂σ/∂ζ (m × nζ), valid set ``[lower, upper]`` (±inf when one-sided). The
    Set-Based CLIK adds its safety and activation thresholds inside this set.
    """

    sigma: Any
    J: Any
    lower: Any
    upper: Any


@dataclass
class TaskOutput:
    """What a task contributes: rows plus value/Jacobian for logging (and set-based data)."""

    rows: list
    value: Any = None
    jacobian: Any = None
    set_based: SetBased | None = None


# ------------------------------------------------------------------------------ parameters


@dataclass
class _Param:
    name: str
    size: int
    default: np.ndarray
    offset: int
    symbol: Any


class ParameterRegistry:
    """Named CasADi symbols packed into one parameter vector (SX).

    ``add(name, size, default)`` returns the symbol (size × 1). :meth:`vector` is the packed
    symbol, :meth:`defaults` the packed default values, :meth:`pack` writes values by name.
    """

    def __init__(self) -> None:
        self._params: dict[str, _Param] = {}
        self._offset = 0
        self._frozen = False

    def add(self, name: str, size: int, default=0.0):
        if self._frozen:
            raise TaskDefinitionError(f"parameter {name!r} added after the hierarchy was compiled")
        if name in self._params:
            raise TaskDefinitionError(
                f"parameter {name!r} registered twice (two tasks with the same name?)"
            )
        size = int(size)
        dflt = np.broadcast_to(np.asarray(default, dtype=float).reshape(-1), (size,)).copy()
        sym = ca.SX.sym(name, size)
        self._params[name] = _Param(name, size, dflt, self._offset, sym)
        self._offset += size
        return sym

    def freeze(self) -> None:
        self._frozen = True

    @property
    def size(self) -> int:
        return self._offset

    @property
    def names(self) -> list[str]:
        return list(self._params)

    def __contains__(self, name: str) -> bool:
        return name in self._params

    def vector(self):
        syms = [p.symbol for p in self._params.values()]
        return ca.vertcat(*syms) if syms else ca.SX.zeros(0, 1)

    def defaults(self) -> np.ndarray:
        out = np.zeros(self._offset)
        for p in self._params.values():
            out[p.offset : p.offset + p.size] = p.default
        return out

    def slice(self, name: str) -> slice:
        p = self._lookup(name)
        return slice(p.offset, p.offset + p.size)

    def _lookup(self, name: str) -> _Param:
        try:
            return self._params[name]
        except KeyError:
            prefix = name.split(".")[0]
            near = [n for n in self._params if n.startswith(prefix + ".")] or self.names
            raise TaskDefinitionError(
                f"unknown parameter {name!r}; known parameters: {', '.join(near)}"
            ) from None

    def pack(self, values: dict, out: np.ndarray) -> None:
        """Write ``values`` (name → scalar/array) into the packed vector ``out`` in place.

        Called every control tick with some forty entries: a Python float or a float array of
        the right size is written without the generic conversion (the same values either way).
        """
        params = self._params
        for name, value in values.items():
            p = params.get(name)
            if p is None:
                p = self._lookup(name)  # raises, naming the near ones
            kind = type(value)
            if kind is float and p.size == 1:
                out[p.offset] = value
                continue
            if kind is np.ndarray and value.dtype == np.float64 and value.size == p.size > 1:
                out[p.offset : p.offset + p.size] = value.reshape(-1)
                continue
            arr = np.asarray(value, dtype=float).reshape(-1)
            if arr.size == 1 and p.size > 1:
                arr = np.full(p.size, float(arr[0]))
            if arr.size != p.size:
                raise TaskDefinitionError(
                    f"parameter {name!r} needs {p.size} numbers, got {arr.size}"
                )
            out[p.offset : p.offset + p.size] = arr


# ------------------------------------------------------------------------------ build context


@dataclass
class BuildContext:
    """What a task sees while it builds: the model, symbolic q (SX, nq × 1), parameters, dt.

    ``model`` may be ``None`` for synthetic problems (then ``nzeta`` must be given and ``q`` is
    empty). ``dt`` [s] is the control period (used to check discrete-time gains, math.md §B.5).
    """

    model: Any
    params: ParameterRegistry
    nzeta: int
    q: Any
    dt: float = 0.01
    cache: dict = field(default_factory=dict)

    @classmethod
    def create(cls, model=None, nzeta: int | None = None, dt: float = 0.01) -> BuildContext:
        if model is None:
            if nzeta is None or int(nzeta) <= 0:
                raise TaskDefinitionError("without a RobotModel, nzeta must be a positive integer")
            return cls(None, ParameterRegistry(), int(nzeta), ca.SX.zeros(0, 1), float(dt))
        q = ca.SX.sym("q", model.nq)
        return cls(model, ParameterRegistry(), int(model.nzeta), q, float(dt))

    def require_model(self, task: Task):
        if self.model is None:
            raise TaskDefinitionError(f"task {task.name!r} needs a RobotModel")
        return self.model

    def qdot_map(self):
        """S(q), nq × nζ (cached per build)."""
        if "S" not in self.cache:
            self.cache["S"] = self.model.zeta_to_qdot_expr(self.q)
        return self.cache["S"]

    def pose(self, frame: str):
        """(p, R) of a frame at the symbolic q (cached per build)."""
        key = ("pose", frame)
        if key not in self.cache:
            self.cache[key] = self.model.pose_expr(frame, self.q)
        return self.cache[key]


def scalar_jacobian(ctx: BuildContext, value):
    """∂value/∂ζ (m × nζ) of an expression of q, by CasADi AD: (∂value/∂q) S(q)."""
    return ca.jacobian(value, ctx.q) @ ctx.qdot_map()


# --------------------------------------------------------------------------------- points


@dataclass(frozen=True)
class Point:
    """A point fixed to ``frame`` at ``offset`` [m] (frame coordinates)."""

    frame: str
    offset: tuple = (0.0, 0.0, 0.0)

    @property
    def label(self) -> str:
        if any(self.offset):
            return f"{self.frame}+{tuple(round(float(v), 4) for v in self.offset)}"
        return self.frame


@dataclass(frozen=True)
class Midpoint:
    """The midpoint of two points (e.g. between two joints, the seed's §3.1.2.1 "mid 6–8")."""

    a: Any
    b: Any

    @property
    def label(self) -> str:
        return f"mid({self.a.label},{self.b.label})"


@dataclass(frozen=True)
class SegmentPoint:
    """The point of segment [a, b] (link coordinates [m]) nearest to a partner point.

    Used for the torso/head capsules of ``model.self_collision_primitives``: distances to a
    capsule are measured to its axis and ``radius`` [m] is subtracted.
    """

    link: str
    a: tuple
    b: tuple
    radius: float = 0.0
    name: str = ""

    @property
    def label(self) -> str:
        return self.name or f"segment({self.link})"

    @classmethod
    def from_primitive(cls, model, name: str) -> SegmentPoint:
        prims = model.self_collision_primitives
        if name not in prims:
            raise TaskDefinitionError(
                f"unknown self-collision primitive {name!r}; known: {', '.join(prims) or 'none'}"
            )
        link, a, b, radius = prims[name]
        return cls(link, tuple(map(float, a)), tuple(map(float, b)), float(radius), name)


def point_expr(ctx: BuildContext, spec, partner=None):
    """World position (3 × 1 SX) of a point spec at ctx.q; ``partner`` for :class:`SegmentPoint`.

    For a segment the nearest point is recomputed from the partner's position at every q, so
    AD differentiates through it; at an interior nearest point the derivative of the segment
    parameter drops out (first-order optimality), as math.md §B.9.4 states.
    """
    if isinstance(spec, str):
        spec = Point(spec)
    if isinstance(spec, Point):
        p, rot = ctx.pose(spec.frame)
        if any(spec.offset):
            p = p + rot @ ca.DM(np.asarray(spec.offset, dtype=float).reshape(3, 1))
        return p
    if isinstance(spec, Midpoint):
        return 0.5 * (point_expr(ctx, spec.a) + point_expr(ctx, spec.b))
    if isinstance(spec, SegmentPoint):
        p_link, rot = ctx.pose(spec.link)
        a = p_link + rot @ ca.DM(np.asarray(spec.a, dtype=float).reshape(3, 1))
        b = p_link + rot @ ca.DM(np.asarray(spec.b, dtype=float).reshape(3, 1))
        if partner is None:
            return 0.5 * (a + b)
        ab = b - a
        denom = ca.fmax(ca.dot(ab, ab), 1e-12)
        t = ca.fmin(ca.fmax(ca.dot(partner - a, ab) / denom, 0.0), 1.0)
        return a + t * ab
    raise TaskDefinitionError(
        f"unknown point spec {spec!r}; allowed: Point, Midpoint, SegmentPoint or a frame name"
    )


def point_radius(spec) -> float:
    return float(spec.radius) if isinstance(spec, SegmentPoint) else 0.0


# ----------------------------------------------------------------------------------- tasks


class Task:
    """Base class: a named contributor of rows. Subclasses implement :meth:`_build`.

    ``name`` must be an identifier (it prefixes the task's parameters). After building,
    :attr:`output` holds the :class:`TaskOutput` of the last build.
    """

    kind = "task"

    def __init__(self, name: str) -> None:
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise TaskDefinitionError(
                f"task name {name!r} must be an identifier (letters, digits, underscore)"
            )
        self.name = name
        self.output: TaskOutput | None = None

    def param(self, ctx: BuildContext, field_name: str, size: int, default=0.0):
        return ctx.params.add(f"{self.name}.{field_name}", size, default)

    def build(self, ctx: BuildContext) -> TaskOutput:
        enabled = self.param(ctx, "enabled", 1, 1.0)
        out = self._build(ctx)
        on = enabled[0] > 0.5
        rows = []
        for r in out.rows:
            if isinstance(r, Bounds):
                rows.append(
                    Bounds(
                        list(r.index),
                        ca.if_else(on, r.lower, -ca.inf),
                        ca.if_else(on, r.upper, ca.inf),
                    )
                )
            elif isinstance(r, Equality):
                rows.append(Equality(ca.if_else(on, r.A, 0.0), ca.if_else(on, r.b, 0.0)))
            elif isinstance(r, Inequality):
                rows.append(Inequality(ca.if_else(on, r.A, 0.0), ca.if_else(on, r.b, 0.0)))
            else:
                raise TaskDefinitionError(
                    f"task {self.name!r} returned {type(r).__name__}; allowed: Equality, "
                    "Inequality, Bounds"
                )
        out.rows = rows
        if out.set_based is not None:
            sb = out.set_based
            out.set_based = SetBased(
                sb.sigma, sb.J, ca.if_else(on, sb.lower, -ca.inf), ca.if_else(on, sb.upper, ca.inf)
            )
        self.output = out
        return out

    def _build(self, ctx: BuildContext) -> TaskOutput:  # pragma: no cover - abstract
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


class LinearTask(Task):
    """Rows with parameter matrices: ``A ζ = b`` or ``A ζ <= b``, ``A`` and ``b`` set per tick.

    Parameters ``<name>.A`` (m·nζ numbers, column-major as CasADi reshapes) and ``<name>.b``
    (m). Used for synthetic problems (HQP tests, benchmarks) and for user-defined rows.
    """

    def __init__(self, name: str, m: int, kind: str = "equality") -> None:
        super().__init__(name)
        if kind not in ("equality", "inequality"):
            raise TaskDefinitionError(f"kind {kind!r}: allowed 'equality' or 'inequality'")
        if int(m) <= 0:
            raise TaskDefinitionError(f"task {name!r}: m must be a positive row count, got {m}")
        self.m = int(m)
        self.kind = kind

    def _build(self, ctx: BuildContext) -> TaskOutput:
        a = ca.reshape(self.param(ctx, "A", self.m * ctx.nzeta), self.m, ctx.nzeta)
        b = self.param(ctx, "b", self.m)
        row = Equality(a, b) if self.kind == "equality" else Inequality(a, b)
        value = a @ ca.SX.zeros(ctx.nzeta, 1) - b
        return TaskOutput([row], value=value, jacobian=a)

    @staticmethod
    def pack_matrix(a: np.ndarray) -> np.ndarray:
        """The parameter vector for ``<name>.A`` from an m × nζ numpy matrix."""
        return np.asarray(a, dtype=float).reshape(-1, order="F")
