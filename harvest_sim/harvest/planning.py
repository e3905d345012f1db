"""Waypoints and their reference postures for one candidate (collision-aware IK, control.ik).

:meth:`HarvestPlanning.plan` returns a :class:`Plan` (waypoints, one IK posture per waypoint, the
approach turn and the solutions by waypoint) or raises :class:`Unreachable` with the reason. What
it reuses between candidates (the crate side's postures, the tool's turn over the crate) lives in
an explicit :class:`PlanCache` the caller owns, so an evaluator can plan with a fresh one and
never share state with the policy.

Every posture keeps the controller's wall and self-collision distances a clearance above their
minima (HarvestController.safety_margins), inside the joint limits with a margin, and is solved
from the previous waypoint's posture first (a short joint motion), then the ready posture, then
seeded random starts.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from control.ik import IkResult, load_lapack, solve_ik
from control.spatial import rot_z
from harvest_sim.exceptions import HarvestSimError
from harvest_sim.planner import BoxTarget, HarvestPlanner, Pose, Waypoint

log = logging.getLogger(__name__)

#: The waypoints on the crate side: their tool may turn about the vertical (the held bunch hangs
#: the same), and their postures are cached between candidates.
BOX_SIDE = ("transport", "pre_release", "release")


class Unreachable(HarvestSimError):
    """No collision-free IK posture for a waypoint; ``vine_side``: a vine-side waypoint (another
    approach turn may reach it)."""

    def __init__(self, reason: str, vine_side: bool = False) -> None:
        super().__init__(reason)
        self.reason, self.vine_side = reason, vine_side


@dataclass
class PlanCache:
    """What planning reuses between candidates of one episode (owned by the caller)."""

    #: (waypoint name, rounded position) → (turn [rad], posture) of crate-side waypoints
    box_postures: dict[tuple, tuple[float, np.ndarray]] = field(default_factory=dict)
    #: the tool's turn over the crate [rad], chosen at the first plan
    release_yaw: float | None = None


@dataclass
class Plan:
    """Waypoints of one candidate with their IK postures."""

    waypoints: list[Waypoint]
    postures: list[np.ndarray]
    approach_deg: float
    #: waypoint name → (turn [rad], posture): hints for a refined plan of the same candidate
    solutions: dict[str, tuple[float, np.ndarray]]


class HarvestPlanning:
    """IK planning over a :class:`~harvest_sim.planner.HarvestPlanner` (geometry of the
    waypoints) and a HarvestController (kinematics, safety distances).

    Args:
        planner: the waypoint geometry.
        controller: harvest_sim.harvest.controller.HarvestController.
        ready_q: the ready posture (whole q).
        seed: the episode seed (random IK starts are reproducible).
    """

    def __init__(self, planner: HarvestPlanner, controller, ready_q: np.ndarray, seed: int) -> None:
        self.planner, self.ctl = planner, controller
        self.model, self.cfg = controller.model, controller.cfg
        self.ik_cfg = self.cfg.ik
        self.ready_q = np.asarray(ready_q, float)
        self.seed = int(seed)
        self.dual = controller.dual
        m = self.model
        lift = controller.profile.lift
        arms = {n for s in controller.active_sides for n in m.groups.get(f"arm_{s}", [])}
        self.ik_joints = [n for n in controller.joints
                          if n in m.groups.get("torso", []) or n in arms]
        self._scales = np.array([m.qdot_max[m.q_index(n)] for n in self.ik_joints])
        self._margins = np.array([self.ik_cfg.lift_margin_m if n == lift
                                  else self.ik_cfg.limit_margin_rad for n in self.ik_joints])
        self._ik_idx = np.array([m.q_index(n) for n in self.ik_joints])
        self._constraints = {c: controller.safety_margins(c) for c in
                             (self.ik_cfg.clearance_m, self.ik_cfg.approach_clearance_m)}
        load_lapack()  # while the episode is built, not in its first plan

    # ---- one IK solve -----------------------------------------------------------------------
    def constraints(self, box_side: bool) -> Callable[[np.ndarray], tuple]:
        return self._constraints[self.ik_cfg.clearance_m if box_side
                                 else self.ik_cfg.approach_clearance_m]

    def solve(self, wp: Waypoint, seed_q: np.ndarray, q_preferred: np.ndarray, box_side: bool,
              free_left: bool, held: tuple[str, ...] = (), **options: Any) -> IkResult:
        """Collision-aware IK of the torso and the active arms for ``wp``'s tool poses;
        ``free_left``: the left tool's orientation is free; ``held``: joints kept at their
        ``seed_q`` values."""
        targets = {}
        for side, pose in (("right", wp.right), ("left", wp.left)):
            if pose is not None:
                t = np.eye(4)
                t[:3, :3], t[:3, 3] = pose.rotation, pose.position
                targets[self.ctl.tcp[side]] = t
        keep = [i for i, n in enumerate(self.ik_joints) if n not in held]
        return solve_ik(self.model, targets, seed_q, [self.ik_joints[i] for i in keep],
                        q_preferred=q_preferred, limit_margin=self._margins[keep],
                        position_only=[self.ctl.tcp["left"]] if free_left and wp.left is not None
                        else [], constraints=self.constraints(box_side),
                        joint_scales=self._scales[keep], **options)

    def lift_held(self, wp: Waypoint, q_prev: np.ndarray, q_found: np.ndarray,
                  free_left: bool) -> np.ndarray:
        """``q_found``, or a posture for ``wp`` with the torso lift where ``q_prev`` has it when
        that one is nearer ``q_prev`` in joint time (``ik.lift_held_alternative``).

        The lift is the slowest joint (the farming robot's 0.07 m/s): a crate-side posture that
        the IK reaches by moving it 0.1-0.17 m makes the transit wait for it (2-2.6 s), while
        the arm alone reaches the same pose with the lift where it is."""
        lift = self.ctl.profile.lift
        if not self.ik_cfg.lift_held_alternative or lift is None or lift not in self.ik_joints:
            return q_found
        res = self.solve(wp, q_prev, q_prev, True, free_left=free_left, held=(lift,),
                         restarts=self.ik_cfg.restarts,
                         rng=np.random.default_rng([self.seed, 11]))
        if res.converged and self.ctl.joint_time(q_prev, res.q) < \
                self.ctl.joint_time(q_prev, q_found):
            return res.q
        return q_found

    def random_starts(self, q: np.ndarray) -> list[np.ndarray]:
        rng = np.random.default_rng([self.seed, 7])
        idx, m = self._ik_idx, self.model
        # continuous joints (the MOVO's Jaco arms) start within one turn, as control.ik does
        lo = np.where(np.isfinite(m.q_lower[idx]), m.q_lower[idx], -np.pi)
        hi = np.where(np.isfinite(m.q_upper[idx]), m.q_upper[idx], np.pi)
        out = []
        for _ in range(self.ik_cfg.random_starts):
            s = np.asarray(q, float).copy()
            s[idx] = rng.uniform(lo, hi)
            out.append(s)
        return out

    # ---- a whole candidate ------------------------------------------------------------------
    def plan(self, estimate: np.ndarray, box: BoxTarget, length: float | None, q_now: np.ndarray,
             cache: PlanCache, approach_deg: float | None = None,
             hints: dict[str, tuple[float, np.ndarray]] | None = None,
             vine_only: bool = False) -> Plan:
        """The plan of a candidate whose cut point is estimated at ``estimate`` (world) [m].

        The approach may turn about the vertical by ``ik.approach_yaw_offsets_deg``: each turn's
        pre-grasp posture is solved once from the current posture and the turns are tried by
        their joint time from it. ``approach_deg``: a turn tried first without ranking (a refined
        estimate keeps its candidate's turn). ``hints``: first IK starts per waypoint.
        ``vine_only``: plan the vine-side waypoints only (a reachability check)."""
        if approach_deg is not None:
            try:
                wps = self._waypoints(estimate, box, length, approach_deg, vine_only)
                return self._postures(wps, q_now, cache, approach_deg, hints=hints)
            except Unreachable:
                pass
        q_start = self.ready_q if self.dual else np.asarray(q_now, float)
        ranked = []
        for k, deg in enumerate(self.ik_cfg.approach_yaw_offsets_deg):
            wps = self._waypoints(estimate, box, length, deg, vine_only)
            res = self.solve(wps[0], q_start, self.ready_q, False, free_left=True, restarts=0,
                             max_iterations=100)
            cost = self.ctl.joint_time(q_now, res.q) if res.converged else math.inf
            ranked.append((cost, k, deg, wps, res))
        ranked.sort(key=lambda item: (item[0], item[1]))
        failure: Unreachable | None = None
        for _, _, deg, wps, res in ranked:
            try:
                return self._postures(wps, q_now, cache, deg, first=res)
            except Unreachable as exc:
                # dual arm: another turn is another supporting-tool orientation, held down to
                # the crate, so a crate-side failure may go away with it too
                if not (exc.vine_side or self.dual):
                    raise
                failure = failure or exc
        raise failure if failure is not None else Unreachable("no approach turn configured")

    def _waypoints(self, estimate, box, length, deg: float, vine_only: bool) -> list[Waypoint]:
        wps = self.planner.plan(estimate, box, length, math.radians(deg))
        return [w for w in wps if w.name not in BOX_SIDE] if vine_only else wps

    def _postures(self, wps: list[Waypoint], q_now: np.ndarray, cache: PlanCache, deg: float,
                  first: IkResult | None = None,
                  hints: dict[str, tuple[float, np.ndarray]] | None = None) -> Plan:
        """An IK posture for every waypoint, each seeded from the previous one (see the module
        docstring); crate-side waypoints try the episode's turn first, then the others. A
        refined plan (``hints``: the first plan's postures) keeps the first plan's choices of
        the lift (:meth:`lift_held`, :meth:`_approach_lift`) and starts from them."""
        q = np.asarray(q_now, float).copy()
        slow_choices = hints is None
        out_wps: list[Waypoint] = []
        refs: list[np.ndarray] = []
        if cache.release_yaw is None and any(w.name == "pre_release" for w in wps):
            cache.release_yaw = self.choose_release_yaw(wps)
        yaw_offset = cache.release_yaw or 0.0
        release_offsets = [math.radians(d) for d in self.ik_cfg.release_yaw_offsets_deg]
        # dual arm: the tools' relative orientation R_r^T R_l, from the first coordinated
        # solution (where the left one's orientation is free), held from then on
        rel_rot: np.ndarray | None = None
        solved: dict[str, tuple[float, np.ndarray]] = {}
        for wp in wps:
            box_side = wp.name in BOX_SIDE
            key = (wp.name, *np.round(wp.right.position, 3)) if wp.right is not None else None
            cached = cache.box_postures.get(key) if box_side and wp.left is None else None
            if cached is not None and self.ctl.joint_time(q, cached[1]) <= \
                    self.ik_cfg.cache_max_joint_time_s:
                off, ref = cached
                yaw_offset = off
                out_wps.append(turn_waypoint(wp, off) if off else wp)
                if slow_choices:
                    ref = self.lift_held(out_wps[-1], q, ref, free_left=True)
                refs.append(ref)
                solved[wp.name] = (off, ref)
                q = ref
                continue
            offsets = [0.0]
            if box_side:  # the last turn used first, so pre-release and release agree
                offsets = [yaw_offset] + [o for o in release_offsets if abs(o - yaw_offset) > 1e-9]
            found, best = None, None
            if first is not None and first.converged and wp is wps[0]:
                found, offsets = (wp, first, 0.0), []
            for off in offsets:
                cand = turn_waypoint(wp, off) if off else wp
                if rel_rot is not None and cand.coordinated and cand.left is not None:
                    cand = with_left_rotation(cand, cand.right.rotation @ rel_rot)
                primary = off == offsets[0]
                hint = (hints or {}).get(wp.name)
                hinted = (hint[1],) if hint is not None and abs(hint[0] - off) < 1e-9 else ()
                # a crate-side turn other than the first gets two starts only (an unreachable
                # crate pose otherwise costs ~400 LM runs per candidate)
                starts = (*hinted, q, self.ready_q, *self.random_starts(q)) if primary \
                    else (*hinted, q, self.ready_q)
                for attempt, seed_q in enumerate(starts):
                    res = self.solve(cand, seed_q, self.ready_q if wp.name == "pre_grasp" else q,
                                     box_side, free_left=rel_rot is None or not cand.coordinated,
                                     restarts=self.ik_cfg.restarts if primary else 0,
                                     rng=np.random.default_rng([self.seed, attempt]))
                    if best is None or res.position_error_m < best.position_error_m:
                        best = res
                    if res.converged:
                        found = (cand, res, off)
                        break
                if found is not None:
                    break
            if found is None:
                raise Unreachable(f"{wp.name}: no collision-free inverse-kinematics solution "
                                  f"inside the joint limits (residual {best.position_error_m:.3f} "
                                  f"m, clearance margin {best.min_constraint_margin:.3f} m)",
                                  vine_side=not box_side)
            cand, res, off = found
            if box_side and slow_choices:
                res = dataclasses.replace(res, q=self.lift_held(
                    cand, q, res.q, free_left=rel_rot is None or not cand.coordinated))
            if box_side:
                yaw_offset = off
                cache.release_yaw = off
                # transport depends on where the bunch was, a supporting left tool on the bunch
                if wp.name != "transport" and wp.left is None:
                    cache.box_postures[key] = (off, res.q)
            if cand.left is not None and (rel_rot is None or not cand.coordinated):
                left_rot = self.model.frame_pose(self.ctl.tcp["left"], res.q)[:3, :3]
                cand = with_left_rotation(cand, left_rot)
                if cand.coordinated:
                    rel_rot = cand.right.rotation.T @ left_rot
            out_wps.append(cand)
            refs.append(res.q)
            solved[wp.name] = (off, res.q)
            q = res.q
        if slow_choices:
            self._approach_lift(out_wps, refs, solved)
        return Plan(out_wps, refs, deg, solved)

    def _approach_lift(self, wps: list[Waypoint], refs: list[np.ndarray],
                       solved: dict[str, tuple[float, np.ndarray]]) -> None:
        """The pre-grasp posture re-solved with the torso lift where the grasp posture has it,
        when the approach between them would move the slow joints for longer than
        ``ik.approach_max_joint_time_s`` (in place on ``refs`` and ``solved``).

        Near the arm's reach the grasp posture, solved from the pre-grasp one, raises the lift
        by up to 0.12 m to go the last 0.12 m; the 0.5 s approach then waits 1.7 s for the lift
        (the tool 6 cm behind its segment). With the lift already there at the pre-grasp, it
        moves during the transit and the look again instead, and the approach is the arm's."""
        lift, limit = self.ctl.profile.lift, self.ik_cfg.approach_max_joint_time_s
        names = [w.name for w in wps]
        if limit is None or lift is None or lift not in self.ik_joints \
                or names[:2] != ["pre_grasp", "grasp"]:
            return
        pre, grasp = refs[0], refs[1]
        before = self.ctl.joint_time(pre, grasp)
        if before <= limit:
            return
        # the left tool keeps the orientation its pre-grasp was planned with (dual: the
        # relative pose held from there on was taken from it)
        res = self.solve(wps[0], grasp, grasp, False, free_left=False, held=(lift,),
                         restarts=self.ik_cfg.restarts, rng=np.random.default_rng([self.seed, 13]))
        if res.converged and self.ctl.joint_time(res.q, grasp) < before:
            refs[0] = res.q
            solved["pre_grasp"] = (solved["pre_grasp"][0], res.q)

    def choose_release_yaw(self, wps: list[Waypoint]) -> float:
        """The tool's turn over the crate [rad]: among ``ik.release_yaw_offsets_deg`` whose
        pre-release pose has a collision-free posture, the one closest in joint time to the
        ready pose (short transits vine ↔ crate)."""
        wp = next((w for w in wps if w.name == "pre_release"), None)
        if wp is None:
            return 0.0
        best_cost, best_off = math.inf, 0.0
        for deg in self.ik_cfg.release_yaw_offsets_deg:
            cand = turn_waypoint(wp, math.radians(deg)) if deg else wp
            res = self.solve(cand, self.ready_q, self.ready_q, True, free_left=True,
                             restarts=self.ik_cfg.restarts,
                             rng=np.random.default_rng([self.seed, int(deg) % 360]))
            if res.converged:
                cost = self.ctl.joint_time(self.ready_q, res.q)
                if cost < best_cost:
                    best_cost, best_off = cost, math.radians(deg)
        log.info("crate side: tool turned %.0f deg (%.2f s of joint motion from the ready pose)",
                 math.degrees(best_off), best_cost)
        return best_off

    def recovery_posture(self, wp: Waypoint, ref: np.ndarray, q_now: np.ndarray) -> np.ndarray:
        """The posture a stalled waypoint is finished in: an IK solution from where the arm
        stopped when nearer in joint time than the planned ``ref``, else ``ref``."""
        res = self.solve(wp, q_now, q_now, True, free_left=not wp.coordinated, restarts=0)
        if res.converged and self.ctl.joint_time(q_now, res.q) < self.ctl.joint_time(q_now, ref):
            return res.q
        return ref


def turn_waypoint(wp: Waypoint, yaw: float) -> Waypoint:
    """``wp`` with each tool's orientation turned by ``yaw`` [rad] about the world vertical."""
    turn = rot_z(yaw)

    def turned(pose: Pose | None) -> Pose | None:
        return None if pose is None else Pose.from_matrix(turn @ pose.rotation, pose.position)

    return dataclasses.replace(wp, right=turned(wp.right), left=turned(wp.left))


def with_left_rotation(wp: Waypoint, rot: np.ndarray) -> Waypoint:
    """``wp`` with the left tool's orientation replaced by ``rot`` (its position kept)."""
    return dataclasses.replace(wp, left=Pose.from_matrix(rot, wp.left.position))
