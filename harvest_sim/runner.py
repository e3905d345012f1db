"""The closed control loop on the simulated robot (seed §2.1, Eq. 6; math.md §B.11).

One control tick of period T (100 Hz by default):

1. read the simulated robot: measured q and q̇ (PyBullet encoders);
2. the per-tick callback (harvesting loop, validation case) sets task parameters, moves the head
   and fingers, acts on the world;
3. the high-level controller computes ζ from its OWN state q_d (never from the measured q);
4. the intermediate controller sends q̇_ref = q̇_d + K (q_d − q) to PyBullet's velocity motors,
   with q̇_d = S(q_d) ζ for the base and the ζ joints and the application's rates for head/fingers;
5. physics steps ``physics_substeps`` times (T / substeps each);
6. q_d ← integrate(q_d, ζ, T) (exact unicycle or omnidirectional base step);
7. the recorder stores the tick: the state measured at its start (with the safety monitor's
   joint margins, speed ratios, wall and self-collision distances computed from PyBullet link
   poses), the command it produced, and the self-contacts PyBullet found in the step.

No joint is ever reset during a run: :meth:`Runner.reset` is the only place that sets joint
states, before t = 0. A QP failure or a non-finite ζ becomes a safe stop (ζ = 0) and is counted.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from control.tasks.base import Midpoint, Point, SegmentPoint
from harvest_sim.config.control import ControlConfig, check_rate_ratio
from harvest_sim.exceptions import ScenarioError, SimulationError
from harvest_sim.recording import Recorder

log = logging.getLogger(__name__)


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
    """The parts of :class:`harvest_sim.sim_robot.SimRobot` the loop uses."""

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


class SafetyMonitor:
    """Measure joint margins, velocity ratios, wall and self-collision distances, self-contacts
    on the SIMULATED robot (PyBullet link poses and encoders), never on q_d."""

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

    def _pose(self, link: str) -> np.ndarray:
        if link not in self._pose_cache:
            self._pose_cache[link] = np.asarray(self.plant.link_pose(link), dtype=float)
        return self._pose_cache[link]

    def point(self, point: PointSpec | str) -> np.ndarray:
        """World position of a point definition [m], from the simulated link poses."""
        if isinstance(point, str):
            point = Point(point)
        if isinstance(point, Midpoint):
            return 0.5 * (self.point(point.a) + self.point(point.b))
        return _apply(self._pose(point.frame), point.offset)

    def _closest(self, seg: SegmentPoint, p: np.ndarray) -> np.ndarray:
        pose = self._pose(seg.link)
        a, b = _apply(pose, seg.a), _apply(pose, seg.b)
        ab = b - a
        denom = float(ab @ ab)
        s = 0.0 if denom < 1e-12 else float(np.clip((p - a) @ ab / denom, 0.0, 1.0))
        return a + s * ab

    def measure(self, q: np.ndarray, qdot: np.ndarray) -> dict[str, np.ndarray]:
        """One tick of measurements (arrays in the order of the ``*_names`` attributes)."""
        self._pose_cache.clear()
        lower = self.model.q_lower[self._jidx]
        upper = self.model.q_upper[self._jidx]
        qj = q[self._jidx]
        margin = np.minimum(qj - lower, upper - qj)   # < 0: outside the limits
        ratio = np.abs(qdot[self._jidx]) / self.model.qdot_max[self._jidx]
        walls = []
        for wall in self.spec.walls:
            if wall.frame == "world":
                origin, normal = np.asarray(wall.origin, float), np.asarray(wall.normal, float)
            else:
                pose = self._pose(wall.frame)
                origin = _apply(pose, wall.origin)
                normal = pose[:3, :3] @ np.asarray(wall.normal, float)
            for point in wall.points.values():
                walls.append(float(normal @ (self.point(point) - origin)))
        pairs = []
        for pair in self.spec.pairs:
            pa = self.point(pair.a)
            if isinstance(pair.b, SegmentPoint):
                dist = np.linalg.norm(pa - self._closest(pair.b, pa)) - pair.b.radius
            else:
                dist = np.linalg.norm(pa - self.point(pair.b))
            pairs.append(float(dist))
        return {
            "joint_margin": margin,
            "velocity_ratio": ratio,
            "wall_distance": np.asarray(walls, float),
            "self_collision_distance": np.asarray(pairs, float),
        }


# ------------------------------------------------------------------------------------------------
# The loop
# ------------------------------------------------------------------------------------------------
@dataclass
class RunStats:
    """Counters of a run (reported)."""

    ticks: int = 0
    qp_failures: int = 0
    nonfinite_commands: int = 0
    clipped_commands: int = 0
    self_contact_ticks: int = 0
    solve_times_s: list[float] = field(default_factory=list)
    wall_time_s: float = 0.0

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
        }


class Runner:
    """High-level controller + intermediate controller + PyBullet plant, at a fixed rate.

    Args:
        plant: the simulated robot (its PyBullet client is stepped by the runner).
        model: the kinematic model (``q_names`` order is shared with the plant).
        config: rates and the intermediate gain.
        controller: ``controller(q_d, ctx) -> ControlStep``.
        recorder: where ticks go (one is made if omitted).
        safety: what to measure on the simulated robot.
        on_tick: per-tick callback (sets ``ctx.params``, ``ctx.phase``, application joints, world).
        physics_rate_hz: optional explicit physics rate [Hz]; must be an integer multiple of the
            control rate (else :class:`ScenarioError`). Default: ``config.physics_substeps × rate``.
        step_physics: function that advances the physics by one step (default:
            ``pybullet.stepSimulation`` on the plant's client).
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
        self.stats = RunStats()
        nq = len(model.q_names)
        # q entries the application drives directly (head, fingers; CONTRACTS §2)
        groups = getattr(model, "groups", {})
        self.app_joints = [n for g in ("head", "fingers") for n in groups.get(g, [])]
        self._app_idx = np.array([model.q_names.index(n) for n in self.app_joints], dtype=int)
        self._app_rate = np.zeros(len(self.app_joints))
        self._app_target: dict[int, float] = {}
        self.q_d = np.zeros(nq)
        self.k = 0
        self._forces = [config.motor_force_scale * plant.motor_force(n) for n in model.q_names]
        self._step_physics = step_physics or self._default_step
        self._pb = None
        if step_physics is None:
            import pybullet as pb  # harvest_sim is the only package that touches PyBullet

            self._pb = pb
            pb.setTimeStep(self.physics_dt, physicsClientId=plant.client)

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
        for i, qi in enumerate(self._app_idx):
            target = self._app_target.get(int(qi))
            if target is not None:
                vmax = float(self.model.qdot_max[qi])
                rates[i] = np.clip((target - self.q_d[qi]) / self.dt, -vmax, vmax)
        return rates

    # -- the loop ------------------------------------------------------------------------------
    def run(self, duration_s: float, stop: Callable[[TickContext], bool] | None = None) -> RunStats:
        """Run ticks for ``duration_s`` [s] of simulated time (or until ``stop(ctx)`` is True)."""
        n_ticks = int(round(duration_s / self.dt))
        start = time.perf_counter()
        for _ in range(n_ticks):
            ctx = self.tick()
            if stop is not None and stop(ctx):
                break
        self.stats.wall_time_s += time.perf_counter() - start
        return self.stats

    def tick(self) -> TickContext:
        """One control tick (see the module docstring); returns the tick's context."""
        model = self.model
        q = np.asarray(self.plant.read_q(self.model.q_names), dtype=float)
        qdot = np.asarray(self.plant.read_qdot(self.model.q_names), dtype=float)
        ctx = TickContext(k=self.k, t=self.t, dt=self.dt, q=q, qdot=qdot, q_d=self.q_d.copy(),
                          runner=self)
        rec = self.recorder
        rec.begin_tick(ctx.t)  # the callback may record case signals into this tick's row
        # measured before the physics step: the state the tick starts from
        safety = self.monitor.measure(q, qdot)
        if self.on_tick is not None:
            self.on_tick(ctx)
        step = self.controller(self.q_d.copy(), ctx)
        zeta = np.asarray(step.zeta, dtype=float).reshape(-1)
        ok = bool(step.ok)
        if zeta.shape != (len(model.zeta_names),):
            raise SimulationError(
                f"controller returned ζ of shape {zeta.shape}; expected ({len(model.zeta_names)},)"
            )
        if not np.all(np.isfinite(zeta)):
            self.stats.nonfinite_commands += 1
            ok = False
        if not ok:
            # safe stop: the controller never sends a NaN or a failed solution
            self.stats.qp_failures += 1
            log.warning("t = %.2f s: controller status %r; safe stop (ζ = 0)", self.t, step.status)
            zeta = np.zeros_like(zeta)
        s = np.asarray(model.zeta_to_qdot(self.q_d), dtype=float)
        qdot_d = s @ zeta
        app_rates = self._app_rates()
        qdot_d[self._app_idx] = app_rates
        qdot_ref = qdot_d + self.config.intermediate_gain * (self.q_d - q)
        vmax = model.qdot_max
        bounded = np.isfinite(vmax)
        clipped = np.where(bounded, np.clip(qdot_ref, -vmax, vmax), qdot_ref)
        if np.any(np.abs(clipped - qdot_ref) > 1e-9):
            self.stats.clipped_commands += 1
        self.plant.command_velocities(model.q_names, clipped, self._forces)
        for _ in range(self.substeps):
            self._step_physics()
        # record the state at the start of the tick with the command it produced
        rec.state(q, self.q_d, zeta, qdot)
        rec.series("qdot_ref", model.q_names, clipped)
        rec.solver(step.status if ok else f"safe_stop:{step.status}", ok, step.solve_time_s,
                   list(step.level_slack_norms) or None)
        rec.label("phase", ctx.phase)
        rec.series("joint_margin", self.monitor.joint_names, safety["joint_margin"])
        rec.series("velocity_ratio", self.monitor.joint_names, safety["velocity_ratio"])
        if self.monitor.wall_names:
            rec.series("wall_distance", self.monitor.wall_names, safety["wall_distance"])
        if self.monitor.pair_names:
            rec.series("self_collision_distance", self.monitor.pair_names,
                       safety["self_collision_distance"])
        contacts = self._self_contacts()
        rec.series("self_contacts", ["count"], [contacts])
        if contacts:
            self.stats.self_contact_ticks += 1
        self.stats.ticks += 1
        self.stats.solve_times_s.append(float(step.solve_time_s))
        # the high-level controller integrates its own state
        q_next = np.asarray(model.integrate(self.q_d, zeta, self.dt), dtype=float)
        q_next[self._app_idx] = self.q_d[self._app_idx] + self.dt * app_rates
        self.q_d = q_next
        self.k += 1
        ctx.zeta, ctx.step = zeta, step
        return ctx

    def _self_contacts(self) -> int:
        fn = getattr(self.plant, "self_contacts", None)
        if fn is None:
            return 0
        return int(len(fn()))
