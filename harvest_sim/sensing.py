"""What the robot senses in its hands, and what it concludes from it (robot side).

The world (:mod:`harvest_sim.world.grasping`) fills a :class:`GripperState` per hand from the
simulated sensors; the harvesting policy reads only these values, never a body id or a true
pose. This module has no PyBullet and no world imports, so the policy can use it on either side
of the line between what the robot knows and what the world knows.

"Something is in the hand" is the robot's own conclusion from the finger gap after closing and
the touch sensors (:func:`is_holding`); a bunch it carries shows as wrist load (:func:`is_loaded`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True)
class GripperState:
    """The sensed state of one hand.

    Attributes:
        gap_m: distance between the finger pads [m], from the finger joint positions (the
            encoders) and the gripper's closed gap; the fully closed, empty farming-robot
            gripper reads 0.004 m, a stem between the pads reads about its diameter.
        touch: True when either finger pad is in contact with anything (simulated touch
            sensor on the pads' inner faces).
        touch_force_n: sum of the normal forces on both pads [N].
        wrist_load_n: magnitude of the force the outside world puts on the hand [N]: the held
            object's pull plus any contact on the hand's links, as a wrist force sensor tared
            with the hand's own weight reads it (the pads' opposed squeeze cancels out).
        finger_positions_m: each finger joint's position from its encoder [m], 0 at its closed
            stop, negative when pressed past it (the stop yields ~1.5 mm under the finger
            force); None when the hand reports only the gap.
    """

    gap_m: float
    touch: bool
    touch_force_n: float
    wrist_load_n: float
    finger_positions_m: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        for name in ("gap_m", "touch_force_n", "wrist_load_n"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"GripperState.{name} = {value}; allowed: a finite number")
        if self.finger_positions_m is not None and \
                not all(math.isfinite(q) for q in self.finger_positions_m):
            raise ValueError(f"GripperState.finger_positions_m = {self.finger_positions_m}; "
                             "allowed: finite positions [m], or None")

    def finger_on_stop(self, overtravel_m: float) -> bool:
        """True when a finger is pressed past its closed stop by more than ``overtravel_m`` [m]:
        it closed onto the stop, not onto what is between the pads."""
        return self.finger_positions_m is not None and \
            min(self.finger_positions_m, default=0.0) < -overtravel_m


class HoldingThresholds(Protocol):
    """The thresholds :func:`is_holding` and :func:`is_loaded` read (the scenario's sensing
    section provides them, or :class:`SensingThresholds`)."""

    stem_gap_m: tuple[float, float]
    min_touch_force_n: float
    min_load_n: float
    finger_overtravel_m: float


@dataclass(frozen=True)
class SensingThresholds:
    """Default thresholds of the hand's senses (project's choices).

    Attributes:
        stem_gap_m: finger gap after closing that means "a stem is between the fingers" [m]:
            above the farming robot's closed gap (0.004 m) and below a cane (0.016 m); the
            scenario's peduncles are 0.007 m thick.
        min_touch_force_n: least pad normal force that counts as holding something [N].
        min_load_n: least wrist load of a cut, held bunch [N] (the lightest bunch weighs ~3 N).
        finger_overtravel_m: a finger farther than this past its closed stop is on the stop [m].
    """

    stem_gap_m: tuple[float, float] = (0.005, 0.012)
    min_touch_force_n: float = 0.5
    min_load_n: float = 1.0
    finger_overtravel_m: float = 0.00075


def is_holding(state: GripperState, cfg: HoldingThresholds) -> bool:
    """True when the closed fingers hold a stem: the gap is a stem's, the pads feel it, and
    each finger stopped on it (a finger pressed onto its closed stop with the gap of a stem is
    the other finger pushing the stem against the vine onto it: no pinch; cut, the bunch falls)."""
    lo, hi = cfg.stem_gap_m
    return bool(state.touch and state.touch_force_n >= cfg.min_touch_force_n
                and lo <= state.gap_m <= hi
                and not state.finger_on_stop(cfg.finger_overtravel_m))


def is_loaded(state: GripperState, cfg: HoldingThresholds) -> bool:
    """True when the hand carries a load (a cut bunch hanging from the fingers)."""
    return bool(state.wrist_load_n >= cfg.min_load_n)
