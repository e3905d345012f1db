"""Posture / joint-velocity task (math.md §B.9.8; the seed's sinusoidal safety test).

For the chosen joints j: ζ_j = q̇_ff,j + K (q_target,j − q_j) + a_j sin(2π f t + φ_j).
Parameters: ``target`` [rad or m], ``velocity`` q̇_ff, ``gain`` K [1/s], ``amplitude`` a,
``frequency`` f [Hz], ``phase`` φ [rad], ``time`` t [s]. The seed's sinusoid values were lost;
:meth:`Posture.seed_sinusoid` uses seed-scenarios.md's suggestion (0.3 rad/s, 0.1 Hz), our choice.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from control.tasks.base import BuildContext, Equality, Task, TaskOutput
from control.tasks.limits import _resolve_joints

__all__ = ["Posture"]

SEED_SINUSOID_AMPLITUDE = 0.3  # rad/s, project's choice
SEED_SINUSOID_FREQUENCY = 0.1  # Hz, project's choice


class Posture(Task):
    """Joint-space velocity/posture rows on ``joints`` (default: every torso/arm joint)."""

    def __init__(self, name: str = "posture", joints=None, gain: float = 0.0, target=None,
                 amplitude=0.0, frequency: float = 0.0, phase=0.0) -> None:
        super().__init__(name)
        self.joints, self.gain, self.target = joints, float(gain), target
        self.amplitude, self.frequency, self.phase = amplitude, float(frequency), phase

    @classmethod
    def seed_sinusoid(cls, model, name: str = "sinusoid", joints=None) -> Posture:
        """The safety-validation sinusoid on every arm joint, phases spread over 2π."""
        if joints is None:
            joints = model.groups["arm_left"] + model.groups["arm_right"]
        k = len(joints)
        phase = [2.0 * math.pi * i / k for i in range(k)]
        return cls(name, joints, amplitude=SEED_SINUSOID_AMPLITUDE,
                   frequency=SEED_SINUSOID_FREQUENCY, phase=phase)

    def _build(self, ctx: BuildContext) -> TaskOutput:
        model = ctx.require_model(self)
        self.joint_names = _resolve_joints(self, model, self.joints)
        k = len(self.joint_names)
        qi = [model.q_index(j) for j in self.joint_names]
        target0 = model.home_q()[qi] if self.target is None else self.target
        target = self.param(ctx, "target", k, target0)
        vel = self.param(ctx, "velocity", k, 0.0)
        gain = self.param(ctx, "gain", 1, self.gain)[0]
        amp = self.param(ctx, "amplitude", k, self.amplitude)
        freq = self.param(ctx, "frequency", 1, self.frequency)[0]
        phase = self.param(ctx, "phase", k, self.phase)
        t = self.param(ctx, "time", 1, 0.0)[0]
        q = ca.vertcat(*[ctx.q[i] for i in qi])
        sel = ca.DM.zeros(k, ctx.nzeta)
        for r, j in enumerate(self.joint_names):
            sel[r, model.zeta_index(j)] = 1.0
        b = vel + gain * (target - q) + amp * ca.sin(2.0 * np.pi * freq * t + phase)
        return TaskOutput([Equality(sel, b)], value=q, jacobian=sel)
