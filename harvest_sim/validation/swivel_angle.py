"""Seed §3.1.2.3 (Figs. 22–23): end-effector poses held, both swivel angles follow a smooth
reference (internal motion)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from control.spatial import wrap_angle
from control.tasks import swivel_angle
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
    rotation_error,
)

#: Colours of the left and right arm triangles in the snapshots (RGB).
SWIVEL_RGB = ((200, 40, 160), (230, 120, 0))


class SwivelCase(ValidationCase):
    """Seed §3.1.2.3: EE poses held, swivel angles follow a quintic reference (Fig. 22)."""

    title = "HQP swivel-angle task (seed §3.1.2.3, Fig. 22)"
    snapshot_figure = "Fig. 23"

    def controller(self) -> Any:
        from control.hqp import Level
        from control.tasks import Swivel, Uncoordinated

        gains = self.control_cfg.gains
        hold = Uncoordinated("hold", gain=gains.task)
        swivels = [Swivel(f"swivel_{side}", side, gain=gains.swivel) for side in SIDES]
        self.swivel_tasks = swivels
        return self.hqp([self.limit_level(), Level([hold], name="hold", damping=self.damping()),
                         Level(swivels, name="swivel")])

    def measured_psi(self, side: str) -> float:
        pts = [self.sim.link_pose(f)[:3, 3] for f in self.swivel_tasks[SIDES.index(side)]
               .points(self.model)]
        return swivel_angle(*pts)

    def start(self) -> None:
        from control.tasks import uncoordinated_targets

        self.pose0 = {side: self.tcp_pose(side) for side in SIDES}
        self.psi0 = {side: self.measured_psi(side) for side in SIDES}
        self.hold_params = uncoordinated_targets("hold", self.pose0["left"], self.pose0["right"])

    def on_tick(self, ctx: TickContext) -> None:
        cfg = self.cfg
        s, sd = ramp(ctx.t, cfg.ramp_s)
        ctx.params.update(self.hold_params)
        psi_d, psi, drift, rot = [], [], [], []
        for side in SIDES:
            delta = getattr(cfg, f"delta_psi_{side}_rad")
            target = self.psi0[side] + s * delta
            ctx.params[f"swivel_{side}.psi"] = target
            ctx.params[f"swivel_{side}.psi_dot"] = sd * delta
            psi_d.append(target)
            psi.append(self.measured_psi(side))
            pose, pose0 = self.tcp_pose(side), self.pose0[side]
            drift.append(np.linalg.norm(pose[:3, 3] - pose0[:3, 3]))
            rot.append(np.linalg.norm(rotation_error(pose0[:3, :3], pose[:3, :3])))
        rec = ctx.runner.recorder
        rec.series("swivel_desired", list(SIDES), psi_d)
        rec.series("swivel_actual", list(SIDES), psi)
        rec.series("swivel_error", list(SIDES),
                   [wrap_angle(a - b) for a, b in zip(psi_d, psi)])
        rec.series("ee_position_drift", list(SIDES), drift)
        rec.series("ee_orientation_drift", list(SIDES), rot)

    def case_checks(self, arrays: dict[str, np.ndarray]) -> list[Check]:
        tol, t = self.cfg.tolerances, arrays["t"]
        out = []
        for i, side in enumerate(SIDES):
            out.append(convergence_check(f"{side}_swivel_error", t,
                                         np.abs(arrays["swivel_error"][:, i]),
                                         tol.swivel_error_rad, tol.final_window_s, "rad"))
            out.append(check_at_most(f"{side}_ee_position_drift",
                                     float(np.max(arrays["ee_position_drift"][:, i])),
                                     self.cfg.max_ee_drift_m, "m",
                                     "largest EE displacement over the run (simulated)"))
            out.append(check_at_most(f"{side}_ee_orientation_drift",
                                     float(np.max(arrays["ee_orientation_drift"][:, i])),
                                     self.cfg.max_ee_rotation_drift, "-",
                                     "largest EE quaternion error over the run (simulated)"))
        return out

    def case_summary(self, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
        out = super().case_summary(arrays)
        out["psi_start_rad"] = dict(self.psi0)
        out["psi_end_rad"] = dict(zip(SIDES, arrays["swivel_actual"][-1].tolist()))
        return out

    def case_plots(self, arrays: dict[str, np.ndarray], plot_dir: Path) -> list[Path]:
        t = arrays["t"]
        e = arrays["swivel_error"]
        paths = [plots.component_panels(
            plot_dir / "swivel_errors.png", t,
            [(f"{side} arm: swivel-angle error ψ_d − ψ", ["error"], e[:, [i]], "rad")
             for i, side in enumerate(SIDES)],
            title="Swivel-angle errors (simulated; seed Fig. 22)")]
        paths.append(plots.desired_vs_actual(
            plot_dir / "swivel_desired_vs_actual.png", t,
            [(f"{side} arm swivel angle", ["ψ"], arrays["swivel_desired"][:, [i]],
              arrays["swivel_actual"][:, [i]], "rad") for i, side in enumerate(SIDES)],
            title="Swivel angles: desired (dashed) vs simulated"))
        paths.append(plots.component_panels(
            plot_dir / "ee_drift.png", t,
            [("EE position drift ‖p − p₀‖", list(SIDES), arrays["ee_position_drift"], "m"),
             ("EE orientation drift ‖e_O‖", list(SIDES), arrays["ee_orientation_drift"], "-")],
            title="End-effectors held still during the internal motion (simulated)"))
        return paths

    # -- snapshots (seed Fig. 23) --------------------------------------------------------------
    def snapshot_instants(self, arrays: dict[str, np.ndarray]) -> list[tuple[int, str]]:
        """Start, a third and two thirds of the ψ_d profile, its end, the end of the run."""
        t, n = arrays["t"], len(arrays["t"])
        ramp_s = self.cfg.ramp_s
        out = [(0, "start")]
        for frac, label in ((1 / 3, "a third of the swivel motion"),
                            (2 / 3, "two thirds of the swivel motion"),
                            (1.0, "swivel reference reached")):
            k = int(np.searchsorted(t, frac * ramp_s))
            if k < n - 1:
                out.append((k, label))
        out.append((n - 1, "end"))
        return out

    def snapshot_markers(self, k: int, arrays: dict[str, np.ndarray]) -> MarkerSource:
        """Each arm's shoulder–elbow–wrist triangle (its plane turns about the shoulder–wrist
        line as ψ changes) with the measured ψ; the tool stays where it was."""
        psi = arrays["swivel_actual"][k]

        def markers(sim: Any) -> list[Marker]:
            out = []
            for i, task in enumerate(self.swivel_tasks):
                _, shoulder, elbow, wrist = (sim.link_pose(f)[:3, 3]
                                             for f in task.points(self.model))
                out.append(Marker(tuple(tuple(v) for v in (elbow, shoulder, wrist, elbow)),
                                  f"psi {psi[i]:+.2f}", SWIVEL_RGB[i]))
            return out

        return markers
