"""The harvest policy: detections in, skills out.

scan (every scan view, detect, fuse) → candidates (every fused detection with a finite estimate in
the camera's range; estimates closer than ``sensing.dedupe_radius_m`` are one) → order (in reach
first, nearest first, from the estimates alone) → for each candidate: plan (IK) → pre-grasp →
look again and refine → grasp (close under the force limit; "holding" is sensed from the finger
gap and touch) → on a sensed miss: back to the pre-grasp, look again, a new estimate, try again
(or give up: nothing there) → cut (the wrist load says whether the bunch now hangs from the hand)
→ post-grasp → transport → pre-release → release (open), watching the hand all the way (a bunch
lost in transport is sensed).

The policy knows the robot's own senses and plans only (:mod:`harvest_sim.sim.robot_io`); which
bunch it held, and whether it landed in the crate, is the evaluator's business afterwards.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harvest_sim.harvest.planning import PlanCache, Unreachable
from harvest_sim.harvest.skills import Abandon, InputRegulator, StallPredicted
from harvest_sim.planner import BoxTarget, Waypoint
from harvest_sim.sensing import is_holding

log = logging.getLogger(__name__)

#: Phases at the vine: a failure there backs the tools out of the canopy first.
VINE_PHASES = ("pre_grasp", "pre_grasp_joint_space", "pre_grasp_recovery", "look_again", "grasp",
               "cut", "post_grasp")
#: Ticks in a row that the hand must read empty before the bunch counts as lost [-] (project's
#: choice: 0.05 s at 100 Hz; a swinging bunch unloads the wrist for a tick or two).
LOST_TICKS = 5


@dataclass
class Candidate:
    """One fused detection the robot tries to harvest, and what became of it.

    ``estimate``: the scan's cut point (world) [m]; ``final_estimate``: the last one used (after
    the looks again). ``outcome``: ``released`` (let go over the crate), ``unreachable``,
    ``grasp_missed`` (sensed misses), ``not_confirmed`` (a look again saw nothing there),
    ``cut_failed``, ``lost_in_transport``, ``timeout``, ``solver_failure``, ``episode_timeout``.
    """

    index: int
    estimate: np.ndarray
    confidence: float
    length_m: float | None
    n_views: int = 1
    final_estimate: np.ndarray | None = None
    outcome: str = "pending"
    reason: str | None = None
    grasp_attempts: int = 0
    refined: int = 0
    #: the blade closed on this candidate (the robot's own action): its bunch may be gone
    cut_tried: bool = False
    #: given up before the robot moved: the controller's rollout stopped short of the pre-grasp
    stalled: bool = False
    t_start_s: float | None = None
    t_end_s: float | None = None
    phase_times_s: dict[str, float] = field(default_factory=dict)

    @property
    def time_s(self) -> float | None:
        """Time spent on the candidate [s]."""
        if self.t_start_s is None or self.t_end_s is None:
            return None
        return self.t_end_s - self.t_start_s

    def as_dict(self) -> dict[str, Any]:
        return {"index": self.index, "estimate": self.estimate.tolist(),
                "final_estimate": None if self.final_estimate is None
                else self.final_estimate.tolist(),
                "confidence": self.confidence, "n_views": self.n_views, "length_m": self.length_m,
                "outcome": self.outcome, "reason": self.reason,
                "grasp_attempts": self.grasp_attempts, "refined": self.refined,
                "t_start_s": self.t_start_s, "t_end_s": self.t_end_s, "time_s": self.time_s,
                "phase_times_s": dict(self.phase_times_s)}


class HarvestPolicy:
    """Run the harvest on the robot's senses (see the module docstring).

    Args:
        skills: harvest_sim.harvest.skills.Skills.
        planning: HarvestPlanning.
        planner: the waypoint geometry (order, directions).
        harvest: the scenario's HarvestConfig.
        fusion_radius_m: perception's multi-view merge radius [m].
        scan_targets: the look-at points of the scan (world) [m].
        crate: ``f(spot) -> BoxTarget``: where the robot's crate is (its own calibration).
        on_progress: called with (event, info) at phase changes.
    """

    def __init__(self, skills, planning, planner, harvest, fusion_radius_m: float,
                 scan_targets, crate, on_progress=None) -> None:
        self.s, self.planning, self.planner, self.cfg = skills, planning, planner, harvest
        self.fusion_radius_m = float(fusion_radius_m)
        self.scan_targets = [np.asarray(t, float) for t in scan_targets]
        self.crate = crate
        self.on_progress = on_progress or (lambda event, info: None)
        self.cache = PlanCache()
        self.candidates: list[Candidate] = []
        self.refused: list[dict[str, Any]] = []
        self.releases = 0
        self.side = "right"  # the harvesting hand
        #: called with the candidates after the scan (recordings)
        self.scan_observers: list = []

    # ---- perception -------------------------------------------------------------------------
    def scan(self) -> list:
        """Every scan view, detected and fused (perception.fuse_detections)."""
        from perception.fusion import fuse_detections

        self.s.phase = "look"
        views = [self.s.look(target) for target in self.scan_targets]
        return fuse_detections(views, merge_radius_m=self.fusion_radius_m)

    def make_candidates(self, fused: list, first_index: int = 0,
                        earlier: list[Candidate] = ()) -> list[Candidate]:
        """Every fused detection with a finite estimate inside the camera's range, the most
        confident first; an estimate within ``sensing.dedupe_radius_m`` of a kept one, or inside
        the estimated body of a kept bunch (a stem cannot hang inside another bunch's berries:
        a part of that bunch seen apart), is the same bunch. ``earlier``: the candidates of
        earlier scans (a rescan, the next station): a detection near one of them is that bunch
        again, except near one that failed before its blade closed (its bunch still hangs):
        there a detection farther than ``recovery.retry_radius_m`` from what was tried is a new
        estimate, worth ``recovery.new_estimate_retries`` more candidates."""
        sensing = self.cfg.sensing
        known, tried = self._earlier_estimates(earlier)
        cam = self.s.model.frame_pose(self.s.model.camera_frame, self.s.robot.joint_state())
        near: list[Any] = []
        for fb in sorted(fused, key=lambda f: -float(f.confidence)):
            p = np.asarray(fb.peduncle_world, float)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                self._refuse(fb, "non-finite cut point")
                continue
            rng = float(np.linalg.norm(p - cam[:3, 3]))
            if rng > sensing.max_range_m:
                self._refuse(fb, f"{rng:.2f} m from the camera; allowed: ≤ {sensing.max_range_m} m")
                continue
            if any(np.linalg.norm(p - np.asarray(k.peduncle_world)) < sensing.dedupe_radius_m
                   for k in near):
                self._refuse(fb, "duplicate of a more confident candidate")
                continue
            if any(np.linalg.norm(p - k) < sensing.dedupe_radius_m for k in known):
                self._refuse(fb, "an earlier candidate's bunch, seen again")
                continue
            refusal = self._tried_here(p, tried)
            if refusal is not None:
                self._refuse(fb, refusal)
                continue
            near.append(fb)
        kept: list[Any] = []
        # of two estimates one inside the other's bunch, the higher one is the stem
        for fb in sorted(near, key=lambda f: -float(f.peduncle_world[2])):
            if any(in_bunch_body(np.asarray(fb.peduncle_world, float), k) for k in kept):
                self._refuse(fb, "inside the estimated body of another candidate's bunch")
                continue
            kept.append(fb)
        kept.sort(key=lambda f: -float(f.confidence))
        out = []
        for i, fb in enumerate(kept, start=first_index):
            length = float(fb.size_m[1]) if np.isfinite(fb.size_m[1]) else None
            out.append(Candidate(i, np.asarray(fb.peduncle_world, float).copy(),
                                 float(fb.confidence), length, int(fb.n_views)))
        return out

    def _earlier_estimates(self, earlier: list[Candidate]) -> tuple[list, list]:
        """(known, tried): the estimates of ``earlier`` candidates whose bunch is taken (pending,
        released, or the blade closed on it), and those that failed before the blade closed, each
        with every estimate it was tried at (world) [m]. Without retries every one is known."""
        retry = self.cfg.recovery.new_estimate_retries > 0
        known, tried = [], []
        for c in earlier:
            if retry and c.outcome not in ("pending", "released") and not c.cut_tried:
                tried.append([c.estimate] + ([] if c.final_estimate is None
                                             else [c.final_estimate]))
            else:
                known.append(c.estimate)
        return known, tried

    def _tried_here(self, p: np.ndarray, tried: list) -> str | None:
        """Why a detection at ``p`` near candidates that failed uncut is refused (None: a new
        estimate of that bunch, or another bunch)."""
        rec, sensing = self.cfg.recovery, self.cfg.sensing
        near = [ests for ests in tried
                if any(np.linalg.norm(p - e) < sensing.dedupe_radius_m for e in ests)]
        if not near:
            return None
        if any(np.linalg.norm(p - e) < rec.retry_radius_m for ests in near for e in ests):
            return "where an earlier candidate failed, seen again"
        if len(near) > rec.new_estimate_retries:
            return f"{len(near)} earlier candidates failed there"
        return None

    def _refuse(self, fb, reason: str) -> None:
        log.info("detection refused: %s", reason)
        self.refused.append({"estimate": np.asarray(fb.peduncle_world, float).tolist(),
                             "reason": reason})

    def look_again(self, estimate: np.ndarray) -> tuple[np.ndarray, float | None] | None:
        """From where the arm is, look at ``estimate`` again (up to 1 + recovery.look_again
        views); the detection nearest to it within ``recovery.refine_radius_m`` refines it (the
        mean of the two estimates: a partly hidden view moves the cut point by half its error).
        None when nothing is seen there."""
        self.s.phase = "look_again"
        rec = self.cfg.recovery
        for _ in range(1 + rec.look_again):
            dets = [d for d in self.s.look(estimate)
                    if np.all(np.isfinite(d.peduncle_world))]
            near = [d for d in dets
                    if np.linalg.norm(d.peduncle_world - estimate) < rec.refine_radius_m]
            if near:
                best = min(near, key=lambda d: np.linalg.norm(d.peduncle_world - estimate))
                return 0.5 * (estimate + np.asarray(best.peduncle_world, float)), \
                    float(best.size_m[1])
        return None

    # ---- the episode ------------------------------------------------------------------------
    def run(self) -> list[Candidate]:
        s = self.s
        for side in ("left", "right"):
            s.open_fingers(side, wait=False)
        self.candidates = self.make_candidates(self.scan())
        for observe in self.scan_observers:
            observe(self.candidates)
        self.on_progress("scanned", {"detections": len(self.candidates)})
        self._harvest_all(self.candidates)
        lift = self.s.ctl.profile.lift
        if self.cfg.recovery.rescan_lift_m is not None and lift is not None:
            new = self.rescan(lift, self.cfg.recovery.rescan_lift_m)
            self.on_progress("rescanned", {"detections": len(new)})
            self._harvest_all(new)
        s.move_ready()
        return self.candidates

    def _harvest_all(self, candidates: list[Candidate]) -> None:
        s = self.s
        start = s.tool_pose(self.side)[:3, 3]
        order = self.planner.order({str(c.index): c.estimate for c in candidates}, start)
        by_index = {c.index: c for c in candidates}
        for k, (key, reach) in enumerate(order):
            cand = by_index[int(key)]
            if not reach.reachable:
                cand.outcome, cand.reason = "unreachable", reach.reason
                continue
            if s.t > self.cfg.timeouts.episode_s:
                cand.outcome, cand.reason = "episode_timeout", "episode time limit reached"
                continue
            s.label = f"{k + 1}/{len(order)}"
            self.on_progress("candidate", {"index": cand.index, "k": k})
            self._attempt(cand)
            self.on_progress("candidate_done", {"index": cand.index, "outcome": cand.outcome})
        if self.cfg.recovery.retry_stalled_from_ready:
            self._retry_stalled([by_index[int(key)] for key, _ in order])

    def _retry_stalled(self, candidates: list[Candidate]) -> None:
        """Each candidate given up before the robot moved (its pre-grasp rollout stalled from
        where the arms were, often the release posture of the bunch before) is tried once more
        from the ready posture; its time counts from the move there."""
        s = self.s
        for cand in (c for c in candidates if c.stalled):
            if s.t > self.cfg.timeouts.episode_s:
                break
            t0 = s.t
            cand.stalled = False
            s.move_ready()
            self._attempt(cand)
            cand.t_start_s = t0

    def rescan(self, lift: str, offset_m: float) -> list[Candidate]:
        """Scan again with the torso lift ``offset_m`` [m] from the ready pose; the candidates
        whose estimates are new (not the same bunch as an earlier candidate's estimate)."""
        s, m = self.s, self.s.model
        i = m.q_index(lift)
        q = s.ready_q.copy()
        q[i] = float(np.clip(q[i] + offset_m, m.q_lower[i], m.q_upper[i]))
        s.move_joints(q, "rescan_posture")
        fresh = self.make_candidates(self.scan(), first_index=len(self.candidates),
                                     earlier=self.candidates)
        self.candidates.extend(fresh)
        s.move_ready()
        return fresh

    def _attempt(self, cand: Candidate) -> None:
        s = self.s
        cand.t_start_s = s.t
        before = dict(s.phase_time)
        try:
            self._harvest(cand)
            cand.outcome = "released"
        except (Abandon, Unreachable) as exc:
            cand.outcome = exc.outcome if isinstance(exc, Abandon) else "unreachable"
            cand.reason = exc.reason
            log.info("candidate %d: %s (%s)", cand.index, cand.outcome, cand.reason)
            # a pre-grasp given up before the robot moved leaves nothing to clean up
            cand.stalled = isinstance(exc, StallPredicted)
            if not cand.stalled:
                self._clean_up(at_vine=s.phase in VINE_PHASES)
        cand.t_end_s = s.t
        cand.phase_times_s = {ph: v - before.get(ph, 0.0) for ph, v in s.phase_time.items()
                              if v - before.get(ph, 0.0) > 0}

    def _plan(self, estimate, length, approach_deg=None, hints=None):
        return self.planning.plan(estimate, self.crate(self.releases), length,
                                  np.asarray(self.s.robot.q_d, float), self.cache,
                                  approach_deg=approach_deg, hints=hints)

    def _harvest(self, cand: Candidate) -> None:
        s, cfg, side = self.s, self.cfg, self.side
        estimate, length = cand.estimate, cand.length_m
        plan = self._to_pre_grasp(self._plan(estimate, length), estimate, length)
        seen = self.look_again(estimate)
        if seen is not None:
            plan, estimate, length = self._refine(cand, plan, seen)
        cand.final_estimate = estimate
        while True:
            cand.grasp_attempts += 1
            s.move(plan.waypoints[1], plan.postures[1])
            state = s.close_and_sense(side)
            if is_holding(state, cfg.sensing):
                break
            log.info("candidate %d: sensed miss (gap %.1f mm, touch %s)", cand.index,
                     1e3 * state.gap_m, state.touch)
            s.open_fingers(side)
            s.move_or_recover(plan.waypoints[0], plan.postures[0])
            if cand.grasp_attempts > cfg.recovery.grasp_retries:
                raise Abandon("grasp_missed", f"the fingers closed on no stem "
                              f"{cand.grasp_attempts} times (last gap {1e3 * state.gap_m:.1f} mm)")
            seen = self.look_again(estimate)
            if seen is None:
                raise Abandon("not_confirmed", "after a sensed miss the look again saw nothing "
                              "near the estimate")
            plan, estimate, length = self._refine(cand, plan, seen)
        cand.cut_tried = True
        state = s.cut(side)
        if state.wrist_load_n < cfg.sensing.min_load_n:
            raise Abandon("cut_failed", f"no load on the wrist after the cut "
                          f"({state.wrist_load_n:.2f} N < {cfg.sensing.min_load_n} N)")
        watch = self._lost_watch()
        if self.s.ctl.dual:
            s.regulator = self._support_regulator(state.wrist_load_n)
        s.carrying = True
        try:
            self._carry(plan, watch)
        finally:
            s.regulator, s.carrying = None, False

    def _to_pre_grasp(self, plan, estimate: np.ndarray, length: float | None):
        """To ``plan``'s pre-grasp; when the controller's rollout stops far short of it
        (:class:`~harvest_sim.harvest.skills.StallPredicted`, nothing moved), the plans of the
        other approach turns (``ik.approach_yaw_offsets_deg``) are tried the same way. Returns
        the plan whose pre-grasp the tools reached."""
        try:
            self.s.move_or_recover(plan.waypoints[0], plan.postures[0])
            return plan
        except StallPredicted as exc:
            stall = exc
        for deg in self.cfg.ik.approach_yaw_offsets_deg:
            if abs(deg - plan.approach_deg) < 1e-9:
                continue
            try:
                other = self._plan(estimate, length, approach_deg=deg)
            except Unreachable:
                continue
            if abs(other.approach_deg - deg) > 1e-9:  # that turn had no plan
                continue
            try:
                self.s.move_or_recover(other.waypoints[0], other.postures[0])
                log.info("pre-grasp reached with the approach turned %.0f deg", deg)
                return other
            except StallPredicted as exc:
                stall = exc
        raise stall

    def _refine(self, cand: Candidate, plan, seen) -> tuple:
        """Re-plan ``cand`` from a look again's ``seen`` (estimate, length), keeping the approach
        turn and starting the IK from the previous plan's postures, then go to its pre-grasp;
        returns (plan, estimate, length)."""
        estimate, length = seen
        cand.refined += 1
        cand.final_estimate = estimate
        plan = self._plan(estimate, length, plan.approach_deg, plan.solutions)
        self.s.move_or_recover(plan.waypoints[0], plan.postures[0])
        return plan, estimate, length

    def _carry(self, plan, watch) -> None:
        """The cut bunch from the vine to the crate and let go over it."""
        s, cfg, side = self.s, self.cfg, self.side
        for wp, ref in zip(plan.waypoints[2:], plan.postures[2:]):
            if wp.action == "release" and s.ctl.dual:
                s.drop_support()
                if cfg.dual_arm.park_before_release:
                    self._support_park(wp)
            # over the crate the hand lets go once it is there; the supporting tool goes on to
            # its park pose meanwhile (it carries nothing)
            lead = (side,) if wp.action == "release" else None
            try:
                # lowering into the crate the bunch may touch down: its weight leaves the wrist
                s.move_or_recover(wp, ref, watch=None if wp.action == "release" else watch,
                                  lead=lead)
            except Abandon as exc:
                if exc.outcome == "lost_in_transport" and wp.name == "post_grasp":
                    # lost while lifting it off the vine: the stem held, the fingers slipped
                    raise Abandon("cut_failed", f"the stem held when the hand lifted the bunch "
                                  f"({exc.reason})") from exc
                raise
            if wp.action == "release":
                s.phase = "release"
                self._wait_steady_load()
                s.open_fingers(side)
                self.releases += 1
                s.hold(cfg.motion.release_settle_s)

    def _support_park(self, release: Waypoint) -> None:
        """Dual arm, over the crate, after ``Skills.drop_support``: the supporting tool goes on
        to its park pose (``release``'s left pose) while the harvesting one holds the bunch
        where it is, so the descent into the crate no longer lowers the bunch onto it."""
        self.s.move_support(Waypoint("support_park", None, release.left, False,
                                     release.eps_position, release.eps_orientation))

    def _support_regulator(self, weight_n: float) -> InputRegulator:
        """While both tools carry the bunch (coordinated), the supporting tool's height
        follows its wrist load towards ``dual_arm.support_share`` of the load of both hands (it
        carries part of the weight without pushing the bunch out of the pinch); with
        ``dual_arm.support_max_weight_share`` set, it drops away while its load is above that
        multiple of ``weight_n`` (the harvesting wrist's load after the cut [N])."""
        d, robot, dt = self.cfg.dual_arm, self.s.robot, self.s.dt
        lo, hi = d.support_travel_m
        cap = None if d.support_max_weight_share is None else d.support_max_weight_share * weight_n
        state = {"dz": 0.0, "applied": 0.0, "pose": None, "touched": False}

        def regulate(u) -> None:
            if not u.coordinated:
                return
            left = robot.gripper("left").wrist_load_n
            total = left + robot.gripper(self.side).wrist_load_n
            state["touched"] |= left >= self.cfg.sensing.min_touch_force_n
            if not state["touched"]:  # not under the bunch yet: rise until it feels it
                rate = d.support_approach_mps
            elif cap is not None and left > cap:  # squeezing the bunch: away, fast
                rate = -d.support_retreat_mps
            else:
                rate = -d.support_admittance_m_per_ns * (left - d.support_share * total)
            state["dz"] = float(np.clip(state["dz"] + rate * dt, lo, hi))
            # a pose the segment did not set afresh this tick carries the last offset already
            already = state["applied"] if u.poses["left"] is state["pose"] else 0.0
            pose = u.poses["left"].copy()
            pose[2, 3] += state["dz"] - already
            u.poses["left"] = state["pose"] = pose
            state["applied"] = state["dz"]

        return InputRegulator(regulate, coordinated_only=True)

    def _wait_steady_load(self) -> None:
        """Hold over the crate until the wrist load is steady (a swinging bunch pulls on the
        wrist with a varying force: m (g cos θ + L θ̇²)), so it drops where it hangs: at most
        ``motion.release_steady_timeout_s``, steady when the load stayed within
        ``sensing.steady_load_fraction`` of its mean over ``motion.release_steady_s``."""
        s, m, sensing = self.s, self.cfg.motion, self.cfg.sensing
        need = max(2, int(round(m.release_steady_s / s.dt)))
        loads: list[float] = []

        def steady(ctx) -> bool:
            loads.append(s.robot.gripper(self.side).wrist_load_n)
            recent = np.asarray(loads[-need:])
            if recent.size < need or recent.mean() <= 0.0:
                return False
            return float(np.max(np.abs(recent - recent.mean()))) <= \
                sensing.steady_load_fraction * float(recent.mean())

        s.hold(m.release_steady_timeout_s, steady)

    def _lost_watch(self):
        """``f() -> reason | None``: the wrists carry no load for LOST_TICKS ticks in a row (the
        bunch is gone). The gap alone does not say it: a squeezed stem can read below a stem's
        gap while the hand still carries the bunch. Dual arm: the load of both hands (the
        supporting one may carry most of it)."""
        sensing, robot, side = self.cfg.sensing, self.s.robot, self.side
        sides = self.s.ctl.active_sides
        count = {"n": 0}

        def watch() -> str | None:
            st = robot.gripper(side)
            load = sum(robot.gripper(s).wrist_load_n for s in sides)
            empty = load < sensing.min_load_n
            count["n"] = count["n"] + 1 if empty else 0
            if count["n"] >= LOST_TICKS:
                return (f"the hand reads empty (gap {1e3 * st.gap_m:.1f} mm, wrist load "
                        f"{load:.2f} N)")
            return None

        return watch

    def _clean_up(self, at_vine: bool) -> None:
        """After a failure: open the fingers, hold, back out of the canopy when at the vine,
        then the ready posture."""
        s = self.s
        s.open_fingers(self.side, wait=False)
        s.hold_here()
        try:
            s.hold(0.5)
            if at_vine:
                away = -self.planner.horizontal_towards(s.u.poses["right"][:3, 3], "shoulder")
                s.back_off(self.cfg.motion.back_off_m, away)
            s.move_ready()
        except Abandon as exc:
            log.info("clean-up after a failure: %s", exc.reason)


def in_bunch_body(point: np.ndarray, fb) -> bool:
    """``point`` (world) [m] lies inside the estimated body of the bunch ``fb`` hangs (a
    vertical cylinder of its estimated width below its cut point, its estimated length long)."""
    top = np.asarray(fb.peduncle_world, float)
    width, length = (float(x) for x in fb.size_m)
    below = top[2] - point[2]
    return bool(0.0 < below < length and np.hypot(*(point[:2] - top[:2])) < 0.5 * width)


def crate_target(opening_centre: np.ndarray, floor_z: float, inner_half: tuple[float, float]):
    """``f(spot) -> BoxTarget`` for a crate fixed on the robot (its calibration)."""
    def target(spot: int) -> BoxTarget:
        return BoxTarget(np.asarray(opening_centre, float), float(floor_z), inner_half, spot=spot)

    return target
