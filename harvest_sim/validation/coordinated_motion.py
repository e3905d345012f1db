"""Seed §3.1.2.2, second simulation (Figs. 20–21): absolute/relative motion with α = 0.5, HQP."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from control.spatial import matrix_to_quat, quat_error, rpy_to_matrix
from control.tasks import absolute_relative
from harvest_sim import plots
from harvest_sim.sim.runner import TickContext
from harvest_sim.validation.base import (
    Check,
    quat_names,
    rotation_error,
    world_rate,
    xyz_names,
)
from harvest_sim.validation.pose import PoseCase, pose_panels


class CoordinatedCase(PoseCase):
    """Seed §3.1.2.2, second simulation: absolute/relative motion with α = 0.5 (Fig. 20)."""

    title = "HQP coordinated motion (seed §3.1.2.2, Fig. 20)"
    error_figure = "Fig. 20"
    snapshot_figure = "Fig. 21"
    labels = ("absolute", "relative")
    error_key = "coordinated_error"

    def controller(self) -> Any:
        from control.hqp import Level
        from control.tasks import Coordinated

        task = Coordinated("coordinated", alpha=self.cfg.alpha, gain=self.control_cfg.gains.task)
        return self.hqp([self.limit_level(),
                         Level([task], name="coordinated", damping=self.damping())])

    def start(self) -> None:
        super().start()
        self.frames0 = absolute_relative(self.pose0["left"], self.pose0["right"], self.cfg.alpha)

    def targets(self, t: float, r_l: np.ndarray) -> tuple:
        """(p_a, R_a, twist_a, p_rel, R_rel, twist_rel) at time t; twists in the world frame.

        Step: p_a0 + s Δp_a (R_a held), p_rel0 + s Δp_rel, R_rel0 R_rpy(s rpy); trajectory:
        further + σ Δp_a₂, + σ Δp_rel₂, · R_rpy(σ rpy₂). ``r_l`` (the controller's left TCP
        rotation) maps the relative angular rate, defined in the left TCP frame, to the world.
        """
        s, sd, sig, sigd = self.progress(t)
        p_a0, r_a0, p_rel0, r_rel0 = self.frames0
        dpa = np.asarray(self.cfg.delta_p_abs_m)
        dpr, rpy = np.asarray(self.cfg.relative.delta_p_m), np.asarray(self.cfg.relative.rpy_rad)
        p_a, v_a = p_a0 + s * dpa, sd * dpa
        p_rel, v_rel = p_rel0 + s * dpr, sd * dpr
        r_rel = r_rel0 @ rpy_to_matrix(s * rpy)
        h = 1e-4  # [s] for the numeric angular rate of the composed rotation
        s_h, _, sig_h, _ = self.progress(t + h)
        r_rel_h = r_rel0 @ rpy_to_matrix(s_h * rpy)
        traj = self.trajectory
        if traj is not None:
            dpa2 = np.asarray(traj.delta_p_abs_m)
            dpr2, rpy2 = np.asarray(traj.relative.delta_p_m), np.asarray(traj.relative.rpy_rad)
            p_a, v_a = p_a + sig * dpa2, v_a + sigd * dpa2
            p_rel, v_rel = p_rel + sig * dpr2, v_rel + sigd * dpr2
            r_rel = r_rel @ rpy_to_matrix(sig * rpy2)
            r_rel_h = r_rel_h @ rpy_to_matrix(sig_h * rpy2)
        omega_rel = np.zeros(3)
        if sd > 0 or sigd > 0:
            # relative rate in the left frame, rotated to the world like the task's error
            omega_rel = r_l @ world_rate(r_rel, r_rel_h, h)
        return (p_a, r_a0, np.r_[v_a, 0.0, 0.0, 0.0], p_rel, r_rel, np.r_[v_rel, omega_rel])

    def on_tick(self, ctx: TickContext) -> None:
        r_l_d = self.model.frame_pose(self.model.tcp_frame("left"), ctx.q_d)[:3, :3]
        p_a_d, r_a_d, tw_a, p_rel_d, r_rel_d, tw_rel = self.targets(ctx.t, r_l_d)
        ctx.phase = self.phase(ctx.t)
        ctx.params.update({
            "coordinated.alpha": self.cfg.alpha,
            "coordinated.abs_position": p_a_d, "coordinated.abs_quaternion": matrix_to_quat(r_a_d),
            "coordinated.abs_twist": tw_a,
            "coordinated.rel_position": p_rel_d,
            "coordinated.rel_quaternion": matrix_to_quat(r_rel_d), "coordinated.rel_twist": tw_rel,
        })
        pose_l, pose_r = self.tcp_pose("left"), self.tcp_pose("right")
        p_a, r_a, p_rel, r_rel = absolute_relative(pose_l, pose_r, self.cfg.alpha)
        errors = [p_a_d - p_a, rotation_error(r_a_d, r_a), p_rel_d - p_rel,
                  pose_l[:3, :3] @ quat_error(matrix_to_quat(r_rel_d), matrix_to_quat(r_rel))]
        self.record_errors(ctx, self.error_key, self.labels, errors)
        names = xyz_names("abs_p") + quat_names("abs_") + xyz_names("rel_p") + quat_names("rel_")
        rec = ctx.runner.recorder
        rec.series("coordinated_desired", names, np.concatenate(
            [p_a_d, matrix_to_quat(r_a_d), p_rel_d, matrix_to_quat(r_rel_d)]))
        rec.series("coordinated_actual", names, np.concatenate(
            [p_a, matrix_to_quat(r_a), p_rel, matrix_to_quat(r_rel)]))

    def case_checks(self, arrays: dict[str, np.ndarray]) -> list[Check]:
        return self.convergence(arrays, self.error_key, self.labels)

    def case_plots(self, arrays: dict[str, np.ndarray], plot_dir: Path) -> list[Path]:
        t = arrays["t"]
        paths = [plots.component_panels(
            plot_dir / "coordinated_errors.png", t,
            self.error_panels(arrays, self.error_key, self.labels,
                              ("absolute frame", "relative frame")),
            title=f"Coordinated motion (α = {self.cfg.alpha:g}): absolute and relative errors "
                  f"(simulated; seed {self.error_figure})")]
        d, a = arrays["coordinated_desired"], arrays["coordinated_actual"]
        panels = pose_panels(d, a, list(self.labels))
        paths.append(plots.desired_vs_actual(
            plot_dir / "coordinated_desired_vs_actual.png", t, panels,
            title="Coordinated motion: desired (dashed) vs simulated absolute/relative poses"))
        paths += self.tracking_plot(arrays, plot_dir / "coordinated_tracking_errors.png",
                                    ("absolute frame", "relative frame"), "Coordinated motion")
        return paths

    def desired_tcp_positions(self, arrays: dict[str, np.ndarray], k: int,
                              ) -> dict[str, np.ndarray]:
        """From the desired absolute and relative positions: p_a = α p_l + (1 − α) p_r and
        p_rel = p_r − p_l give p_l = p_a − (1 − α) p_rel, p_r = p_a + α p_rel."""
        d, alpha = arrays["coordinated_desired"][k], self.cfg.alpha
        p_a, p_rel = d[0:3], d[7:10]
        return {"left": p_a - (1.0 - alpha) * p_rel, "right": p_a + alpha * p_rel}
