"""The parts every validation case shares: checks, results, measured-pose helpers, the base class.

A case (one file per case in this package, listed in :mod:`harvest_sim.validation.registry`)
subclasses :class:`ValidationCase`: it builds its controller, sets its task parameters each tick
and measures its own signals on the SIMULATED robot (PyBullet encoders and link poses, never the
controller state q_d), then adds its checks and plots to the common ones (joint limits, joint
speeds, walls, self-collision, solver failures, self-contacts).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from control.spatial import log_so3, matrix_to_quat, quat_error
from harvest_sim import plots
from harvest_sim.exceptions import ScenarioError
from harvest_sim.sim.runner import ControlStep, PairSpec, SafetySpec, TickContext
from harvest_sim.snapshots import MarkerSource, SnapshotTaker, StripCamera

SIDES = ("left", "right")  # the order of every per-arm list
GRAVITY = (0.0, 0.0, -9.81)  # m/s², world -z


# ------------------------------------------------------------------------------------------------
# Results
# ------------------------------------------------------------------------------------------------
@dataclass
class Check:
    """One pass criterion: ``passed`` when ``value`` is on the right side of ``limit``."""

    name: str
    passed: bool
    value: float | None
    limit: float | None
    unit: str = ""
    detail: str = ""

    def as_dict(self) -> dict[str, Any]:
        """The report entry: name, passed, value, limit (plus unit and detail)."""
        return {"name": self.name, "passed": bool(self.passed), "value": self.value,
                "limit": self.limit, "unit": self.unit, "detail": self.detail}


#: Slack for rounding in the comparisons [value units] (a joint commanded at exactly its
#: velocity limit reads back from the physics engine as 1 + 1e-9 of it).
ROUNDING = 1e-6


def check_at_least(name: str, value: float, limit: float, unit: str = "",
                   detail: str = "") -> Check:
    """Passed when ``value >= limit`` (up to rounding; a NaN value fails)."""
    ok = bool(np.isfinite(value) and value >= limit - ROUNDING)
    return Check(name, ok, float(value), float(limit), unit, detail)


def check_at_most(name: str, value: float, limit: float, unit: str = "",
                  detail: str = "") -> Check:
    """Passed when ``value <= limit`` (up to rounding; a NaN value fails)."""
    ok = bool(np.isfinite(value) and value <= limit + ROUNDING)
    return Check(name, ok, float(value), float(limit), unit, detail)


@dataclass
class CaseResult:
    """Outcome of one validation case."""

    name: str
    checks: list[Check] = field(default_factory=list)
    run_dir: Path | None = None
    outcome: str = "running"
    error: str | None = None
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    notes: str = ""

    @property
    def passed(self) -> bool:
        """True when the case ran and every check passed."""
        return self.outcome == "passed"


# ------------------------------------------------------------------------------------------------
# Geometry helpers on measured poses (numpy; same formulas as the tasks, math.md §B.3–B.4, §B.9.7)
# ------------------------------------------------------------------------------------------------
def quintic(tau: float) -> tuple[float, float]:
    """Smooth step s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on [0, 1] and ds/dτ (zero speed at both ends)."""
    tau = float(np.clip(tau, 0.0, 1.0))
    s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)
    ds = 30.0 * tau * tau * (1.0 - tau) ** 2
    return s, ds


def ramp(t: float, duration: float) -> tuple[float, float]:
    """Progress s(t) ∈ [0, 1] and ṡ [1/s] of a quintic ramp of ``duration`` [s] (0: a step)."""
    if duration <= 0.0:
        return 1.0, 0.0
    s, ds = quintic(t / duration)
    return s, ds / duration


def rotation_error(r_d: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Quaternion error e_O = vec(Q_d ⊗ Q⁻¹) in the world (math.md §B.3)."""
    return quat_error(matrix_to_quat(r_d), matrix_to_quat(r))


def final_window(t: np.ndarray, window_s: float) -> np.ndarray:
    """Boolean mask of the last ``window_s`` seconds of ``t``."""
    return t >= t[-1] - window_s + 1e-12


# ------------------------------------------------------------------------------------------------
# Common checks on the recorded simulated state
# ------------------------------------------------------------------------------------------------
def safety_checks(arrays: dict[str, np.ndarray], tolerances: Any, *,
                  wall_d_min: np.ndarray | None = None,
                  pair_d_min: np.ndarray | None = None) -> list[Check]:
    """Joint limits, joint velocities, walls, self-collision, finiteness, solver failures."""
    checks: list[Check] = []
    q = arrays["q"]
    checks.append(Check("state_finite", bool(np.all(np.isfinite(q))), float(np.isfinite(q).mean()),
                        1.0, "-", "fraction of finite joint values"))
    margin = arrays["joint_margin"]
    names = list(arrays["joint_margin_names"])
    worst = int(np.nanargmin(np.nanmin(margin, axis=0)))
    checks.append(check_at_least(
        "joint_position_limits", float(np.nanmin(margin)), 0.0 - tolerances.joint_limit_rad,
        "rad|m",
        f"smallest margin to a URDF limit over the run (joint {names[worst]})"))
    ratio = arrays["velocity_ratio"]
    worst = int(np.nanargmax(np.nanmax(ratio, axis=0)))
    checks.append(check_at_most(
        "joint_velocity_limits", float(np.nanmax(ratio)), tolerances.velocity_ratio, "-",
        f"largest |q̇|/q̇_max over the run (joint {names[worst]})"))
    for key, d_min in (("wall_distance", wall_d_min), ("self_collision_distance", pair_d_min)):
        if key not in arrays or d_min is None or not d_min.size:
            continue
        d = arrays[key] - d_min[None, :]
        worst = int(np.nanargmin(np.nanmin(d, axis=0)))
        name = list(arrays[f"{key}_names"])[worst]
        checks.append(check_at_least(
            key, float(np.nanmin(d)), -tolerances.distance_m, "m",
            f"smallest (d − d_min) over the run ({name}, d_min {d_min[worst]:g} m)"))
    failures = float(np.sum(arrays["solver_ok"] < 0.5))
    checks.append(check_at_most("solver_failures", failures, 0.0, "ticks",
                                "ticks where the controller fell back to a safe stop"))
    return checks


def convergence_check(name: str, t: np.ndarray, error_norm: np.ndarray, limit: float,
                      window_s: float, unit: str) -> Check:
    """Largest error over the last ``window_s`` below ``limit``."""
    mask = final_window(t, window_s)
    value = float(np.nanmax(error_norm[mask])) if np.any(mask) else float("nan")
    return check_at_most(name, value, limit, unit,
                         f"largest error over the last {window_s:g} s (simulated robot)")


def world_rate(r_now: np.ndarray, r_next: np.ndarray, h: float) -> np.ndarray:
    """Angular velocity ω [rad/s] (world) that turns r_now into r_next in h seconds."""
    return log_so3(r_next @ r_now.T) / h


def pose_matrix(p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """4×4 homogeneous transform from a position [m] and a rotation matrix."""
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r, p
    return out


def xyz_names(prefix: str) -> list[str]:
    """Column names ``<prefix>x``, ``<prefix>y``, ``<prefix>z``."""
    return [f"{prefix}{a}" for a in "xyz"]


def quat_names(prefix: str) -> list[str]:
    """Column names of a quaternion ``[x, y, z, w]``: ``<prefix>qx`` ... ``<prefix>qw``."""
    return [f"{prefix}q{a}" for a in "xyzw"]


def point_world(sim: Any, spec: Any) -> np.ndarray:
    """World position [m] of a :class:`~control.tasks.Point` or :class:`~control.tasks.Midpoint`
    on the simulated robot as it is posed now."""
    from control.tasks import Midpoint

    if isinstance(spec, Midpoint):
        return 0.5 * (point_world(sim, spec.a) + point_world(sim, spec.b))
    pose = sim.link_pose(spec.frame)
    return pose[:3, :3] @ np.asarray(spec.offset, dtype=float) + pose[:3, 3]


def pair_points(sim: Any, pair: PairSpec) -> tuple[np.ndarray, np.ndarray]:
    """The two world points [m] whose distance a self-collision pair measures (for a capsule
    partner: the nearest point of its surface)."""
    from control.tasks import SegmentPoint

    a = point_world(sim, pair.a)
    if not isinstance(pair.b, SegmentPoint):
        return a, point_world(sim, pair.b)
    pose = sim.link_pose(pair.b.link)
    s0 = pose[:3, :3] @ np.asarray(pair.b.a, float) + pose[:3, 3]
    s1 = pose[:3, :3] @ np.asarray(pair.b.b, float) + pose[:3, 3]
    ab = s1 - s0
    u = float(np.clip(np.dot(a - s0, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
    c = s0 + u * ab
    away = a - c
    norm = float(np.linalg.norm(away))
    return a, c + (pair.b.radius / norm) * away if norm > 1e-12 else c


# ------------------------------------------------------------------------------------------------
# The base class of the cases
# ------------------------------------------------------------------------------------------------
class ValidationCase:
    """One validation case: builds the controller, runs it, checks and plots (subclasses fill in).

    Subclasses implement :meth:`controller`, :meth:`on_tick` (task parameters for this tick and
    the case's measured signals), :meth:`case_checks` and :meth:`case_plots`, and may choose the
    snapshot strip's instants and markers (:meth:`snapshot_instants`, then
    :meth:`snapshot_markers` for each chosen row, in that order).
    """

    title = ""
    #: The seed's figure of snapshots this case's strip mirrors.
    snapshot_figure = ""
    #: The strip's camera (project's choice: a front-left three-quarter view, a little from above,
    #: turned with the start base yaw, framing the upper body (the torso's subtree: torso, arms,
    #: head) over the strip's instants).
    snapshot_camera = StripCamera()

    def __init__(self, scenario: Any, short: bool = False) -> None:
        self.scenario = scenario
        self.cfg = scenario.validation
        self.control_cfg = scenario.control
        self.short = short
        self.duration_s = self.cfg.short_duration_s if short else self.cfg.duration_s
        self.safety = SafetySpec()
        self.activity: dict[str, int] = {}

    # -- set-up --------------------------------------------------------------------------------
    def setup(self, client: int) -> None:
        """Load the model and the simulated robot in ``client``; compute the start pose q0."""
        from control.kinematics import RobotModel
        from control.resources import robot_urdf
        from harvest_sim.sim.robot import SimRobot

        self.model = RobotModel.load(self.scenario.robot)
        self.sim = SimRobot(robot_urdf(self.scenario.robot), client)
        self.q0 = self.initial_q()

    def initial_q(self) -> np.ndarray:
        """Home pose, with the case's ``start_joints`` and ``base_pose``."""
        model = self.model
        q = model.home_q()
        for name, value in self.cfg.start_joints.items():
            if name not in model.q_names:
                raise ScenarioError(
                    f"{self.scenario.source_path}: validation.start_joints.{name}: unknown joint; "
                    f"allowed: {', '.join(model.q_names[3:])}"
                )
            q[model.q_index(name)] = value
        for name, value in zip(("base_x", "base_y", "base_yaw"), self.cfg.base_pose):
            q[model.q_index(name)] = value
        return q

    def start(self) -> None:
        """Called after the reset, before t = 0 (initial measured poses are available)."""

    # -- pieces used by several cases ----------------------------------------------------------
    def limit_level(self) -> Any:
        """Top HQP level: joint position limits (soft margin inside the URDF) + velocity limits."""
        from control.hqp import Level
        from control.tasks import JointPositionLimits, JointVelocityLimits

        return Level([
            JointPositionLimits(gain=self.control_cfg.gains.joint_limit,
                                margin=self.cfg.controller_limit_margin_rad),
            JointVelocityLimits(),
        ], name="limits")

    def damping(self) -> Any:
        from control.hqp import Damping

        d = self.control_cfg.damping
        return Damping(epsilon=d.epsilon, lambda_max=d.lambda_max)

    def hqp(self, levels: Sequence[Any]) -> Any:
        """Compile the HQP once and wrap it as a runner controller."""
        from control.hqp import Hierarchy, HqpController

        hqp = HqpController(self.model, Hierarchy(list(levels)), dt=self.control_cfg.dt,
                            solver=self.control_cfg.qp_solver,
                            mu=self.control_cfg.qp_regularization)
        self.hqp_controller = hqp

        def controller(q_d: np.ndarray, ctx: TickContext) -> ControlStep:
            res = hqp.step(q_d, ctx.params)
            for task, rows in res.active_rows.items():
                self.activity[task] = self.activity.get(task, 0) + 1
                ctx.runner.recorder.series(f"active_rows:{task}", ["count"], [len(rows)])
            return ControlStep.of(res)

        return controller

    def tcp_pose(self, side: str) -> np.ndarray:
        """Measured TCP pose (4×4 tcp_to_world) from PyBullet."""
        return self.sim.link_pose(self.model.tcp_frame(side))

    # -- per case ------------------------------------------------------------------------------
    def controller(self) -> Any:  # pragma: no cover - abstract
        raise NotImplementedError

    def on_tick(self, ctx: TickContext) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def case_checks(self, arrays: dict[str, np.ndarray]) -> list[Check]:
        return []

    def case_plots(self, arrays: dict[str, np.ndarray], plot_dir: Path) -> list[Path]:
        return []

    def snapshot_instants(self, arrays: dict[str, np.ndarray]) -> list[tuple[int, str]]:
        """Rows of the recorded arrays shown in the snapshot strip, with captions (4–6 of them;
        default: start, two intermediate instants and the end)."""
        n = len(arrays["t"])
        return [(0, "start"), (n // 3, "motion"), ((2 * n) // 3, "motion"), (n - 1, "end")]

    def snapshot_markers(self, k: int, arrays: dict[str, np.ndarray]) -> MarkerSource:
        """Markers drawn on the frame of row ``k`` (default none)."""
        return ()

    def write_snapshots(self, arrays: dict[str, np.ndarray], path: Path,
                        ) -> tuple[Path, list[dict[str, Any]]]:
        """Render the strip (seed Figs. 17, 19, 21, 23): the simulated robot posed in its recorded
        state q at each instant, from one overview camera; the robot's final state is restored.
        Returns the PNG path and the instants (``t`` [s], ``label``)."""
        t, q = arrays["t"], arrays["q"]
        names = [str(n) for n in arrays["q_names"]]
        merged: dict[int, list[str]] = {}
        for k, label in self.snapshot_instants(arrays):
            merged.setdefault(int(np.clip(k, 0, len(t) - 1)), []).append(label)
        torso = self.model.groups.get("torso", [])
        upper_body = self.sim.link_name(self.sim.joint_index(torso[0])) if torso else None
        camera = dataclasses.replace(self.snapshot_camera, heading_rad=float(self.cfg.base_pose[2]),
                                     fit_root_link=upper_body)
        taker = SnapshotTaker(self.sim, camera)
        for k in sorted(merged):
            taker.add(float(t[k]), "; ".join(merged[k]), q[k], names,
                      self.snapshot_markers(k, arrays))
        title = (f"{self.scenario.name}: the simulated robot at key instants "
                 f"(seed {self.snapshot_figure})")
        return taker.write_strip(path, title), taker.summary()

    def case_summary(self, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
        """Report fields: constraint activity and the intermediate controller's tracking error."""
        names = self.runner.monitor.joint_names
        idx = [self.model.q_index(n) for n in names]
        err = np.abs(arrays["q_d"][:, idx] - arrays["q"][:, idx]).max(axis=0)
        worst = int(np.argmax(err))
        return {"active_constraint_ticks": dict(self.activity),
                "max_tracking_error": {"joint": names[worst], "value": float(err[worst])}}

    def notes(self, summary: dict[str, Any]) -> str:
        """One line for the console table."""
        active = ", ".join(sorted(summary.get("active_constraint_ticks", {}))) or "none"
        track = summary["max_tracking_error"]
        return (f"active constraints: {active}; max |q_d − q| {track['value']:.2g} "
                f"({track['joint']})")

    # -- common output -------------------------------------------------------------------------
    def checks(self, arrays: dict[str, np.ndarray]) -> list[Check]:
        """Safety checks on the simulated state, self-contacts, then the case's own checks."""
        mon = self.runner.monitor
        out = safety_checks(arrays, self.cfg.tolerances, wall_d_min=mon.wall_d_min,
                            pair_d_min=mon.pair_d_min)
        contacts = float(np.sum(arrays["self_contacts"] > 0))
        out.append(check_at_most("self_contacts", contacts, 0.0, "ticks",
                                 "ticks with a PyBullet contact between two robot links"))
        return out + self.case_checks(arrays)

    def plots(self, arrays: dict[str, np.ndarray], plot_dir: Path) -> list[Path]:
        """Joint positions/velocities per arm with limits, tracking error, then the case's."""
        model, t = self.model, arrays["t"]
        paths = []
        for side in SIDES:
            names = model.groups[f"arm_{side}"]
            idx = [model.q_index(n) for n in names]
            paths.append(plots.joint_panels(
                plot_dir / f"joint_positions_{side}.png", t, arrays["q"][:, idx], names,
                model.q_lower[idx], model.q_upper[idx], reference=arrays["q_d"][:, idx],
                title=f"{side} arm joint positions (simulated) and URDF limits (dashed red)",
                unit="rad"))
            vmax = model.qdot_max[idx]
            paths.append(plots.joint_panels(
                plot_dir / f"joint_velocities_{side}.png", t, arrays["qdot"][:, idx], names,
                -vmax, vmax, reference=arrays["qdot_ref"][:, idx],
                reference_label="qdot_ref (command)",
                title=f"{side} arm joint velocities (simulated) and limits", unit="rad/s"))
            paths.append(plots.joint_panels(
                plot_dir / f"tracking_error_{side}.png", t,
                arrays["q_d"][:, idx] - arrays["q"][:, idx], names, None, None,
                title=f"{side} arm intermediate-controller error q_d − q", unit="rad"))
        return paths + self.case_plots(arrays, plot_dir)
