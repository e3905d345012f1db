"""Virtual walls: planes through three points that control points must stay in front of.

math.md §B.9.3: n = (P₂ − P₁) × (P₃ − P₁)/‖·‖ (the point order sets the allowed side),
d = nᵀ(p_c − P₁), HQP row −J_d ζ <= k_w (d − d_min) (ḋ >= −k_w (d − d_min)). A wall given in a
link frame (e.g. ``base_link``) moves with that link, so the base columns drop out of J_d; a
``"world"`` wall keeps them. J_d is the AD derivative of d(q) times S(q).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from control.exceptions import TaskDefinitionError
from control.tasks.base import (
    BuildContext,
    Inequality,
    Point,
    SetBased,
    Task,
    TaskOutput,
    point_expr,
    scalar_jacobian,
)

__all__ = ["VirtualWall"]

DEFAULT_WALL_GAIN = 5.0  # k_w [1/s]; project's choice (seed-scenarios.md suggestion)


class VirtualWall(Task):
    """One plane, several control points (rows in the order of ``control_points``).

    Args:
        plane: three points P₁, P₂, P₃ [m] in ``frame`` (parameter ``plane``, 9 numbers).
        control_points: :class:`~control.tasks.base.Point` / ``Midpoint`` specs or frame names.
        frame: ``"world"`` or a link name the wall is fixed to.
        d_min: minimum signed distance [m] (parameter ``d_min``); gain k_w [1/s] (``gain``).
    """

    def __init__(
        self, name: str, plane, control_points, frame: str = "world", d_min: float = 0.0,
        gain: float = DEFAULT_WALL_GAIN,
    ) -> None:
        super().__init__(name)
        pts = np.asarray(plane, dtype=float)
        if pts.shape != (3, 3):
            raise TaskDefinitionError(f"task {name!r}: plane must be 3 points x 3 coordinates [m]")
        if np.linalg.norm(np.cross(pts[1] - pts[0], pts[2] - pts[0])) < 1e-9:
            raise TaskDefinitionError(f"task {name!r}: the three plane points are collinear")
        if not control_points:
            raise TaskDefinitionError(f"task {name!r}: needs at least one control point")
        self.plane = pts
        self.control_points = [Point(c) if isinstance(c, str) else c for c in control_points]
        self.frame, self.d_min, self.gain = frame, float(d_min), float(gain)

    def _build(self, ctx: BuildContext) -> TaskOutput:
        model = ctx.require_model(self)
        plane = ca.reshape(self.param(ctx, "plane", 9, self.plane.reshape(-1)), 3, 3)  # columns
        d_min = self.param(ctx, "d_min", 1, self.d_min)[0]
        gain = self.param(ctx, "gain", 1, self.gain)[0]
        p1, p2, p3 = plane[:, 0], plane[:, 1], plane[:, 2]
        if self.frame != "world":
            if self.frame not in model.frame_names:
                raise TaskDefinitionError(
                    f"task {self.name!r}: frame {self.frame!r} is not a link of {model.name}"
                )
            p_f, r_f = ctx.pose(self.frame)
            p1, p2, p3 = (p_f + r_f @ p for p in (p1, p2, p3))
        nrm = ca.cross(p2 - p1, p3 - p1)
        nrm = nrm / ca.norm_2(nrm)
        d = ca.vertcat(*[ca.dot(nrm, point_expr(ctx, c) - p1) for c in self.control_points])
        jac = scalar_jacobian(ctx, d)
        rows = [Inequality(-jac, gain * (d - d_min))]
        k = d.shape[0]
        lower = d_min * ca.DM.ones(k)
        return TaskOutput(rows, value=d, jacobian=jac,
                          set_based=SetBased(d, jac, lower, ca.inf * ca.DM.ones(k)))
