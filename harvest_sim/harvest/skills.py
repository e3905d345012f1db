"""The harvest's skills: small motions and actions over the robot and its controller.

move (a Ruckig segment per tool to a waypoint, HQP targets with feed-forward each tick, done when
the MEASURED tools are within the waypoint's thresholds), move_or_recover (a transit: rolled out
first, made in joint space when the rollout stalls), move_joints (a joint-space move), hold, look
(turn the head where its self-collision distances stay safe, render, detect), close_and_sense,
open_fingers, cut.

A skill sees only what the robot has (harvest_sim.sim.robot_io.RobotIO: joint states, finger gap,
touch, wrist load, head camera frames) and its own plans; it never sees the world.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from control.solution import HqpResult
from control.spatial import matrix_to_quat, quat_error, wrap_angle
from control.trajectory import CartesianTrajectory
from harvest_sim.harvest.controller import SIDES, ControlInput
from harvest_sim.harvest.joint_paths import plan_joint_path, tool_sweep
from harvest_sim.planner import Pose, Waypoint
from harvest_sim.sensing import GripperState
from harvest_sim.sim.runner import ControlStep, TickContext

log = logging.getLogger(__name__)

#: The waypoints finished in joint space when they stall (the grasp needs the Cartesian
#: millimetres, the lift after it is 4 cm).
RECOVERABLE_WAYPOINTS = ("pre_grasp", "transport", "pre_release", "release")
#: The fingers have stopped when the gap changed less than FINGER_STOP_M [m] over the last
#: FINGER_STOP_TICKS ticks (project's choice: 0.2 mm in 0.05 s; they close at 0.1 m/s).
FINGER_STOP_M = 2e-4
FINGER_STOP_TICKS = 5
_EYE4 = np.eye(4)
#: Samples of the head's path checked against its self-collision distances [-].
HEAD_PATH_SAMPLES = 12


class Abandon(Exception):  # noqa: N818 (control flow inside one candidate, not an error for users)
    """The current candidate is given up: ``outcome`` (a report label) and ``reason``."""

    def __init__(self, outcome: str, reason: str) -> None:
        super().__init__(reason)
        self.outcome, self.reason = outcome, reason


class StallPredicted(Abandon):
    """A transit given up before the robot moved: the controller's rollout of it stops farther
    short than ``motion.pre_grasp_stall_abandon_m`` (outcome ``timeout``); another plan may
    still get there."""

    def __init__(self, reason: str) -> None:
        super().__init__("timeout", reason)


@dataclass
class Segment:
    """The Ruckig segments of one waypoint (side → trajectory), the reference blend and the
    longest segment's duration [s]."""

    trajs: dict[str, CartesianTrajectory]
    follow: Callable[[ControlInput, float, float], None] | None
    duration: float
    #: per side, the target past its trajectory's end (made on first use)
    _held: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False)

    def apply(self, u: ControlInput, tau: float, sides: tuple[str, ...] | None = None) -> None:
        """Set ``u``'s tool targets (of ``sides``, default all) and reference blend at ``tau``
        [s] into the segment. Past a trajectory's end its target is the same every tick: one
        pose and zero twist are made once and set again (the same numbers; nothing changes a
        target in place, the support regulator sets a copy)."""
        for side in self.trajs if sides is None else sides:
            tr = self.trajs[side]
            if tau >= tr.duration:
                held = self._held.get(side)
                if held is None:
                    p, rot, _, _ = tr.sample(tau)
                    held = self._held[side] = (_pose_matrix(p, rot), np.zeros(6))
                u.poses[side], u.twists[side] = held
                continue
            p, rot, v, w = tr.sample(tau)
            u.poses[side] = _pose_matrix(p, rot)
            u.twists[side] = np.concatenate((v, w))
        if self.follow is not None:
            self.follow(u, tau, self.duration)


def _pose_matrix(position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """The 4×4 pose of a world position [m] and rotation."""
    pose = _EYE4.copy()
    pose[:3, :3], pose[:3, 3] = rotation, position
    return pose


@dataclass
class Rollout:
    """The controller's steps over one segment, computed before the robot moves."""

    q_d: list[np.ndarray] = field(default_factory=list)
    results: list[HqpResult] = field(default_factory=list)
    arrives: bool = False
    used: int = 0
    #: how far [m] the arriving tools are from their targets where a stalled rollout ends (the
    #: controller's own state, the model's kinematics); 0 when it arrives
    shortfall_m: float = 0.0


@dataclass(frozen=True)
class InputRegulator:
    """A per-tick change of the control input made from the robot's senses (the dual arm's
    support following its wrist load), applied after the segment has set the targets.

    ``coordinated_only``: it leaves the input alone while the tools move uncoordinated, so a
    rollout of such a move is exactly what the robot then does and is replayed."""

    apply: Callable[[ControlInput], None]
    coordinated_only: bool = False

    def __call__(self, u: ControlInput) -> None:
        self.apply(u)

    def acts_on(self, wp: Waypoint) -> bool:
        """Whether it may change the input on the way to ``wp``."""
        return bool(wp.coordinated) or not self.coordinated_only


class Skills:
    """The skills of one episode (see the module docstring).

    Args:
        robot: the robot's senses and commands (RobotIO).
        controller: HarvestController.
        planning: HarvestPlanning (stall recoveries solve IK from where the arm stopped).
        harvest: the scenario's HarvestConfig.
        detector: ``detect(RgbdFrame) -> list[BunchDetection]``.
        ready_q: the ready posture (whole q).
    """

    def __init__(self, robot, controller, planning, harvest, detector, ready_q: np.ndarray) -> None:
        self.robot, self.ctl, self.planning, self.cfg = robot, controller, planning, harvest
        self.model = controller.model
        self.detector = detector
        self.ready_q = np.asarray(ready_q, float)
        self.u = controller.holding_input(self.ready_q)
        self.phase = "start"
        self.label = "-"
        self.phase_time: dict[str, float] = {}
        self.solver_failures_in_row = 0
        self.stalls_predicted = 0
        #: releases let go from the pre-release pose because the descent's rollout stalled
        self.releases_from_above = 0
        #: pre-releases that stalled near their pose, left where they stopped
        self.pre_releases_accepted = 0
        self.stall_recoveries = 0
        self.head_views_limited = 0
        self.views: list[dict] = []
        #: the joint-space moves planned on the model (``motion.joint_path_clearance_m``)
        self.joint_paths: list[dict] = []
        #: joint-space moves made through the ready pose (``motion.max_tool_sweep_m``)
        self.sweep_detours = 0
        #: stalled transits made Cartesian first since every joint-space way swept
        self.sweep_cartesian = 0
        self._rollout: Rollout | None = None
        #: (segment, start time [s], sides): the rest of a segment whose move returned before
        #: these tools arrived (``move(..., lead=...)``); every tick samples it until it ends
        self._background: tuple[Segment, float, tuple[str, ...]] | None = None
        #: set by the policy while the hand carries a cut bunch (gentler accelerations)
        self.carrying = False
        self._tool_poses: dict[str, np.ndarray] | None = None
        #: called after every tick with (skills, ctx): recording, video, observers
        self.observers: list[Callable[[Skills, TickContext], None]] = []
        #: while set, it adjusts the input before every step (force-following skills); the
        #: transits it acts on then step live (a rollout cannot know the forces ahead)
        self.regulator: InputRegulator | None = None
        #: called with (rgb, detections) after every head view (video inset, recordings)
        self.view_observers: list[Callable[[np.ndarray, list], None]] = []

    # ---- the loop ---------------------------------------------------------------------------
    @property
    def dt(self) -> float:
        return self.robot.dt

    @property
    def t(self) -> float:
        return self.robot.t

    def control(self, q_d: np.ndarray, ctx: TickContext) -> ControlStep:
        """The runner's controller callback: the rollout's step when it was computed from this
        q_d, else a live step with the current input."""
        res = self._replayed(q_d)
        if res is None:
            res = self.ctl.step(q_d, self.u)
        self.ctl.count(res)
        self.ctl.next_input(self.u, res)
        return ControlStep.of(res)

    def _replayed(self, q_d: np.ndarray) -> HqpResult | None:
        rollout = self._rollout
        if rollout is None:
            return None
        k = rollout.used
        if k >= len(rollout.results) or not np.array_equal(rollout.q_d[k], q_d):
            self._rollout = None
            return None
        rollout.used += 1
        return rollout.results[k]

    def tick(self) -> TickContext:
        if self._background is not None:
            self._apply_background()
        ctx = self.robot.tick(self.phase)
        step = ctx.step
        self.solver_failures_in_row = self.solver_failures_in_row + 1 \
            if step is not None and not step.ok else 0
        self.phase_time[self.phase] = self.phase_time.get(self.phase, 0.0) + self.dt
        self._tool_poses = dict(zip(SIDES, self.model.frame_poses(
            [self.ctl.tcp[s] for s in SIDES], ctx.q)))
        for observe in self.observers:
            observe(self, ctx)
        if self.solver_failures_in_row >= self.cfg.controller.solver_failure_ticks:
            self.solver_failures_in_row = 0
            raise Abandon("solver_failure", f"QP failed for "
                          f"{self.cfg.controller.solver_failure_ticks} ticks in phase {self.phase}")
        return ctx

    def _apply_background(self) -> None:
        seg, t0, sides = self._background
        tau = self.t - t0
        seg.apply(self.u, tau, sides)
        if tau >= seg.duration:
            self._background = None

    def finish_background(self) -> None:
        """Hold until the tools left moving by ``move(..., lead=...)`` reach their goals (the
        next motion starts from rest at its targets)."""
        if self._background is not None:
            seg, t0, _ = self._background
            self.hold(max(seg.duration - (self.t - t0), self.dt))
            self._background = None

    def tool_pose(self, side: str) -> np.ndarray:
        """Measured tool pose of ``side`` (world 4×4) at the last tick."""
        if self._tool_poses is None:
            return self.model.frame_pose(self.ctl.tcp[side], self.robot.joint_state())
        return self._tool_poses[side]

    def errors(self, side: str) -> tuple[float, float]:
        """(‖e_P‖ [m], ‖e_O‖ [-]) of one measured tool against its target."""
        return pose_errors(self.u.poses[side], self.tool_pose(side))

    # ---- Cartesian motions ------------------------------------------------------------------
    def _trajectory(self, start: np.ndarray, goal: Pose, angle_scale: float = 1.0,
                    carrying: bool = False, transit: bool = False, approach: bool = False):
        """Ruckig segment from ``start`` to ``goal`` at the scenario's limits: accelerations
        scaled while ``carrying``, cruise speeds scaled in an empty-hand ``transit``, the
        linear cruise speed capped by ``limits.approach_speed_mps`` on a grasp ``approach``."""
        lim = self.cfg.limits
        goal_t = np.eye(4)
        goal_t[:3, :3], goal_t[:3, 3] = goal.rotation, goal.position
        accel = lim.carry_acceleration_factor if carrying else 1.0
        speed = lim.transit_speed_factor if transit else 1.0
        v_max = speed * lim.v_max_position
        if approach and lim.approach_speed_mps is not None:
            v_max = min(v_max, lim.approach_speed_mps)
        return CartesianTrajectory(start, goal_t, v_max,
                                   accel * lim.a_max_position,
                                   speed * angle_scale * lim.v_max_angle,
                                   accel * angle_scale * lim.a_max_angle)

    def segment(self, wp: Waypoint, reference: np.ndarray | None) -> Segment:
        """The Ruckig segments from the current targets to ``wp`` and the blend of the rest
        posture and swivel targets towards ``reference`` (an IK posture at ``wp``)."""
        trajs = {}
        transit = wp.name == "pre_grasp" and not self.carrying
        approach = wp.name == "grasp"
        if wp.right is not None:
            trajs["right"] = self._trajectory(self.u.poses["right"], wp.right,
                                              carrying=self.carrying, transit=transit,
                                              approach=approach)
        if wp.left is not None:
            # the supporting tool carries nothing while it takes up its place or leaves
            free = wp.name in ("pre_grasp", "release")
            scale = self.cfg.motion.support_angle_limit_factor if free else 1.0
            trajs["left"] = self._trajectory(self.u.poses["left"], wp.left, scale,
                                             carrying=self.carrying and not free,
                                             transit=free, approach=approach)
        follow = None if reference is None else self._reference_blend(np.asarray(reference))
        return Segment(trajs, follow, max((tr.duration for tr in trajs.values()), default=0.0))

    def _reference_blend(self, reference: np.ndarray) -> Callable[[ControlInput, float, float],
                                                                  None]:
        """Quintic blend of the rest posture and swivel targets from the current q_d to
        ``reference`` over the segment (then held)."""
        idx = self.ctl.joint_idx
        q_d = np.asarray(self.robot.q_d, float)
        start = q_d[idx].copy()
        delta = reference[idx] - start
        psi0 = {s: self.ctl.swivel(s, q_d) for s in SIDES}
        dpsi = {s: wrap_angle(self.ctl.swivel(s, reference) - psi0[s]) for s in SIDES}

        def follow(u: ControlInput, tau: float, duration: float) -> None:
            span = max(duration, 0.5)
            pos, rate = quintic(tau / span)
            u.rest_target = start + pos * delta
            u.rest_velocity = (rate / span if tau < span else 0.0) * delta
            u.swivel = {s: psi0[s] + pos * dpsi[s] for s in SIDES}

        return follow

    def move(self, wp: Waypoint, reference: np.ndarray | None = None,
             timeout_s: float | None = None, watch: Callable[[], str | None] | None = None,
             lead: tuple[str, ...] | None = None) -> None:
        """Follow the segments to ``wp`` until the measured tools are within its thresholds.

        ``watch``: called every tick; a returned reason abandons the candidate as ``lost``.
        ``lead``: the tools whose arrival ends the move (default: all of ``wp``'s); the others
        go on along their segments while the next skills tick."""
        self.finish_background()
        self.phase = wp.name
        self.u.coordinated = wp.coordinated
        seg = self.segment(wp, reference)
        ends = tuple(seg.trajs) if lead is None else tuple(s for s in seg.trajs if s in lead)
        t0 = self.t
        deadline = seg.duration + (self.cfg.timeouts.segment_s if timeout_s is None else timeout_s)
        while True:
            tau = self.t - t0
            seg.apply(self.u, tau)
            if self.regulator is not None:
                self.regulator(self.u)
            self.tick()
            if watch is not None:
                lost = watch()
                if lost is not None:
                    raise Abandon("lost_in_transport", f"{wp.name}: {lost}")
            if (tau >= max(seg.trajs[s].duration for s in ends)
                    and all(wp.within(*self.errors(s)) for s in ends)):
                rest = tuple(s for s in seg.trajs if s not in ends)
                if rest and tau < seg.duration:
                    self._background = (seg, t0, rest)
                return
            if tau > deadline:
                e_p, e_o = self.errors("right")
                raise Abandon("timeout", f"{wp.name} not reached within {deadline:.1f} s "
                              f"(|e_P| = {e_p:.3f} m, |e_O| = {e_o:.3f})")

    def roll_out(self, wp: Waypoint, reference: np.ndarray,
                 lead: tuple[str, ...] | None = None) -> Rollout:
        """The controller's steps over the segment to ``wp``, before the robot moves.

        The controller integrates its own state q_d and never reads the measured q, so stepping
        it on a copy of the input with the targets :meth:`move` will set is exactly the motion
        the robot is about to command (bit for bit; the segment then replays the steps). It stops
        when the tools arrive after the segment's end, or ``motion.transit_stall_s`` after it.
        ``lead``: as in :meth:`move`, the tools whose arrival counts (default: all)."""
        self.finish_background()
        seg = self.segment(wp, reference)
        m, dt, k0 = self.model, self.dt, self.robot.k
        q = np.asarray(self.robot.q_d, float).copy()
        u = self.u.copy()
        u.coordinated = wp.coordinated
        end = u.copy()
        seg.apply(end, seg.duration)
        ends = [s for s in seg.trajs if lead is None or s in lead]
        goals = [end.poses[s] for s in ends]
        frames = [self.ctl.tcp[s] for s in ends]
        arrival = max((seg.trajs[s].duration for s in ends), default=seg.duration)
        out = Rollout()
        n_steps = int(math.ceil((seg.duration + self.cfg.motion.transit_stall_s) / dt))
        for k in range(n_steps + 1):
            tau = (k0 + k) * dt - k0 * dt  # as move() computes it from the runner's clock
            if tau >= arrival and all(wp.within(*pose_errors(goal, pose))
                                           for goal, pose in zip(goals, m.frame_poses(frames, q))):
                out.arrives = True
                break
            if k == n_steps:
                out.shortfall_m = max((float(np.linalg.norm(goal[:3, 3] - pose[:3, 3]))
                                       for goal, pose in zip(goals, m.frame_poses(frames, q))),
                                      default=0.0)
                break
            seg.apply(u, tau)
            res = self.ctl.step(q, u)
            out.q_d.append(q)
            out.results.append(res)
            self.ctl.next_input(u, res)
            q = m.integrate(q, res.zeta, dt)  # as the runner does (head, fingers held)
        return out

    def move_or_recover(self, wp: Waypoint, ref: np.ndarray,
                        watch: Callable[[], str | None] | None = None,
                        lead: tuple[str, ...] | None = None) -> None:
        """A transit waypoint: the Cartesian segment, or in joint space to ``ref`` when the
        rollout stalls (a joint limit or the safety level blocks the straight line), and the
        rest of the way in joint space after a real stall. ``lead``: as in :meth:`move`."""
        if wp.name not in RECOVERABLE_WAYPOINTS:
            self.move(wp, ref, watch=watch, lead=lead)
            return
        motion = self.cfg.motion
        # with a regulator acting (the dual arm's support following its wrist load) the rollout
        # cannot be replayed, but without it it still says whether the harvesting tool gets there
        regulated = self.regulator is not None and self.regulator.acts_on(wp)
        rollout = self.roll_out(wp, ref, lead) \
            if not regulated or motion.predict_regulated_stalls else None
        stalls = rollout is not None and not rollout.arrives
        cartesian_first = False
        if stalls and wp.name == "pre_grasp" and motion.pre_grasp_stall_abandon_m is not None:
            short = rollout.shortfall_m
            if short > motion.pre_grasp_stall_abandon_m:
                raise StallPredicted(f"pre_grasp: the controller's rollout stops {short:.3f} m "
                                     f"short of it (limit {motion.pre_grasp_stall_abandon_m} "
                                     "m); not tried")
            # near it: along the segment as far as it goes, the rest in joint space from there
            cartesian_first = True
        accept = motion.pre_release_stall_accept_m
        if stalls and wp.name == "pre_release" and accept is not None \
                and rollout.shortfall_m <= accept:
            # near it: along the segment as far as it goes; where it stops is near enough
            cartesian_first = True
        if stalls and wp.action == "release" and motion.release_from_above_on_stall:
            # the hand is over the crate at its pre-release pose: the bunch is let go from
            # there instead of after a joint-space detour (single-arm seed 13: a 3.6 s
            # reconfiguration of the arm for the last 8 cm of the descent)
            self.releases_from_above += 1
            log.info("%s: the controller's rollout stalls; the bunch is let go from where the "
                     "hand is", wp.name)
            if lead is not None and wp.left is not None and "left" not in lead:
                # the supporting tool still leaves for its park pose, out from under the bunch
                # (dual-arm seed 919: it stayed there and the released bunch fell on its blade,
                # 50 N, kicking the left wrist to 1.5x its speed limit)
                self.move_or_stop(Waypoint("support_park", None, wp.left, False,
                                           wp.eps_position, wp.eps_orientation), lead=("left",))
            return
        if stalls and not cartesian_first:
            self.stalls_predicted += 1
            wp_joint = self.support_clear_for_joint_move(wp)
            q_now = np.asarray(self.robot.q_d, float)
            # the arm may have left the planned branch on the way here (the HQP moves the
            # redundant joints as its tasks need): a posture solved from where it is can be
            # seconds nearer (single-arm seed 13: 3.0 s to the planned release posture)
            goal = self.planning.recovery_posture(wp_joint, ref, q_now) \
                if motion.joint_space_from_here or wp_joint is not wp else ref
            legs = self.sweep_legs(goal, f"{wp.name}_joint_space")
            if legs is not None:
                log.info("%s: the controller's rollout stalls %.3f m short; joint-space motion "
                         "to an IK posture %.1f s away (the planned one: %.1f s)", wp.name,
                         rollout.shortfall_m, self.ctl.joint_time(q_now, goal),
                         self.ctl.joint_time(q_now, ref))
                self.move_joints(goal, f"{wp.name}_joint_space", motion.recovery_timeout_s,
                                 self._recovery_speed(), trapezoid=True, watch=watch,
                                 legs=legs)
                return
            # every joint-space way swings a tool towards the row: the Cartesian segment as far
            # as it goes (straight lines), then the recovery from where it stops
            self.sweep_cartesian += 1
            log.info("%s: the controller's rollout stalls, the joint-space motion would swing a "
                     "tool towards the row: the Cartesian segment first", wp.name)
        self._rollout = None if regulated else rollout
        try:
            self.move(wp, ref, timeout_s=motion.transit_stall_s, watch=watch, lead=lead)
            return
        except Abandon as exc:
            if exc.outcome != "timeout":
                raise
            reason = exc.reason
        finally:
            self._rollout = None
        if wp.name == "pre_release" and accept is not None:
            tool, target = ("right", wp.right) if wp.right is not None else ("left", wp.left)
            short = float(np.linalg.norm(self.tool_pose(tool)[:3, 3] - target.position))
            if short <= accept:
                self.pre_releases_accepted += 1
                log.info("pre_release stalled %.3f m from its pose (within %.2f m): the descent "
                         "starts from here", short, accept)
                return
        self.stall_recoveries += 1
        wp_joint = self.support_clear_for_joint_move(wp)
        q_now = np.asarray(self.robot.q_d, float)
        goal = self.planning.recovery_posture(wp_joint, ref, q_now)
        log.info("%s stalled (%s); joint-space recovery to a posture %.1f s away", wp.name,
                 reason, self.ctl.joint_time(q_now, goal))
        legs = self.sweep_legs(goal, f"{wp.name}_recovery")
        if legs is None and wp.name == "transport":
            # the transport is a pass-through between the vine and the crate: the pre-release
            # goes on from where the hand stopped rather than swinging it towards the row
            self.sweep_cartesian += 1
            log.info("%s: the recovery would swing a tool towards the row; on from here",
                     wp.name)
            return
        self.move_joints(goal, f"{wp.name}_recovery", motion.recovery_timeout_s,
                         self._recovery_speed(), trapezoid=True, watch=watch, legs=legs)

    def support_clear_for_joint_move(self, wp: Waypoint) -> Waypoint:
        """Dual arm, a cut bunch in the hand, before a joint-space move to ``wp`` (a joint line
        holds no relative pose between the tools, and the supporting tool pushed the bunch out
        of the pinch): with ``dual_arm.support_drop_before_joint_moves`` the supporting tool
        drops out from under the bunch (:meth:`drop_support`) and ``wp`` is returned with its
        left pose ``dual_arm.support_drop_m`` lower, so the move keeps it there; else ``wp``."""
        d = self.cfg.dual_arm
        if not (d.support_drop_before_joint_moves and self.carrying and self.ctl.dual
                and wp.left is not None):
            return wp
        self.drop_support()
        left = wp.left
        lowered = Pose.from_matrix(left.rotation, left.position - [0.0, 0.0, d.support_drop_m])
        return dataclasses.replace(wp, left=lowered)

    def drop_support(self) -> None:
        """Dual arm: the supporting (left) tool drops ``dual_arm.support_drop_m`` straight down
        from where it is (out from under the bunch, which the right tool holds)."""
        th = self.cfg.thresholds
        pose = self.tool_pose("left")
        below = Pose.from_matrix(pose[:3, :3],
                                 pose[:3, 3] - [0.0, 0.0, self.cfg.dual_arm.support_drop_m])
        self.move_support(Waypoint("support_away", None, below, False,
                                   3 * th.transit_position_m, th.transit_orientation))

    def move_support(self, wp: Waypoint) -> None:
        """The supporting tool alone to ``wp`` with the support regulator off (it would move the
        target the tool follows); a timeout (``motion.transit_stall_s``) leaves it where it
        stopped."""
        regulator, self.regulator = self.regulator, None
        try:
            self.move_or_stop(wp)
        finally:
            self.regulator = regulator

    def _recovery_speed(self) -> float:
        """The peak speed of a joint-space recovery as a fraction of the speed limits (slower
        with a cut bunch in the hand when ``motion.carrying_recovery_speed_fraction`` is set)."""
        motion = self.cfg.motion
        if self.carrying and motion.carrying_recovery_speed_fraction is not None:
            return motion.carrying_recovery_speed_fraction
        return motion.recovery_speed_fraction

    # ---- joint space ------------------------------------------------------------------------
    def move_joints(self, q_goal: np.ndarray, phase: str, timeout_s: float = 10.0,
                    speed_fraction: float = 0.5, trapezoid: bool = False,
                    watch: Callable[[], str | None] | None = None,
                    legs: list[np.ndarray] | None = None) -> None:
        """Torso and arms to ``q_goal`` in joint space (feed-forward + gain in the operational
        level), then Cartesian holding there. Every joint follows one time scaling: a quintic,
        or with ``trapezoid`` the shortest trapezoid with acceleration ≤ joint_accel_per_s ×
        each speed limit; ``speed_fraction``: the peak speed as a fraction of each limit.

        With ``motion.joint_path_clearance_m`` set, the move is planned on the robot's model
        first (:mod:`harvest_sim.harvest.joint_paths`): a straight line that passes inside the
        safety clearance is replaced by the arms in sequence; each leg is one such move. With
        ``motion.max_tool_sweep_m`` set, a line that swings a tool towards the row goes through
        the ready pose when that keeps within it (:meth:`sweep_legs`; ``legs``: its answer,
        when the caller has it already)."""
        if legs is None:
            legs = self.sweep_legs(q_goal, phase) or [np.asarray(q_goal, float)]
        for leg in legs:
            self._move_joints_planned(leg, phase, timeout_s, speed_fraction, trapezoid, watch)

    def sweep_legs(self, q_goal: np.ndarray, phase: str) -> list[np.ndarray] | None:
        """``[q_goal]``, or ``[ready, q_goal]`` when the straight joint line to ``q_goal`` takes
        a tool more than ``motion.max_tool_sweep_m`` nearer the row than both its ends and the
        way through the ready pose (torso and arms) keeps within it; None when neither does
        (model only: the tools' positions along the lines,
        :func:`~harvest_sim.harvest.joint_paths.tool_sweep`)."""
        limit = self.cfg.motion.max_tool_sweep_m
        goal = np.asarray(q_goal, float)
        idx = self.ctl.joint_idx
        if limit is None or np.allclose(goal[idx], self.ready_q[idx]):
            return [goal]
        self.finish_background()
        start = np.asarray(self.robot.q_d, float).copy()
        m = self.model
        frames = [self.ctl.tcp[s] for s in SIDES]
        forward = m.frame_pose(self.ctl.profile.base_frame, start)[:3, 0]

        def tools(q: np.ndarray) -> np.ndarray:
            return np.array([pose[:3, 3] for pose in m.frame_poses(frames, q)])

        straight = tool_sweep(tools, forward, start, goal)
        if straight <= limit:
            return [goal]
        via = start.copy()
        via[idx] = self.ready_q[idx]
        through = max(tool_sweep(tools, forward, start, via), tool_sweep(tools, forward, via, goal))
        log.info("%s: the straight joint line takes a tool %.2f m towards the row, through the "
                 "ready pose %.2f m", phase, straight, through)
        if through > limit:
            return None
        self.sweep_detours += 1
        return [via, goal]

    def _move_joints_planned(self, q_goal: np.ndarray, phase: str, timeout_s: float,
                             speed_fraction: float, trapezoid: bool,
                             watch: Callable[[], str | None] | None) -> None:
        """One joint-space move, planned with ``motion.joint_path_clearance_m`` when set."""
        clearance = self.cfg.motion.joint_path_clearance_m
        if clearance is None:
            self._move_joints_leg(q_goal, phase, timeout_s, speed_fraction, trapezoid, watch)
            return
        self.finish_background()
        margins = self.ctl.safety_margins(clearance)
        start = np.asarray(self.robot.q_d, float).copy()
        groups = {g: [self.model.q_index(n) for n in self.model.groups.get(g, [])]
                  for g in ("torso", "arm_left", "arm_right")}
        # a line that stays above the minima themselves is left to the safety level
        path = plan_joint_path(margins, start, np.asarray(q_goal, float), groups,
                               tolerance_m=clearance)
        self.joint_paths.append({"t": self.t, "phase": phase, "order": path.order,
                                 "deficit_m": path.deficit})
        if path.order != "both" or path.deficit > 0.0:
            log.info("%s: joint path %s (%.3f m inside the %.2f m clearance)", phase,
                     path.order, path.deficit, clearance)
        for leg in path.postures:
            self._move_joints_leg(leg, phase, timeout_s, speed_fraction, trapezoid, watch)

    def _move_joints_leg(self, q_goal: np.ndarray, phase: str, timeout_s: float,
                         speed_fraction: float, trapezoid: bool,
                         watch: Callable[[], str | None] | None) -> None:
        """One straight joint-space move (:meth:`move_joints`)."""
        self.finish_background()
        self.phase = phase
        idx = self.ctl.joint_idx
        start = np.asarray(self.robot.q_d, float)[idx].copy()
        goal = np.asarray(q_goal, float)[idx]
        delta = goal - start
        reach = float(np.max(np.abs(delta) / self.model.qdot_max[idx]))
        if trapezoid:
            reach = max(reach, 1e-9)
            duration, scaling = trapezoid_scaling(speed_fraction / reach,
                                                  self.cfg.motion.joint_accel_per_s / reach)
        else:
            duration = max(0.5, 1.875 * reach / speed_fraction)  # quintic peak = 1.875 × mean

            def scaling(x: float) -> tuple[float, float]:
                pos, slope = quintic(x / duration)
                return pos, slope / duration
        t0 = self.t
        tol = self.cfg.motion.ready_tolerance
        try:
            n = int(round((duration + timeout_s) / self.dt))
            for k in range(n):
                pos, rate = scaling(self.t - t0)
                self.u.joint_target, self.u.joint_velocity = start + pos * delta, rate * delta
                ctx = self.tick()
                if watch is not None:
                    lost = watch()
                    if lost is not None:
                        raise Abandon("lost_in_transport", f"{phase}: {lost}")
                if self.t - t0 >= duration and np.max(np.abs(ctx.q[idx] - goal)) < tol:
                    break
                if k == n - 1:
                    log.info("%s: joint goal not reached within %.1f s", phase, duration + timeout_s)
        finally:
            self.u.joint_target = self.u.joint_velocity = None
        q = self.robot.joint_state()
        held = self.ctl.holding_input(q)
        self.u.poses, self.u.twists, self.u.swivel = held.poses, held.twists, held.swivel
        self.u.rest_target = np.asarray(q_goal, float)[idx].copy()
        self.u.rest_velocity = None

    def move_ready(self) -> None:
        """Joint-space motion to the ready posture (the start, and after every candidate).

        With ``motion.ready_cartesian_first`` the tools first go to their ready poses (the
        model's forward kinematics of the ready posture, world) as a Cartesian transit, when
        the controller's rollout of it arrives; the joint-space move then only finishes the
        posture (a straight joint line from a posture far from the ready one can run into the
        safety level's sets and stall there until its timeout)."""
        if self.cfg.motion.ready_cartesian_first:
            self._ready_transit()
        self.move_joints(self.ready_q, "ready")

    def _ready_transit(self) -> None:
        """The tools to their ready poses as one uncoordinated Cartesian transit with the
        posture blended towards the ready posture; nothing when the rollout stalls (a stall on
        the way ends the transit, the joint-space move goes on from there)."""
        self.finish_background()
        frames = [self.ctl.tcp[s] for s in self.ctl.active_sides]
        goals = dict(zip(self.ctl.active_sides, self.model.frame_poses(frames, self.ready_q)))
        th = self.cfg.thresholds

        def pose(side: str) -> Pose | None:
            goal = goals.get(side)
            return None if goal is None else Pose.from_matrix(goal[:3, :3], goal[:3, 3])

        wp = Waypoint("ready_transit", pose("right"), pose("left"), False,
                      th.transit_position_m, th.transit_orientation)
        rollout = self.roll_out(wp, self.ready_q)
        if not rollout.arrives:
            log.info("t = %.2f s: the Cartesian transit to the ready poses stalls in the "
                     "controller's rollout; joint space only", self.t)
            return
        self._rollout = rollout
        try:
            self.move_or_stop(wp, self.ready_q)
        finally:
            self._rollout = None

    def hold(self, duration_s: float, until: Callable[[TickContext], bool] | None = None) -> bool:
        """Tick with the targets held for ``duration_s`` [s] (or until ``until(ctx)``)."""
        self.u.twists = {s: np.zeros(6) for s in SIDES}
        for _ in range(max(1, int(round(duration_s / self.dt)))):
            ctx = self.tick()
            if until is not None and until(ctx):
                return True
        return False

    def back_off(self, distance_m: float, away: np.ndarray) -> None:
        """Both tools ``distance_m`` [m] along the horizontal unit vector ``away`` (loose
        thresholds; a stall ends it)."""
        poses = [Pose.from_matrix(self.u.poses[s][:3, :3], self.u.poses[s][:3, 3] +
                                  distance_m * away) for s in ("right", "left")]
        th = self.cfg.thresholds
        self.move_or_stop(Waypoint("back_off", poses[0], poses[1] if self.ctl.dual else None,
                                   False, 3 * th.transit_position_m, th.transit_orientation))

    def move_or_stop(self, wp: Waypoint, reference: np.ndarray | None = None,
                     lead: tuple[str, ...] | None = None) -> None:
        """:meth:`move` to ``wp`` with ``motion.transit_stall_s`` as its timeout; a timeout
        leaves the tools where they stopped (any other abandon propagates)."""
        try:
            self.move(wp, reference, timeout_s=self.cfg.motion.transit_stall_s, lead=lead)
        except Abandon as exc:
            if exc.outcome != "timeout":
                raise

    def hold_here(self) -> None:
        """Targets where the tools are now (after a failure)."""
        self._background = None
        held = self.ctl.holding_input(self.robot.joint_state())
        self.u.poses, self.u.twists = held.poses, held.twists
        self.u.coordinated = False

    # ---- hands ------------------------------------------------------------------------------
    def close_and_sense(self, side: str) -> GripperState:
        """Close the fingers under their force limit, wait until they have stopped (on what is
        between them, or closed), and read what they hold."""
        self.phase = "grasp"
        g = self.cfg.gripper
        if self.cfg.motion.hold_redundancy_at_stem:
            self.hold_redundancy()
        self.robot.close_fingers(side)
        gaps = [self.robot.gripper(side).gap_m]

        def stopped(ctx) -> bool:
            gaps.append(self.robot.gripper(side).gap_m)
            recent = gaps[-FINGER_STOP_TICKS:]
            return len(recent) == FINGER_STOP_TICKS and max(recent) - min(recent) < FINGER_STOP_M

        self.hold(2.0 * g.actuation_s, stopped)
        return self.robot.gripper(side)

    def hold_redundancy(self) -> None:
        """Hold the arms' redundancy where the controller is: the rest posture and swivel
        targets at q_d, the reference blend of a segment still running in the background
        dropped (its tool targets go on). The tools' tasks keep them where they are; the
        posture and swivel levels then ask for no null-space motion."""
        q_d = np.asarray(self.robot.q_d, float)
        self.u.rest_target = q_d[self.ctl.joint_idx].copy()
        self.u.rest_velocity = None
        self.u.swivel = {s: self.ctl.swivel(s, q_d) for s in SIDES}
        if self._background is not None:
            seg, t0, sides = self._background
            self._background = (Segment(seg.trajs, None, seg.duration), t0, sides)

    def open_fingers(self, side: str, wait: bool = True) -> None:
        self.robot.open_fingers(side, self.cfg.gripper.open_m)
        if wait:
            self.hold(self.cfg.gripper.actuation_s)

    def cut(self, side: str) -> GripperState:
        """Close the blade across what the fingers hold, let the load settle, read the hand."""
        self.phase = "cut"
        self.robot.actuate_blade(side)
        self.hold(self.cfg.gripper.actuation_s)
        return self.robot.gripper(side)

    # ---- the head ---------------------------------------------------------------------------
    def head_angles_for(self, target: np.ndarray, q: np.ndarray) -> tuple[float, float]:
        """Pan/tilt that put ``target`` (world) on the optical axis (Gauss-Newton) [rad]."""
        m, prof = self.model, self.ctl.profile
        i_pan, i_tilt = m.q_index(prof.head_pan), m.q_index(prof.head_tilt)
        lo = np.array([m.q_lower[i_pan], m.q_lower[i_tilt]])
        hi = np.array([m.q_upper[i_pan], m.q_upper[i_tilt]])
        x = np.array([q[i_pan], q[i_tilt]], float)

        def residual(x: np.ndarray) -> np.ndarray:
            qq = q.copy()
            qq[i_pan], qq[i_tilt] = x
            cam = m.frame_pose(m.camera_frame, qq)
            pc = cam[:3, :3].T @ (target - cam[:3, 3])
            return np.array([pc[0], pc[1]]) / max(pc[2], 1e-3)

        for _ in range(15):
            r = residual(x)
            if np.linalg.norm(r) < 1e-4:
                break
            jac = np.column_stack([(residual(x + h) - r) / 1e-5 for h in np.eye(2) * 1e-5])
            x = np.clip(x + np.clip(np.linalg.lstsq(jac, -r, rcond=None)[0], -0.5, 0.5), lo, hi)
        return float(x[0]), float(x[1])

    def safe_head_angles(self, pan: float, tilt: float, q: np.ndarray) -> tuple[float, float,
                                                                                   float]:
        """The head move towards (pan, tilt) [rad] that keeps every self-collision distance of
        the head ``safety.head_clearance_m`` above its minimum along the whole path, checked on
        the robot's own model at the measured arm posture: the full move when it is safe, else
        the safe part of it. Returns (pan, tilt, fraction of the move kept)."""
        m, prof = self.model, self.ctl.profile
        i_pan, i_tilt = m.q_index(prof.head_pan), m.q_index(prof.head_tilt)
        start = np.array([q[i_pan], q[i_tilt]], float)
        delta = np.array([pan, tilt]) - start
        clearance = self.cfg.safety.head_clearance_m
        kept = 0.0
        for s in np.linspace(0.0, 1.0, HEAD_PATH_SAMPLES + 1)[1:]:
            qq = np.array(q, float)
            qq[i_pan], qq[i_tilt] = start + s * delta
            margins = self.ctl.self_collision_margins(qq)
            if min((v for k, v in margins.items() if "head" in k), default=math.inf) < clearance:
                break
            kept = float(s)
        pan_k, tilt_k = start + kept * delta
        return float(pan_k), float(tilt_k), kept

    def look(self, target: np.ndarray) -> list:
        """Turn the head towards ``target`` (world) as far as its safety distances allow, wait,
        render and detect. A view the camera cannot give yields no detections."""
        q = self.robot.joint_state()
        pan, tilt = self.head_angles_for(np.asarray(target, float), q)
        pan, tilt, kept = self.safe_head_angles(pan, tilt, q)
        if kept < 1.0:
            self.head_views_limited += 1
            log.info("t = %.2f s: head turned %.0f %% of the way to its view (self-collision "
                     "distance)", self.t, 100 * kept)
        self.robot.point_head(pan, tilt)
        tol = self.cfg.motion.head_tolerance_rad
        self.hold(3.0, lambda ctx: self.robot.head_error(ctx.q, pan, tilt) < tol)
        self.hold(self.cfg.look_time_s)
        frame = self.robot.head_frame()
        if frame is None:
            return []
        detections = self.detector.detect(frame)
        self.views.append({"t": self.t, "phase": self.phase, "detections": len(detections),
                           "head_fraction": kept})
        for observe in self.view_observers:
            observe(frame.rgb, detections)
        return detections


def pose_errors(target: np.ndarray, pose: np.ndarray) -> tuple[float, float]:
    """(‖e_P‖ [m], ‖e_O‖ [-]) of a tool ``pose`` against its ``target`` (world 4×4 each)."""
    e_o = quat_error(matrix_to_quat(target[:3, :3]), matrix_to_quat(pose[:3, :3]))
    return float(np.linalg.norm(target[:3, 3] - pose[:3, 3])), float(np.linalg.norm(e_o))


def trapezoid_scaling(rate_max: float, accel_max: float) -> tuple[float, Callable]:
    """The shortest s(t) from 0 to 1 at rest to rest with |ṡ| ≤ ``rate_max`` [1/s] and
    |s̈| ≤ ``accel_max`` [1/s²]: its duration [s] and ``t -> (s, ṡ)`` (t clipped to it)."""
    t_acc = rate_max / accel_max
    if rate_max * t_acc >= 1.0:  # never cruises: a triangle
        t_acc = math.sqrt(1.0 / accel_max)
        rate_max = accel_max * t_acc
    duration = 1.0 / rate_max + t_acc
    s_acc = 0.5 * accel_max * t_acc ** 2

    def scaling(t: float) -> tuple[float, float]:
        t = min(max(t, 0.0), duration)
        if t < t_acc:
            return 0.5 * accel_max * t * t, accel_max * t
        if t > duration - t_acc:
            left = duration - t
            return 1.0 - 0.5 * accel_max * left * left, accel_max * left
        return s_acc + rate_max * (t - t_acc), rate_max

    return duration, scaling


def quintic(x: float) -> tuple[float, float]:
    """Smooth step s(x) = 10x³ − 15x⁴ + 6x⁵ on x clipped to [0, 1] and its slope ds/dx."""
    x = float(np.clip(x, 0.0, 1.0))
    return 10 * x**3 - 15 * x**4 + 6 * x**5, 30 * x**2 - 60 * x**3 + 30 * x**4
