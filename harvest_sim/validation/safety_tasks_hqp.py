"""Seed §3.1.2.1 (Figs. 12–17): HQP safety tasks against a sinusoid that drives joints past limits."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from harvest_sim import plots
from harvest_sim.exceptions import ScenarioError
from harvest_sim.runner import PairSpec, SafetySpec, TickContext, WallSpec
from harvest_sim.validation.base import SIDES, ValidationCase
from harvest_sim.validation.self_collision_labels import pair_label, seed_pair_groups


class SafetyTasksCase(ValidationCase):
    """Seed §3.1.2.1: limits > base wall > self-collision > sinusoid (Figs. 13–16)."""

    title = "HQP safety tasks (seed §3.1.2.1, Figs. 12–17)"
    POINT_FRAMES = {"elbow": "elbow_frame", "wrist": "wrist_frame", "tcp": "tcp_frame",
                    "flange": "flange_frame"}

    def controller(self) -> Any:
        from control.hqp import Level
        from control.tasks import (
            Point,
            Posture,
            SelfCollision,
            VirtualWall,
            seed_self_collision_pairs,
        )

        cfg, gains, model = self.cfg, self.control_cfg.gains, self.model
        h = cfg.wall_height_m
        # P1, P2, P3 counter-clockwise seen from above: the normal points up (allowed side)
        plane = [[0.0, 0.0, h], [1.0, 0.0, h], [0.0, 1.0, h]]
        points = {f"{side}_{kind}": Point(getattr(model, self.POINT_FRAMES[kind])(side))
                  for side in SIDES for kind in cfg.wall_points}
        wall = VirtualWall("base_wall", plane, list(points.values()), frame="base_link",
                           d_min=cfg.wall_d_min_m, gain=gains.wall)
        collision = SelfCollision("self_collision", seed_self_collision_pairs(model),
                                  d_min=cfg.self_collision_d_min_m, gain=gains.self_collision)
        joints = model.groups["arm_left"] + model.groups["arm_right"]
        self.sine_joints = joints
        k = len(model.groups["arm_left"])
        phase = [cfg.sinusoid_phase_rad + (i % k) * cfg.sinusoid_phase_step_rad
                 for i in range(len(joints))]
        amplitude = [cfg.sinusoid_amplitude_rad_s * cfg.sinusoid_scale.get(j, 1.0) for j in joints]
        bad = sorted(set(cfg.sinusoid_scale) - set(joints))
        if bad:
            raise ScenarioError(
                f"{self.scenario.source_path}: validation.sinusoid_scale: unknown joints {bad}; "
                f"allowed: {', '.join(joints)}"
            )
        self.sine = (np.asarray(amplitude), 2.0 * np.pi * cfg.sinusoid_frequency_hz,
                     np.asarray(phase))
        sinusoid = Posture("sinusoid", joints, amplitude=amplitude,
                           frequency=cfg.sinusoid_frequency_hz, phase=phase)
        self.safety = SafetySpec(
            walls=(WallSpec("base_wall", "base_link", (0.0, 0.0, h), (0.0, 0.0, 1.0), points,
                            cfg.wall_d_min_m),),
            pairs=tuple(PairSpec(pair_label(a, b), a, b, d)
                        for (a, b), d in zip(collision.pairs, collision.d_mins)),
        )
        return self.hqp([self.limit_level(), Level([wall], name="wall"),
                         Level([collision], name="self_collision"),
                         Level([sinusoid], name="sinusoid")])

    def on_tick(self, ctx: TickContext) -> None:
        ctx.params["sinusoid.time"] = ctx.t
        amp, omega, phase = self.sine
        idx = [self.model.q_index(j) for j in self.sine_joints]
        ctx.runner.recorder.series("sinusoid_reference", [self.model.q_names[i] for i in idx],
                                   amp * np.sin(omega * ctx.t + phase))

    def case_summary(self, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
        out = super().case_summary(arrays)
        q_d = arrays["q_d"]
        model = self.model
        margin = self.cfg.controller_limit_margin_rad
        at_limit = []
        for j in self.sine_joints:
            i = model.q_index(j)
            lo, hi = model.q_lower[i] + margin, model.q_upper[i] - margin
            if np.any(q_d[:, i] <= lo + 1e-3) or np.any(q_d[:, i] >= hi - 1e-3):
                at_limit.append(j)
        out["joints_that_reached_their_limit"] = at_limit
        return out

    def case_plots(self, arrays: dict[str, np.ndarray], plot_dir: Path) -> list[Path]:
        t, mon = arrays["t"], self.runner.monitor
        paths = []
        names = list(arrays["wall_distance_names"])
        groups = {f"{side} arm: control points vs the base wall": [
            i for i, n in enumerate(names) if n.split(":")[1].startswith(side)] for side in SIDES}
        paths.append(plots.distance_panels(
            plot_dir / "wall_distances.png", t, arrays["wall_distance"], names, mon.wall_d_min,
            groups, title="Distance of elbows, wrists and tools from the wall on the base "
                          "(simulated; seed Fig. 15)", cols=2))
        pnames = list(arrays["self_collision_distance_names"])
        paths.append(plots.distance_panels(
            plot_dir / "self_collision_distances.png", t, arrays["self_collision_distance"],
            pnames, mon.pair_d_min, seed_pair_groups(self.safety.pairs),
            title="Self-collision distances (simulated; seed Fig. 16)", cols=3))
        return paths
