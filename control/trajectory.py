"""Straight-line Cartesian trajectories with trapezoidal velocity (Ruckig, offline).

One pose-to-pose segment of the harvesting motion (math.md §B.12, seed §3.2): p(t) = p_A +
s(t) u along the unit direction u of the segment, R(t) = R_A Rot(r, ϑ(t)) about the fixed axis r
of R_Aᵀ R_B = Rot(r, ϑ_f). Ruckig gets 2 DoFs, the path length s ∈ [0, L] [m] and the angle
ϑ ∈ [0, ϑ_f] [rad] (math.md §B.12's s(t) and ϑ(t)), so the limits hold for the tool's speed along
its path: ‖ṗ‖ = ṡ <= v_max, ‖ω‖ = ϑ̇ <= ω_max, and likewise the accelerations (per-axis limits
on x, y, z would let a diagonal segment reach √3 v_max). ``max_jerk`` stays infinite, so each
profile is a trapezoid (acceleration in {0, ±a_max}); ``Synchronization.Phase`` makes the two
proportional, s(t)/L = ϑ(t)/ϑ_f, so position and orientation arrive together. The trajectory is
calculated once (``Ruckig(2)`` without a control period). ``intermediate_positions`` is never
set: in the pip (Community) version it would call Ruckig's remote server. Chain segments for
waypoints.

Frames: poses are ``frame_to_world`` for a TCP or for the absolute/relative frames; ``sample``
returns the world position [m], rotation, linear velocity [m/s] and angular velocity [rad/s].
"""

from __future__ import annotations

import math

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

from control.exceptions import TrajectoryError
from control.spatial import log_so3

__all__ = ["CartesianTrajectory"]

_SMALL_ANGLE = 1e-12  # below this [rad] the rotation axis is undefined and ϑ_f = 0
_SMALL_LENGTH = 1e-12  # below this [m] the segment is a pure rotation (L = 0)


class CartesianTrajectory:
    """Pose A → pose B, zero velocity and acceleration at both ends.

    Args:
        pose_a, pose_b: 4×4 ``frame_to_world`` transforms [m].
        max_velocity: the tool's linear speed along the path [m/s] and
            ``max_angular_velocity`` its angular speed [rad/s].
        max_acceleration: linear [m/s²] and ``max_angular_acceleration`` [rad/s²], along the
            path and about the rotation axis.

    Raises:
        TrajectoryError: invalid limits or poses, or when Ruckig rejects the input.
    """

    def __init__(
        self,
        pose_a,
        pose_b,
        max_velocity: float,
        max_acceleration: float,
        max_angular_velocity: float,
        max_angular_acceleration: float,
    ) -> None:
        self.pose_a = self._pose(pose_a, "pose_a")
        self.pose_b = self._pose(pose_b, "pose_b")
        limits = (max_velocity, max_acceleration, max_angular_velocity, max_angular_acceleration)
        if not all(np.isfinite(v) and v > 0 for v in limits):
            raise TrajectoryError(
                f"velocity/acceleration limits must be finite and > 0, got {limits}"
            )
        r_a, r_b = self.pose_a[:3, :3], self.pose_b[:3, :3]
        rotvec = log_so3(r_a.T @ r_b)
        angle = float(np.linalg.norm(rotvec))
        # axis r in the A frame; any axis when there is no rotation
        self.axis = rotvec / angle if angle > _SMALL_ANGLE else np.array([0.0, 0.0, 1.0])
        self.angle = angle if angle > _SMALL_ANGLE else 0.0
        line = self.pose_b[:3, 3] - self.pose_a[:3, 3]
        length = float(np.linalg.norm(line))
        #: straight-line length L [m] and unit direction u (any unit vector when L = 0)
        self.length = length if length > _SMALL_LENGTH else 0.0
        self.direction = line / length if self.length else np.array([1.0, 0.0, 0.0])
        inp = InputParameter(2)
        inp.current_position = [0.0, 0.0]
        inp.current_velocity = [0.0, 0.0]
        inp.current_acceleration = [0.0, 0.0]
        inp.target_position = [self.length, self.angle]
        inp.target_velocity = [0.0, 0.0]
        inp.target_acceleration = [0.0, 0.0]
        inp.max_velocity = [max_velocity, max_angular_velocity]
        inp.max_acceleration = [max_acceleration, max_angular_acceleration]
        inp.synchronization = Synchronization.Phase
        self._traj = Trajectory(2)
        try:
            result = Ruckig(2).calculate(inp, self._traj)
        except RuntimeError as e:  # Ruckig raises on invalid input in Python
            raise TrajectoryError(f"Ruckig rejected the trajectory: {e}") from e
        if result not in (Result.Working, Result.Finished):
            raise TrajectoryError(f"Ruckig could not calculate the trajectory: {result}")
        self.limits = np.array(limits, dtype=float)
        # sample() is called every control tick: the rotation's constant parts, once
        k = self.axis
        self._skew = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        self._skew2 = self._skew @ self._skew
        self._axis_world = r_a @ self.axis
        self._eye3 = np.eye(3)
        self._duration = float(self._traj.duration)

    @staticmethod
    def _pose(pose, what: str) -> np.ndarray:
        arr = np.asarray(pose, dtype=float)
        if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
            raise TrajectoryError(f"{what} must be a finite 4x4 transform, got shape {arr.shape}")
        rot = arr[:3, :3]
        if np.abs(rot.T @ rot - np.eye(3)).max() > 1e-6:
            raise TrajectoryError(f"{what}: the rotation part is not orthonormal")
        return arr

    @property
    def duration(self) -> float:
        """Total time [s]."""
        return self._duration

    def sample_path(self, t: float):
        """Ruckig's (position, velocity, acceleration) of the 2 DoFs (s [m], ϑ [rad]) at ``t``
        [s] (clamped)."""
        t = min(max(float(t), 0.0), self._duration)
        pos, vel, acc = self._traj.at_time(t)
        return np.asarray(pos), np.asarray(vel), np.asarray(acc)

    def sample_dofs(self, t: float):
        """(position, velocity, acceleration) of (x, y, z [m], ϑ [rad]) at ``t`` [s] (clamped)."""
        pos, vel, acc = self.sample_path(t)
        u = self.direction
        return (np.append(self.pose_a[:3, 3] + pos[0] * u, pos[1]), np.append(vel[0] * u, vel[1]),
                np.append(acc[0] * u, acc[1]))

    def sample(self, t: float):
        """``(p, R, v, ω)`` at time ``t`` [s]: world position, rotation, twist (t clamped)."""
        # called every control tick: Ruckig's lists straight to floats, no (4,) stacking
        (s, angle), (s_dot, angle_dot), _ = self._traj.at_time(min(max(float(t), 0.0),
                                                                   self._duration))
        u = self.direction
        # Rodrigues about the fixed axis (axis_angle_matrix without its checks)
        turn = self._eye3 + math.sin(angle) * self._skew + (1.0 - math.cos(angle)) * self._skew2
        rot = self.pose_a[:3, :3] @ turn
        return self.pose_a[:3, 3] + s * u, rot, s_dot * u, angle_dot * self._axis_world
