"""A whole-row episode (issue 17), assembled: the harvest episode with a driving base, a person
guard, a worker in the inter-row and the row's numbers.

World side: the crate follows the base (a constraint), the worker walks (harvest_sim/world/
worker.py) and its distance to the robot is the robot's person sensor (a stand-in for a person
detector, labelled so in the report); :class:`RowEvaluator` scores each bunch's reachability
from a stop in front of it. Robot side: :class:`~harvest_sim.harvest.row_policy.RowPolicy` over
a :class:`~harvest_sim.harvest.row_policy.GuardedRobot`, with the
:class:`~harvest_sim.harvest.drive.RowController` (the HQP with the base command).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from harvest_sim.config.row import drive_path
from harvest_sim.harvest.drive import RowController
from harvest_sim.harvest.episode import HarvestEpisode
from harvest_sim.harvest.evaluation import Evaluator
from harvest_sim.harvest.planning import HarvestPlanning, PlanCache, Unreachable
from harvest_sim.harvest.policy import crate_target
from harvest_sim.harvest.row_policy import (
    DRIVE_PHASES,
    SCAN_PHASES,
    WAIT_PHASES,
    GuardedRobot,
    PersonGuard,
    RowPolicy,
)
from harvest_sim.planner import HarvestPlanner

#: Arms count as moving when a commanded arm rate exceeds this [rad/s].
ARM_MOVING_RAD_S = 1e-4


class RowEvaluator(Evaluator):
    """Reachability of a bunch from a stop in front of it: the base where the robot's station
    window would have it centred on the true cut point (the same planning, safety constraints
    and crate as every station), whatever stops the robot chose."""

    def __init__(self, world, planner, controller, ready_q, crate_in_base, window_m, seed,
                 settle_speed_mps, model, base_frame) -> None:
        self._planner0, self._ctl, self._model, self._base_frame = planner, controller, model, \
            base_frame
        self._crate_in_base, self._window, self._seed = crate_in_base, window_m, seed
        self._i_x = model.q_index("base_x")
        super().__init__(world, HarvestPlanning(planner, controller, ready_q, seed), ready_q,
                         None, settle_speed_mps)

    #: bunch -> time its crate was exchanged (collected at rest in the crate) [s]
    collected: dict[int, float] = {}

    def evaluate(self, candidates, events):
        rows, cand_rows, summary = super().evaluate(candidates, events)
        if not self.collected:
            return rows, cand_rows, summary
        for r in rows:
            if r.id in self.collected:
                r.in_box, r.reachable, r.failure, r.reason = True, True, None, None
                cutter = next((c for c in candidates if c.index == r.candidate), None)
                if cutter is not None:
                    r.cycle_time_s = cutter.time_s
        return rows, cand_rows, self._summary({r.id: r for r in rows}, cand_rows)

    def bunch_speeds(self) -> np.ndarray:
        return np.array([0.0 if b.index in self.collected else self.world.bunch_speed(b.index)
                         for b in self.world.bunches])

    def truly_reachable(self, bunch_id: int) -> tuple[bool, str | None]:
        tr = self.start[bunch_id]
        q = np.asarray(self.ready_q, float).copy()
        q[self._i_x] = float(tr.cut_point[0]) - 0.5 * sum(self._window)
        base = self._model.frame_pose(self._base_frame, q)
        planner = HarvestPlanner(self._planner0.config, self._planner0.reach, base)
        planning = HarvestPlanning(planner, self._ctl, q, self._seed)
        reach = planner.check(tr.cut_point)
        if not reach.reachable:
            return False, reach.reason
        centre, floor_dz, half = self._crate_in_base
        crate = crate_target((base @ np.append(centre, 1.0))[:3], float(base[2, 3] + floor_dz),
                             half)
        try:
            planning.plan(tr.cut_point, crate(0), tr.length, q, PlanCache())
        except Unreachable as exc:
            return False, exc.reason
        return True, None


class RowEpisode(HarvestEpisode):
    """Build one whole-row episode; :meth:`run` it (arguments as HarvestEpisode)."""

    controller_class = RowController

    def world_class(self, world_cls):
        class RowWorld(world_cls):
            box_follows_base = True

        return RowWorld

    def skills_robot(self):
        cfg = self.cfg
        self.guard = PersonGuard(cfg.row.person, cfg.controller.velocity_limit_scale)
        self.guarded = GuardedRobot(self.robot, self.guard)
        return self.guarded

    def __init__(self, scenario, seed, client, video=None, on_progress=None,
                 detector=None, record: bool = True, frames_every: int = 0) -> None:
        self._last_zeta: np.ndarray | None = None
        self._timed: set[int] = set()
        super().__init__(scenario, seed, client, video, on_progress, detector, record,
                         frames_every)
        row = self.cfg.row
        self.guarded.skills = self.skills
        model = self.model
        self._arm_zeta = np.array([model.zeta_index(n) for s in ("left", "right")
                                   for n in model.groups.get(f"arm_{s}", [])])
        self.worker = None
        if row.worker is not None:
            from harvest_sim.world.worker import Worker

            self.worker = Worker(client, row.worker, self.world.robot,
                                 row.person.stop_distance_m)
            self.robot.after_physics(self._update_worker)
            self.robot.set_person_sensor(self.worker.range_m)
        self.collected: dict[int, float] = {}  # bunch -> time its crate was exchanged [s]
        self.robot.set_crate_exchange(self._exchange_crate)
        # the crate in the base frame (the robot's calibration, measured once at the start)
        base = model.frame_pose(self.profile.base_frame, self.ready_q)
        inv = np.linalg.inv(base)
        opening = (inv @ np.append(self.crate(0).opening_centre, 1.0))[:3]
        box = self.crate(0)
        self.crate_in_base = (opening, float(box.floor_z - base[2, 3]), tuple(box.inner_half))
        scan = scenario.camera.scan
        y_scan = float(np.mean(scenario.world.bunches.lateral_offset_m)) + scan.target_offset_m
        self.row_policy = RowPolicy(
            self.skills, self.policy, self.cfg, self.planner.reach, self.crate_in_base,
            drive_path(scenario), scan.target_height_m, y_scan,
            scenario.perception.fusion_radius_m, self.seed, self.on_progress)
        self.skills.observers.append(self._record_person)
        self.evaluator = RowEvaluator(self.world, self.planner, self.controller, self.ready_q,
                                      self.crate_in_base, row.stations.window_m, self.seed,
                                      self.cfg.settle_speed_mps, model, self.profile.base_frame)
        self.evaluator.collected = self.collected

    # ---- per tick ---------------------------------------------------------------------------
    def _control(self, q_d, ctx):
        if getattr(self, "guard", None) is not None and self.guard.restricted \
                and self._skills is not None:
            # a rollout was computed without the guard's DoF switches: step live
            self._skills._rollout = None
        step = super()._control(q_d, ctx)
        self._last_zeta = np.asarray(step.zeta, float)
        return step

    def _record_person(self, skills, ctx) -> None:
        """Per tick: the sensed person range and the guard's state (0 free, 1 freeze, 2 stop),
        as the guard will use them on the next tick."""
        state = {"free": 0.0, "freeze": 1.0, "stop": 2.0}[self.guard.state]
        rng = self.robot.person_range()
        self.runner.recorder.series("person", ["range_m", "guard_state"],
                                    [rng if np.isfinite(rng) else np.nan, state])

    def _exchange_crate(self) -> None:
        """World side: the bunches at rest in the crate are collected (scored as harvested)
        and put on a pallet at the start of the row; the crate is empty again."""
        import pybullet as p

        w = self.world
        pallet = np.array([self.scenario.world.placement.along_row_m - 1.5, -1.6, 0.15])
        for b in w.bunches:
            tr = w.truth(b.index)
            if b.index in self.collected or b.on_vine or b.attach_constraint is not None:
                continue
            if w.box.contains(w.client, tr.centroid) and \
                    w.bunch_speed(b.index) < 5 * self.cfg.settle_speed_mps:
                self.collected[b.index] = self.runner.t
                k = len(self.collected)
                pos = pallet + np.array([0.25 * (k % 6), 0.25 * (k // 6), 0.0])
                p.resetBasePositionAndOrientation(b.body, pos.tolist(), [0, 0, 0, 1],
                                                  physicsClientId=w.client)
                p.resetBaseVelocity(b.body, [0, 0, 0], [0, 0, 0], physicsClientId=w.client)
                p.changeDynamics(b.body, -1, mass=0.0, physicsClientId=w.client)

    def _update_worker(self) -> None:
        z = self._last_zeta
        moving = z is not None and bool(np.max(np.abs(z[self._arm_zeta]), initial=0.0)
                                        > ARM_MOVING_RAD_S)
        self.worker.update(self.runner.t, moving)

    # ---- the episode ------------------------------------------------------------------------
    def _act(self) -> None:
        self.row_policy.run()
        self.guarded.passive = True  # the robot holds while the world settles
        self._settle()

    def results(self) -> dict[str, Any]:
        # the candidates' times were read on the skills' clock (it waits while the robot stops
        # for a person): simulated time for the report and the evaluator's event matching
        for c in self.policy.candidates:
            if id(c) in self._timed or c.t_end_s is None:
                continue
            self._timed.add(id(c))
            for name in ("t_start_s", "t_end_s"):
                if getattr(c, name) is not None:
                    setattr(c, name, self.guarded.to_sim_time(getattr(c, name)))
        out = super().results()
        out["row"] = self.row_summary(out)
        if self.worker is not None:  # an arm moving inside the stop distance is a violation
            n = int(self.worker.arm_moving_inside_stop_ticks)
            out["safety"]["violations"]["person_arm_moving_inside_stop_distance"] = n
            out["safety"]["violations_count"] += n
        return out

    def row_summary(self, out: dict[str, Any]) -> dict[str, Any]:
        """The robot's account of the row, the worker's closest approach, the grower's
        numbers (bunches, kg and metres of row per hour of robot time, time shares, what was
        left on the vine and why)."""
        rp = self.row_policy
        own = rp.summary()
        sim_t = max(self.t, 1e-9)
        hours = sim_t / 3600.0
        rows = out["bunches"]
        start = self.evaluator.start
        in_box = [r for r in rows if r["in_box"]]
        own["crate"]["collected_in_exchanges"] = sorted(self.collected)
        kg = float(sum(start[r["id"]].mass for r in in_box))
        xs = [st["base"][0] for st in own["stations"]]
        lo, hi = self.cfg.row.stations.window_m
        covered = (max(xs) + hi) - (min(xs) + lo) if xs else 0.0
        phases = dict(self.skills.phase_time)
        total = sum(phases.values()) or 1.0
        drive = sum(phases.get(p, 0.0) for p in DRIVE_PHASES)
        scan = sum(phases.get(p, 0.0) for p in SCAN_PHASES)
        wait = sum(phases.get(p, 0.0) for p in WAIT_PHASES)
        other = phases.get("settle", 0.0) + phases.get("done", 0.0) + phases.get("start", 0.0)
        pick = total - drive - scan - wait - other
        missed = [r for r in rows if not r["in_box"]]
        left = [r for r in missed if not r["cut"]]  # still hanging on the vine
        reasons: dict[str, int] = {}
        for r in left:
            reasons[r["failure"] or "unknown"] = reasons.get(r["failure"] or "unknown", 0) + 1
        lost: dict[str, int] = {}
        for r in missed:
            if r["cut"]:
                lost[r["failure"] or "unknown"] = lost.get(r["failure"] or "unknown", 0) + 1
        grower = {
            "robot_time_h": hours,
            "bunches_per_h": len(in_box) / hours,
            "kg_per_h": kg / hours,
            "kg_in_crate": kg,
            "row_m_per_h": covered / hours,
            "row_covered_m": covered,
            "driven_m": own["driven_m"],
            "time_share": {"driving": drive / total, "scanning": scan / total,
                           "picking": pick / total, "waiting_for_worker": wait / total,
                           "other": other / total},
            "left_on_vine_share": len(left) / len(rows) if rows else None,
            "left_on_vine_reasons": dict(sorted(reasons.items())),
            "cut_not_in_crate": len(missed) - len(left),
            "cut_not_in_crate_reasons": dict(sorted(lost.items())),
        }
        worker = None
        if self.worker is not None:
            worker = {**self.worker.summary(self.runner.dt),
                      "frozen_s": self.guard.frozen_s, "stopped_s": self.guard.stopped_s,
                      "violations_arm_moving_inside_stop_distance_ticks":
                          self.worker.arm_moving_inside_stop_ticks}
        return {**own, "grower": grower, "worker": worker}
