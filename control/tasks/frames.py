"""Cartesian pose tasks: one TCP, both TCPs (uncoordinated), absolute/relative (coordinated).

math.md §B.3 (uncoordinated, quaternion error with sign fix; Siciliano et al. 2009 §3.7.3) and
§B.4 (coordinated: Chiacchio, Chiaverini, Siciliano 1996; α-weighted absolute frame of the
extended cooperative task space, Park & Lee 2015, as written in Almeida & Karayiannidis 2019):

    p_a = α p_l + (1 − α) p_r,  R_a = R_l Rot(k_rel, (1 − α) θ_rel),
    p_rel = p_r − p_l,          R_rel = R_lᵀ R_r,
    J_c = [α J_l + (1 − α) J_r; J_r − J_l].

α = 1 → the left tool, 0.5 → the mid-frame, 0 → the right tool. Every Jacobian is world-aligned,
linear rows first. Rows: J ζ = twist_d + K e, e = [p_d − p; e_O]. Quaternions are [x, y, z, w].

Switching online between uncoordinated and coordinated motion: put both tasks at the same level,
enable one (parameter ``<name>.enabled``), and before enabling the other set its targets with
:func:`coordinated_targets` / :func:`uncoordinated_targets`, which map the desired poses and
twists exactly (twists through the invertible map of Eq. 5), so ζ changes only by what the error
asks for (orientation errors agree to first order).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from control.exceptions import TaskDefinitionError
from control.spatial import (
    _mat3,
    _matrix_to_quat_scalars,
    matrix_to_quat,
    matrix_to_quat_expr,
    quat_error_expr,
    quat_multiply_expr,
    quat_to_matrix,
)
from control.tasks.base import BuildContext, Equality, Task, TaskOutput

__all__ = [
    "Coordinated",
    "PoseTask",
    "TargetCache",
    "Uncoordinated",
    "absolute_relative",
    "coordinated_targets",
    "uncoordinated_targets",
]

DEFAULT_POSE_GAIN = 5.0  # K [1/s]; project's choice (seed-scenarios.md suggestion)
_IDENTITY_QUAT = (0.0, 0.0, 0.0, 1.0)


def _slerp_identity_expr(quat, frac):
    """Q^frac of a unit quaternion (w >= 0) as a CasADi expression: rotation by frac·θ."""
    vec, w = quat[0:3], quat[3]
    nv = ca.norm_2(vec)
    half = ca.atan2(nv, w)
    safe = ca.if_else(nv > 1e-12, nv, 1.0)
    scale = ca.if_else(nv > 1e-12, ca.sin(frac * half) / safe, frac)
    return ca.vertcat(scale * vec, ca.cos(frac * half))


def absolute_relative(pose_l: np.ndarray, pose_r: np.ndarray, alpha: float):
    """Numeric absolute/relative frames (math.md §B.4) from two 4×4 tool-to-world poses.

    Returns ``(p_a, R_a, p_rel, R_rel)``: absolute position/rotation in world, relative position
    p_r − p_l in world, relative rotation R_lᵀ R_r (right tool in the left tool frame).
    """
    return _absolute_relative(pose_l, pose_r, alpha)[:4]


def _absolute_relative(pose_l: np.ndarray, pose_r: np.ndarray, alpha: float):
    """:func:`absolute_relative` and the quaternion of R_rel it forms on the way (floats)."""
    if not 0.0 <= alpha <= 1.0:
        raise TaskDefinitionError(f"alpha must be in [0, 1], got {alpha}")
    pl, rl = pose_l[:3, 3], pose_l[:3, :3]
    pr, rr = pose_r[:3, 3], pose_r[:3, :3]
    r_rel = rl.T @ rr
    q_rel = _matrix_to_quat_scalars(r_rel)
    x, y, z, w = q_rel
    nv = math.sqrt(x * x + y * y + z * z)
    half = math.atan2(nv, w)
    scale = math.sin((1 - alpha) * half) / nv if nv > 1e-12 else (1 - alpha)
    r_a = rl @ quat_to_matrix((scale * x, scale * y, scale * z, math.cos((1 - alpha) * half)))
    return alpha * pl + (1 - alpha) * pr, r_a, pr - pl, r_rel, q_rel


def coordinated_targets(name: str, pose_l, pose_r, alpha: float, twist_l=None, twist_r=None):
    """Parameters of :class:`Coordinated` ``name`` equivalent to TCP targets ``pose_l``/``pose_r``.

    Twists [v; ω] (world) are mapped with Eq. 5: absolute α t_l + (1 − α) t_r, relative t_r − t_l.
    """
    tl = np.zeros(6) if twist_l is None else np.asarray(twist_l, float)
    tr = np.zeros(6) if twist_r is None else np.asarray(twist_r, float)
    p_a, r_a, p_rel, _r_rel, q_rel = _absolute_relative(np.asarray(pose_l), np.asarray(pose_r),
                                                        alpha)
    return {
        f"{name}.alpha": alpha,
        f"{name}.abs_position": p_a,
        f"{name}.abs_quaternion": matrix_to_quat(r_a),
        f"{name}.abs_twist": alpha * tl + (1 - alpha) * tr,
        f"{name}.rel_position": p_rel,
        f"{name}.rel_quaternion": np.array(q_rel),
        f"{name}.rel_twist": tr - tl,
    }


def uncoordinated_targets(name: str, pose_l, pose_r, twist_l=None, twist_r=None):
    """Parameters of :class:`Uncoordinated` ``name`` for TCP targets (4×4) and twists [v; ω]."""
    tl = np.zeros(6) if twist_l is None else np.asarray(twist_l, float)
    tr = np.zeros(6) if twist_r is None else np.asarray(twist_r, float)
    pose_l, pose_r = np.asarray(pose_l), np.asarray(pose_r)
    return {
        f"{name}.left_position": pose_l[:3, 3],
        f"{name}.left_quaternion": matrix_to_quat(pose_l[:3, :3]),
        f"{name}.left_twist": tl,
        f"{name}.right_position": pose_r[:3, 3],
        f"{name}.right_quaternion": matrix_to_quat(pose_r[:3, :3]),
        f"{name}.right_twist": tr,
    }


def _array_key(arr: np.ndarray) -> tuple:
    """The exact identity of an array's value: dtype, shape and every bit."""
    return arr.dtype, arr.shape, arr.tobytes()


class TargetCache:
    """The quaternions and absolute/relative frames of tool target poses, recomputed only when
    a pose changes bit for bit.

    Every tick sets every target parameter, but a held target (the supporting hand, a tool
    waiting for its gripper, a segment's end) is the same pose tick after tick; the numbers
    below are pure functions of the poses, so the last value of each slot is returned while
    its poses' bits are unchanged, a comparison of bytes instead of a conversion. The values
    are exactly what :func:`coordinated_targets` / :func:`uncoordinated_targets` compute, as
    tuples of Python floats.
    """

    def __init__(self) -> None:
        self._last: dict[str, tuple] = {}

    def pose(self, slot: str, pose) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """``(position [m], quaternion [x, y, z, w])`` of the 4×4 ``pose``: ``pose[:3, 3]`` and
        ``matrix_to_quat(pose[:3, :3])``, for cache slot ``slot`` (one entry each, e.g. the
        side)."""
        pose = np.asarray(pose)
        key = _array_key(pose)
        last = self._last.get(slot)
        if last is not None and last[0] == key:
            return last[1]
        rot = _mat3(pose[:3, :3], "rotation")
        value = (tuple(np.asarray(pose[:3, 3], dtype=float).tolist()),
                 _matrix_to_quat_scalars(rot))
        self._last[slot] = (key, value)
        return value

    def coordinated(self, pose_l, pose_r, alpha: float):
        """``(p_a, Q_a, p_rel, Q_rel)`` of :func:`coordinated_targets` for the 4×4 tool target
        poses and α (positions [m] in world, quaternions [x, y, z, w])."""
        pose_l, pose_r = np.asarray(pose_l), np.asarray(pose_r)
        key = (alpha, _array_key(pose_l), _array_key(pose_r))
        last = self._last.get("coordinated")
        if last is not None and last[0] == key:
            return last[1]
        p_a, r_a, p_rel, _r_rel, q_rel = _absolute_relative(pose_l, pose_r, alpha)
        value = (tuple(p_a.tolist()), _matrix_to_quat_scalars(r_a), tuple(p_rel.tolist()), q_rel)
        self._last["coordinated"] = (key, value)
        return value


def _pose_rows(task: Task, ctx: BuildContext, frame: str, prefix: str, gain):
    """(J, b, value) of one frame's pose task with parameters ``<prefix>position`` etc."""
    model = ctx.model
    if frame not in model.frame_names:
        raise TaskDefinitionError(
            f"task {task.name!r}: frame {frame!r} is not a link of {model.name}"
        )
    p_d = task.param(ctx, f"{prefix}position", 3, 0.0)
    q_d = task.param(ctx, f"{prefix}quaternion", 4, _IDENTITY_QUAT)
    twist = task.param(ctx, f"{prefix}twist", 6, 0.0)
    p, rot = ctx.pose(frame)
    quat = matrix_to_quat_expr(rot)
    err = ca.vertcat(p_d - p, quat_error_expr(q_d, quat))
    jac = model.jacobian_expr(frame, ctx.q)
    return jac, twist + gain * err, ca.vertcat(p, quat)


class PoseTask(Task):
    """Pose of one frame (default: a TCP): J ζ = twist_d + K [p_d − p; e_O] (6 rows).

    Parameters ``position`` [m], ``quaternion`` [x, y, z, w], ``twist`` [m/s; rad/s] (world),
    ``gain`` K [1/s] (scalar). Value: [p; Q] (7).
    """

    def __init__(self, name: str, frame: str, gain: float = DEFAULT_POSE_GAIN) -> None:
        super().__init__(name)
        self.frame, self.gain = frame, float(gain)

    def _build(self, ctx: BuildContext) -> TaskOutput:
        ctx.require_model(self)
        gain = self.param(ctx, "gain", 1, self.gain)[0]
        jac, b, value = _pose_rows(self, ctx, self.frame, "", gain)
        return TaskOutput([Equality(jac, b)], value=value, jacobian=jac)


class Uncoordinated(Task):
    """Both TCP poses (seed Eq. 3): 12 rows [left; right]; parameters ``left_position``,
    ``left_quaternion``, ``left_twist``, the same for ``right_``, and ``gain`` K [1/s]."""

    def __init__(self, name: str = "uncoordinated", frames=None, gain: float = DEFAULT_POSE_GAIN):
        super().__init__(name)
        self.frames, self.gain = frames, float(gain)

    def _build(self, ctx: BuildContext) -> TaskOutput:
        model = ctx.require_model(self)
        fl, fr = self.frames or (model.tcp_frame("left"), model.tcp_frame("right"))
        gain = self.param(ctx, "gain", 1, self.gain)[0]
        jl, bl, vl = _pose_rows(self, ctx, fl, "left_", gain)
        jr, br, vr = _pose_rows(self, ctx, fr, "right_", gain)
        jac = ca.vertcat(jl, jr)
        return TaskOutput([Equality(jac, ca.vertcat(bl, br))], value=ca.vertcat(vl, vr),
                          jacobian=jac)


class Coordinated(Task):
    """Absolute/relative motion of the two TCPs (seed Eq. 4–5), 12 rows [absolute; relative].

    Parameters: ``alpha`` α in [0, 1] (clamped), ``abs_position`` [m], ``abs_quaternion``,
    ``abs_twist`` (world), ``rel_position`` (p_r − p_l, world) [m], ``rel_quaternion`` (R_lᵀ R_r),
    ``rel_twist`` ([ṗ_rel; ω_r − ω_l], world), ``gain`` K [1/s].
    The relative orientation error is computed in the left tool frame and rotated to world.
    Value: [p_a; Q_a; p_rel; Q_rel] (14).
    """

    def __init__(self, name: str = "coordinated", alpha: float = 0.5, frames=None,
                 gain: float = DEFAULT_POSE_GAIN) -> None:
        super().__init__(name)
        if not 0.0 <= alpha <= 1.0:
            raise TaskDefinitionError(f"task {name!r}: alpha must be in [0, 1], got {alpha}")
        self.alpha, self.frames, self.gain = float(alpha), frames, float(gain)

    def _build(self, ctx: BuildContext) -> TaskOutput:
        model = ctx.require_model(self)
        fl, fr = self.frames or (model.tcp_frame("left"), model.tcp_frame("right"))
        alpha = ca.fmin(ca.fmax(self.param(ctx, "alpha", 1, self.alpha)[0], 0.0), 1.0)
        gain = self.param(ctx, "gain", 1, self.gain)[0]
        pa_d = self.param(ctx, "abs_position", 3, 0.0)
        qa_d = self.param(ctx, "abs_quaternion", 4, _IDENTITY_QUAT)
        ta_d = self.param(ctx, "abs_twist", 6, 0.0)
        pr_d = self.param(ctx, "rel_position", 3, 0.0)
        qr_d = self.param(ctx, "rel_quaternion", 4, _IDENTITY_QUAT)
        tr_d = self.param(ctx, "rel_twist", 6, 0.0)
        pl, rl = ctx.pose(fl)
        pr, rr = ctx.pose(fr)
        jl, jr = model.jacobian_expr(fl, ctx.q), model.jacobian_expr(fr, ctx.q)
        r_rel = rl.T @ rr
        q_rel = matrix_to_quat_expr(r_rel)
        q_l = matrix_to_quat_expr(rl)
        q_a = quat_multiply_expr(q_l, _slerp_identity_expr(q_rel, 1.0 - alpha))
        p_a = alpha * pl + (1.0 - alpha) * pr
        p_rel = pr - pl
        e_abs = ca.vertcat(pa_d - p_a, quat_error_expr(qa_d, q_a))
        e_rel = ca.vertcat(pr_d - p_rel, rl @ quat_error_expr(qr_d, q_rel))
        jac = ca.vertcat(alpha * jl + (1.0 - alpha) * jr, jr - jl)
        b = ca.vertcat(ta_d, tr_d) + gain * ca.vertcat(e_abs, e_rel)
        value = ca.vertcat(p_a, q_a, p_rel, q_rel)
        return TaskOutput([Equality(jac, b)], value=value, jacobian=jac)
