"""Self-collision avoidance between pairs of points (math.md §B.9.4; seed §3.1.2.1).

d = ‖p_i − p_j‖ − r_i − r_j (r: capsule radius of a :class:`SegmentPoint`, else 0),
HQP row −J_d ζ <= k_c (d − d_min). J_d is the AD derivative of d(q) times S(q); for a segment
point the nearest point is recomputed at each q and, to first order, behaves as a point fixed on
its link. Base columns vanish (relative distance).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from control.exceptions import TaskDefinitionError
from control.tasks.base import (
    BuildContext,
    Inequality,
    Midpoint,
    Point,
    SegmentPoint,
    SetBased,
    Task,
    TaskOutput,
    point_expr,
    point_radius,
    scalar_jacobian,
)

__all__ = ["SelfCollision", "forearm_capsule", "forearm_pairs", "seed_self_collision_pairs"]

DEFAULT_COLLISION_GAIN = 5.0  # k_c [1/s]; project's choice (seed-scenarios.md suggestion)
DEFAULT_COLLISION_DMIN = 0.10  # d_min [m]; project's choice (seed value lost)
_DIST_EPS = 1e-9  # keeps ‖·‖ differentiable when two points coincide


class SelfCollision(Task):
    """Rows for a list of point pairs ``(a, b)`` or ``(a, b, d_min)``; parameters ``d_min``
    (one per pair) [m] and ``gain`` k_c [1/s]."""

    def __init__(self, name: str, pairs, d_min: float = DEFAULT_COLLISION_DMIN,
                 gain: float = DEFAULT_COLLISION_GAIN) -> None:
        super().__init__(name)
        if not pairs:
            raise TaskDefinitionError(f"task {name!r}: needs at least one point pair")
        self.pairs, self.d_mins = [], []
        for pair in pairs:
            if len(pair) not in (2, 3):
                raise TaskDefinitionError(
                    f"task {name!r}: a pair is (point_a, point_b) or (point_a, point_b, d_min)"
                )
            a, b = (Point(x) if isinstance(x, str) else x for x in pair[:2])
            self.pairs.append((a, b))
            self.d_mins.append(float(pair[2]) if len(pair) == 3 else float(d_min))
        self.gain = float(gain)

    @property
    def pair_labels(self) -> list[str]:
        return [f"{a.label}|{b.label}" for a, b in self.pairs]

    def _build(self, ctx: BuildContext) -> TaskOutput:
        ctx.require_model(self)
        d_min = self.param(ctx, "d_min", len(self.pairs), self.d_mins)
        gain = self.param(ctx, "gain", 1, self.gain)[0]
        dist = []
        for a, b in self.pairs:
            if isinstance(a, SegmentPoint) and not isinstance(b, SegmentPoint):
                a, b = b, a
            pa = point_expr(ctx, a)
            pb = point_expr(ctx, b, partner=pa)
            diff = pa - pb
            dist.append(ca.sqrt(ca.dot(diff, diff) + _DIST_EPS**2) - point_radius(a)
                        - point_radius(b))
        d = ca.vertcat(*dist)
        jac = scalar_jacobian(ctx, d)
        k = d.shape[0]
        return TaskOutput([Inequality(-jac, gain * (d - d_min))], value=d, jacobian=jac,
                          set_based=SetBased(d, jac, d_min, ca.inf * ca.DM.ones(k)))


def seed_self_collision_pairs(model) -> list[tuple]:
    """The seed's §3.1.2.1 pair set, mapped to our frames [INF].

    The seed numbers joints from the torso (joint 1), so its arm joints 2..8 are our
    ``arm_<side>_1..7``: joint 6 = arm_5, joint 8 = arm_7. Points of each arm:
    {arm_5, mid(arm_5, arm_7), arm_7, tcp}; partners: the head and torso capsules, and of the
    other arm {mid(arm_2, arm_3), mid(arm_3, arm_5), mid(arm_5, arm_7), arm_5, arm_7, tcp}.
    Symmetric arm–arm pairs are listed once.
    """

    def link(side, k):
        return Point(f"arm_{side}_{k}_link")

    def arm_points(side):
        return [link(side, 5), Midpoint(link(side, 5), link(side, 7)), link(side, 7),
                Point(model.tcp_frame(side))]

    def partner_points(side):
        return [Midpoint(link(side, 2), link(side, 3)), Midpoint(link(side, 3), link(side, 5))]

    prims = [SegmentPoint.from_primitive(model, n) for n in ("head", "torso")
             if n in model.self_collision_primitives]
    pairs = []
    for side in ("left", "right"):
        for p in arm_points(side):
            pairs += [(p, c) for c in prims]
    left, right = arm_points("left"), arm_points("right")
    pairs += [(a, b) for a in left for b in right]  # joint6/mid6-8/joint8/EE vs the same
    pairs += [(a, b) for a in left for b in partner_points("right")]
    pairs += [(a, b) for a in right for b in partner_points("left")]
    return pairs


def forearm_capsule(model, side: str, radius: float) -> SegmentPoint:
    """The forearm of one arm as a capsule: the axis from the ``arm_<side>_4`` joint (elbow) to
    the ``arm_<side>_5`` joint, in ``arm_<side>_4_link`` coordinates [m], of ``radius`` [m].

    The seed's points sit on the joints, so a forearm passing beside the other arm's wrist or
    tool is not seen between them (our dual-arm harvest lifts one arm under the other)."""
    link, child = f"arm_{side}_4_link", f"arm_{side}_5_link"
    for frame in (link, child):
        if frame not in model.frame_names:
            raise TaskDefinitionError(f"forearm capsule: robot {model.name!r} has no frame "
                                      f"{frame!r}; allowed: an arm with arm_<side>_4/5 links")
    q = model.home_q()
    # joint 5 turns about its own origin, so its origin is fixed in the link-4 frame
    end = (np.linalg.inv(model.frame_pose(link, q)) @ model.frame_pose(child, q))[:3, 3]
    return SegmentPoint(link, (0.0, 0.0, 0.0), tuple(float(v) for v in end), float(radius),
                        f"forearm_{side}")


def forearm_pairs(model, radius: float) -> list[tuple]:
    """Each arm's forearm capsule against the other arm's wrist points and tool: the point
    set of :func:`seed_self_collision_pairs`' arm points, {arm_5, mid(arm_5, arm_7), arm_7,
    tcp}, as ``(point, capsule)`` pairs (a capsule is a pair's second member)."""

    def arm_points(side):
        p5, p7 = Point(f"arm_{side}_5_link"), Point(f"arm_{side}_7_link")
        return [p5, Midpoint(p5, p7), p7, Point(model.tcp_frame(side))]

    return [(p, forearm_capsule(model, other, radius))
            for side, other in (("left", "right"), ("right", "left")) for p in arm_points(side)]
