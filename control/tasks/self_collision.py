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

__all__ = ["SEED_JOINT_TO_ARM_JOINT", "SelfCollision", "forearm_capsule", "forearm_pairs",
           "seed_arm_points", "seed_point", "seed_self_collision_pairs", "upper_arm_capsule",
           "upper_arm_pairs"]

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


#: The seed's joint numbers (§3.1.2.1, Fig. 16) → our arm joints (robots.md §A.5 [INF]): the
#: prototype's two torso joints come first (1 = lift, 2 = yaw), so seed joint j is arm_{j − 2};
#: its collision points are the joints' origins (joint 6 = arm_4, the elbow; joint 8 = arm_6,
#: the wrist centre), which is also how the seed words the walls ("elbows, wrists").
SEED_JOINT_TO_ARM_JOINT = {3: 1, 4: 2, 6: 4, 8: 6}


def seed_point(side: str, joint: int) -> Point:
    """The origin of the seed's ``joint`` (3, 4, 6 or 8) on arm ``side``: a :class:`Point` at
    the ``arm_<side>_<k>_link`` frame, k = joint − 2 (:data:`SEED_JOINT_TO_ARM_JOINT`)."""
    if joint not in SEED_JOINT_TO_ARM_JOINT:
        raise TaskDefinitionError(f"seed joint {joint!r} is not a collision point; allowed: "
                                  f"{', '.join(map(str, SEED_JOINT_TO_ARM_JOINT))}")
    return Point(f"arm_{side}_{SEED_JOINT_TO_ARM_JOINT[joint]}_link")


def seed_arm_points(model, side: str) -> list:
    """The seed's four points of one arm: joint 6 (elbow), mid 6–8, joint 8 (wrist), EE (TCP)."""
    elbow, wrist = seed_point(side, 6), seed_point(side, 8)
    return [elbow, Midpoint(elbow, wrist), wrist, Point(model.tcp_frame(side))]


def seed_self_collision_pairs(model) -> list[tuple]:
    """The seed's §3.1.2.1 pair set (Fig. 16), with robots.md §A.5's joint mapping [INF].

    Each arm's four points {joint 6, mid 6–8, joint 8, EE} (:func:`seed_arm_points`) against the
    closest points of the head and torso capsules (``model.self_collision_primitives``), against
    the other arm's same four points, and against the other arm's mid-points 3–4 and 4–6 (its
    mid 6–8 is one of the four). Symmetric arm–arm pairs are listed once: 48 pairs with a head
    and a torso.
    """
    for side in ("left", "right"):
        for joint in SEED_JOINT_TO_ARM_JOINT:
            frame = seed_point(side, joint).frame
            if frame not in model.frame_names:
                raise TaskDefinitionError(f"self-collision points: robot {model.name!r} has no "
                                          f"frame {frame!r}; allowed: arms with arm_<side>_1..6 "
                                          "links")

    def partner_mids(side):
        return [Midpoint(seed_point(side, 3), seed_point(side, 4)),
                Midpoint(seed_point(side, 4), seed_point(side, 6))]

    prims = [SegmentPoint.from_primitive(model, n) for n in ("head", "torso")
             if n in model.self_collision_primitives]
    left, right = seed_arm_points(model, "left"), seed_arm_points(model, "right")
    pairs = [(p, c) for points in (left, right) for p in points for c in prims]
    pairs += [(a, b) for a in left for b in right]  # joint 6/mid 6–8/joint 8/EE vs the same
    pairs += [(a, b) for a in left for b in partner_mids("right")]
    pairs += [(a, b) for a in right for b in partner_mids("left")]
    return pairs


def forearm_capsule(model, side: str, radius: float) -> SegmentPoint:
    """The forearm of one arm as a capsule: the axis from the ``arm_<side>_4`` joint (elbow) to
    the ``arm_<side>_5`` joint, in ``arm_<side>_4_link`` coordinates [m], of ``radius`` [m].

    The seed's points sit on the joints and at mid 6–8, so a forearm passing beside the other
    arm's wrist or tool between them is seen only through those points."""
    # joint 5 turns about its own origin, so its origin is fixed in the link-4 frame
    return _link_capsule(model, side, 4, 5, radius, "forearm")


def forearm_pairs(model, radius: float) -> list[tuple]:
    """Each arm's forearm capsule against the other arm's seed points (:func:`seed_arm_points`:
    joint 6, mid 6–8, joint 8, EE), as ``(point, capsule)`` pairs (a capsule is a pair's second
    member)."""
    return [(p, forearm_capsule(model, other, radius))
            for side, other in (("left", "right"), ("right", "left"))
            for p in seed_arm_points(model, side)]


def upper_arm_capsule(model, side: str, radius: float) -> SegmentPoint:
    """The upper arm of one arm as a capsule: the axis from the ``arm_<side>_2`` joint (the
    shoulder) to the ``arm_<side>_4`` joint (the elbow), in ``arm_<side>_2_link`` coordinates
    [m], of ``radius`` [m].

    Joint 3 turns about the upper arm's own axis, so the elbow's origin is fixed in the link-2
    frame. The seed's points of an arm start at its elbow, and the partner mid-points 3–4 and 4–6
    sit at the shoulder and half way along the upper arm: an elbow or forearm folded across the
    chest onto the other shoulder's half of the upper arm is seen by none of them."""
    return _link_capsule(model, side, 2, 4, radius, "upper_arm")


def _link_capsule(model, side: str, first: int, last: int, radius: float,
                  label: str) -> SegmentPoint:
    """A capsule of ``radius`` [m] from the ``arm_<side>_<first>`` link's origin to the
    ``arm_<side>_<last>`` joint, in the first link's coordinates (the joints between turn about
    this axis, so its end is fixed there), measured at the home pose."""
    link, child = f"arm_{side}_{first}_link", f"arm_{side}_{last}_link"
    for frame in (link, child):
        if frame not in model.frame_names:
            raise TaskDefinitionError(
                f"{label.replace('_', '-')} capsule: robot {model.name!r} has no frame "
                f"{frame!r}; allowed: an arm with arm_<side>_{first}/{last} links")
    q = model.home_q()
    end = (np.linalg.inv(model.frame_pose(link, q)) @ model.frame_pose(child, q))[:3, 3]
    return SegmentPoint(link, (0.0, 0.0, 0.0), tuple(float(v) for v in end), float(radius),
                        f"{label}_{side}")


def upper_arm_pairs(model, radius: float) -> list[tuple]:
    """Each arm's upper-arm capsule (:func:`upper_arm_capsule`) against the other arm's
    mid-upper-arm (the ``arm_<side>_3`` joint), elbow, mid forearm and wrist points, and against
    its own tool point (a hand folded back onto its own shoulder), as ``(point, capsule)`` pairs
    (a capsule is a pair's second member)."""
    out = []
    for side, other in (("left", "right"), ("right", "left")):
        elbow, wrist = seed_point(side, 6), seed_point(side, 8)
        points = [Point(f"arm_{side}_3_link"), elbow, Midpoint(elbow, wrist), wrist]
        out += [(p, upper_arm_capsule(model, other, radius)) for p in points]
        out.append((Point(model.tcp_frame(side)), upper_arm_capsule(model, side, radius)))
    return out
