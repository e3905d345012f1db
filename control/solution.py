"""``HqpResult``: what one controller step returns (qpsolvers ``Solution`` / Drake style)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["HqpResult"]


@dataclass
class HqpResult:
    """Result of one HQP (or CLIK) step.

    Attributes:
        zeta: (nζ,) commanded system velocity [m/s, rad/s]; zeros after a failed step (safe stop).
        level_slack_norms: (n_levels,) ‖w_k‖ of every priority level at the returned ζ
            (equality residual and inequality violation, in the task's units per second).
        active_rows: task name → indices of its inequality rows that are active (A ζ − b within
            the active tolerance of 0, or violated) at the returned ζ. Bounds rows are numbered
            [upper rows; lower rows].
        status: ``"ok"`` or a message naming the level that failed and why.
        ok: ``True`` when every level solved; ``False`` means ``zeta`` is the safe stop.
        solve_time_s: wall-clock time of the step [s] (the single compiled call, or the whole
            per-level path).
        level_names: name of every level, in priority order.
        failed_level: index of the first level that failed (its solver missed its constraints
            or gave a non-finite point): ``zeta`` then meets only the levels above it (best
            effort) or is the safe stop; ``None`` when every level was solved.
    """

    zeta: np.ndarray
    level_slack_norms: np.ndarray
    active_rows: dict[str, np.ndarray] = field(default_factory=dict)
    status: str = "ok"
    ok: bool = True
    solve_time_s: float = 0.0
    level_names: list[str] = field(default_factory=list)
    failed_level: int | None = None

    def __post_init__(self) -> None:
        self.zeta = np.asarray(self.zeta, dtype=float)
        self.level_slack_norms = np.asarray(self.level_slack_norms, dtype=float)
