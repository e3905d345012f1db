"""Seed names of the self-collision points and pairs, and the panels of the seed's Fig. 16.

Kept together in one module: the labels of the safety case's pairs and their grouping into the
figure's panels change together.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from harvest_sim.sim.runner import PairSpec


def _point_kind(spec: Any) -> str:
    """Seed name of an arm point (joint 6, mid 6–8, joint 8, EE) or a partner (mid 3–4, ...)."""
    from control.tasks import Midpoint, Point, SegmentPoint

    if isinstance(spec, SegmentPoint):
        return spec.label
    if isinstance(spec, Midpoint):
        ka, kb = _point_kind(spec.a), _point_kind(spec.b)
        return f"mid {ka.split()[-1]}–{kb.split()[-1]}"
    if isinstance(spec, Point):
        name = spec.frame
        if name.endswith("_tcp_link"):
            return "EE"
        parts = name.split("_")
        if len(parts) >= 4 and parts[0] == "arm" and parts[2].isdigit():
            return f"joint {int(parts[2]) + 2}"  # seed numbering: torso lift, yaw = 1, 2 (A.5)
        return name
    return str(spec)


def _side(spec: Any) -> str:
    label = getattr(spec, "label", str(spec))
    return "left" if "_left_" in label else "right" if "_right_" in label else ""


def pair_label(a: Any, b: Any) -> str:
    """Short readable pair name, e.g. ``left EE | head`` or ``left joint 6 | right mid 3–4``."""
    sb = _side(b)
    return f"{_side(a)} {_point_kind(a)} | {(sb + ' ') if sb else ''}{_point_kind(b)}"


def seed_pair_groups(pairs: Sequence[PairSpec]) -> dict[str, list[int]]:
    """The 12 panels a)–n) of the seed's Fig. 16, in its order: each arm point (EE, mid 6–8,
    joint 6, joint 8) against the head and torso, against the other arm's joint 6, joint 8 and EE,
    and against its mid-points 3–4, 4–6 and 6–8 (an arm–arm pair, listed once, is in the panels
    of both its points)."""
    from control.tasks import SegmentPoint

    arm_kinds = ("EE", "mid 6–8", "joint 6", "joint 8")
    partners = ("head and torso", "other arm's joint 6, joint 8, EE",
                "other arm's mid 3–4, 4–6, 6–8")
    panels = [(a, b) for a in arm_kinds for b in partners]
    groups: dict[str, list[int]] = {f"{letter}) {a} vs {b}": [] for letter, (a, b)
                                    in zip("abcdefghilmn", panels)}
    keys = dict(zip(panels, groups))
    for i, pair in enumerate(pairs):
        ka, kb = _point_kind(pair.a), _point_kind(pair.b)
        for own, other, spec in ((ka, kb, pair.b), (kb, ka, pair.a)):
            if own not in arm_kinds:  # a head/torso capsule or a partner mid-point
                continue
            partner = (partners[0] if isinstance(spec, SegmentPoint)
                       else partners[2] if other.startswith("mid") else partners[1])
            if i not in groups[keys[(own, partner)]]:
                groups[keys[(own, partner)]].append(i)
    return {k: v for k, v in groups.items() if v}
