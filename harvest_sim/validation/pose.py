"""Shared parts of the operational-task cases (uncoordinated, coordinated, MOVO tray): start TCP
poses, errors measured on the simulated robot, their convergence checks and plots."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from harvest_sim.runner import TickContext
from harvest_sim.validation.base import SIDES, Check, ValidationCase, convergence_check


class PoseCase(ValidationCase):
    """Shared parts of the operational-task cases: start TCP poses, error plots."""

    def start(self) -> None:
        self.pose0 = {side: self.tcp_pose(side) for side in SIDES}

    def record_errors(self, ctx: TickContext, key: str, labels: Sequence[str],
                      errors: Sequence[np.ndarray]) -> None:
        """Record e = [e_P; e_O] blocks measured on the simulated robot."""
        names = [f"{lab}_{kind}{a}" for lab in labels for kind in ("p", "o") for a in "xyz"]
        ctx.runner.recorder.series(key, names, np.concatenate(errors))

    def error_panels(self, arrays: dict[str, np.ndarray], key: str, labels: Sequence[str],
                     titles: Sequence[str]) -> list[tuple]:
        e = arrays[key]
        panels = []
        for b, title in enumerate(titles[: len(labels)]):
            panels.append((f"{title}: position error", ["x", "y", "z"], e[:, 6 * b:6 * b + 3], "m"))
        for b, title in enumerate(titles[: len(labels)]):
            panels.append((f"{title}: orientation error (quaternion)", ["x", "y", "z"],
                           e[:, 6 * b + 3:6 * b + 6], "-"))
        return panels

    def convergence(self, arrays: dict[str, np.ndarray], key: str,
                    labels: Sequence[str]) -> list[Check]:
        tol, t, e = self.cfg.tolerances, arrays["t"], arrays[key]
        out = []
        for b, lab in enumerate(labels):
            out.append(convergence_check(f"{lab}_position_error", t,
                                         np.linalg.norm(e[:, 6 * b:6 * b + 3], axis=1),
                                         tol.position_error_m, tol.final_window_s, "m"))
            out.append(convergence_check(f"{lab}_orientation_error", t,
                                         np.linalg.norm(e[:, 6 * b + 3:6 * b + 6], axis=1),
                                         tol.orientation_error, tol.final_window_s, "-"))
        return out

    def case_summary(self, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
        out = super().case_summary(arrays)
        e = arrays[self.error_key]
        out["final_error_norms"] = {
            f"{lab}_{kind}": float(np.linalg.norm(e[-1, 6 * b + 3 * k:6 * b + 3 * k + 3]))
            for b, lab in enumerate(self.labels)
            for k, kind in enumerate(("position", "orientation"))
        }
        return out


def pose_panels(desired: np.ndarray, actual: np.ndarray, labels: list[str]) -> list[tuple]:
    """Position and quaternion panels (desired vs actual) of frames packed 7 per row block
    (x, y, z, qx, qy, qz, qw) for :func:`harvest_sim.plots.desired_vs_actual`."""
    panels = []
    for b, lab in enumerate(labels):
        pos, quat = slice(7 * b, 7 * b + 3), slice(7 * b + 3, 7 * b + 7)
        panels.append((f"{lab} position", list("xyz"), desired[:, pos], actual[:, pos], "m"))
        panels.append((f"{lab} quaternion", ["qx", "qy", "qz", "qw"], desired[:, quat],
                       actual[:, quat], "-"))
    return panels
