"""Helpers shared by the kinematics tests (importable because pytest puts tests/ on sys.path)."""

from __future__ import annotations

import numpy as np

from control.kinematics import RobotModel


def random_q(model: RobotModel, rng: np.random.Generator) -> np.ndarray:
    """Uniform inside finite limits; ±π for unbounded joints; base position within ±3 m."""
    lo, hi = model.q_lower.copy(), model.q_upper.copy()
    unbounded = ~np.isfinite(lo) | ~np.isfinite(hi)
    lo[unbounded], hi[unbounded] = -np.pi, np.pi
    for name in model.groups["base"][:2]:
        i = model.q_index(name)
        lo[i], hi[i] = -3.0, 3.0
    return rng.uniform(lo, hi)
