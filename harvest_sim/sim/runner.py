"""The closed control loop on the simulated robot (seed §2.1, Eq. 6; math.md §B.11).

One control tick of period T (100 Hz by default):

1. read the simulated robot: measured q and q̇ (PyBullet encoders);
2. the per-tick callback (harvesting loop, validation case) sets task parameters, moves the head
   and fingers, acts on the world;
3. the high-level controller computes ζ from its OWN state q_d (never from the measured q);
4. the intermediate controller sends q̇_ref = q̇_d + K (q_d − q) to PyBullet's velocity motors
   (K diagonal: one gain per q entry, ``control.intermediate_gain``),
   with q̇_d = S(q_d) ζ for the base and the ζ joints and the application's rates for head/fingers;
5. physics steps ``physics_substeps`` times (T / substeps each);
6. q_d ← integrate(q_d, ζ, T) (exact unicycle or omnidirectional base step);
7. the recorder stores the tick: the state measured at its start (with the safety monitor's
   joint margins, speed ratios, wall and self-collision distances of the measured q), the
   command it produced, and the self-contacts PyBullet found in the step.

Physics: the runner sets the client's constraint solver to
:data:`harvest_sim.sim.robot.LOOP_SOLVER` (fewer iterations than the open-loop hold settings; the
intermediate controller corrects the creep they leave). Each tick is timed part by part
(:attr:`Runner.timing`, printed by tools/profile_tick.py).

No joint is ever reset during a run: :meth:`Runner.reset` is the only place that sets joint
states, before t = 0. A QP failure or a non-finite ζ becomes a safe stop (ζ = 0) and is counted.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import casadi as ca
import numpy as np

# numpy's einsum and clip without their Python wrappers (same arithmetic: the wrappers only
# forward), as the safety monitor and the loop call them every tick
try:  # numpy >= 2
    from numpy._core.multiarray import c_einsum as _einsum
    from numpy._core.umath import clip as _clip
except ImportError:  # numpy 1.x
    from numpy.core.multiarray import c_einsum as _einsum
    from numpy.core.umath import clip as _clip

from control.kinematics import _FastFunction
from control.tasks.base import Midpoint, Point, SegmentPoint
from harvest_sim.config.control import ControlConfig, check_rate_ratio
from harvest_sim.exceptions import ScenarioError, SimulationError
from harvest_sim.recording import Recorder

log = logging.getLogger(__name__)

_max = np.maximum.reduce   # ndarray.max without its wrapper (pass axis=None: over all entries)


# ------------------------------------------------------------------------------------------------
# What the runner needs from its parts (duck-typed: RobotModel, SimRobot and controllers)
# ------------------------------------------------------------------------------------------------
class KinematicModel(Protocol):
    """The parts of :class:`control.RobotModel` the loop uses."""

    q_names: list[str]
    zeta_names: list[str]
    q_lower: np.ndarray
    q_upper: np.ndarray
    qdot_max: np.ndarray

    def zeta_to_qdot(self, q: np.ndarray) -> np.ndarray: ...
    def integrate(self, q: np.ndarray, zeta: np.ndarray, dt: float) -> np.ndarray: ...


class Plant(Protocol):
    """The parts of :class:`harvest_sim.sim.robot.SimRobot` the loop uses.

    Optional, used when present (one PyBullet query instead of several): ``read_state(names)``
    → (q, q̇), ``link_index(name)`` with ``link_frames_by_index(indices)`` → (positions,
    rotations), ``self_contact_count()``; else ``read_q``/``read_qdot``, ``link_pose`` per link,
    ``len(self_contacts())``.
    """

    client: int

    def reset(self, q: np.ndarray, names: Sequence[str] | None = None) -> None: ...
    def read_q(self, names: Sequence[str]) -> np.ndarray: ...
    def read_qdot(self, names: Sequence[str]) -> np.ndarray: ...
    def command_velocities(self, names: Sequence[str], qdot: np.ndarray,
                           max_forces: Sequence[float] | None = None) -> None: ...
    def link_pose(self, link: str) -> np.ndarray: ...
    def motor_force(self, name: str) -> float: ...


@dataclass
class ControlStep:
    """The high-level controller's answer for one tick.

    Attributes:
        zeta: system velocity ζ (nzeta,) [m/s, rad/s].
        ok: False when the solver failed; the runner then stops the robot (ζ = 0).
        status: solver status label.
        solve_time_s: wall time of the solve [s].
        level_slack_norms: ‖w_k‖ per priority level (HQP) or task residual (CLIK).
        active: names of the set-based tasks active this tick (CLIK), else None.
    """

    zeta: np.ndarray
    ok: bool = True
    status: str = "ok"
    solve_time_s: float = 0.0
    level_slack_norms: Sequence[float] = ()
    active: Sequence[str] | None = None

    @classmethod
    def of(cls, result: Any, active: Sequence[str] | None = None) -> ControlStep:
        """The step of a controller's result (control.solution.HqpResult or the CLIK's: ``zeta``,
        ``ok``, ``status``, ``solve_time_s``, ``level_slack_norms``)."""
        return cls(zeta=np.asarray(result.zeta), ok=bool(result.ok), status=str(result.status),
                   solve_time_s=float(result.solve_time_s),
                   level_slack_norms=list(result.level_slack_norms), active=active)


Controller = Callable[[np.ndarray, "TickContext"], ControlStep]
"""``controller(q_d, ctx) -> ControlStep``: one high-level step from the controller's state q_d."""


@dataclass
class TickContext:
    """What the per-tick callback and the controller see at tick ``k`` (time ``t`` [s])."""

    k: int
    t: float
    dt: float
    q: np.ndarray          # measured configuration (model order) [m, rad]
    qdot: np.ndarray       # measured joint rates [m/s, rad/s]
    q_d: np.ndarray        # high-level state (copy: change it only through the runner)
    runner: Runner
    params: dict[str, Any] = field(default_factory=dict)  # task parameters for the controller
    phase: str = ""
    zeta: np.ndarray | None = None        # filled after the controller step
    step: ControlStep | None = None


TickCallback = Callable[[TickContext], None]


# ------------------------------------------------------------------------------------------------
# Safety measurement on the simulated robot: point definitions shared with the tasks
# ------------------------------------------------------------------------------------------------
# Point definitions are the controller's own (control.tasks.base): Point (frame + offset),
# Midpoint, SegmentPoint (closest point of a capsule axis, radius subtracted), so the distances
# measured here are the ones the tasks constrain, evaluated on PyBullet's link poses.
PointSpec = Point | Midpoint


@dataclass(frozen=True)
class WallSpec:
    """A plane through ``origin`` with unit ``normal`` (inside side), fixed to ``frame``
    (a link name, or ``"world"``); each point must keep ``n·(p − origin) ≥ d_min`` [m]."""

    name: str
    frame: str
    origin: tuple[float, float, float]
    normal: tuple[float, float, float]
    points: dict[str, PointSpec]
    d_min: float


@dataclass(frozen=True)
class PairSpec:
    """A self-collision pair: ‖p_a − p_b‖ ≥ d_min [m]; ``b`` may be a segment (closest point)."""

    name: str
    a: PointSpec
    b: PointSpec | SegmentPoint
    d_min: float


@dataclass(frozen=True)
class SafetySpec:
    """Everything the monitor measures; names are the column names in the time series."""

    walls: tuple[WallSpec, ...] = ()
    pairs: tuple[PairSpec, ...] = ()
    joint_names: tuple[str, ...] = ()      # joints whose limits are checked (default: ζ joints)


def _apply(link_to_world: np.ndarray, offset: Sequence[float]) -> np.ndarray:
    return link_to_world[:3, :3] @ np.asarray(offset, dtype=float) + link_to_world[:3, 3]


class _PointTable:
    """The "base" points (link frame + offset) the monitor measures, and every point definition
    as weights over them: a :class:`Point` is one base point, a :class:`Midpoint` the mean of
    its parts; a :class:`SegmentPoint`'s ends are two more base points."""

    def __init__(self) -> None:
        self.frames: list[str] = []          # distinct frames, query order
        self._frame_index: dict[str, int] = {}
        self.base_frame: list[int] = []      # per base point: index into frames
        self.base_offset: list[tuple[float, float, float]] = []
        self._base_index: dict[tuple[str, tuple[float, ...]], int] = {}

    def frame(self, name: str) -> int:
        if name not in self._frame_index:
            self._frame_index[name] = len(self.frames)
            self.frames.append(name)
        return self._frame_index[name]

    def base(self, frame: str, offset: Sequence[float]) -> int:
        off = tuple(float(v) for v in offset)
        if len(off) != 3:
            raise ScenarioError(f"safety point offset {offset!r} on {frame!r}: allowed: 3 values")
        key = (frame, off)
        if key not in self._base_index:
            self._base_index[key] = len(self.base_frame)
            self.base_frame.append(self.frame(frame))
            self.base_offset.append(off)
        return self._base_index[key]

    def weights(self, point: PointSpec | str) -> dict[int, float]:
        """A point definition as {base point: weight}."""
        if isinstance(point, str):
            point = Point(point)
        if isinstance(point, Midpoint):
            out: dict[int, float] = {}
            for part in (point.a, point.b):
                for k, w in self.weights(part).items():
                    out[k] = out.get(k, 0.0) + 0.5 * w
            return out
        if isinstance(point, Point):
            return {self.base(point.frame, point.offset): 1.0}
        raise ScenarioError(
            f"safety point {point!r}: allowed: Point, Midpoint (or a SegmentPoint as a pair's b)"
        )


_EMPTY = np.zeros(0)
_ZERO_POSITION = np.zeros((1, 3))
_IDENTITY_ROTATION = np.eye(3)[None]

#: Largest difference allowed between the kinematic and the link-state distances [m] for the
#: monitor to measure kinematically (PyBullet's link frames, from its centre-of-mass frames,
#: agree with the URDF chain to ~1e-7 m; another robot's model or a moved root to centimetres).
KINEMATIC_AGREEMENT_M = 1e-6

#: Name of the identity frame of walls given in the world (not a link name: URDF names are
#: printable, so it never collides with a robot's root link, often called "world").
_WORLD = "\x00world"


class SafetyMonitor:
    """Measure joint margins, velocity ratios, wall and self-collision distances, self-contacts
    on the SIMULATED robot (its encoders and link poses), never on q_d.

    The spec is compiled once: every wall and pair distance is one CasADi function of the
    measured q through the model's URDF chain, when that agrees with the plant's link states
    (:meth:`_kinematic_measure`); else each tick reads every needed link pose with one batched
    query (``plant.link_frames_by_index`` when the plant has it, else ``link_pose`` per link)
    and computes the distances with vectorised numpy. :meth:`point` is the per-point reference
    from the link states (the same values within :data:`KINEMATIC_AGREEMENT_M`).
    """

    def __init__(self, plant: Plant, model: KinematicModel, spec: SafetySpec) -> None:
        self.plant = plant
        self.model = model
        self.spec = spec
        names = list(spec.joint_names) or [
            n for n in model.zeta_names if n in model.q_names
        ]
        self.joint_names = names
        self._jidx = np.array([model.q_names.index(n) for n in names], dtype=int)
        self.wall_names = [f"{w.name}:{p}" for w in spec.walls for p in w.points]
        self.pair_names = [p.name for p in spec.pairs]
        self.wall_d_min = np.array([w.d_min for w in spec.walls for _ in w.points], dtype=float)
        self.pair_d_min = np.array([p.d_min for p in spec.pairs], dtype=float)
        self._pose_cache: dict[str, np.ndarray] = {}
        self._lower = model.q_lower[self._jidx]
        self._upper = model.q_upper[self._jidx]
        self._inv_vmax = 1.0 / model.qdot_max[self._jidx]
        self._compile(spec)

    def _compile(self, spec: SafetySpec) -> None:
        # Every measured quantity is a 3-vector that is LINEAR in the world positions of a few
        # base points (frame + offset): a wall point minus the wall origin, the wall normal (the
        # point at ``normal`` in the wall's frame minus the frame origin), a point-point
        # difference, a segment's (a_pt − s0) and (s1 − s0). One weight matrix maps the base
        # points to all of them, so a tick is one batched pose query, one small product for the
        # base points and one matrix product; rows are grouped so the parts are slices.
        table = _PointTable()
        world = _WORLD   # a wall in the world frame: its base points sit in an identity frame
        rows: list[dict[int, float]] = []

        def combo(*terms: tuple[float, dict[int, float]]) -> int:
            out: dict[int, float] = {}
            for sign, weights in terms:
                for k, w in weights.items():
                    out[k] = out.get(k, 0.0) + sign * w
            rows.append(out)
            return len(rows) - 1

        def base(frame: str, offset: Sequence[float]) -> dict[int, float]:
            return {table.base(frame, offset): 1.0}

        wall_terms = []
        for wall in spec.walls:
            frame = world if wall.frame == "world" else wall.frame
            origin = base(frame, wall.origin)
            direction = (base(frame, wall.normal), base(frame, (0.0, 0.0, 0.0)))
            for point in wall.points.values():
                wall_terms.append((table.weights(point), origin, direction))
        pp_rows, pp_terms, ps_rows, ps_terms, ps_r = [], [], [], [], []
        for r, pair in enumerate(spec.pairs):
            a = table.weights(pair.a)
            if isinstance(pair.b, SegmentPoint):
                ps_rows.append(r)
                ps_terms.append((a, base(pair.b.link, pair.b.a), base(pair.b.link, pair.b.b)))
                ps_r.append(float(pair.b.radius))
            else:
                pp_rows.append(r)
                pp_terms.append((a, table.weights(pair.b)))
        nw, npp, nps = len(wall_terms), len(pp_terms), len(ps_terms)
        for point, origin, _ in wall_terms:          # rows [0, nw): point − origin
            combo((1.0, point), (-1.0, origin))
        for _, _, (tip, root) in wall_terms:         # rows [nw, 2 nw): the normal
            combo((1.0, tip), (-1.0, root))
        for a, b in pp_terms:                        # point-point differences
            combo((1.0, a), (-1.0, b))
        for a, s0, _ in ps_terms:                    # segment: point − s0
            combo((1.0, a), (-1.0, s0))
        for _, s0, s1 in ps_terms:                   # segment: s1 − s0
            combo((1.0, s1), (-1.0, s0))
        self._world_frame = table.frames.index(world) if world in table.frames else -1
        self._frames = [f for f in table.frames if f != world]
        base_frame = np.asarray(table.base_frame, dtype=int)
        if self._world_frame >= 0:
            # the identity frame goes last, after the queried links
            base_frame = np.where(base_frame > self._world_frame, base_frame - 1, base_frame)
            base_frame[np.asarray(table.base_frame) == self._world_frame] = len(self._frames)
        self._base_frame = base_frame
        self._base_offset = np.asarray(table.base_offset, dtype=float).reshape(-1, 3)
        self._base_offset_column = self._base_offset[:, :, None]
        weights = np.zeros((len(rows), len(table.base_frame)))
        for r, row in enumerate(rows):
            for k, w in row.items():
                weights[r, k] = w
        self._weights = weights
        self._slices = (nw, 2 * nw, 2 * nw + npp, 2 * nw + npp + nps, 2 * nw + npp + 2 * nps)
        self._frame_indices = None
        link_index = getattr(self.plant, "link_index", None)
        if callable(link_index) and hasattr(self.plant, "link_frames_by_index"):
            self._frame_indices = [int(link_index(f)) for f in self._frames]
        self._pp_rows = np.asarray(pp_rows, dtype=int)
        self._ps_rows = np.asarray(ps_rows, dtype=int)
        self._ps_radius = np.asarray(ps_r, dtype=float)
        # a segment's length is fixed on its link: only one shorter than ~3e-5 m can come out
        # below measure's 1e-12 m² (degenerate) threshold once its ends are in the world
        self._ps_may_be_degenerate = any(
            sum((b - a) ** 2 for a, b in zip(pair.b.a, pair.b.b)) < 1e-9
            for pair in spec.pairs if isinstance(pair.b, SegmentPoint))
        self._pp_all = npp == len(spec.pairs)   # no reordering needed
        self._n_pairs = len(spec.pairs)
        self._kinematic = self._kinematic_measure()

    def _kinematic_measure(self) -> _FastFunction | None:
        """Every wall and pair distance as one CasADi function of the measured q, through the
        URDF kinematics of ``model`` (~10 µs a tick against ~85 µs for the batched link-state
        query and its numpy; dual-arm harvest spec). The link poses of a fixed-base body are a
        function of its encoders: the function is used when it agrees with the link-state
        measurement at the plant's present state within :data:`KINEMATIC_AGREEMENT_M` (it does
        not for another robot's model, or a root moved away from the world origin with a wall in
        the world frame), else the monitor keeps the link-state query."""
        model = self.model
        if not self._weights.shape[0] or not hasattr(model, "pose_expr") \
                or not hasattr(self.plant, "read_state"):
            return None
        q = ca.SX.sym("q", len(model.q_names))
        pos, rot = [], []
        for frame in self._frames:
            p_f, r_f = model.pose_expr(frame, q)
            pos.append(p_f)
            rot.append(r_f)
        if self._world_frame >= 0:   # the identity frame goes last, as in link_frames' use
            pos.append(ca.SX.zeros(3, 1))
            rot.append(ca.SX.eye(3))
        base = [rot[f] @ ca.DM(off) + pos[f] for f, off in zip(self._base_frame.tolist(),
                                                                self._base_offset.tolist())]
        vec = []
        for row in self._weights:
            acc = ca.SX.zeros(3, 1)
            for k in np.nonzero(row)[0].tolist():
                acc = acc + float(row[k]) * base[k]
            vec.append(acc)
        nw, nw2, npp, nps, _ = self._slices
        walls = [ca.dot(vec[nw + i], vec[i]) for i in range(nw)]
        pairs: list[Any] = [None] * self._n_pairs
        for i, r in enumerate(self._pp_rows.tolist()):
            pairs[r] = ca.norm_2(vec[nw2 + i])
        for i, r in enumerate(self._ps_rows.tolist()):
            u, ab = vec[npp + i], vec[nps + i]   # point − s0, s1 − s0
            denom = ca.dot(ab, ab)
            short = denom < 1e-12   # a degenerate segment: its point
            s = ca.if_else(short, 0.0, ca.fmin(ca.fmax(
                ca.dot(u, ab) / ca.if_else(short, 1.0, denom), 0.0), 1.0))
            pairs[r] = ca.norm_2(u - s * ab) - float(self._ps_radius[i])
        fun = _FastFunction(ca.Function("safety_distances", [q], [ca.vertcat(*walls, *pairs)]))
        q_now, _ = self.plant.read_state(list(model.q_names))
        q_now = np.asarray(q_now, dtype=float)
        got = fun(q_now)[0].ravel()
        want = self._link_state_distances()
        if got.shape != want.shape:   # pragma: no cover - both list every wall and pair
            return None
        gap = float(np.max(np.abs(got - want), initial=0.0))
        if not gap <= KINEMATIC_AGREEMENT_M:
            log.warning("the safety monitor's kinematic distances differ from the link states by "
                        "%.3g m; it measures link states", gap)
            return None
        return fun

    def link_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions (nframes, 3) [m] and rotations (nframes, 3, 3) of every link frame the
        spec uses, in the world, from one batched query."""
        if not self._frames:
            return np.zeros((0, 3)), np.zeros((0, 3, 3))
        if self._frame_indices is not None:
            return self.plant.link_frames_by_index(self._frame_indices)
        poses = np.stack([np.asarray(self.plant.link_pose(f), dtype=float) for f in self._frames])
        return poses[:, :3, 3], poses[:, :3, :3]

    def _pose(self, link: str) -> np.ndarray:
        if link not in self._pose_cache:
            self._pose_cache[link] = np.asarray(self.plant.link_pose(link), dtype=float)
        return self._pose_cache[link]

    def point(self, point: PointSpec | str) -> np.ndarray:
        """World position of a point definition [m], from the simulated link poses (one point,
        one ``link_pose`` per frame: the reference the batched :meth:`measure` agrees with)."""
        if isinstance(point, str):
            point = Point(point)
        if isinstance(point, Midpoint):
            return 0.5 * (self.point(point.a) + self.point(point.b))
        return _apply(self._pose(point.frame), point.offset)

    def measure(self, q: np.ndarray, qdot: np.ndarray) -> dict[str, np.ndarray]:
        """One tick of measurements (arrays in the order of the ``*_names`` attributes), from
        the measured ``q`` and ``qdot`` (model.q_names order)."""
        self._pose_cache.clear()
        qj = q[self._jidx]
        margin = np.minimum(qj - self._lower, self._upper - qj)   # < 0: outside the limits
        ratio = np.abs(qdot[self._jidx]) * self._inv_vmax
        walls = _EMPTY
        pairs = _EMPTY
        if self._kinematic is not None:
            out = self._kinematic(q)[0][:, 0]
            nw = self._slices[0]
            walls, pairs = out[:nw], out[nw:]
        elif self._weights.shape[0]:
            distances = self._link_state_distances()
            nw = self._slices[0]
            walls, pairs = distances[:nw], distances[nw:]
        return {
            "joint_margin": margin,
            "velocity_ratio": ratio,
            "wall_distance": walls,
            "self_collision_distance": pairs,
        }

    def _link_state_distances(self) -> np.ndarray:
        """The wall distances then the pair distances [m] from the plant's link poses (one
        batched query)."""
        walls = _EMPTY
        pairs = _EMPTY
        if self._weights.shape[0]:
            pos, rot = self.link_frames()
            if self._world_frame >= 0:
                pos = np.concatenate((pos, _ZERO_POSITION))
                rot = np.concatenate((rot, _IDENTITY_ROTATION))
            fr = self._base_frame
            base = (rot[fr] @ self._base_offset_column)[:, :, 0] + pos[fr]
            vec = self._weights @ base
            nw, nw2, npp, nps, nps2 = self._slices
            if nw:
                walls = _einsum("ni,ni->n", vec[nw:nw2], vec[:nw])
            pairs = np.empty(self._n_pairs)
            if npp > nw2:
                dpp = vec[nw2:npp]
                dist = np.sqrt(_einsum("ni,ni->n", dpp, dpp))
                if self._pp_all:
                    pairs = dist
                else:
                    pairs[self._pp_rows] = dist
            if nps > npp:
                u, ab = vec[npp:nps], vec[nps:nps2]   # point − s0, s1 − s0
                denom = _einsum("ni,ni->n", ab, ab)
                num = _einsum("ni,ni->n", u, ab)
                short = denom < 1e-12 if self._ps_may_be_degenerate else None
                if short is not None and short.any():
                    s = np.where(short, 0.0, _clip(num / np.where(short, 1.0, denom), 0.0, 1.0))
                else:   # no degenerate segment: the same values without the two selections
                    s = _clip(num / denom, 0.0, 1.0)
                d = u - s[:, None] * ab
                pairs[self._ps_rows] = np.sqrt(_einsum("ni,ni->n", d, d)) - self._ps_radius
        return np.concatenate((walls, pairs))


# ------------------------------------------------------------------------------------------------
# The loop
# ------------------------------------------------------------------------------------------------
_COUNT = ("count",)  # column name of the self-contact series
#: The parts of one tick timed by :class:`TickTiming`, in tick order.
TICK_PARTS = ("read", "safety", "callback", "controller", "command", "physics", "contacts",
              "record", "integrate")


@dataclass
class TickTiming:
    """Wall time spent in each part of :meth:`Runner.tick` [s], summed over the ticks."""

    ticks: int = 0
    totals: dict[str, float] = field(default_factory=lambda: dict.fromkeys(TICK_PARTS, 0.0))

    def per_tick_ms(self) -> dict[str, float]:
        """Mean time per tick of each part [ms] (plus ``"total"``)."""
        n = max(self.ticks, 1)
        out = {k: 1e3 * v / n for k, v in self.totals.items()}
        out["total"] = sum(out.values())
        return out


@dataclass
class RunStats:
    """Counters of a run (reported)."""

    ticks: int = 0
    qp_failures: int = 0
    nonfinite_commands: int = 0
    clipped_commands: int = 0
    self_contact_ticks: int = 0
    solve_times_s: list[float] = field(default_factory=list)
    wall_time_s: float = 0.0     # inside Runner.tick (callbacks included) [s]
    #: largest change of the commanded ζ from one tick to the next: max_i |Δζ_i| and ‖Δζ‖₂
    #: [m/s, rad/s per tick] (the first tick is measured from rest)
    zeta_step_max_abs: float = 0.0
    zeta_step_max_norm: float = 0.0

    def summary(self) -> dict[str, Any]:
        """JSON-ready numbers: counts and solve-time statistics [s]."""
        times = np.asarray(self.solve_times_s, float)
        return {
            "ticks": self.ticks,
            "qp_failures": self.qp_failures,
            "nonfinite_commands": self.nonfinite_commands,
            "clipped_commands": self.clipped_commands,
            "self_contact_ticks": self.self_contact_ticks,
            "solve_time_mean_s": float(times.mean()) if times.size else None,
            "solve_time_p95_s": float(np.percentile(times, 95)) if times.size else None,
            "solve_time_max_s": float(times.max()) if times.size else None,
            "wall_time_s": self.wall_time_s,
            "zeta_step_max_abs": self.zeta_step_max_abs,
            "zeta_step_max_norm": self.zeta_step_max_norm,
        }


class Runner:
    """High-level controller + intermediate controller + PyBullet plant, at a fixed rate.

    Args:
        plant: the simulated robot (its PyBullet client is stepped by the runner).
        model: the kinematic model (``q_names`` order is shared with the plant).
        config: rates and the intermediate gain (one K, or K per joint).
        controller: ``controller(q_d, ctx) -> ControlStep``.
        recorder: where ticks go (one is made if omitted).
        safety: what to measure on the simulated robot.
        on_tick: per-tick callback (sets ``ctx.params``, ``ctx.phase``, application joints, world).
        physics_rate_hz: optional explicit physics rate [Hz]; must be an integer multiple of the
            control rate (else :class:`ScenarioError`). Default: ``config.physics_substeps × rate``.
        step_physics: function that advances the physics by one step (default:
            ``pybullet.stepSimulation`` on the plant's client).
        solver: PyBullet constraint-solver settings of the run (client-wide), default
            :data:`harvest_sim.sim.robot.LOOP_SOLVER`: the intermediate controller corrects the
            creep that fewer solver iterations leave (not used with ``step_physics``).
    """

    def __init__(
        self,
        plant: Plant,
        model: KinematicModel,
        config: ControlConfig,
        controller: Controller,
        *,
        recorder: Recorder | None = None,
        safety: SafetySpec | None = None,
        on_tick: TickCallback | None = None,
        physics_rate_hz: float | None = None,
        step_physics: Callable[[], None] | None = None,
        solver: Any = None,
    ) -> None:
        self.plant = plant
        self.model = model
        self.config = config
        self.controller = controller
        self.on_tick = on_tick
        self.dt = config.dt
        rate = config.rate_hz * config.physics_substeps
        if physics_rate_hz is not None:
            rate = physics_rate_hz
        try:
            self.substeps = check_rate_ratio(config.rate_hz, rate)
        except ValueError as exc:
            raise ScenarioError(f"control.physics_rate_hz: {exc}") from exc
        self.physics_dt = self.dt / self.substeps
        self.recorder = recorder or Recorder(model.q_names, model.zeta_names)
        self.monitor = SafetyMonitor(plant, model, safety or SafetySpec())
        mon = self.monitor
        # the recorder's column names as tuples (checked once, then passed every tick)
        self._safety_keys = (tuple(mon.joint_names), tuple(mon.wall_names), tuple(mon.pair_names))
        self.stats = RunStats()
        self.timing = TickTiming()
        nq = len(model.q_names)
        self._q_names = list(model.q_names)
        self._q_key = tuple(self._q_names)
        # q entries the application drives directly (head, fingers; CONTRACTS §2)
        groups = getattr(model, "groups", {})
        self.app_joints = [n for g in ("head", "fingers") for n in groups.get(g, [])]
        self._app_idx = np.array([model.q_names.index(n) for n in self.app_joints], dtype=int)
        self._app_rate = np.zeros(len(self.app_joints))
        self._app_target: dict[int, float] = {}
        self._app_vmax = [float(model.qdot_max[i]) for i in self._app_idx]
        self._app_slots: dict[int, list[int]] = {}   # q index -> its entries in app_joints
        for i, qi in enumerate(self._app_idx.tolist()):
            self._app_slots.setdefault(qi, []).append(i)
        self.q_d = np.zeros(nq)
        self.k = 0
        #: the label recorded with each tick (``phase`` of the time series); on_tick may change it
        self.phase = ""
        self._zeta_prev = np.zeros(len(model.zeta_names))  # the last commanded ζ (at rest)
        try:
            #: K of q̇_ref = q̇_d + K (q_d − q) per q entry [1/s] (the diagonal of seed Eq. 6)
            self.intermediate_gains = config.intermediate_gains(model.q_names)
        except ValueError as exc:
            raise ScenarioError(str(exc)) from exc
        self._forces = [config.motor_force_scale * plant.motor_force(n) for n in model.q_names]
        self._vmax = config.command_speed_fraction * np.asarray(model.qdot_max, dtype=float)
        self._vmin = -self._vmax
        self._read_state = getattr(plant, "read_state", None)
        self._contact_count = getattr(plant, "self_contact_count", None)
        self._contact_list = getattr(plant, "self_contacts", None)
        self._step_physics = step_physics or self._default_step
        self._pb = None
        if step_physics is None:
            import pybullet as pb  # harvest_sim is the only package that touches PyBullet

            from harvest_sim.sim.robot import LOOP_SOLVER, configure_solver

            self._pb = pb
            pb.setTimeStep(self.physics_dt, physicsClientId=plant.client)
            self.solver = solver if solver is not None else LOOP_SOLVER
            configure_solver(plant.client, self.solver)

    def _default_step(self) -> None:
        self._pb.stepSimulation(physicsClientId=self.plant.client)

    @property
    def t(self) -> float:
        """Simulated time of the next tick [s]."""
        return self.k * self.dt

    # -- set-up --------------------------------------------------------------------------------
    def reset(self, q0: np.ndarray) -> None:
        """Set the simulated joints and the high-level state to ``q0`` (before t = 0 only)."""
        if self.k != 0:
            raise SimulationError(
                f"Runner.reset at t = {self.t:.3f} s: joints may only be set before the run starts"
            )
        q0 = np.asarray(q0, dtype=float)
        if q0.shape != (len(self.model.q_names),) or not np.all(np.isfinite(q0)):
            raise SimulationError(
                f"Runner.reset: q0 must be {len(self.model.q_names)} finite values "
                f"(model.q_names order); got shape {q0.shape}"
            )
        self.plant.reset(q0, names=self.model.q_names)
        self.q_d = q0.copy()

    # -- application joints (head, fingers) ----------------------------------------------------
    def set_app_joint_rate(self, name: str, rate: float) -> None:
        """Drive an application joint (head/finger) at ``rate`` [rad/s or m/s] from now on."""
        i = self._app_index(name)
        self._app_target.pop(int(self._app_idx[i]), None)
        self._app_rate[i] = float(rate)

    def set_app_joint_target(self, name: str, value: float) -> None:
        """Move an application joint to ``value`` at its velocity limit, then hold it."""
        i = self._app_index(name)
        self._app_target[int(self._app_idx[i])] = float(value)

    def _app_index(self, name: str) -> int:
        if name not in self.app_joints:
            raise SimulationError(
                f"{name!r} is not an application joint; allowed: {', '.join(self.app_joints)}"
            )
        return self.app_joints.index(name)

    def _app_rates(self) -> np.ndarray:
        rates = self._app_rate.copy()
        if self._app_target:
            q_d, dt = self.q_d, self.dt
            for qi, target in self._app_target.items():   # entries are independent
                for i in self._app_slots[qi]:
                    vmax = self._app_vmax[i]
                    rates[i] = min(max((target - q_d[qi]) / dt, -vmax), vmax)
        return rates

    # -- the loop ------------------------------------------------------------------------------
    def run(self, duration_s: float, stop: Callable[[TickContext], bool] | None = None) -> RunStats:
        """Run ticks for ``duration_s`` [s] of simulated time (or until ``stop(ctx)`` is True)."""
        n_ticks = int(round(duration_s / self.dt))
        for _ in range(n_ticks):
            ctx = self.tick()
            if stop is not None and stop(ctx):
                break
        return self.stats

    def _read(self) -> tuple[np.ndarray, np.ndarray]:
        if self._read_state is not None:
            q, qdot = self._read_state(self._q_names)
        else:
            q = self.plant.read_q(self._q_names)
            qdot = self.plant.read_qdot(self._q_names)
        return np.asarray(q, dtype=float), np.asarray(qdot, dtype=float)

    def tick(self) -> TickContext:
        """One control tick (see the module docstring); returns the tick's context."""
        clock = time.perf_counter
        totals = self.timing.totals
        t0 = clock()
        model = self.model
        q, qdot = self._read()
        ctx = TickContext(k=self.k, t=self.t, dt=self.dt, q=q, qdot=qdot, q_d=self.q_d.copy(),
                          runner=self, phase=self.phase)
        rec = self.recorder
        rec.begin_tick(ctx.t)  # the callback may record case signals into this tick's row
        t1 = clock()
        # measured before the physics step: the state the tick starts from
        safety = self.monitor.measure(q, qdot)
        t2 = clock()
        if self.on_tick is not None:
            self.on_tick(ctx)
        t3 = clock()
        step = self.controller(self.q_d.copy(), ctx)
        t4 = clock()
        zeta = np.asarray(step.zeta, dtype=float).reshape(-1)
        ok = bool(step.ok)
        if zeta.shape != (len(model.zeta_names),):
            raise SimulationError(
                f"controller returned ζ of shape {zeta.shape}; expected ({len(model.zeta_names)},)"
            )
        if not np.isfinite(zeta).all():
            self.stats.nonfinite_commands += 1
            ok = False
        if not ok:
            # safe stop: the controller never sends a NaN or a failed solution
            self.stats.qp_failures += 1
            log.warning("t = %.2f s: controller status %r; safe stop (ζ = 0)", self.t, step.status)
            zeta = np.zeros_like(zeta)
        self._count_zeta_step(zeta)
        s = np.asarray(model.zeta_to_qdot(self.q_d), dtype=float)
        qdot_d = s @ zeta
        app_rates = self._app_rates()
        qdot_d[self._app_idx] = app_rates
        qdot_ref = qdot_d + self.intermediate_gains * (self.q_d - q)
        clipped = _clip(qdot_ref, self._vmin, self._vmax)   # ±inf leave unbounded joints alone
        if _max(np.abs(clipped - qdot_ref), axis=None, initial=0.0) > 1e-9:
            self.stats.clipped_commands += 1
        self.plant.command_velocities(self._q_names, clipped, self._forces)
        t5 = clock()
        for _ in range(self.substeps):
            self._step_physics()
        t6 = clock()
        contacts = self._self_contacts()
        t7 = clock()
        # record the state at the start of the tick with the command it produced
        rec.state(q, self.q_d, zeta, qdot)
        rec.series("qdot_ref", self._q_key, clipped)
        slacks = step.level_slack_norms
        rec.solver(step.status if ok else f"safe_stop:{step.status}", ok, step.solve_time_s,
                   slacks if len(slacks) else None)
        rec.label("phase", ctx.phase)
        joint_key, wall_key, pair_key = self._safety_keys
        rec.series("joint_margin", joint_key, safety["joint_margin"])
        rec.series("velocity_ratio", joint_key, safety["velocity_ratio"])
        if wall_key:
            rec.series("wall_distance", wall_key, safety["wall_distance"])
        if pair_key:
            rec.series("self_collision_distance", pair_key, safety["self_collision_distance"])
        rec.series("self_contacts", _COUNT, (contacts,))
        if contacts:
            self.stats.self_contact_ticks += 1
        self.stats.ticks += 1
        self.stats.solve_times_s.append(float(step.solve_time_s))
        t8 = clock()
        # the high-level controller integrates its own state
        q_next = np.asarray(model.integrate(self.q_d, zeta, self.dt), dtype=float)
        q_next[self._app_idx] = self.q_d[self._app_idx] + self.dt * app_rates
        self.q_d = q_next
        self.k += 1
        ctx.zeta, ctx.step = zeta, step
        t9 = clock()
        totals["read"] += t1 - t0
        totals["safety"] += t2 - t1
        totals["callback"] += t3 - t2
        totals["controller"] += t4 - t3
        totals["command"] += t5 - t4
        totals["physics"] += t6 - t5
        totals["contacts"] += t7 - t6
        totals["record"] += t8 - t7
        totals["integrate"] += t9 - t8
        self.timing.ticks += 1
        self.stats.wall_time_s += t9 - t0
        return ctx

    def _count_zeta_step(self, zeta: np.ndarray) -> None:
        step = zeta - self._zeta_prev
        self._zeta_prev = zeta.copy()
        stats = self.stats
        largest = float(_max(np.abs(step), axis=None, initial=0))
        stats.zeta_step_max_abs = max(stats.zeta_step_max_abs, largest)
        # ‖Δζ‖₂ as np.linalg.norm computes it for a vector: sqrt(Δζ · Δζ)
        stats.zeta_step_max_norm = max(stats.zeta_step_max_norm, math.sqrt(step.dot(step)))

    def _self_contacts(self) -> int:
        if self._contact_count is not None:
            return int(self._contact_count())
        if self._contact_list is None:
            return 0
        return int(len(self._contact_list()))
