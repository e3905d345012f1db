"""Joint position limits, joint/base velocity limits and DoF switching (math.md §B.9.1–2, §B.1).

All three give :class:`~control.tasks.base.Bounds` on ζ, so a top level made of them is solved in
closed form by the HQP.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from control.exceptions import TaskDefinitionError
from control.tasks.base import Bounds, BuildContext, SetBased, Task, TaskOutput

__all__ = ["DOF_GROUPS", "DofSwitch", "JointAccelerationLimits", "JointPositionLimits",
           "JointVelocityLimits", "zeta_joints"]

# Defaults (project's choices; seed-scenarios.md suggests K_q = 5 1/s).
DEFAULT_POSITION_GAIN = 5.0  # K_q [1/s]
DOF_GROUPS = ("base", "torso_lift", "torso_yaw", "arm_left", "arm_right")


def zeta_joints(model) -> list[str]:
    """Names of the joints in ζ (torso and arms; the base velocities are not joints)."""
    return [n for n in model.zeta_names if not n.startswith("base_")]


def _resolve_joints(task: Task, model, joints) -> list[str]:
    valid = zeta_joints(model)
    if joints is None:
        return valid
    joints = list(joints)
    bad = [j for j in joints if j not in valid]
    if bad:
        raise TaskDefinitionError(
            f"task {task.name!r}: {', '.join(bad)} not in zeta; allowed joints: {', '.join(valid)}"
        )
    return joints


class JointPositionLimits(Task):
    """q̇_j <= K_q (q_M − m − q_j), −q̇_j <= −K_q (q_m + m − q_j) for the chosen upper-body joints.

    K_q is clamped to 1/T inside the graph (T = control period), so the integrated q never
    crosses a bound (math.md §B.9.1). Parameters: ``gain`` K_q [1/s], ``margin`` m per joint
    [rad or m] (soft limits inside the URDF limits). ``joints`` default: every torso/arm joint.
    Set-based view: σ = q_j in [q_m + m, q_M − m].
    """

    def __init__(
        self, name: str = "joint_position_limits", joints=None, gain: float = DEFAULT_POSITION_GAIN,
        margin: float = 0.0,
    ) -> None:
        super().__init__(name)
        if not gain > 0:
            raise TaskDefinitionError(f"task {name!r}: gain K_q must be > 0 [1/s], got {gain}")
        self.joints, self.gain, self.margin = joints, float(gain), margin

    def _build(self, ctx: BuildContext) -> TaskOutput:
        model = ctx.require_model(self)
        self.joint_names = _resolve_joints(self, model, self.joints)
        if self.gain * ctx.dt > 1.0:
            raise TaskDefinitionError(
                f"task {self.name!r}: T*K_q = {ctx.dt}*{self.gain} > 1 lets q cross its limit; "
                f"use gain <= {1.0 / ctx.dt:g} 1/s"
            )
        k = len(self.joint_names)
        gain = ca.fmin(self.param(ctx, "gain", 1, self.gain)[0], 1.0 / ctx.dt)
        margin = self.param(ctx, "margin", k, self.margin)
        zi = [model.zeta_index(j) for j in self.joint_names]
        qi = [model.q_index(j) for j in self.joint_names]
        q = ca.vertcat(*[ctx.q[i] for i in qi])
        lo = ca.DM(model.q_lower[qi]) + margin
        hi = ca.DM(model.q_upper[qi]) - margin
        sel = ca.DM.zeros(k, ctx.nzeta)
        for r, i in enumerate(zi):
            sel[r, i] = 1.0
        rows = [Bounds(zi, gain * (lo - q), gain * (hi - q))]
        return TaskOutput(rows, value=q, jacobian=sel, set_based=SetBased(q, sel, lo, hi))


class JointVelocityLimits(Task):
    """|ζ_i| <= s · ζ_max,i for the chosen entries of ζ (base velocities and joints).

    ``names`` default: every entry of ζ. Parameter ``scale`` s (default 1, project's choice) of
    ``model.zeta_max`` [m/s, rad/s].
    """

    def __init__(self, name: str = "joint_velocity_limits", names=None, scale: float = 1.0):
        super().__init__(name)
        if not scale > 0:
            raise TaskDefinitionError(f"task {name!r}: scale must be > 0, got {scale}")
        self.names, self.scale = names, float(scale)

    def _build(self, ctx: BuildContext) -> TaskOutput:
        model = ctx.require_model(self)
        names = list(model.zeta_names) if self.names is None else list(self.names)
        bad = [n for n in names if n not in model.zeta_names]
        if bad:
            raise TaskDefinitionError(
                f"task {self.name!r}: {', '.join(bad)} not in zeta; allowed: "
                f"{', '.join(model.zeta_names)}"
            )
        zi = [model.zeta_index(n) for n in names]
        vmax = self.param(ctx, "scale", 1, self.scale)[0] * ca.DM(np.asarray(model.zeta_max)[zi])
        return TaskOutput([Bounds(zi, -vmax, vmax)])


class JointAccelerationLimits(Task):
    """|ζ_i − ζ_prev,i| <= a_max,i · dt: the command changes by at most ``a_max`` per tick.

    A velocity-level HQP can reverse a joint's command from one tick to the next (an active
    set change, a waypoint switch); real motors, and PyBullet's, cannot follow that. Parameters:
    ``previous`` (the last ζ entries of ``names``, set by the caller every tick) and ``a_max``
    [m/s², rad/s²] (project's choice of default). Put it in a level below the position and
    velocity limits, so those win when the two conflict.
    """

    def __init__(self, name: str = "joint_acceleration_limits", names=None,
                 a_max: float = 20.0) -> None:
        super().__init__(name)
        if not a_max > 0:
            raise TaskDefinitionError(f"task {name!r}: a_max must be > 0, got {a_max}")
        self.names, self.a_max = names, float(a_max)

    def _build(self, ctx: BuildContext) -> TaskOutput:
        model = ctx.require_model(self)
        self.joint_names = _resolve_joints(self, model, self.names)
        zi = [model.zeta_index(n) for n in self.joint_names]
        prev = self.param(ctx, "previous", len(zi), 0.0)
        step = self.param(ctx, "a_max", len(zi), self.a_max) * ctx.dt
        return TaskOutput([Bounds(zi, prev - step, prev + step)])


class DofSwitch(Task):
    """Lock blocks of ζ online (seed §1.3): parameter ``lock_<group>`` = 1 bounds the block to 0.

    Groups: ``base`` (base velocities), ``torso_lift``, ``torso_yaw``, ``arm_left``, ``arm_right``
    (only those the robot has). The HQP then moves the remaining DoFs only; the CLIK zeroes the
    locked columns.
    """

    def __init__(self, name: str = "dof_switch", locked=()) -> None:
        super().__init__(name)
        bad = [g for g in locked if g not in DOF_GROUPS]
        if bad:
            raise TaskDefinitionError(
                f"task {name!r}: unknown DoF groups {bad}; allowed: {', '.join(DOF_GROUPS)}"
            )
        self.locked = tuple(locked)

    @staticmethod
    def group_indices(model) -> dict[str, list[int]]:
        out = {
            "base": [i for i, n in enumerate(model.zeta_names) if n.startswith("base_")],
            "torso_lift": [model.zeta_index(n) for n in model.zeta_names if "torso_lift" in n],
            "torso_yaw": [model.zeta_index(n) for n in model.zeta_names if "torso_yaw" in n],
            "arm_left": [model.zeta_index(n) for n in model.groups.get("arm_left", [])],
            "arm_right": [model.zeta_index(n) for n in model.groups.get("arm_right", [])],
        }
        return {g: idx for g, idx in out.items() if idx}

    def _build(self, ctx: BuildContext) -> TaskOutput:
        model = ctx.require_model(self)
        rows = []
        self.groups = self.group_indices(model)
        for group, idx in self.groups.items():
            flag = self.param(ctx, f"lock_{group}", 1, 1.0 if group in self.locked else 0.0)[0]
            lock = flag > 0.5
            k = len(idx)
            rows.append(
                Bounds(idx, ca.if_else(lock, ca.DM.zeros(k), -ca.inf * ca.DM.ones(k)),
                       ca.if_else(lock, ca.DM.zeros(k), ca.inf * ca.DM.ones(k)))
            )
        return TaskOutput(rows)
