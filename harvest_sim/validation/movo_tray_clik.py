"""Seed §3.1.1 (Figs. 10–11): MOVO carries a 40 cm tray with both hands, Set-Based CLIK."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from harvest_sim import plots
from harvest_sim.sim.runner import ControlStep, SafetySpec, TickContext, WallSpec
from harvest_sim.snapshots import Marker, MarkerSource
from harvest_sim.validation.base import SIDES, Check, check_at_least, ramp, xyz_names
from harvest_sim.validation.coordinated_motion import CoordinatedCase


class MovoTrayCase(CoordinatedCase):
    """Seed §3.1.1 (Figs. 10–11): MOVO carries a 40 cm tray, Set-Based CLIK.

    Hierarchy: (1) set-based limits of joints 2, 4, 6 of both arms (+ velocity scaling),
    (2) six set-based walls forming a box around each arm base frame, (3) the coordinated task
    towards an absolute pose behind the start, turned about a world axis; relative pose held.
    """

    title = "Set-Based CLIK on MOVO, dual-arm tray (seed §3.1.1, Fig. 11)"
    error_figure = "Fig. 11a–b"
    snapshot_figure = "Fig. 10b"
    AXES = "xyz"

    # -- start pose: the hands hold the tray -----------------------------------------------------
    def initial_q(self) -> np.ndarray:
        q = super().initial_q()
        if self.cfg.start_solve_s <= 0.0:
            return q
        return self._solve_tray_grip(q)

    def _solve_tray_grip(self, q: np.ndarray) -> np.ndarray:
        """Kinematic solve before t = 0 (no physics): hands ``tray_length_m`` apart, base locked."""
        from control.hqp import Level
        from control.tasks import Coordinated, DofSwitch, coordinated_targets

        model, alpha = self.model, self.cfg.alpha
        lock = DofSwitch("start_lock", locked=("base",))
        task = Coordinated("start_grip", alpha=alpha, gain=self.control_cfg.gains.task)
        self.hqp([Level([lock]), self.limit_level(), Level([task], damping=self.damping())])
        solver = self.hqp_controller
        pose_l = model.frame_pose(model.tcp_frame("left"), q)
        pose_r = model.frame_pose(model.tcp_frame("right"), q)
        params = coordinated_targets("start_grip", pose_l, pose_r, alpha)
        p_rel = params["start_grip.rel_position"]
        params["start_grip.rel_position"] = p_rel / np.linalg.norm(p_rel) * self.cfg.tray_length_m
        params["start_lock.lock_base"] = 1.0
        solver.set_params(params)
        dt = self.control_cfg.dt
        for _ in range(int(round(self.cfg.start_solve_s / dt))):
            res = solver.step(q)
            q = model.integrate(q, res.zeta, dt)
        self.activity.clear()
        return q

    def limit_level(self) -> Any:
        from control.hqp import Level
        from control.tasks import JointPositionLimits, JointVelocityLimits

        return Level([JointPositionLimits(gain=self.control_cfg.gains.joint_limit, margin=0.0),
                      JointVelocityLimits()], name="limits")

    # -- the box ---------------------------------------------------------------------------------
    def box(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) corners of the box in the arm's mount frame [m] (left mirrored in x)."""
        lo, hi = np.asarray(self.cfg.box_lower_m, float), np.asarray(self.cfg.box_upper_m, float)
        if side == "left":
            lo, hi = np.array([-hi[0], lo[1], lo[2]]), np.array([-lo[0], hi[1], hi[2]])
        return lo, hi

    @staticmethod
    def wall_plane(axis: int, value: float, inside_positive: bool) -> tuple[list, np.ndarray]:
        """Three points of the plane {x_axis = value} ordered so the normal points inside."""
        e = np.eye(3)
        p1 = e[axis] * value
        u, v = e[(axis + 1) % 3], e[(axis + 2) % 3]  # u × v = +e[axis]
        if inside_positive:
            pts = [p1, p1 + u, p1 + v]
        else:
            pts = [p1, p1 + v, p1 + u]
        normal = e[axis] * (1.0 if inside_positive else -1.0)
        return [list(map(float, x)) for x in pts], normal

    def controller(self) -> Any:
        from control.clik import SetBasedClik, Thresholds
        from control.hqp import Hierarchy, Level
        from control.tasks import (
            Coordinated,
            JointPositionLimits,
            JointVelocityLimits,
            Point,
            VirtualWall,
        )

        cfg, model, gains = self.cfg, self.model, self.control_cfg.gains
        self.limit_names = [f"arm_{side}_{j}_joint" for side in SIDES for j in cfg.limit_joints]
        limits = JointPositionLimits("joint_limits", joints=self.limit_names,
                                     gain=gains.joint_limit)
        point_frames = {"tcp": model.tcp_frame, "wrist": model.wrist_frame,
                        "elbow": model.elbow_frame}
        walls, wall_specs, self.wall_rows = [], [], []
        for side in SIDES:
            lo, hi = self.box(side)
            mount = model.mount_frame(side)
            points = {k: Point(point_frames[k](side)) for k in cfg.wall_points}
            for axis in range(3):
                for bound, inside_pos, tag in ((lo[axis], True, "min"), (hi[axis], False, "max")):
                    name = f"wall_{side}_{self.AXES[axis]}{tag}"
                    plane, normal = self.wall_plane(axis, float(bound), inside_pos)
                    walls.append(VirtualWall(name, plane, list(points.values()), frame=mount,
                                             d_min=0.0, gain=gains.wall))
                    wall_specs.append(WallSpec(name, mount, tuple(plane[0]), tuple(normal),
                                               points, 0.0))
                    self.wall_rows += [f"{name}:{k}" for k in points]
        coordinated = Coordinated("coordinated", alpha=cfg.alpha, gain=gains.task)
        hierarchy = Hierarchy([Level([limits, JointVelocityLimits()], name="joint_limits"),
                               Level(walls, name="walls"),
                               Level([coordinated], name="coordinated")])
        joint_th = Thresholds(cfg.joint_limit_safety_margin_rad,
                              cfg.joint_limit_activation_margin_rad)
        wall_th = Thresholds(cfg.wall_safety_margin_m, cfg.wall_activation_margin_m)
        thresholds = {"joint_limits": joint_th, **{w.name: wall_th for w in walls}}
        damping = self.control_cfg.damping
        clik = SetBasedClik(model, hierarchy, dt=self.control_cfg.dt, thresholds=thresholds,
                            set_gain=cfg.set_gain, epsilon=damping.epsilon,
                            lambda_max=damping.lambda_max)
        self.clik = clik
        self.safety = SafetySpec(walls=tuple(wall_specs))
        self.set_names = [f"limit:{j}" for j in self.limit_names] + self.wall_rows
        n_points = len(cfg.wall_points)

        def controller(q_d: np.ndarray, ctx: TickContext) -> ControlStep:
            res = clik.step(q_d, ctx.params)
            active = np.zeros(len(self.set_names))
            for task, rows in res.active_rows.items():
                self.activity[task] = self.activity.get(task, 0) + 1
                for r in rows:
                    if task == "joint_limits":
                        active[int(r)] = 1.0
                    else:
                        w = [i for i, n in enumerate(self.wall_rows) if n.startswith(task + ":")]
                        active[len(self.limit_names) + w[int(r) % n_points]] = 1.0
            ctx.runner.recorder.series("set_active", self.set_names, active)
            names = [n for n, a in zip(self.set_names, active) if a]
            return ControlStep.of(res, active=names)

        return controller

    def targets(self, t: float, r_l: np.ndarray) -> tuple:
        """Constant (or ramped) absolute target behind the start, turned; relative pose held."""
        from control.spatial import axis_angle_matrix

        cfg = self.cfg
        s, sd = ramp(t, cfg.ramp_s)
        p_a0, r_a0, p_rel0, r_rel0 = self.frames0
        yaw0 = self.q0[self.model.q_index("base_yaw")]
        c, si = np.cos(yaw0), np.sin(yaw0)
        offset = np.array([[c, -si, 0.0], [si, c, 0.0], [0.0, 0.0, 1.0]]) @ np.asarray(
            cfg.target_offset_m)
        axis = np.eye(3)[self.AXES.index(cfg.target_rotation_axis)]
        angle = np.deg2rad(cfg.target_rotation_deg)
        r_a = axis_angle_matrix(axis, s * angle) @ r_a0
        omega = axis * angle * sd
        return (p_a0 + s * offset, r_a, np.r_[sd * offset, omega], p_rel0, r_rel0, np.zeros(6))

    def on_tick(self, ctx: TickContext) -> None:
        super().on_tick(ctx)
        rows = []
        for side in SIDES:
            mount = self.sim.link_pose(self.model.mount_frame(side))
            tcp = self.tcp_pose(side)
            rows.append(mount[:3, :3].T @ (tcp[:3, 3] - mount[:3, 3]))
        ctx.runner.recorder.series("tcp_in_mount", xyz_names("left_") + xyz_names("right_"),
                                   np.concatenate(rows))

    def case_summary(self, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
        out = super().case_summary(arrays)
        act = arrays["set_active"] > 0.5
        out["set_based_tasks_that_became_active"] = {
            n: {"active_ticks": int(act[:, i].sum()),
                "first_active_s": float(arrays["t"][np.argmax(act[:, i])])}
            for i, n in enumerate(arrays["set_active_names"]) if act[:, i].any()}
        out["start_tray_length_m"] = float(np.linalg.norm(self.frames0[2]))
        return out

    def notes(self, summary: dict[str, Any]) -> str:
        active = ", ".join(summary["set_based_tasks_that_became_active"]) or "none"
        return f"set-based tasks that became active: {active}"

    def case_checks(self, arrays: dict[str, np.ndarray]) -> list[Check]:
        out = super().case_checks(arrays)
        # the physical sets of the set-based tasks, measured on the simulated robot
        margin = arrays["joint_margin"]
        names = list(arrays["joint_margin_names"])
        idx = [names.index(n) for n in self.limit_names]
        out.append(check_at_least("set_joint_limits_2_4_6", float(np.min(margin[:, idx])),
                                  0.0 - self.cfg.tolerances.joint_limit_rad, "rad",
                                  "smallest margin of the limited joints to their URDF limits"))
        return out

    def case_plots(self, arrays: dict[str, np.ndarray], plot_dir: Path) -> list[Path]:
        paths = super().case_plots(arrays, plot_dir)
        t, cfg = arrays["t"], self.cfg
        for b, side in enumerate(SIDES):
            lo, hi = self.box(side)
            paths.append(plots.box_panels(
                plot_dir / f"box_{side}.png", t, arrays["tcp_in_mount"][:, 3 * b:3 * b + 3],
                lo, hi, frame=f"{side} arm base frame", safety_margin=cfg.wall_safety_margin_m,
                title=f"{side} end-effector in its arm base frame and the virtual box walls "
                      "(simulated; seed Fig. 11)"))
        model = self.model
        idx = [model.q_index(n) for n in self.limit_names]
        margin = cfg.joint_limit_safety_margin_rad
        paths.append(plots.joint_panels(
            plot_dir / "limited_joints.png", t, arrays["q"][:, idx], self.limit_names,
            model.q_lower[idx], model.q_upper[idx], reference=None, safety_margin=margin,
            title=f"Joints 2, 4, 6 (simulated), URDF limits and safety thresholds {margin:g} rad "
                  "inside (seed Fig. 11e–f)", unit="rad"))
        paths.append(plots.active_tasks(
            plot_dir / "set_based_active.png", t, arrays["set_active"] > 0.5,
            list(arrays["set_active_names"]), title="Set-based tasks active over time"))
        return paths

    # -- snapshots -----------------------------------------------------------------------------
    def snapshot_instants(self, arrays: dict[str, np.ndarray]) -> list[tuple[int, str]]:
        """Start, half-way to the target, the first set-based task activation, the end."""
        n = len(arrays["t"])
        out = super().snapshot_instants(arrays)[:2]
        active = np.flatnonzero((arrays["set_active"] > 0.5).any(axis=1))
        if active.size:
            name = arrays["set_active_names"][int(np.argmax(arrays["set_active"][active[0]]))]
            out.append((int(active[0]), f"first set-based task active: {name}"))
        out += [(n // 2, "tray carried"), (n - 1, "end")]
        return out

    def snapshot_markers(self, k: int, arrays: dict[str, np.ndarray]) -> MarkerSource:
        """The targets, and the tray as a line between the two TCPs with its length."""
        targets = list(super().snapshot_markers(k, arrays))

        def markers(sim: Any) -> list[Marker]:
            pl, pr = (sim.link_pose(self.model.tcp_frame(side))[:3, 3] for side in SIDES)
            tray = Marker((tuple(pl), tuple(pr)), f"tray {np.linalg.norm(pr - pl):.3f} m",
                          (40, 60, 220))
            return [*targets, tray]

        return markers
