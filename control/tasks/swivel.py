"""Swivel (arm) angle task, math.md §B.9.7 (Kreutz-Delgado, Long, Seraji 1992; seed §2.3).

ψ = angle between the plane (B, S, W) and the plane (S, E, W), B = arm mount (arm_1 origin),
S = shoulder (axes 2/3), E = elbow (arm_4 origin), W = wrist centre (arm_6 origin):
u = (W − S)/‖W − S‖, e⊥ = (E − S) − ((E − S)·u)u, b⊥ = (B − S) − ((B − S)·u)u,
ψ = atan2(u·(b⊥ × e⊥), b⊥·e⊥). J_ψ by CasADi AD (times S(q)); :func:`swivel_point_gradients`
gives the analytic Blondel & Karplus (1996) gradients used to test it. Undefined when E or B is
on the S–W line (arm stretched).

HQP row (one per arm): J_ψ ζ = ψ̇_d + k_ψ wrap(ψ_d − ψ).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from control.exceptions import TaskDefinitionError
from control.tasks.base import BuildContext, Equality, Task, TaskOutput, scalar_jacobian

__all__ = ["Swivel", "swivel_angle", "swivel_angle_expr", "swivel_point_gradients"]

DEFAULT_SWIVEL_GAIN = 2.0  # k_ψ [1/s]; project's choice


def swivel_angle_expr(b, s, e, w):
    """ψ [rad] of the four points (CasADi 3-vectors or numpy arrays)."""
    u = (w - s) / ca.norm_2(w - s)
    e_p = (e - s) - ca.dot(e - s, u) * u
    b_p = (b - s) - ca.dot(b - s, u) * u
    return ca.atan2(ca.dot(u, ca.cross(b_p, e_p)), ca.dot(b_p, e_p))


def swivel_angle(b, s, e, w) -> float:
    """Numeric ψ [rad] of four points [m]."""
    b, s, e, w = (np.asarray(x, dtype=float) for x in (b, s, e, w))
    u = (w - s) / np.linalg.norm(w - s)
    e_p = (e - s) - np.dot(e - s, u) * u
    b_p = (b - s) - np.dot(b - s, u) * u
    return float(np.arctan2(np.dot(u, np.cross(b_p, e_p)), np.dot(b_p, e_p)))


def swivel_point_gradients(b, s, e, w) -> dict[str, np.ndarray]:
    """Analytic ∂ψ/∂X for X in B, S, E, W (Blondel & Karplus 1996, math.md §B.9.7)."""
    b, s, e, w = (np.asarray(x, dtype=float) for x in (b, s, e, w))
    f, g, h = b - s, s - w, e - w
    a, c = np.cross(f, g), np.cross(h, g)
    ng, aa, cc = np.linalg.norm(g), a @ a, c @ c
    fg, hg = f @ g, h @ g
    return {
        "B": -ng * a / aa,
        "E": ng * c / cc,
        "S": ng * a / aa + fg * a / (aa * ng) - hg * c / (cc * ng),
        "W": -ng * c / cc - fg * a / (aa * ng) + hg * c / (cc * ng),
    }


class Swivel(Task):
    """Swivel angle of one arm: parameters ``psi`` ψ_d [rad], ``psi_dot`` [rad/s], ``gain``."""

    def __init__(self, name: str, side: str, psi: float = 0.0, gain: float = DEFAULT_SWIVEL_GAIN):
        super().__init__(name)
        if side not in ("left", "right"):
            raise TaskDefinitionError(
                f"task {name!r}: side must be 'left' or 'right', got {side!r}"
            )
        self.side, self.psi, self.gain = side, float(psi), float(gain)

    def points(self, model) -> list[str]:
        s = self.side
        return [model.mount_frame(s), model.shoulder_frame(s), model.elbow_frame(s),
                model.wrist_frame(s)]

    def _build(self, ctx: BuildContext) -> TaskOutput:
        model = ctx.require_model(self)
        psi_d = self.param(ctx, "psi", 1, self.psi)[0]
        psi_dot = self.param(ctx, "psi_dot", 1, 0.0)[0]
        gain = self.param(ctx, "gain", 1, self.gain)[0]
        b, s, e, w = (ctx.pose(f)[0] for f in self.points(model))
        psi = swivel_angle_expr(b, s, e, w)
        jac = scalar_jacobian(ctx, psi)
        err = psi_d - psi
        err = ca.atan2(ca.sin(err), ca.cos(err))
        return TaskOutput([Equality(jac, psi_dot + gain * err)], value=psi, jacobian=jac)
