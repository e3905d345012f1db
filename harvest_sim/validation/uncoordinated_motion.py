"""Seed §3.1.2.2, first simulation (Figs. 18–19): each end-effector to its own offset pose, HQP."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from control.spatial import matrix_to_quat, rpy_to_matrix
from harvest_sim import plots
from harvest_sim.sim.runner import TickContext
from harvest_sim.validation.base import (
    SIDES,
    Check,
    pose_matrix,
    quat_names,
    rotation_error,
    world_rate,
    xyz_names,
)
from harvest_sim.validation.pose import PoseCase, pose_panels


class UncoordinatedCase(PoseCase):
    """Seed §3.1.2.2, first simulation: each TCP to its own offset pose (Fig. 18)."""

    title = "HQP uncoordinated motion (seed §3.1.2.2, Fig. 18)"
    snapshot_figure = "Fig. 19"
    labels = ("left", "right")
    error_key = "ee_error"

    def controller(self) -> Any:
        from control.hqp import Level
        from control.tasks import Uncoordinated

        task = Uncoordinated("uncoordinated", gain=self.control_cfg.gains.task)
        return self.hqp([self.limit_level(),
                         Level([task], name="uncoordinated", damping=self.damping())])

    def targets(self, t: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Desired TCP pose (4×4) and twist [v; ω] (world) of each side at time t.

        Step: p_0 + s Δp, R_0 R_rpy(s rpy); trajectory: further + σ Δp₂, · R_rpy(σ rpy₂).
        """
        s, sd, sig, sigd = self.progress(t)
        traj = self.trajectory
        h = 1e-4  # [s] for the numeric angular rate of the composed rotation
        s_h, _, sig_h, _ = self.progress(t + h)
        out = {}
        for side in SIDES:
            off = getattr(self.cfg, side)
            p0, r0 = self.pose0[side][:3, 3], self.pose0[side][:3, :3]
            dp, rpy = np.asarray(off.delta_p_m), np.asarray(off.rpy_rad)
            p_d, v_d = p0 + s * dp, sd * dp
            r_d, r_h = r0 @ rpy_to_matrix(s * rpy), r0 @ rpy_to_matrix(s_h * rpy)
            if traj is not None:
                move = getattr(traj, side)
                dp2, rpy2 = np.asarray(move.delta_p_m), np.asarray(move.rpy_rad)
                p_d, v_d = p_d + sig * dp2, v_d + sigd * dp2
                r_d, r_h = r_d @ rpy_to_matrix(sig * rpy2), r_h @ rpy_to_matrix(sig_h * rpy2)
            omega = world_rate(r_d, r_h, h) if sd > 0 or sigd > 0 else np.zeros(3)
            out[side] = (pose_matrix(p_d, r_d), np.r_[v_d, omega])
        return out

    def on_tick(self, ctx: TickContext) -> None:
        from control.tasks import uncoordinated_targets

        tg = self.targets(ctx.t)
        ctx.phase = self.phase(ctx.t)
        ctx.params.update(uncoordinated_targets("uncoordinated", tg["left"][0], tg["right"][0],
                                                tg["left"][1], tg["right"][1]))
        errors, desired, actual = [], [], []
        for side in SIDES:
            pose_d, pose = tg[side][0], self.tcp_pose(side)
            errors += [pose_d[:3, 3] - pose[:3, 3], rotation_error(pose_d[:3, :3], pose[:3, :3])]
            desired += [pose_d[:3, 3], matrix_to_quat(pose_d[:3, :3])]
            actual += [pose[:3, 3], matrix_to_quat(pose[:3, :3])]
        self.record_errors(ctx, self.error_key, SIDES, errors)
        names = [n for side in SIDES for n in xyz_names(f"{side}_p") + quat_names(f"{side}_")]
        ctx.runner.recorder.series("ee_desired", names, np.concatenate(desired))
        ctx.runner.recorder.series("ee_actual", names, np.concatenate(actual))

    def case_checks(self, arrays: dict[str, np.ndarray]) -> list[Check]:
        return self.convergence(arrays, self.error_key, SIDES)

    def case_plots(self, arrays: dict[str, np.ndarray], plot_dir: Path) -> list[Path]:
        t = arrays["t"]
        paths = [plots.component_panels(
            plot_dir / "ee_errors.png", t,
            self.error_panels(arrays, self.error_key, SIDES, ("left EE", "right EE")),
            title="Uncoordinated motion: end-effector errors (simulated; seed Fig. 18)")]
        d, a = arrays["ee_desired"], arrays["ee_actual"]
        panels = pose_panels(d, a, [f"{side} EE" for side in SIDES])
        paths.append(plots.desired_vs_actual(
            plot_dir / "ee_desired_vs_actual.png", t, panels,
            title="Uncoordinated motion: desired (dashed) vs simulated end-effector poses"))
        paths += self.tracking_plot(arrays, plot_dir / "ee_tracking_errors.png",
                                    ("left EE", "right EE"), "Uncoordinated motion")
        return paths

    def desired_tcp_positions(self, arrays: dict[str, np.ndarray], k: int,
                              ) -> dict[str, np.ndarray]:
        d = arrays["ee_desired"][k]
        return {side: d[7 * b:7 * b + 3] for b, side in enumerate(SIDES)}
