"""Seed §3.1.2.1 (Figs. 12–17): HQP safety tasks against a sinusoid that drives joints past limits."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from harvest_sim import plots
from harvest_sim.exceptions import ScenarioError
from harvest_sim.sim.runner import PairSpec, SafetySpec, TickContext, WallSpec
from harvest_sim.snapshots import Marker, MarkerSource
from harvest_sim.validation.base import SIDES, ValidationCase, pair_points, point_world
from harvest_sim.validation.self_collision_labels import pair_label, seed_pair_groups


class SafetyTasksCase(ValidationCase):
    """Seed §3.1.2.1: limits > base wall > self-collision > sinusoid (Figs. 13–16)."""

    title = "HQP safety tasks (seed §3.1.2.1, Figs. 12–17)"
    snapshot_figure = "Fig. 17"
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

    # -- snapshots (seed Fig. 17) --------------------------------------------------------------
    def snapshot_instants(self, arrays: dict[str, np.ndarray]) -> list[tuple[int, str]]:
        """Start, a joint closest to its URDF limit, the closest wall approach, the closest
        self-collision approach, the end."""
        mon, n = self.runner.monitor, len(arrays["t"])
        margin = arrays["joint_margin"]
        kj = int(np.nanargmin(np.nanmin(margin, axis=1)))
        self._snap_joint = (kj, str(arrays["joint_margin_names"][int(np.nanargmin(margin[kj]))]))
        wall = arrays["wall_distance"] - mon.wall_d_min[None, :]
        kw = int(np.nanargmin(np.nanmin(wall, axis=1)))
        self._snap_wall = (kw, int(np.nanargmin(wall[kw])))
        pair = arrays["self_collision_distance"] - mon.pair_d_min[None, :]
        kp = int(np.nanargmin(np.nanmin(pair, axis=1)))
        self._snap_pair = (kp, int(np.nanargmin(pair[kp])))
        wname = str(arrays["wall_distance_names"][self._snap_wall[1]]).split(":")[1]
        pname = str(arrays["self_collision_distance_names"][self._snap_pair[1]])
        joint = self._snap_joint[1]
        return [(0, "start"),
                (kj, f"{joint} closest to its limit ({margin[kj].min():.3f} rad left)"),
                (kw, f"closest to the base wall: {wname.replace('_', ' ')}"),
                (kp, f"closest self-collision pair: {pname}"),
                (n - 1, "end")]

    def snapshot_markers(self, k: int, arrays: dict[str, np.ndarray]) -> MarkerSource:
        """The wall distance (point to plane) and the pair distance (point to point) drawn at
        their closest instants, and the joint at its limit."""
        markers = []
        if k == self._snap_joint[0]:
            joint = self._snap_joint[1]
            markers.append(lambda sim: [Marker(
                (tuple(sim.link_pose(sim.link_name(sim.joint_index(joint)))[:3, 3]),),
                "limit", (230, 120, 0))])
        if k == self._snap_wall[0]:
            col = self._snap_wall[1]
            wall = self.safety.walls[0]
            spec = list(wall.points.values())[col]
            d = float(arrays["wall_distance"][k, col])

            def wall_marker(sim):
                pt = point_world(sim, spec)
                frame = sim.link_pose(wall.frame)
                normal = frame[:3, :3] @ np.asarray(wall.normal, float)
                origin = frame[:3, :3] @ np.asarray(wall.origin, float) + frame[:3, 3]
                foot = pt - float(np.dot(pt - origin, normal)) * normal
                return [Marker((tuple(pt), tuple(foot)), f"wall {d:.3f} m", (200, 30, 30))]

            markers.append(wall_marker)
        if k == self._snap_pair[0]:
            pair = self.safety.pairs[self._snap_pair[1]]
            d = float(arrays["self_collision_distance"][k, self._snap_pair[1]])
            markers.append(lambda sim: [Marker(tuple(tuple(v) for v in pair_points(sim, pair)),
                                               f"{d:.3f} m", (40, 60, 220))])
        return lambda sim: [m for source in markers for m in source(sim)]
