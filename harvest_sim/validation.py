"""The seed's five validation simulations (CANOPIES D5.1 §3.1, Figs. 10–22) on the simulated robot.

Each case builds its controller (Set-Based CLIK for MOVO, HQP for the farming robot), runs the
closed loop of :mod:`harvest_sim.runner` in its own PyBullet DIRECT client, measures every pass
criterion on the SIMULATED robot (PyBullet encoders and link poses, never the controller state q_d)
and writes ``DIR/<case>/`` with ``report.json``, ``timeseries.npz`` and ``plots/*.png``.

Pass criteria (the seed's, with thresholds that are the project's choices, see
:mod:`harvest_sim.config.validation`): joints inside their URDF limits, joint speeds inside their
limits, every wall and self-collision distance above its minimum for the whole run, no QP failure,
and the case's errors converged below their thresholds over the last ``final_window_s``.
"""

from __future__ import annotations

import logging
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from control.spatial import log_so3, matrix_to_quat, quat_error, rpy_to_matrix
from control.tasks import absolute_relative, swivel_angle
from harvest_sim import plots
from harvest_sim.exceptions import HarvestSimError, ScenarioError
from harvest_sim.recording import Recorder
from harvest_sim.report import base_report, write_json
from harvest_sim.runner import ControlStep, PairSpec, Runner, SafetySpec, TickContext, WallSpec

log = logging.getLogger(__name__)

SIDES = ("left", "right")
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


def wrap_angle(a: float) -> float:
    """Angle wrapped to (−π, π]."""
    return float((a + np.pi) % (2.0 * np.pi) - np.pi)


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
    if "wall_distance" in arrays and wall_d_min is not None and wall_d_min.size:
        d = arrays["wall_distance"] - wall_d_min[None, :]
        worst = int(np.nanargmin(np.nanmin(d, axis=0)))
        wnames = list(arrays["wall_distance_names"])
        checks.append(check_at_least(
            "wall_distance", float(np.nanmin(d)), -tolerances.distance_m, "m",
            f"smallest (d − d_min) over the run ({wnames[worst]}, d_min "
            f"{wall_d_min[worst]:g} m)"))
    if "self_collision_distance" in arrays and pair_d_min is not None and pair_d_min.size:
        d = arrays["self_collision_distance"] - pair_d_min[None, :]
        worst = int(np.nanargmin(np.nanmin(d, axis=0)))
        pnames = list(arrays["self_collision_distance_names"])
        checks.append(check_at_least(
            "self_collision_distance", float(np.nanmin(d)), -tolerances.distance_m, "m",
            f"smallest (d − d_min) over the run ({pnames[worst]}, d_min {pair_d_min[worst]:g} m)"))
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


def _world_rate(r_now: np.ndarray, r_next: np.ndarray, h: float) -> np.ndarray:
    """Angular velocity ω [rad/s] (world) that turns r_now into r_next in h seconds."""
    return log_so3(r_next @ r_now.T) / h


def _pose(p: np.ndarray, r: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r, p
    return out


def _xyz(prefix: str) -> list[str]:
    return [f"{prefix}{a}" for a in "xyz"]


def _quat_names(prefix: str) -> list[str]:
    return [f"{prefix}q{a}" for a in "xyzw"]


# ------------------------------------------------------------------------------------------------
# The cases
# ------------------------------------------------------------------------------------------------
class ValidationCase:
    """One validation case: builds the controller, runs it, checks and plots (subclasses fill in).

    Subclasses implement :meth:`controller`, :meth:`on_tick` (task parameters for this tick and
    the case's measured signals), :meth:`case_checks` and :meth:`case_plots`.
    """

    title = ""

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
        from harvest_sim.sim_robot import SimRobot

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
            return ControlStep(res.zeta, res.ok, res.status, res.solve_time_s,
                               list(res.level_slack_norms))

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


class SafetyTasksCase(ValidationCase):
    """Seed §3.1.2.1: limits > base wall > self-collision > sinusoid (Figs. 13–16)."""

    title = "HQP safety tasks (seed §3.1.2.1, Figs. 12–17)"
    POINT_FRAMES = {"elbow": "elbow_frame", "wrist": "wrist_frame", "tcp": "tcp_frame",
                    "flange": "flange_frame"}

    def controller(self) -> Any:
        from control.hqp import Level
        from control.tasks import (
            Point,
            Posture,
            SelfCollision,
            VirtualWall,
            seed_self_collision_pairs,
        )

        cfg, gains, model = self.cfg, self.control_cfg.gains, self.model
        h = cfg.wall_height_m
        # P1, P2, P3 counter-clockwise seen from above: the normal points up (allowed side)
        plane = [[0.0, 0.0, h], [1.0, 0.0, h], [0.0, 1.0, h]]
        points = {f"{side}_{kind}": Point(getattr(model, self.POINT_FRAMES[kind])(side))
                  for side in SIDES for kind in cfg.wall_points}
        wall = VirtualWall("base_wall", plane, list(points.values()), frame="base_link",
                           d_min=cfg.wall_d_min_m, gain=gains.wall)
        collision = SelfCollision("self_collision", seed_self_collision_pairs(model),
                                  d_min=cfg.self_collision_d_min_m, gain=gains.self_collision)
        joints = model.groups["arm_left"] + model.groups["arm_right"]
        self.sine_joints = joints
        k = len(model.groups["arm_left"])
        phase = [cfg.sinusoid_phase_rad + (i % k) * cfg.sinusoid_phase_step_rad
                 for i in range(len(joints))]
        amplitude = [cfg.sinusoid_amplitude_rad_s * cfg.sinusoid_scale.get(j, 1.0) for j in joints]
        bad = sorted(set(cfg.sinusoid_scale) - set(joints))
        if bad:
            raise ScenarioError(
                f"{self.scenario.source_path}: validation.sinusoid_scale: unknown joints {bad}; "
                f"allowed: {', '.join(joints)}"
            )
        self.sine = (np.asarray(amplitude), 2.0 * np.pi * cfg.sinusoid_frequency_hz,
                     np.asarray(phase))
        sinusoid = Posture("sinusoid", joints, amplitude=amplitude,
                           frequency=cfg.sinusoid_frequency_hz, phase=phase)
        self.safety = SafetySpec(
            walls=(WallSpec("base_wall", "base_link", (0.0, 0.0, h), (0.0, 0.0, 1.0), points,
                            cfg.wall_d_min_m),),
            pairs=tuple(PairSpec(pair_label(a, b), a, b, d)
                        for (a, b), d in zip(collision.pairs, collision.d_mins)),
        )
        return self.hqp([self.limit_level(), Level([wall], name="wall"),
                         Level([collision], name="self_collision"),
                         Level([sinusoid], name="sinusoid")])

    def on_tick(self, ctx: TickContext) -> None:
        ctx.params["sinusoid.time"] = ctx.t
        amp, omega, phase = self.sine
        idx = [self.model.q_index(j) for j in self.sine_joints]
        ctx.runner.recorder.series("sinusoid_reference", [self.model.q_names[i] for i in idx],
                                   amp * np.sin(omega * ctx.t + phase))

    def case_summary(self, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
        out = super().case_summary(arrays)
        q_d = arrays["q_d"]
        model = self.model
        margin = self.cfg.controller_limit_margin_rad
        at_limit = []
        for j in self.sine_joints:
            i = model.q_index(j)
            lo, hi = model.q_lower[i] + margin, model.q_upper[i] - margin
            if np.any(q_d[:, i] <= lo + 1e-3) or np.any(q_d[:, i] >= hi - 1e-3):
                at_limit.append(j)
        out["joints_that_reached_their_limit"] = at_limit
        return out

    def case_plots(self, arrays: dict[str, np.ndarray], plot_dir: Path) -> list[Path]:
        t, mon = arrays["t"], self.runner.monitor
        paths = []
        names = list(arrays["wall_distance_names"])
        groups = {f"{side} arm: control points vs the base wall": [
            i for i, n in enumerate(names) if n.split(":")[1].startswith(side)] for side in SIDES}
        paths.append(plots.distance_panels(
            plot_dir / "wall_distances.png", t, arrays["wall_distance"], names, mon.wall_d_min,
            groups, title="Distance of elbows, wrists and tools from the wall on the base "
                          "(simulated; seed Fig. 15)", cols=2))
        pnames = list(arrays["self_collision_distance_names"])
        paths.append(plots.distance_panels(
            plot_dir / "self_collision_distances.png", t, arrays["self_collision_distance"],
            pnames, mon.pair_d_min, seed_pair_groups(self.safety.pairs),
            title="Self-collision distances (simulated; seed Fig. 16)", cols=3))
        return paths


class _PoseCase(ValidationCase):
    """Shared parts of the operational-task cases: start TCP poses, error plots."""

    def start(self) -> None:
        self.pose0 = {side: self.tcp_pose(side) for side in SIDES}

    def record_errors(self, ctx: TickContext, key: str, labels: Sequence[str],
                      errors: Sequence[np.ndarray]) -> None:
        """Record e = [e_P; e_O] blocks measured on the simulated robot."""
        names = [f"{lab}_{kind}{a}" for lab in labels for kind in ("p", "o") for a in "xyz"]
        ctx.runner.recorder.series(key, names, np.concatenate(errors))

    def error_panels(self, arrays: dict[str, np.ndarray], key: str, labels: Sequence[str],
                     titles: Sequence[str]) -> list[tuple]:
        e = arrays[key]
        panels = []
        for b, title in enumerate(titles[: len(labels)]):
            panels.append((f"{title}: position error", ["x", "y", "z"], e[:, 6 * b:6 * b + 3], "m"))
        for b, title in enumerate(titles[: len(labels)]):
            panels.append((f"{title}: orientation error (quaternion)", ["x", "y", "z"],
                           e[:, 6 * b + 3:6 * b + 6], "-"))
        return panels

    def convergence(self, arrays: dict[str, np.ndarray], key: str,
                    labels: Sequence[str]) -> list[Check]:
        tol, t, e = self.cfg.tolerances, arrays["t"], arrays[key]
        out = []
        for b, lab in enumerate(labels):
            out.append(convergence_check(f"{lab}_position_error", t,
                                         np.linalg.norm(e[:, 6 * b:6 * b + 3], axis=1),
                                         tol.position_error_m, tol.final_window_s, "m"))
            out.append(convergence_check(f"{lab}_orientation_error", t,
                                         np.linalg.norm(e[:, 6 * b + 3:6 * b + 6], axis=1),
                                         tol.orientation_error, tol.final_window_s, "-"))
        return out

    def case_summary(self, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
        out = super().case_summary(arrays)
        e = arrays[self.error_key]
        out["final_error_norms"] = {
            f"{lab}_{kind}": float(np.linalg.norm(e[-1, 6 * b + 3 * k:6 * b + 3 * k + 3]))
            for b, lab in enumerate(self.labels)
            for k, kind in enumerate(("position", "orientation"))
        }
        return out


class UncoordinatedCase(_PoseCase):
    """Seed §3.1.2.2, first simulation: each TCP to its own offset pose (Fig. 18)."""

    title = "HQP uncoordinated motion (seed §3.1.2.2, Fig. 18)"
    labels = ("left", "right")
    error_key = "ee_error"

    def controller(self) -> Any:
        from control.hqp import Level
        from control.tasks import Uncoordinated

        task = Uncoordinated("uncoordinated", gain=self.control_cfg.gains.task)
        return self.hqp([self.limit_level(),
                         Level([task], name="uncoordinated", damping=self.damping())])

    def targets(self, t: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Desired TCP pose (4×4) and twist [v; ω] (world) of each side at time t."""
        s, sd = ramp(t, self.cfg.ramp_s)
        out = {}
        for side in SIDES:
            off = getattr(self.cfg, side)
            p0, r0 = self.pose0[side][:3, 3], self.pose0[side][:3, :3]
            dp, rpy = np.asarray(off.delta_p_m), np.asarray(off.rpy_rad)
            r_d = r0 @ rpy_to_matrix(s * rpy)
            h = 1e-4
            s2, _ = ramp(t + h, self.cfg.ramp_s)
            omega = _world_rate(r_d, r0 @ rpy_to_matrix(s2 * rpy), h) if sd > 0 else np.zeros(3)
            out[side] = (_pose(p0 + s * dp, r_d), np.r_[sd * dp, omega])
        return out

    def on_tick(self, ctx: TickContext) -> None:
        from control.tasks import uncoordinated_targets

        tg = self.targets(ctx.t)
        ctx.params.update(uncoordinated_targets("uncoordinated", tg["left"][0], tg["right"][0],
                                                tg["left"][1], tg["right"][1]))
        errors, desired, actual = [], [], []
        for side in SIDES:
            pose_d, pose = tg[side][0], self.tcp_pose(side)
            errors += [pose_d[:3, 3] - pose[:3, 3], rotation_error(pose_d[:3, :3], pose[:3, :3])]
            desired += [pose_d[:3, 3], matrix_to_quat(pose_d[:3, :3])]
            actual += [pose[:3, 3], matrix_to_quat(pose[:3, :3])]
        self.record_errors(ctx, self.error_key, SIDES, errors)
        names = [n for side in SIDES for n in _xyz(f"{side}_p") + _quat_names(f"{side}_")]
        ctx.runner.recorder.series("ee_desired", names, np.concatenate(desired))
        ctx.runner.recorder.series("ee_actual", names, np.concatenate(actual))

    def case_checks(self, arrays: dict[str, np.ndarray]) -> list[Check]:
        return self.convergence(arrays, self.error_key, SIDES)

    def case_plots(self, arrays: dict[str, np.ndarray], plot_dir: Path) -> list[Path]:
        t = arrays["t"]
        paths = [plots.component_panels(
            plot_dir / "ee_errors.png", t,
            self.error_panels(arrays, self.error_key, SIDES, ("left EE", "right EE")),
            title="Uncoordinated motion: end-effector errors (simulated; seed Fig. 18)")]
        d, a = arrays["ee_desired"], arrays["ee_actual"]
        panels = _pose_panels(d, a, [f"{side} EE" for side in SIDES])
        paths.append(plots.desired_vs_actual(
            plot_dir / "ee_desired_vs_actual.png", t, panels,
            title="Uncoordinated motion: desired (dashed) vs simulated end-effector poses"))
        return paths


class CoordinatedCase(_PoseCase):
    """Seed §3.1.2.2, second simulation: absolute/relative motion with α = 0.5 (Fig. 20)."""

    title = "HQP coordinated motion (seed §3.1.2.2, Fig. 20)"
    error_figure = "Fig. 20"
    labels = ("absolute", "relative")
    error_key = "coordinated_error"

    def controller(self) -> Any:
        from control.hqp import Level
        from control.tasks import Coordinated

        task = Coordinated("coordinated", alpha=self.cfg.alpha, gain=self.control_cfg.gains.task)
        return self.hqp([self.limit_level(),
                         Level([task], name="coordinated", damping=self.damping())])

    def start(self) -> None:
        super().start()
        self.frames0 = absolute_relative(self.pose0["left"], self.pose0["right"], self.cfg.alpha)

    def targets(self, t: float, r_l: np.ndarray) -> tuple:
        """(p_a, R_a, twist_a, p_rel, R_rel, twist_rel) at time t; twists in the world frame.

        ``r_l`` (the controller's left TCP rotation) maps the relative angular rate, defined in
        the left TCP frame, to the world.
        """
        s, sd = ramp(t, self.cfg.ramp_s)
        p_a0, r_a0, p_rel0, r_rel0 = self.frames0
        dpa = np.asarray(self.cfg.delta_p_abs_m)
        dpr, rpy = np.asarray(self.cfg.relative.delta_p_m), np.asarray(self.cfg.relative.rpy_rad)
        r_rel = r_rel0 @ rpy_to_matrix(s * rpy)
        omega_rel = np.zeros(3)
        if sd > 0:
            h = 1e-4
            s2, _ = ramp(t + h, self.cfg.ramp_s)
            # relative rate in the left frame, rotated to the world like the task's error
            omega_rel = r_l @ _world_rate(r_rel, r_rel0 @ rpy_to_matrix(s2 * rpy), h)
        return (p_a0 + s * dpa, r_a0, np.r_[sd * dpa, 0.0, 0.0, 0.0],
                p_rel0 + s * dpr, r_rel, np.r_[sd * dpr, omega_rel])

    def on_tick(self, ctx: TickContext) -> None:
        r_l_d = self.model.frame_pose(self.model.tcp_frame("left"), ctx.q_d)[:3, :3]
        p_a_d, r_a_d, tw_a, p_rel_d, r_rel_d, tw_rel = self.targets(ctx.t, r_l_d)
        ctx.params.update({
            "coordinated.alpha": self.cfg.alpha,
            "coordinated.abs_position": p_a_d, "coordinated.abs_quaternion": matrix_to_quat(r_a_d),
            "coordinated.abs_twist": tw_a,
            "coordinated.rel_position": p_rel_d,
            "coordinated.rel_quaternion": matrix_to_quat(r_rel_d), "coordinated.rel_twist": tw_rel,
        })
        pose_l, pose_r = self.tcp_pose("left"), self.tcp_pose("right")
        p_a, r_a, p_rel, r_rel = absolute_relative(pose_l, pose_r, self.cfg.alpha)
        errors = [p_a_d - p_a, rotation_error(r_a_d, r_a), p_rel_d - p_rel,
                  pose_l[:3, :3] @ quat_error(matrix_to_quat(r_rel_d), matrix_to_quat(r_rel))]
        self.record_errors(ctx, self.error_key, self.labels, errors)
        names = _xyz("abs_p") + _quat_names("abs_") + _xyz("rel_p") + _quat_names("rel_")
        rec = ctx.runner.recorder
        rec.series("coordinated_desired", names, np.concatenate(
            [p_a_d, matrix_to_quat(r_a_d), p_rel_d, matrix_to_quat(r_rel_d)]))
        rec.series("coordinated_actual", names, np.concatenate(
            [p_a, matrix_to_quat(r_a), p_rel, matrix_to_quat(r_rel)]))

    def case_checks(self, arrays: dict[str, np.ndarray]) -> list[Check]:
        return self.convergence(arrays, self.error_key, self.labels)

    def case_plots(self, arrays: dict[str, np.ndarray], plot_dir: Path) -> list[Path]:
        t = arrays["t"]
        paths = [plots.component_panels(
            plot_dir / "coordinated_errors.png", t,
            self.error_panels(arrays, self.error_key, self.labels,
                              ("absolute frame", "relative frame")),
            title=f"Coordinated motion (α = {self.cfg.alpha:g}): absolute and relative errors "
                  f"(simulated; seed {self.error_figure})")]
        d, a = arrays["coordinated_desired"], arrays["coordinated_actual"]
        panels = _pose_panels(d, a, list(self.labels))
        paths.append(plots.desired_vs_actual(
            plot_dir / "coordinated_desired_vs_actual.png", t, panels,
            title="Coordinated motion: desired (dashed) vs simulated absolute/relative poses"))
        return paths


class MovoTrayCase(CoordinatedCase):
    """Seed §3.1.1 (Figs. 10–11): MOVO carries a 40 cm tray, Set-Based CLIK.

    Hierarchy: (1) set-based limits of joints 2, 4, 6 of both arms (+ velocity scaling),
    (2) six set-based walls forming a box around each arm base frame, (3) the coordinated task
    towards an absolute pose behind the start, turned about a world axis; relative pose held.
    """

    title = "Set-Based CLIK on MOVO, dual-arm tray (seed §3.1.1, Fig. 11)"
    error_figure = "Fig. 11a–b"
    AXES = "xyz"

    # -- start pose: the hands hold the tray -----------------------------------------------------
    def initial_q(self) -> np.ndarray:
        q = super().initial_q()
        if self.cfg.start_solve_s <= 0.0:
            return q
        return self._solve_tray_grip(q)

    def _solve_tray_grip(self, q: np.ndarray) -> np.ndarray:
        """Kinematic solve before t = 0 (no physics): hands ``tray_length_m`` apart, base locked."""
        from control.hqp import Level
        from control.tasks import Coordinated, DofSwitch, coordinated_targets

        model, alpha = self.model, self.cfg.alpha
        lock = DofSwitch("start_lock", locked=("base",))
        task = Coordinated("start_grip", alpha=alpha, gain=self.control_cfg.gains.task)
        self.hqp([Level([lock]), self.limit_level(), Level([task], damping=self.damping())])
        solver = self.hqp_controller
        pose_l = model.frame_pose(model.tcp_frame("left"), q)
        pose_r = model.frame_pose(model.tcp_frame("right"), q)
        params = coordinated_targets("start_grip", pose_l, pose_r, alpha)
        p_rel = params["start_grip.rel_position"]
        params["start_grip.rel_position"] = p_rel / np.linalg.norm(p_rel) * self.cfg.tray_length_m
        params["start_lock.lock_base"] = 1.0
        solver.set_params(params)
        dt = self.control_cfg.dt
        for _ in range(int(round(self.cfg.start_solve_s / dt))):
            res = solver.step(q)
            q = model.integrate(q, res.zeta, dt)
        self.activity.clear()
        return q

    def limit_level(self) -> Any:
        from control.hqp import Level
        from control.tasks import JointPositionLimits, JointVelocityLimits

        return Level([JointPositionLimits(gain=self.control_cfg.gains.joint_limit, margin=0.0),
                      JointVelocityLimits()], name="limits")

    # -- the box ---------------------------------------------------------------------------------
    def box(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) corners of the box in the arm's mount frame [m] (left mirrored in x)."""
        lo, hi = np.asarray(self.cfg.box_lower_m, float), np.asarray(self.cfg.box_upper_m, float)
        if side == "left":
            lo, hi = np.array([-hi[0], lo[1], lo[2]]), np.array([-lo[0], hi[1], hi[2]])
        return lo, hi

    @staticmethod
    def wall_plane(axis: int, value: float, inside_positive: bool) -> tuple[list, np.ndarray]:
        """Three points of the plane {x_axis = value} ordered so the normal points inside."""
        e = np.eye(3)
        p1 = e[axis] * value
        u, v = e[(axis + 1) % 3], e[(axis + 2) % 3]  # u × v = +e[axis]
        if inside_positive:
            pts = [p1, p1 + u, p1 + v]
        else:
            pts = [p1, p1 + v, p1 + u]
        normal = e[axis] * (1.0 if inside_positive else -1.0)
        return [list(map(float, x)) for x in pts], normal

    def controller(self) -> Any:
        from control.clik import SetBasedClik, Thresholds
        from control.hqp import Hierarchy, Level
        from control.tasks import (
            Coordinated,
            JointPositionLimits,
            JointVelocityLimits,
            Point,
            VirtualWall,
        )

        cfg, model, gains = self.cfg, self.model, self.control_cfg.gains
        self.limit_names = [f"arm_{side}_{j}_joint" for side in SIDES for j in cfg.limit_joints]
        limits = JointPositionLimits("joint_limits", joints=self.limit_names,
                                     gain=gains.joint_limit)
        point_frames = {"tcp": model.tcp_frame, "wrist": model.wrist_frame,
                        "elbow": model.elbow_frame}
        walls, wall_specs, self.wall_rows = [], [], []
        for side in SIDES:
            lo, hi = self.box(side)
            mount = model.mount_frame(side)
            points = {k: Point(point_frames[k](side)) for k in cfg.wall_points}
            for axis in range(3):
                for bound, inside_pos, tag in ((lo[axis], True, "min"), (hi[axis], False, "max")):
                    name = f"wall_{side}_{self.AXES[axis]}{tag}"
                    plane, normal = self.wall_plane(axis, float(bound), inside_pos)
                    walls.append(VirtualWall(name, plane, list(points.values()), frame=mount,
                                             d_min=0.0, gain=gains.wall))
                    wall_specs.append(WallSpec(name, mount, tuple(plane[0]), tuple(normal),
                                               points, 0.0))
                    self.wall_rows += [f"{name}:{k}" for k in points]
        coordinated = Coordinated("coordinated", alpha=cfg.alpha, gain=gains.task)
        hierarchy = Hierarchy([Level([limits, JointVelocityLimits()], name="joint_limits"),
                               Level(walls, name="walls"),
                               Level([coordinated], name="coordinated")])
        joint_th = Thresholds(cfg.joint_limit_safety_margin_rad,
                              cfg.joint_limit_activation_margin_rad)
        wall_th = Thresholds(cfg.wall_safety_margin_m, cfg.wall_activation_margin_m)
        thresholds = {"joint_limits": joint_th, **{w.name: wall_th for w in walls}}
        damping = self.control_cfg.damping
        clik = SetBasedClik(model, hierarchy, dt=self.control_cfg.dt, thresholds=thresholds,
                            set_gain=cfg.set_gain, epsilon=damping.epsilon,
                            lambda_max=damping.lambda_max)
        self.clik = clik
        self.safety = SafetySpec(walls=tuple(wall_specs))
        self.set_names = [f"limit:{j}" for j in self.limit_names] + self.wall_rows
        n_points = len(cfg.wall_points)

        def controller(q_d: np.ndarray, ctx: TickContext) -> ControlStep:
            res = clik.step(q_d, ctx.params)
            active = np.zeros(len(self.set_names))
            for task, rows in res.active_rows.items():
                self.activity[task] = self.activity.get(task, 0) + 1
                for r in rows:
                    if task == "joint_limits":
                        active[int(r)] = 1.0
                    else:
                        w = [i for i, n in enumerate(self.wall_rows) if n.startswith(task + ":")]
                        active[len(self.limit_names) + w[int(r) % n_points]] = 1.0
            ctx.runner.recorder.series("set_active", self.set_names, active)
            names = [n for n, a in zip(self.set_names, active) if a]
            return ControlStep(res.zeta, res.ok, res.status, res.solve_time_s,
                               list(res.level_slack_norms), active=names)

        return controller

    def targets(self, t: float, r_l: np.ndarray) -> tuple:
        """Constant (or ramped) absolute target behind the start, turned; relative pose held."""
        from control.spatial import axis_angle_matrix

        cfg = self.cfg
        s, sd = ramp(t, cfg.ramp_s)
        p_a0, r_a0, p_rel0, r_rel0 = self.frames0
        yaw0 = self.q0[self.model.q_index("base_yaw")]
        c, si = np.cos(yaw0), np.sin(yaw0)
        offset = np.array([[c, -si, 0.0], [si, c, 0.0], [0.0, 0.0, 1.0]]) @ np.asarray(
            cfg.target_offset_m)
        axis = np.eye(3)[self.AXES.index(cfg.target_rotation_axis)]
        angle = np.deg2rad(cfg.target_rotation_deg)
        r_a = axis_angle_matrix(axis, s * angle) @ r_a0
        omega = axis * angle * sd
        return (p_a0 + s * offset, r_a, np.r_[sd * offset, omega], p_rel0, r_rel0, np.zeros(6))

    def on_tick(self, ctx: TickContext) -> None:
        super().on_tick(ctx)
        rows = []
        for side in SIDES:
            mount = self.sim.link_pose(self.model.mount_frame(side))
            tcp = self.tcp_pose(side)
            rows.append(mount[:3, :3].T @ (tcp[:3, 3] - mount[:3, 3]))
        ctx.runner.recorder.series("tcp_in_mount", _xyz("left_") + _xyz("right_"),
                                   np.concatenate(rows))

    def case_summary(self, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
        out = super().case_summary(arrays)
        act = arrays["set_active"] > 0.5
        out["set_based_tasks_that_became_active"] = {
            n: {"active_ticks": int(act[:, i].sum()),
                "first_active_s": float(arrays["t"][np.argmax(act[:, i])])}
            for i, n in enumerate(arrays["set_active_names"]) if act[:, i].any()}
        out["start_tray_length_m"] = float(np.linalg.norm(self.frames0[2]))
        return out

    def notes(self, summary: dict[str, Any]) -> str:
        active = ", ".join(summary["set_based_tasks_that_became_active"]) or "none"
        return f"set-based tasks that became active: {active}"

    def case_checks(self, arrays: dict[str, np.ndarray]) -> list[Check]:
        out = super().case_checks(arrays)
        # the physical sets of the set-based tasks, measured on the simulated robot
        margin = arrays["joint_margin"]
        names = list(arrays["joint_margin_names"])
        idx = [names.index(n) for n in self.limit_names]
        out.append(check_at_least("set_joint_limits_2_4_6", float(np.min(margin[:, idx])),
                                  0.0 - self.cfg.tolerances.joint_limit_rad, "rad",
                                  "smallest margin of the limited joints to their URDF limits"))
        return out

    def case_plots(self, arrays: dict[str, np.ndarray], plot_dir: Path) -> list[Path]:
        paths = super().case_plots(arrays, plot_dir)
        t, cfg = arrays["t"], self.cfg
        for b, side in enumerate(SIDES):
            lo, hi = self.box(side)
            paths.append(plots.box_panels(
                plot_dir / f"box_{side}.png", t, arrays["tcp_in_mount"][:, 3 * b:3 * b + 3],
                lo, hi, frame=f"{side} arm base frame", safety_margin=cfg.wall_safety_margin_m,
                title=f"{side} end-effector in its arm base frame and the virtual box walls "
                      "(simulated; seed Fig. 11)"))
        model = self.model
        idx = [model.q_index(n) for n in self.limit_names]
        margin = cfg.joint_limit_safety_margin_rad
        paths.append(plots.joint_panels(
            plot_dir / "limited_joints.png", t, arrays["q"][:, idx], self.limit_names,
            model.q_lower[idx], model.q_upper[idx], reference=None, safety_margin=margin,
            title=f"Joints 2, 4, 6 (simulated), URDF limits and safety thresholds {margin:g} rad "
                  "inside (seed Fig. 11e–f)", unit="rad"))
        paths.append(plots.active_tasks(
            plot_dir / "set_based_active.png", t, arrays["set_active"] > 0.5,
            list(arrays["set_active_names"]), title="Set-based tasks active over time"))
        return paths


class SwivelCase(ValidationCase):
    """Seed §3.1.2.3: EE poses held, swivel angles follow a quintic reference (Fig. 22)."""

    title = "HQP swivel-angle task (seed §3.1.2.3, Fig. 22)"

    def controller(self) -> Any:
        from control.hqp import Level
        from control.tasks import Swivel, Uncoordinated

        gains = self.control_cfg.gains
        hold = Uncoordinated("hold", gain=gains.task)
        swivels = [Swivel(f"swivel_{side}", side, gain=gains.swivel) for side in SIDES]
        self.swivel_tasks = swivels
        return self.hqp([self.limit_level(), Level([hold], name="hold", damping=self.damping()),
                         Level(swivels, name="swivel")])

    def measured_psi(self, side: str) -> float:
        pts = [self.sim.link_pose(f)[:3, 3] for f in self.swivel_tasks[SIDES.index(side)]
               .points(self.model)]
        return swivel_angle(*pts)

    def start(self) -> None:
        from control.tasks import uncoordinated_targets

        self.pose0 = {side: self.tcp_pose(side) for side in SIDES}
        self.psi0 = {side: self.measured_psi(side) for side in SIDES}
        self.hold_params = uncoordinated_targets("hold", self.pose0["left"], self.pose0["right"])

    def on_tick(self, ctx: TickContext) -> None:
        cfg = self.cfg
        s, sd = ramp(ctx.t, cfg.ramp_s)
        ctx.params.update(self.hold_params)
        psi_d, psi, drift, rot = [], [], [], []
        for side in SIDES:
            delta = getattr(cfg, f"delta_psi_{side}_rad")
            target = self.psi0[side] + s * delta
            ctx.params[f"swivel_{side}.psi"] = target
            ctx.params[f"swivel_{side}.psi_dot"] = sd * delta
            psi_d.append(target)
            psi.append(self.measured_psi(side))
            pose, pose0 = self.tcp_pose(side), self.pose0[side]
            drift.append(np.linalg.norm(pose[:3, 3] - pose0[:3, 3]))
            rot.append(np.linalg.norm(rotation_error(pose0[:3, :3], pose[:3, :3])))
        rec = ctx.runner.recorder
        rec.series("swivel_desired", list(SIDES), psi_d)
        rec.series("swivel_actual", list(SIDES), psi)
        rec.series("swivel_error", list(SIDES),
                   [wrap_angle(a - b) for a, b in zip(psi_d, psi)])
        rec.series("ee_position_drift", list(SIDES), drift)
        rec.series("ee_orientation_drift", list(SIDES), rot)

    def case_checks(self, arrays: dict[str, np.ndarray]) -> list[Check]:
        tol, t = self.cfg.tolerances, arrays["t"]
        out = []
        for i, side in enumerate(SIDES):
            out.append(convergence_check(f"{side}_swivel_error", t,
                                         np.abs(arrays["swivel_error"][:, i]),
                                         tol.swivel_error_rad, tol.final_window_s, "rad"))
            out.append(check_at_most(f"{side}_ee_position_drift",
                                     float(np.max(arrays["ee_position_drift"][:, i])),
                                     self.cfg.max_ee_drift_m, "m",
                                     "largest EE displacement over the run (simulated)"))
            out.append(check_at_most(f"{side}_ee_orientation_drift",
                                     float(np.max(arrays["ee_orientation_drift"][:, i])),
                                     self.cfg.max_ee_rotation_drift, "-",
                                     "largest EE quaternion error over the run (simulated)"))
        return out

    def case_summary(self, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
        out = super().case_summary(arrays)
        out["psi_start_rad"] = dict(self.psi0)
        out["psi_end_rad"] = dict(zip(SIDES, arrays["swivel_actual"][-1].tolist()))
        return out

    def case_plots(self, arrays: dict[str, np.ndarray], plot_dir: Path) -> list[Path]:
        t = arrays["t"]
        e = arrays["swivel_error"]
        paths = [plots.component_panels(
            plot_dir / "swivel_errors.png", t,
            [(f"{side} arm: swivel-angle error ψ_d − ψ", ["error"], e[:, [i]], "rad")
             for i, side in enumerate(SIDES)],
            title="Swivel-angle errors (simulated; seed Fig. 22)")]
        paths.append(plots.desired_vs_actual(
            plot_dir / "swivel_desired_vs_actual.png", t,
            [(f"{side} arm swivel angle", ["ψ"], arrays["swivel_desired"][:, [i]],
              arrays["swivel_actual"][:, [i]], "rad") for i, side in enumerate(SIDES)],
            title="Swivel angles: desired (dashed) vs simulated"))
        paths.append(plots.component_panels(
            plot_dir / "ee_drift.png", t,
            [("EE position drift ‖p − p₀‖", list(SIDES), arrays["ee_position_drift"], "m"),
             ("EE orientation drift ‖e_O‖", list(SIDES), arrays["ee_orientation_drift"], "-")],
            title="End-effectors held still during the internal motion (simulated)"))
        return paths


def _point_kind(spec: Any) -> str:
    """Seed name of an arm point (joint 6, mid 6–8, joint 8, EE) or a partner (mid 3–4, ...)."""
    from control.tasks import Midpoint, Point, SegmentPoint

    if isinstance(spec, SegmentPoint):
        return spec.label
    if isinstance(spec, Midpoint):
        ka, kb = _point_kind(spec.a), _point_kind(spec.b)
        return f"mid {ka.split()[-1]}–{kb.split()[-1]}"
    if isinstance(spec, Point):
        name = spec.frame
        if name.endswith("_tcp_link"):
            return "EE"
        parts = name.split("_")
        if len(parts) >= 4 and parts[0] == "arm" and parts[2].isdigit():
            return f"joint {int(parts[2]) + 2}"  # seed numbering: torso lift, yaw = 1, 2 (A.5)
        return name
    return str(spec)


def _side(spec: Any) -> str:
    label = getattr(spec, "label", str(spec))
    return "left" if "_left_" in label else "right" if "_right_" in label else ""


def pair_label(a: Any, b: Any) -> str:
    """Short readable pair name, e.g. ``left EE | head`` or ``left joint 6 | right mid 3–4``."""
    sb = _side(b)
    return f"{_side(a)} {_point_kind(a)} | {(sb + ' ') if sb else ''}{_point_kind(b)}"


def seed_pair_groups(pairs: Sequence[PairSpec]) -> dict[str, list[int]]:
    """The 12 panels a)–n) of the seed's Fig. 16, in its order: each arm point (EE, mid 6–8,
    joint 6, joint 8) against the head and torso, against the other arm's joint 6, joint 8 and EE,
    and against its mid-points 3–4, 4–6 and 6–8 (an arm–arm pair, listed once, is in the panels
    of both its points)."""
    from control.tasks import SegmentPoint

    arm_kinds = ("EE", "mid 6–8", "joint 6", "joint 8")
    partners = ("head and torso", "other arm's joint 6, joint 8, EE",
                "other arm's mid 3–4, 4–6, 6–8")
    panels = [(a, b) for a in arm_kinds for b in partners]
    groups: dict[str, list[int]] = {f"{letter}) {a} vs {b}": [] for letter, (a, b)
                                    in zip("abcdefghilmn", panels)}
    keys = dict(zip(panels, groups))
    for i, pair in enumerate(pairs):
        ka, kb = _point_kind(pair.a), _point_kind(pair.b)
        for own, other, spec in ((ka, kb, pair.b), (kb, ka, pair.a)):
            if own not in arm_kinds:  # a head/torso capsule or a partner mid-point
                continue
            partner = (partners[0] if isinstance(spec, SegmentPoint)
                       else partners[2] if other.startswith("mid") else partners[1])
            if i not in groups[keys[(own, partner)]]:
                groups[keys[(own, partner)]].append(i)
    return {k: v for k, v in groups.items() if v}


# ------------------------------------------------------------------------------------------------
# Running cases
# ------------------------------------------------------------------------------------------------
VALIDATION_CASES: dict[str, type[ValidationCase]] = {
    "safety_tasks_hqp": SafetyTasksCase,
    "uncoordinated_motion": UncoordinatedCase,
    "coordinated_motion": CoordinatedCase,
    "swivel_angle": SwivelCase,
    "movo_tray_clik": MovoTrayCase,
}
"""Case name (= scenario file stem and ``validation.case``) → implementation."""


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


def _pose_panels(desired: np.ndarray, actual: np.ndarray, labels: list[str]) -> list[tuple]:
    """Position and quaternion panels (desired vs actual) of frames packed 7 per row block
    (x, y, z, qx, qy, qz, qw) for :func:`harvest_sim.plots.desired_vs_actual`."""
    panels = []
    for b, lab in enumerate(labels):
        pos, quat = slice(7 * b, 7 * b + 3), slice(7 * b + 3, 7 * b + 7)
        panels.append((f"{lab} position", list("xyz"), desired[:, pos], actual[:, pos], "m"))
        panels.append((f"{lab} quaternion", ["qx", "qy", "qz", "qw"], desired[:, quat],
                       actual[:, quat], "-"))
    return panels
