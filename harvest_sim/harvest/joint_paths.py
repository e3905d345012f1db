"""Collision-aware joint-space moves of two arms (issue 16, ``motion.joint_path_clearance_m``).

A joint-space move (the ready moves, the joint-space transits) interpolates every torso and arm
joint along one straight line in joint space. The controller's safety level keeps the wall and
self-collision distances on its own state, but a straight line that runs into them makes the
set-based tasks (CLIK) or the safety rows (HQP) fight the posture task: the move stalls against
the constraint until its timeout (measured on ``movo_harvest_coordinated`` seeds 0-2: ready moves
of 13-23 s, a rescan posture of 24 s), and the arm that slides along the constraint lags the
controller's state (seed 1: the right tool 5 cm below its wall minimum on the simulated robot).

:func:`plan_joint_path` checks the straight line on the robot's own model (the controller's
safety distances, :meth:`HarvestController.safety_margins`, sampled along it) and, when it
passes closer than the clearance, tries the arms one after the other (right then left, left then
right; the torso with the first arm), and keeps the sequence that passes least deep into the
clearance. A line that passes inside the clearance by less than a tolerance stays straight: the
controller's safety level deflects such a grazing motion on its own (sequenced arms take up to
twice as long: ``movo_harvest_coordinated`` seed 0, a ready move of 20 s instead of 14 s).

Only the robot's model and its own postures enter here (no world, no truth).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

#: Samples of each leg of a joint path checked against the safety distances [-] (project's
#: choice: a 3 rad leg is checked every 0.19 rad, where the Jaco's links move by <= 0.1 m).
PATH_SAMPLES = 16

Margins = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class JointPath:
    """Postures (whole q) a joint-space move passes through, the last one its goal; ``order``:
    ``both`` (one straight line), ``right_first`` or ``left_first``; ``deficit``: how deep the
    path passes inside the clearance [m] (0: it keeps it)."""

    postures: list[np.ndarray]
    order: str
    deficit: float


def _rows(margins: Margins, q: np.ndarray) -> np.ndarray:
    return np.asarray(margins(q)[0], float).reshape(-1)


def leg_deficit(margins: Margins, start: np.ndarray, goal: np.ndarray,
                allowed: np.ndarray, samples: int = PATH_SAMPLES) -> float:
    """How far [m] the straight joint line ``start`` → ``goal`` passes below ``allowed`` (one
    threshold per safety row); 0 when it keeps every row above its threshold."""
    worst = 0.0
    for s in np.linspace(0.0, 1.0, samples + 1)[1:]:
        q = start + s * (goal - start)
        worst = max(worst, float(np.max(allowed - _rows(margins, q))))
    return worst


def plan_joint_path(margins: Margins, start: np.ndarray, goal: np.ndarray,
                    groups: dict[str, Sequence[int]], tolerance_m: float = 0.0,
                    samples: int = PATH_SAMPLES) -> JointPath:
    """The joint path from ``start`` to ``goal`` (whole q each) that keeps the safety rows of
    ``margins`` (:meth:`HarvestController.safety_margins` at the wanted clearance: negative =
    inside it) best: the straight line when it passes at most ``tolerance_m`` [m] inside the
    clearance, else the arms in sequence when that passes less deep.

    ``groups``: q indices of ``torso``, ``arm_left`` and ``arm_right``. A row already inside the
    clearance at the start or at the goal is only required not to go deeper than there."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    allowed = np.minimum(0.0, np.minimum(_rows(margins, start), _rows(margins, goal)))
    straight = leg_deficit(margins, start, goal, allowed, samples)
    best = JointPath([goal], "both", straight)
    if straight <= tolerance_m:
        return best
    torso = list(groups.get("torso", ()))
    for first, order in (("arm_right", "right_first"), ("arm_left", "left_first")):
        via = start.copy()
        moved = [*torso, *groups.get(first, ())]
        via[moved] = goal[moved]
        deficit = max(leg_deficit(margins, start, via, allowed, samples),
                      leg_deficit(margins, via, goal, allowed, samples))
        if deficit < best.deficit - 1e-6:
            best = JointPath([via, goal], order, deficit)
    return best


def tool_sweep(tool_positions: Callable[[np.ndarray], np.ndarray], forward: np.ndarray,
               start: np.ndarray, goal: np.ndarray, samples: int = PATH_SAMPLES) -> float:
    """How far [m] the straight joint line ``start`` → ``goal`` (whole q each) takes any tool
    beyond both of its ends along ``forward`` (the base's forward axis, towards the row): 0 when
    no tool passes nearer the row than at the start or at the goal.

    ``tool_positions(q)``: the tools' positions at ``q`` (k × 3, the model's frame)."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    forward = np.asarray(forward, float)
    ends = max(float(np.max(tool_positions(start) @ forward)),
               float(np.max(tool_positions(goal) @ forward)))
    worst = 0.0
    for s in np.linspace(0.0, 1.0, samples + 1)[1:-1]:
        reach = float(np.max(tool_positions(start + s * (goal - start)) @ forward))
        worst = max(worst, reach - ends)
    return worst
