"""What the robot reads from its hands (robot side: no world, no ids).

:class:`GripperState` is the simulated sensor reading of one hand: the finger gap from the finger
joint encoders, touch on the finger pads and the load on the wrist. :func:`is_holding` decides from
it whether a stem is between the fingers.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class GripperState:
    """One hand's senses.

    Attributes:
        gap_m: distance between the finger pads from the finger joint positions [m].
        touch: any contact on the finger pads.
        touch_force_n: summed normal force on the pads [N].
        wrist_load_n: force the held object puts on the hand [N] (0 when nothing is held).
    """

    gap_m: float
    touch: bool
    touch_force_n: float
    wrist_load_n: float


def is_holding(state: GripperState, sensing) -> bool:
    """A stem is between the fingers: the pads touch something with at least
    ``sensing.min_touch_force_n`` and the closed gap is a stem's (``sensing.stem_gap_m``)."""
    lo, hi = sensing.stem_gap_m
    return bool(state.touch and state.touch_force_n >= sensing.min_touch_force_n
                and lo <= state.gap_m <= hi)
