"""Driving the unicycle base along the row (robot side): a path follower outside the HQP.

The seed leaves the base's route to the navigation stack (§2.3.1.1) and switches DoFs by
context (§1.3). Here the navigation stack is a pure-pursuit path follower (R. C. Coulter,
"Implementation of the Pure Pursuit Path Tracking Algorithm", CMU-RI-TR-92-01, 1992: steer on
the arc through a look-ahead point L_d ahead on the path, curvature κ = 2 sin α / L_d, ω = v κ)
with turns on the spot at the ends of a leg (a unicycle cannot move sideways, and the robot
faces the vine while it picks). Its (v, ω) reaches the HQP through :class:`BaseCommand`, a
bound on the base's ζ entries in the top (limits) level: while driving the DoF switch unlocks
the base (``dof_switch.lock_base`` = 0) and the command sets it; while picking the base is
locked as in every station harvest. The torso and arms hold the transport posture (the ready
pose, the crate inside the deck wall) in the operational level, with the safety levels on.

Senses: the base pose is the robot's odometry (its planar base encoders), never the world.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import casadi as ca
import numpy as np

from control.spatial import wrap_angle
from control.tasks.base import Bounds, BuildContext, Task, TaskOutput
from harvest_sim.harvest.controller import HarvestController

#: Base ζ names of a unicycle.
UNICYCLE = ("base_v", "base_omega")


class BaseCommand(Task):
    """``ζ_base = velocity`` as bounds (parameter ``velocity``, default 0: the base still).

    Put in the top level with the DoF switch: locked, both bound the base to 0; unlocked, the
    command alone sets it. The caller keeps the command inside the base's velocity limits."""

    def _build(self, ctx: BuildContext) -> TaskOutput:
        model = ctx.require_model(self)
        idx = [i for i, n in enumerate(model.zeta_names) if n.startswith("base_")]
        v = self.param(ctx, "velocity", len(idx), 0.0)
        return TaskOutput([Bounds(idx, ca.vertcat(v), ca.vertcat(v))])


class RowController(HarvestController):
    """The harvest controller with the base command in its limits level (see the module
    docstring); everything else as :class:`HarvestController`."""

    def extra_limit_tasks(self) -> list:
        return [BaseCommand("base_command")]


def drive_params(v: float, omega: float) -> dict[str, np.ndarray | float]:
    """ControlInput.extra while driving: the base unlocked, commanded (v, ω)."""
    return {"dof_switch.lock_base": 0.0, "base_command.velocity": np.array([v, omega], float)}


def parked_params() -> dict[str, np.ndarray | float]:
    """ControlInput.extra while picking: the base locked."""
    return {"dof_switch.lock_base": 1.0, "base_command.velocity": np.zeros(2)}


class PurePursuit:
    """Pure pursuit on a polyline (Coulter 1992) with a trapezoidal speed profile to a stop.

    Args:
        path: (x, y) points [m] (the robot's route, world frame of its odometry).
        lookahead_m: L_d [m]; speed_mps, accel_mps2: cruise speed and ramp;
        omega_max: the largest yaw rate [rad/s].
    """

    def __init__(self, path: Sequence[Sequence[float]], lookahead_m: float, speed_mps: float,
                 accel_mps2: float, omega_max: float) -> None:
        self.path = np.asarray(path, float).reshape(-1, 2)
        seg = np.diff(self.path, axis=0)
        self.seg_len = np.linalg.norm(seg, axis=1)
        self.cum = np.r_[0.0, np.cumsum(self.seg_len)]
        self.length = float(self.cum[-1])
        self.lookahead, self.v_max, self.a_max = float(lookahead_m), float(speed_mps), \
            float(accel_mps2)
        self.omega_max = float(omega_max)
        self.v = 0.0

    def point_at(self, s: float) -> np.ndarray:
        """The path point at arc length ``s`` [m] (clipped to the path)."""
        s = float(np.clip(s, 0.0, self.length))
        k = int(np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, len(self.seg_len) - 1))
        f = 0.0 if self.seg_len[k] == 0 else (s - self.cum[k]) / self.seg_len[k]
        return self.path[k] + f * (self.path[k + 1] - self.path[k])

    def heading_at(self, s: float) -> float:
        """The path's direction at arc length ``s`` [rad]."""
        k = int(np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, len(self.seg_len) - 1))
        d = self.path[k + 1] - self.path[k]
        return math.atan2(d[1], d[0])

    def project(self, xy: np.ndarray) -> float:
        """Arc length of the path point nearest to ``xy`` [m]."""
        best, best_s = math.inf, 0.0
        for k in range(len(self.seg_len)):
            a, b = self.path[k], self.path[k + 1]
            n2 = self.seg_len[k] ** 2
            f = 0.0 if n2 == 0 else float(np.clip(np.dot(xy - a, b - a) / n2, 0.0, 1.0))
            d = float(np.linalg.norm(a + f * (b - a) - xy))
            if d < best:
                best, best_s = d, float(self.cum[k] + f * self.seg_len[k])
        return best_s

    def command(self, pose: Sequence[float], s_stop: float, dt: float) -> tuple[float, float,
                                                                                   float]:
        """(v, ω, distance left along the path) from the base ``pose`` (x, y, yaw) towards
        the stop at arc length ``s_stop``."""
        xy, yaw = np.asarray(pose[:2], float), float(pose[2])
        s = self.project(xy)
        left = s_stop - s
        # the speed ramps up at a_max and down so that it reaches 0 at the stop
        v_brake = math.sqrt(max(2.0 * self.a_max * max(left, 0.0), 0.0))
        v = min(self.v_max, v_brake, self.v + self.a_max * dt)
        v = max(v, 0.0)
        goal = self.point_at(min(s + self.lookahead, s_stop))
        d = goal - xy
        dist = float(np.linalg.norm(d))
        alpha = wrap_angle(math.atan2(d[1], d[0]) - yaw) if dist > 1e-6 else 0.0
        kappa = 2.0 * math.sin(alpha) / max(dist, 1e-3)
        omega = float(np.clip(v * kappa, -self.omega_max, self.omega_max))
        self.v = v
        return v, omega, left


def turn_rate(error: float, omega_prev: float, omega_max: float, accel: float, dt: float) -> float:
    """Yaw rate turning on the spot by ``error`` [rad]: a trapezoid that stops at the goal."""
    brake = math.sqrt(2.0 * accel * abs(error))
    w = min(omega_max, brake, abs(omega_prev) + accel * dt)
    return math.copysign(w, error)
