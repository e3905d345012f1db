"""Seed names of the self-collision points and pairs, and the panels of the seed's Fig. 16.

Kept together in one module: the labels of the safety case's pairs and their grouping into the
figure's panels change together.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from harvest_sim.runner import PairSpec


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
            return f"joint {int(parts[2]) + 1}"  # seed numbering: torso = joint 1 (A.5)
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
    """The 12 panels of the seed's Fig. 16: each arm point against head/torso, against the other
    arm's points (joint 6, mid 6–8, joint 8, EE) and against its mid-points (3–4, 4–6)."""
    from control.tasks import SegmentPoint

    arm_kinds = ("EE", "mid 6–8", "joint 6", "joint 8")
    groups: dict[str, list[int]] = {}
    for i, pair in enumerate(pairs):
        ka = _point_kind(pair.a)
        if isinstance(pair.b, SegmentPoint):
            partner = "head and torso"
        elif _point_kind(pair.b) in arm_kinds:
            partner = "other arm's joint 6 / mid 6–8 / joint 8 / EE"
        else:
            partner = "other arm's mid-points"
        groups.setdefault(f"{ka} vs {partner}", []).append(i)
    order = {k: n for n, k in enumerate(arm_kinds)}
    return dict(sorted(groups.items(), key=lambda kv: (order.get(kv[0].split(" vs ")[0], 9),
                                                       kv[0])))
