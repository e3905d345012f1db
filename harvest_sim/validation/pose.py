"""Shared parts of the operational-task cases (uncoordinated, coordinated, MOVO tray): start TCP
poses, errors measured on the simulated robot, their checks, plots and snapshot instants.

The uncoordinated and coordinated cases may add a second phase (``validation.trajectory``): after
the step has converged the targets move along a quintic rest-to-rest path with the path's twist
fed forward. Their checks are then: the step converged (over the final window before the motion),
the error stayed below a bound while the targets moved, and the error converged at the end.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from harvest_sim import plots
from harvest_sim.sim.runner import TickContext
from harvest_sim.snapshots import Marker, MarkerSource
from harvest_sim.validation.base import (
    SIDES,
    Check,
    ValidationCase,
    check_at_most,
    convergence_check,
    ramp,
)

#: Colour of the target markers in the snapshots (RGB).
TARGET_RGB = (20, 150, 60)


class PoseCase(ValidationCase):
    """Shared parts of the operational-task cases: start TCP poses, error checks and plots."""

    labels: tuple[str, ...] = ()
    error_key = ""

    def start(self) -> None:
        self.pose0 = {side: self.tcp_pose(side) for side in SIDES}

    # -- the timeline: step, then (optionally) the moving targets ------------------------------
    @property
    def trajectory(self) -> Any:
        """The moving-target phase (``validation.trajectory``), or None for a step only."""
        return getattr(self.cfg, "trajectory", None)

    def progress(self, t: float) -> tuple[float, float, float, float]:
        """(s, ṡ) of the step's ramp and (σ, σ̇) of the trajectory at time t [s] ([-], [1/s]);
        σ = 0 before the trajectory, 1 after it."""
        s, sd = ramp(t, self.cfg.ramp_s)
        traj = self.trajectory
        if traj is None:
            return s, sd, 0.0, 0.0
        sig, sigd = ramp(t - traj.start_s, traj.duration_s)
        return s, sd, sig, sigd

    def phase(self, t: float) -> str:
        """Phase label of time t: ``step``, ``trajectory`` or ``settle``."""
        traj = self.trajectory
        if traj is None or t < traj.start_s:
            return "step"
        return "trajectory" if t <= traj.end_s else "settle"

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

    def error_norms(self, arrays: dict[str, np.ndarray], key: str, b: int,
                    ) -> tuple[np.ndarray, np.ndarray]:
        """‖e_P‖ [m] and ‖e_O‖ [-] of block ``b`` of the recorded errors ``key``."""
        e = arrays[key]
        return (np.linalg.norm(e[:, 6 * b:6 * b + 3], axis=1),
                np.linalg.norm(e[:, 6 * b + 3:6 * b + 6], axis=1))

    def convergence(self, arrays: dict[str, np.ndarray], key: str,
                    labels: Sequence[str]) -> list[Check]:
        """Per frame: the step converged (before the trajectory, if any); with a trajectory,
        also the error bounded while the targets move, and converged at the end."""
        tol, t = self.cfg.tolerances, arrays["t"]
        traj = self.trajectory
        out = []
        norms = [self.error_norms(arrays, key, b) for b in range(len(labels))]
        if traj is None:
            for lab, (ep, eo) in zip(labels, norms):
                out.append(convergence_check(f"{lab}_position_error", t, ep,
                                             tol.position_error_m, tol.final_window_s, "m"))
                out.append(convergence_check(f"{lab}_orientation_error", t, eo,
                                             tol.orientation_error, tol.final_window_s, "-"))
            return out
        window = tol.final_window_s
        before = (t >= traj.start_s - window - 1e-12) & (t < traj.start_s - 1e-12)
        moving = (t >= traj.start_s - 1e-12) & (t <= traj.end_s + 1e-12)
        step_detail = f"largest error over the {window:g} s before the targets move (simulated)"
        move_detail = (f"largest error while the targets move, {traj.start_s:g}–{traj.end_s:g} s "
                       "(simulated)")
        for lab, (ep, eo) in zip(labels, norms):
            out.append(_largest(f"{lab}_position_error", ep, before, tol.position_error_m, "m",
                                step_detail))
            out.append(_largest(f"{lab}_orientation_error", eo, before, tol.orientation_error,
                                "-", step_detail))
        for lab, (ep, eo) in zip(labels, norms):
            out.append(_largest(f"{lab}_tracking_position_error", ep, moving,
                                traj.position_error_bound_m, "m", move_detail))
            out.append(_largest(f"{lab}_tracking_orientation_error", eo, moving,
                                traj.orientation_error_bound, "-", move_detail))
        for lab, (ep, eo) in zip(labels, norms):
            out.append(convergence_check(f"{lab}_final_position_error", t, ep,
                                         tol.position_error_m, window, "m"))
            out.append(convergence_check(f"{lab}_final_orientation_error", t, eo,
                                         tol.orientation_error, window, "-"))
        return out

    def tracking_plot(self, arrays: dict[str, np.ndarray], path: Path, titles: Sequence[str],
                      what: str) -> list[Path]:
        """Error norms around the trajectory phase with their bounds (none without one)."""
        traj = self.trajectory
        if traj is None:
            return []
        t = arrays["t"]
        mask = t >= traj.start_s - self.cfg.tolerances.final_window_s - 1e-12
        panels, bounds = [], {}
        for b, title in enumerate(titles):
            ep, eo = self.error_norms(arrays, self.error_key, b)
            bounds[len(panels)] = traj.position_error_bound_m
            panels.append((f"{title}: ‖e_P‖", ["‖e_P‖"], ep[mask], "m"))
            bounds[len(panels)] = traj.orientation_error_bound
            panels.append((f"{title}: ‖e_O‖", ["‖e_O‖"], eo[mask], "-"))
        return [plots.component_panels(
            path, t[mask], panels, hlines=bounds,
            title=f"{what}: errors while the targets move ({traj.start_s:g}–{traj.end_s:g} s) "
                  "and after, bounds dashed (simulated)")]

    # -- snapshots (seed Figs. 19, 21) ---------------------------------------------------------
    def snapshot_instants(self, arrays: dict[str, np.ndarray]) -> list[tuple[int, str]]:
        """Start, half-way to the step target, (with a trajectory: the targets start to move,
        half-way along the path,) the end."""
        t, n = arrays["t"], len(arrays["t"])
        ep = self.error_norms(arrays, self.error_key, 0)[0]
        half = np.flatnonzero(ep <= 0.5 * ep[0])
        out = [(0, "start"), (int(half[0]) if half.size else n // 4, "half-way to the step target")]
        traj = self.trajectory
        if traj is None:
            out.append((n // 2, "step target held"))
        else:
            out.append((int(np.searchsorted(t, traj.start_s)), "step converged, targets start to move"))
            out.append((int(np.searchsorted(t, traj.start_s + 0.5 * traj.duration_s)),
                        "half-way along the moving targets' path"))
        out.append((n - 1, "end"))
        return out

    def desired_tcp_positions(self, arrays: dict[str, np.ndarray], k: int,
                              ) -> dict[str, np.ndarray]:
        """Desired TCP positions [m, world] at row ``k`` (for the target markers)."""
        return {}

    def snapshot_markers(self, k: int, arrays: dict[str, np.ndarray]) -> MarkerSource:
        """The desired TCP positions of that instant, as green dots."""
        return [Marker((tuple(float(v) for v in p),), f"{side[0].upper()} target", TARGET_RGB)
                for side, p in self.desired_tcp_positions(arrays, k).items()]

    def case_summary(self, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
        out = super().case_summary(arrays)
        e = arrays[self.error_key]
        out["final_error_norms"] = {
            f"{lab}_{kind}": float(np.linalg.norm(e[-1, 6 * b + 3 * k:6 * b + 3 * k + 3]))
            for b, lab in enumerate(self.labels)
            for k, kind in enumerate(("position", "orientation"))
        }
        return out


def _largest(name: str, values: np.ndarray, mask: np.ndarray, limit: float, unit: str,
             detail: str) -> Check:
    """Largest value over ``mask`` at most ``limit`` (NaN, and fails, when the mask is empty)."""
    value = float(np.nanmax(values[mask])) if np.any(mask) else float("nan")
    return check_at_most(name, value, limit, unit, detail)


def continuous_quaternions(quats: np.ndarray, reference: np.ndarray | None = None,
                           ) -> np.ndarray:
    """Quaternions (n, 4) with signs chosen so consecutive rows (or each row and the row of
    ``reference``) lie in one hemisphere: q and −q are one rotation, and a plot of the stored
    (w ≥ 0) values jumps where w crosses zero."""
    q = np.array(quats, dtype=float)
    if reference is not None:
        q[np.einsum("ij,ij->i", q, reference) < 0.0] *= -1.0
        return q
    if len(q) > 1:
        flips = np.einsum("ij,ij->i", q[1:], q[:-1]) < 0.0
        q[1:] *= np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)[:, None]
    return q


def pose_panels(desired: np.ndarray, actual: np.ndarray, labels: list[str]) -> list[tuple]:
    """Position and quaternion panels (desired vs actual) of frames packed 7 per row block
    (x, y, z, qx, qy, qz, qw) for :func:`harvest_sim.plots.desired_vs_actual`; the quaternions
    are drawn sign-continuous (desired along time, actual next to desired)."""
    panels = []
    for b, lab in enumerate(labels):
        pos, quat = slice(7 * b, 7 * b + 3), slice(7 * b + 3, 7 * b + 7)
        q_d = continuous_quaternions(desired[:, quat])
        panels.append((f"{lab} position", list("xyz"), desired[:, pos], actual[:, pos], "m"))
        panels.append((f"{lab} quaternion", ["qx", "qy", "qz", "qw"], q_d,
                       continuous_quaternions(actual[:, quat], q_d), "-"))
    return panels
