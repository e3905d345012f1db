"""Ready-made hierarchies of the seed's validation cases, shared by the benchmark, tools and tests."""

from __future__ import annotations

from collections.abc import Sequence

from control.hqp import Level
from control.tasks import (
    JointPositionLimits,
    JointVelocityLimits,
    Point,
    Posture,
    SelfCollision,
    VirtualWall,
    seed_self_collision_pairs,
)

#: Minimum distance of the elbows, wrists and tools above the base-fixed wall of the safety
#: hierarchy [m] (project's choice for the benchmark: the home points sit 0.54-0.74 m above the
#: base_link plane, so 0.3 m keeps the start feasible with room for the sinusoid to press on it).
SAFETY_WALL_D_MIN_M = 0.3


def seed_safety_hierarchy(model, pairs: Sequence | None = None, extra_levels: int = 1,
                          wall_d_min: float = SAFETY_WALL_D_MIN_M) -> list[Level]:
    """The seed's FR safety hierarchy (§3.1.2.1) with ``extra_levels`` posture levels at the end.

    limits (joint position + velocity) > horizontal wall in base_link for elbows, wrists and
    tools > self-collision pairs (default :func:`control.tasks.seed_self_collision_pairs`) >
    sinusoidal joint motion (> further posture levels, for sizing tables).
    """
    points = [Point(f(side)) for side in ("left", "right")
              for f in (model.elbow_frame, model.wrist_frame, model.tcp_frame)]
    wall = VirtualWall("wall", [[0, 0, 0], [1, 0, 0], [0, 1, 0]], points, frame="base_link",
                       d_min=wall_d_min)
    pairs = seed_self_collision_pairs(model) if pairs is None else list(pairs)
    levels = [Level([JointPositionLimits(), JointVelocityLimits()], name="limits"),
              Level([wall], name="wall"),
              Level([SelfCollision("self_collision", pairs)], name="self_collision"),
              Level([Posture.seed_sinusoid(model)], name="sinusoid")]
    for k in range(1, extra_levels):
        levels.append(Level([Posture(f"posture{k}", gain=1.0)], name=f"posture{k}"))
    return levels
