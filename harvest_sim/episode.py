"""One harvesting episode with perception in the loop (seed §3.2.1–3.2.2).

look (scan the section with the head camera, detect, fuse) → order (reachable first, nearest
first) → for each bunch: pre-grasp (Ruckig segment → HQP targets with feed-forward each tick, next
waypoint when ‖e_P‖ < ε_P and ‖e_O‖ < ε_O on the SIMULATED tool) → look again from the pre-grasp
pose and refine the cut point → grasp (close the fingers; the grasp holds only when the closed
fingers are within ``gripper.grasp_tolerance_m`` of the true cut point → ``world.attach``) → cut
(``world.cut``) → post-grasp → pre-release → release (open, ``world.release``; the bunch falls) →
harvested when the bunch comes to rest inside the box volume measured in PyBullet.

The closed loop is :class:`harvest_sim.runner.Runner` (100 Hz, intermediate controller, physics
substeps, safety measured on the simulated robot). The HQP hierarchy (highest first): joint
position/velocity limits and the locked base > the wall over the base deck and the box +
self-collision > the operational task (uncoordinated, or coordinated in the dual-arm mode,
switched online with the tasks' ``enabled`` flags) > the swivel angles.

Transits (pre-grasp, transport, pre-release, release): before the robot moves, the controller
is rolled out over the segment (it integrates its own state, so the rollout is exact, and the
segment then replays its steps); when the rollout stalls short of the waypoint (a joint limit or
the safety level blocks the straight line), the waypoint is made in joint space to its IK posture
instead, and a real stall is finished that way too.

Failures: out of reach → skipped with the reason; detection lost at pre-grasp → looked again, then
the scan estimate is kept and the row says so; missed grasp → retried ``grasp_retries`` times;
bunch not in the box → ``dropped``; QP failure → safe stop (the runner), bunch abandoned, episode
goes on; too long on a waypoint → ``timeout``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from control.hqp import Hierarchy, HqpController, Level
from control.ik import IkResult, solve_ik
from control.kinematics import RobotModel
from control.solution import HqpResult
from control.spatial import matrix_to_quat, quat_error, rot_z
from control.tasks import (
    Coordinated,
    DofSwitch,
    JointAccelerationLimits,
    JointPositionLimits,
    JointVelocityLimits,
    Point,
    PoseTask,
    Posture,
    SelfCollision,
    Swivel,
    Uncoordinated,
    VirtualWall,
    coordinated_targets,
    seed_self_collision_pairs,
    swivel_angle,
    uncoordinated_targets,
)
from control.tasks.self_collision import DEFAULT_COLLISION_DMIN
from control.trajectory import CartesianTrajectory
from harvest_sim.exceptions import HarvestSimError, SimulationError
from harvest_sim.planner import ArmReach, BoxTarget, HarvestPlanner, Pose, Waypoint
from harvest_sim.runner import ControlStep, PairSpec, Runner, SafetySpec, TickContext, WallSpec
from harvest_sim.scenario import Scenario

log = logging.getLogger(__name__)

FAILURES = ("not_detected", "unreachable", "grasp_missed", "dropped", "solver_failure", "timeout")
#: Dual arm: checked minimum distance between the two TCP points [m] (project's choice: the
#: grippers reach ~0.08 m round their TCPs; the seed's 0.10 m let the two tools touch).
TOOL_PAIR_DMIN_M = 0.16
#: Project's choices, kept here: the wall over the base deck keeps elbows, wrists and tools this
#: far above the deck top, i.e. above the box (height 0.16 m) with 4 cm to spare [m].
WALL_CLEARANCE_ABOVE_BOX_M = 0.04
#: The HQP's wall and self-collision minima exceed the checked ones by this much [m]
#: (project's choice: the simulated robot lags the controller's state q_d).
CONTROLLER_MARGIN_M = 0.01
#: A detection matches a ground-truth bunch when its cut point is this close [m].
MATCH_RADIUS_M = 0.10
#: Consecutive safe-stop ticks that abandon the bunch (0.2 s at 100 Hz).
SOLVER_FAILURE_TICKS = 20
#: A released bunch must stay below ``settle_speed_mps`` this long to count as at rest [s].
SETTLE_HOLD_S = 0.3
#: Wait after a release before the arm moves on [s] (project's choice: the bunch clears the
#: fingers; whether it rests in the box is judged at the end of the episode).
RELEASE_SETTLE_S = 0.25
#: The swivel level (lowest priority, seed §2.3): on. Its error is wrapped to (−π, π] in
#: control/tasks/swivel.py (the home swivel angle is ≈ −2.75 rad, next to the ±π seam).
USE_SWIVEL = True
#: Tolerance band of the HQP's frozen equality rows in the harvest [task units/s] (project's
#: choice: with the library's 1e-9 DAQP called the posture level infeasible on 59 of 217 sampled
#: dual-arm ticks, which then skipped it (best effort); with 1e-7 on 22, for a ζ that moves by a
#: median 2e-6).
HQP_BAND = 1e-7
#: Gain of the lowest-priority posture task towards the IK reference of each segment [1/s]
#: (project's choice: slow, it only steers the redundancy).
REST_POSTURE_GAIN = 1.0
#: Margin of an IK reference posture above every wall and self-collision minimum on the box side,
#: where the held bunch goes down [m] (project's choice).
IK_CLEARANCE_M = 0.03
#: The same margin for the vine-side waypoints, where the tool works close to the head [m]
#: (project's choice: twice the controller's own margin).
IK_APPROACH_CLEARANCE_M = 0.02
#: Turns of the approach direction about the vertical that are solved for every bunch; the one
#: closest in joint time to the current posture is used [deg] (project's choice).
APPROACH_YAW_OFFSETS_DEG = (0, 25, -25)
#: Random IK starts tried for a release-side waypoint before giving up (project's choice).
IK_RANDOM_STARTS = 4
#: Random restarts inside one IK solve (project's choice: the caller tries several seeds).
IK_RESTARTS = 2
#: Distance the IK reference postures keep from every joint limit [rad] (project's choice: the
#: HQP's path between waypoints wanders a little from the references); the lift keeps
#: IK_LIFT_MARGIN_M [m].
IK_LIMIT_MARGIN = 0.2
IK_LIFT_MARGIN_M = 0.02
#: Turns of the tool about the vertical over the box [deg]: the one whose pre-release posture is
#: closest to the ready pose is chosen once per episode, the others are fallbacks (project's
#: choice: the held bunch hangs the same whatever the tool's yaw).
RELEASE_YAW_OFFSETS_DEG = (0, 45, -45, 90, -90, 135, -135, 180)
#: The HQP plans with this fraction of each joint's speed limit (project's choice: the loaded
#: velocity motors overshoot a command at the limit by a few per cent).
VELOCITY_LIMIT_SCALE = 0.95
#: Largest change of a torso or arm joint's velocity command per second [rad/s², m/s²]
#: (project's choice: 0.1 rad/s per 100 Hz tick, several times what the Ruckig segments need).
JOINT_ACCELERATION_LIMIT = 10.0
#: A cached box-side IK posture is reused only when it is this close in joint time to the
#: previous waypoint's posture [s]; otherwise it is solved again from there, so the arm stays on
#: its branch (project's choice).
CACHE_MAX_JOINT_TIME_S = 1.5
#: A transit waypoint not reached this long after its segment ends is finished in joint space;
#: one the controller's rollout does not reach by then is made in joint space from the start
#: [s] (project's choice; see HarvestEpisode._move_or_recover and _roll_out).
TRANSIT_STALL_S = 1.0
#: A stall recovery moves its joints (a trapezoid in time) at up to this fraction of their speed
#: limits, and gives up waiting for them this long after its motion ends [s] (project's
#: choices; with the quintic of the ready moves, recoveries took 2.4-5.6 s, 30-40 % longer).
RECOVERY_SPEED_FRACTION = 0.8
#: Acceleration of a trapezoidal joint motion: this many times each joint's speed limit per
#: second (project's choice: full speed in 0.5 s; HarvestEpisode.move_joints).
JOINT_ACCEL_PER_S = 2.0
RECOVERY_TIMEOUT_S = 2.0
#: Dual arm: the supporting tool's angular limits are the scenario's times this factor where
#: it does not hold its pose relative to the right tool (pre-grasp, release); project's choice
#: (its first turn under a bunch is up to ~2.5 rad).
SUPPORT_ANGLE_LIMIT_FACTOR = 1.5
#: After a failure at the vine the tools back off this far before the joint-space move to the
#: ready pose [m] (project's choice: clear of the bunches hanging 0.17 m apart).
BACK_OFF_M = 0.15
#: The waypoints finished in joint space when they stall (the grasp needs the Cartesian
#: millimetres, the lift after it is 4 cm).
RECOVERABLE_WAYPOINTS = ("pre_grasp", "transport", "pre_release", "release")
#: Head pointing: joint error that counts as "arrived" [rad].
HEAD_TOLERANCE_RAD = 0.01
#: Ready pose: joint error that counts as "arrived" [rad or m] (project's choice).
READY_TOLERANCE_RAD = 0.02


@dataclass
class BunchRow:
    """One row of the report's per-bunch table."""

    id: int
    detected: bool = False
    reachable: bool | None = None
    grasped: bool = False
    cut: bool = False
    released: bool = False
    in_box: bool = False
    cycle_time_s: float | None = None
    localization_error_m: float | None = None
    failure: str | None = None
    reason: str | None = None
    grasp_attempts: int = 0
    refined: bool = False
    phase_times_s: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class _Segment:
    """The Ruckig segments of one waypoint (side → trajectory), the reference follower
    ``f(tau, duration) -> params`` or None, and the longest segment's duration [s]."""

    trajs: dict[str, CartesianTrajectory]
    follow: Callable[[float, float], dict] | None
    duration: float

    def targets(self, tau: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Side → (world pose 4×4, twist (6,) [m/s, rad/s]) at ``tau`` [s] into the segment
        (zero twist once a side's segment has ended)."""
        out = {}
        for side, tr in self.trajs.items():
            p, rot, v, w = tr.sample(tau)
            pose = np.eye(4)
            pose[:3, :3], pose[:3, 3] = rot, p
            out[side] = (pose, np.concatenate((v, w)) if tau < tr.duration else np.zeros(6))
        return out


@dataclass
class _Rollout:
    """The controller's steps over one segment, computed before the robot moves: the state
    q_d each step starts from, its result, whether the tools arrive, and how many steps the
    real segment has used so far (HarvestEpisode._replayed)."""

    q_d: list[np.ndarray] = field(default_factory=list)
    results: list[HqpResult] = field(default_factory=list)
    #: (best-effort, fallback) solves of each step (the controller's counters)
    counts: list[tuple[int, int]] = field(default_factory=list)
    arrives: bool = False
    used: int = 0


class _Abandon(Exception):  # noqa: N818 (control flow inside one bunch, not an error for users)
    def __init__(self, failure: str, reason: str, vine_side: bool = False) -> None:
        super().__init__(reason)
        self.failure, self.reason = failure, reason
        #: an unreachable vine-side waypoint (another approach direction may reach it)
        self.vine_side = vine_side


class HarvestEpisode:
    """Build the world, the controller and the loop of one episode; :meth:`run` it.

    Args:
        scenario: a validated scenario with a ``harvest:`` section.
        seed: the episode seed (world sampling, depth noise).
        client: PyBullet client id (DIRECT or GUI), owned by the caller.
        video: an :class:`~harvest_sim.video.EpisodeVideo` factory ``f(client, dt)`` or None.
        on_progress: called with (event, info dict) at phase changes (progress bars).
    """

    def __init__(self, scenario: Scenario, seed: int, client: int,
                 video: Callable[[int, float], Any] | None = None,
                 on_progress: Callable[[str, dict], None] | None = None) -> None:
        from harvest_sim.world import World
        from perception.detector import GrapeDetector

        if scenario.harvest is None:
            raise HarvestSimError(f"scenario {scenario.name!r} has no harvest: section; "
                                  "allowed: a harvesting scenario (e.g. harvest_single_arm)")
        self.scenario, self.seed, self.client = scenario, int(seed), int(client)
        self.cfg = scenario.harvest
        self.on_progress = on_progress or (lambda event, info: None)
        self.world = World.build(client, scenario.world, scenario.camera, seed=self.seed,
                                 robot=scenario.robot)
        self.model = RobotModel.load(scenario.robot)
        self.robot = self.world.robot
        self.plant = self.robot
        self.detector = GrapeDetector(scenario.perception.to_detector_config())
        self.dual = self.cfg.mode == "dual_arm"
        self.single = not self.dual
        #: the arms the harvest moves (the left one is locked still in the single-arm mode)
        self.active_sides = ("left", "right") if self.dual else ("right",)
        self._build_controller()
        # the robot arrives at the row in its ready pose (project's choice): set before t = 0,
        # the only time the runner sets joints; the tucked home pose is the driving pose
        self.ready_q = self._ready_q(self._read_q())
        q0 = self.ready_q.copy()
        self.runner = Runner(self.plant, self.model, scenario.control, self._control,
                             safety=self._safety_spec(), on_tick=self._on_tick)
        self.runner.reset(q0)
        self._set_swivel_targets(q0)
        self.hqp.set_params({"rest.target": self.ready_q[self._rest_idx]})
        # builds (and compiles, once per machine) the IK's safety distances now, not mid-episode
        self._ik_constraints(IK_CLEARANCE_M)(q0)
        self.dt = self.runner.dt
        base = self.model.frame_pose("base_link", q0)
        self.reach = ArmReach.from_model(self.model, "right", q0)
        self.planner = HarvestPlanner(self.cfg, self.reach, base)
        self.video = video(client, self.dt) if video is not None else None
        self.phase = "start"
        self.bunch_label = "-"
        self.harvested = 0
        self.solver_failures_in_row = 0
        self.phase_time: dict[str, float] = {}
        self.rows: dict[int, BunchRow] = {}
        self.released: list[int] = []  # bunches let go over the box, judged by judge_box()
        # IK of the box-side waypoints: (waypoint, position) -> (yaw offset, posture)
        self._release_cache: dict[tuple, tuple[float, np.ndarray]] = {}
        self._release_yaw: float | None = None  # chosen at the first bunch
        self.approach_deg = 0.0  # the approach turn of the current bunch (plan_bunch)
        #: waypoint name -> (turn [rad], IK posture) of the last plan (references)
        self.last_solutions: dict[str, tuple[float, np.ndarray]] = {}
        self.false_positives = 0
        #: transit waypoints made in joint space because the controller's rollout stalled, and
        #: those finished in joint space after a real stall
        self.stalls_predicted = 0
        self.stall_recoveries = 0
        #: the steps of the current transit, computed ahead (_roll_out), replayed by _control
        self._rollout: _Rollout | None = None
        self.events: list[dict[str, Any]] = []
        self._tcp_r = self.model.tcp_frame("right")
        self._tcp_l = self.model.tcp_frame("left")
        # the links a held bunch passes through: the right hand (wrist roll link on); in the
        # dual-arm mode the supporting hand too, which is the bunch's kinematic support (a
        # cradle is not modelled: a bare gripper 3 cm under a swinging bunch only knocked it out
        # of the crate at the release). The rest of the robot still touches the bunch.
        prefixes = tuple(name for s in self.active_sides
                         for name in (f"gripper_{s}", f"arm_{s}_7", f"arm_{s}_tool",
                                      f"arm_{s}_tcp", f"arm_{s}_wrist"))
        self._hand_links = [self.robot.link_index(n) for n in self.robot.link_names
                            if n.startswith(prefixes)]
        # targets held by the operational task (world poses, 4×4) and their twists
        self.target_l = self.model.frame_pose(self._tcp_l, q0)
        self.target_r = self.model.frame_pose(self._tcp_r, q0)
        self.twist_l = np.zeros(6)
        self.twist_r = np.zeros(6)
        self.coordinated = False
        self._head_view: tuple[np.ndarray, list] | None = None
        #: while set, ``f(t) -> params`` of the joint-space (ready) motion replaces the
        #: Cartesian targets
        self.joint_motion: Callable[[float], dict] | None = None
        self._poses: tuple[np.ndarray, np.ndarray] | None = None

    # ---- construction -----------------------------------------------------------------------
    def _ready_q(self, q0: np.ndarray) -> np.ndarray:
        """The ready configuration: ``harvest.ready_pose`` joints, the rest as in ``q0``."""
        q = np.array(q0, float)
        unknown = [n for n in self.cfg.ready_pose if n not in self.model.q_names]
        if unknown:
            raise HarvestSimError(f"harvest.ready_pose: unknown joints {unknown} for robot "
                                  f"{self.model.name!r}; allowed: {', '.join(self.ready_joints)}")
        for name, value in self.cfg.ready_pose.items():
            i = self.model.q_index(name)
            q[i] = float(np.clip(value, self.model.q_lower[i], self.model.q_upper[i]))
        return q

    def _read_q(self) -> np.ndarray:
        return self.robot.read_q(self.model.q_names)

    def _build_controller(self) -> None:
        model, ctl = self.model, self.scenario.control
        gains = ctl.gains
        deck = self._deck_height_in_base()
        box_h = self.scenario.world.box.size_m[2]
        self.wall_d_min = box_h + WALL_CLEARANCE_ABOVE_BOX_M
        wall_points = [Point(f) for s in ("left", "right")
                       for f in (model.elbow_frame(s), model.wrist_frame(s), model.tcp_frame(s))]
        plane = [[0.0, 0.0, deck], [1.0, 0.0, deck], [0.0, 1.0, deck]]
        self.wall_plane = np.asarray(plane)
        self.wall_points = wall_points
        wall = VirtualWall("deck_wall", plane, wall_points, frame="base_link",
                           d_min=self.wall_d_min + CONTROLLER_MARGIN_M, gain=gains.wall)
        # the seed's points (robots.md A.5: elbow, mid-forearm, wrist, tool) see the supporting
        # forearm under the harvesting arm: without extra forearm capsules the capsule distances
        # stayed >= 0.166 m (checked 0.10 m) on dual-arm seeds 0-4, with no self-contact
        self.collision_pairs = seed_self_collision_pairs(model)
        # the checked minimum of each pair [m]: the two TCP points sit between grippers that
        # reach ~0.08 m round them, so they keep TOOL_PAIR_DMIN_M (dual arm: the tools pass
        # each other on the way under a bunch)
        tcps = {model.tcp_frame("left"), model.tcp_frame("right")}
        self.pair_d_min = np.array([
            TOOL_PAIR_DMIN_M if self.dual and {getattr(a, "frame", None),
                                               getattr(b, "frame", None)} == tcps
            else DEFAULT_COLLISION_DMIN for a, b in self.collision_pairs])
        # the controller keeps CONTROLLER_MARGIN_M more than the checked minimum: the simulated
        # arm lags q_d by a few millimetres while carrying a bunch (project's choice)
        self_col = SelfCollision("self_collision",
                                 [(a, b, d + CONTROLLER_MARGIN_M) for (a, b), d
                                  in zip(self.collision_pairs, self.pair_d_min)],
                                 gain=gains.self_collision)
        self.right_pose = PoseTask("right_pose", model.tcp_frame("right"), gain=gains.task)
        self.uncoord = Uncoordinated("uncoordinated", gain=gains.task)
        self.coord = Coordinated("coordinated", alpha=self.cfg.dual_arm.alpha, gain=gains.task)
        # joint-space moves to the ready pose (start, and after every bunch): the operational
        # level holds this posture task instead of the Cartesian one while it is enabled
        self.ready_joints = [n for n in model.zeta_names
                             if n in model.q_names and not n.startswith("base_")]
        self.posture = Posture("ready", joints=self.ready_joints, gain=gains.task)
        self._accel_idx = np.array([model.zeta_index(n) for n in self.ready_joints])
        self._zeta_prev = np.zeros(len(self._accel_idx))
        q0 = self._read_q()
        self.swivel = [Swivel(f"swivel_{s}", s, psi=self._swivel(s, q0), gain=gains.swivel)
                       for s in ("left", "right")]
        self.accel = JointAccelerationLimits(names=self.ready_joints, a_max=JOINT_ACCELERATION_LIMIT)
        levels = [
            Level([JointPositionLimits(gain=gains.joint_limit),
                   JointVelocityLimits(scale=VELOCITY_LIMIT_SCALE),
                   DofSwitch(locked=("base",))], name="limits"),
            Level([wall, self_col], name="safety"),
            # below safety, above the tasks: the command of a joint changes by at most
            # JOINT_ACCELERATION_LIMIT · dt per tick, so no task can make it chatter between
            # its velocity bounds (the motors cannot follow that) and waypoint switches are smooth
            Level([self.accel], name="smoothness"),
            Level([self.right_pose, self.uncoord, self.coord, self.posture],
                  name="operational"),
        ]
        if USE_SWIVEL:
            levels.append(Level(list(self.swivel), name="swivel"))
        # lowest level: the redundant joints follow the IK reference posture of the current
        # segment (control.ik), so they never drift into their limits (project's choice)
        self.rest = Posture("rest", joints=self.ready_joints, gain=REST_POSTURE_GAIN)
        self._rest_idx = np.array([model.q_index(n) for n in self.ready_joints])
        self.ik_joints = [n for n in self.ready_joints if n.startswith("torso_")
                          or any(n.startswith(f"arm_{s}_") for s in self.active_sides)]
        levels.append(Level([self.rest], name="posture"))
        # IK steps scaled by the joints' speed limits: a reference posture is a short motion
        self._ik_scales = np.array([model.qdot_max[model.q_index(n)] for n in self.ik_joints])
        self._ik_margins = np.array([IK_LIFT_MARGIN_M if n == "torso_lift_joint" else
                                     IK_LIMIT_MARGIN for n in self.ik_joints])
        # the swivel and posture levels only choose among the motions the tasks above leave:
        # a tick on which DAQP misses one of them (it does on degenerate frozen rows: 6 % of
        # the ticks of dual seed 13 with HQP_BAND, 15 % with the library's band) keeps the
        # operational level's solution instead of a qpOASES re-solve of the whole cascade
        # (project's choice; report.json counts them, controller.hqp_best_effort_steps)
        operational = next(k for k, lv in enumerate(levels) if lv.name == "operational")
        self.hqp = HqpController(model, Hierarchy(levels), dt=ctl.dt,
                                 mu=ctl.qp_regularization if ctl.qp_regularization > 0 else 1e-6,
                                 solver=ctl.qp_solver, fallback_solver=ctl.fallback_qp_solver,
                                 best_effort_from=operational + 1, band=HQP_BAND, native=True)
        self.hqp.track_active_rows = False  # the episode never reads them
        # single arm: the right TCP pose task, the left arm locked still in joint space (seed
        # §3.2.1: "the left arm is kept still"); dual arm: uncoordinated/coordinated, switched
        self.hqp_flags = {"coordinated.enabled": 0.0, "ready.enabled": 0.0, "rest.enabled": 1.0,
                          "uncoordinated.enabled": 0.0 if self.single else 1.0,
                          "right_pose.enabled": 1.0 if self.single else 0.0,
                          "dof_switch.lock_arm_left": 1.0 if self.single else 0.0}
        self.hqp.set_params(self.hqp_flags)

    def _swivel(self, side: str, q: np.ndarray) -> float:
        m = self.model
        pts = [m.frame_pose(f, q)[:3, 3] for f in (m.mount_frame(side), m.shoulder_frame(side),
                                                    m.elbow_frame(side), m.wrist_frame(side))]
        return float(swivel_angle(*pts))

    def _deck_height_in_base(self) -> float:
        """Height of the box floor's underside (= the deck top) in the base_link frame [m]."""
        import pybullet as p

        pos, _ = p.getBasePositionAndOrientation(self.world.box.body, physicsClientId=self.client)
        base = self.robot.link_pose("base_link")
        return float((np.linalg.inv(base) @ np.append(np.asarray(pos), 1.0))[2])

    def _safety_spec(self) -> SafetySpec:
        walls = (WallSpec("deck_wall", "base_link", tuple(self.wall_plane[0]), (0.0, 0.0, 1.0),
                          {p.label: p for p in self.wall_points}, self.wall_d_min),)
        pairs = tuple(PairSpec(f"{a.label}|{b.label}", a, b, float(d))
                      for (a, b), d in zip(self.collision_pairs, self.pair_d_min))
        return SafetySpec(walls=walls, pairs=pairs)

    # ---- the loop hooks ---------------------------------------------------------------------
    def _control(self, q_d: np.ndarray, ctx: TickContext) -> ControlStep:
        res = self._replayed(q_d)
        if res is None:
            if self.joint_motion is not None:
                params = self.joint_motion(ctx.t)
            else:
                params = self._task_params({"right": (self.target_r, self.twist_r),
                                            "left": (self.target_l, self.twist_l)},
                                           self.coordinated)
            params["joint_acceleration_limits.previous"] = self._zeta_prev
            res = self.hqp.step(q_d, params)
        self._zeta_prev = np.asarray(res.zeta)[self._accel_idx]
        return ControlStep(zeta=np.asarray(res.zeta), ok=bool(res.ok), status=str(res.status),
                           solve_time_s=float(res.solve_time_s),
                           level_slack_norms=list(res.level_slack_norms))

    def _replayed(self, q_d: np.ndarray) -> HqpResult | None:
        """The rollout's step for this tick when the controller is in the state the rollout
        computed it from (it always is, unless something outside the segment moved q_d: then
        the rollout is dropped and the controller steps live). A live step sets every target
        parameter again, so a replayed one need not store them."""
        rollout = self._rollout
        if rollout is None:
            return None
        k = rollout.used
        if k >= len(rollout.results) or not np.array_equal(rollout.q_d[k], q_d):
            self._rollout = None
            return None
        rollout.used += 1
        self.hqp.count_replayed(*rollout.counts[k], failed_level=rollout.results[k].failed_level)
        return rollout.results[k]

    def _on_tick(self, ctx: TickContext) -> None:
        ctx.phase = self.phase

    def _task_params(self, targets: dict[str, tuple[np.ndarray, np.ndarray]],
                     coordinated: bool) -> dict[str, np.ndarray]:
        """The operational task's parameters for the tools' ``targets`` (side → (world pose 4×4,
        twist (6,) [m/s, rad/s])): the right pose task (single arm), else the coordinated or
        uncoordinated task."""
        (pose_r, twist_r), (pose_l, twist_l) = targets["right"], targets["left"]
        if self.single:
            return {"right_pose.position": pose_r[:3, 3],
                    "right_pose.quaternion": matrix_to_quat(pose_r[:3, :3]),
                    "right_pose.twist": twist_r}
        if coordinated:
            return coordinated_targets("coordinated", pose_l, pose_r, self.cfg.dual_arm.alpha,
                                       twist_l, twist_r)
        return uncoordinated_targets("uncoordinated", pose_l, pose_r, twist_l, twist_r)

    @staticmethod
    def _mode_flags(coordinated: bool) -> dict[str, float]:
        return {"coordinated.enabled": 1.0 if coordinated else 0.0,
                "uncoordinated.enabled": 0.0 if coordinated else 1.0}

    def _set_mode(self, coordinated: bool) -> None:
        if self.single or coordinated == self.coordinated:
            return
        self.coordinated = coordinated
        self.hqp_flags.update(self._mode_flags(coordinated))
        self.hqp.set_params(self.hqp_flags)

    def tick(self) -> TickContext:
        """One control tick plus recording of the task targets and the video frame."""
        ctx = self.runner.tick()
        step = ctx.step
        if step is not None and not step.ok:
            self.solver_failures_in_row += 1
        else:
            self.solver_failures_in_row = 0
        self.phase_time[self.phase] = self.phase_time.get(self.phase, 0.0) + self.dt
        rec = self.runner.recorder
        # both tool poses in one compiled call, kept for the waypoint checks of this tick
        pose_r, pose_l = self.model.frame_poses([self._tcp_r, self._tcp_l], ctx.q)
        self._poses = (pose_r, pose_l)
        tools = [("right", self.target_r, pose_r)]
        if not self.single:  # the left tool is locked still in the single-arm mode
            tools.append(("left", self.target_l, pose_l))
        for side, target, pose in tools:
            qd, qa = matrix_to_quat(target[:3, :3]), matrix_to_quat(pose[:3, :3])
            rec.series(f"tcp_{side}_desired_position", ["x", "y", "z"], target[:3, 3])
            rec.series(f"tcp_{side}_desired_quaternion", ["x", "y", "z", "w"], qd)
            rec.series(f"tcp_{side}_position", ["x", "y", "z"], pose[:3, 3])
            rec.series(f"tcp_{side}_position_error", ["x", "y", "z"], target[:3, 3] - pose[:3, 3])
            rec.series(f"tcp_{side}_orientation_error", ["x", "y", "z"], quat_error(qd, qa))
        rec.series("coordinated", ["on"], [1.0 if self.coordinated else 0.0])
        if self.video is not None:
            focus = pose_r[:3, 3]
            base_yaw = float(ctx.q[self.model.q_index("base_yaw")])
            caption = [f"phase: {self.phase.replace('_', ' ')}",
                       f"bunch: {self.bunch_label}   harvested: {self.harvested}",
                       "mode: single arm (right tool, left still)" if self.single else
                       f"mode: dual arm, {'coordinated' if self.coordinated else 'uncoordinated'}"]
            status = [f"t = {ctx.t:6.2f} s", f"x{self.video.speedup:.1f} speed"]
            self.video.tick(ctx.t, focus, base_yaw, caption, status)
        return ctx

    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return self.runner.t

    def _errors(self, q: np.ndarray, side: str) -> tuple[float, float]:
        """(‖e_P‖ [m], ‖e_O‖ [-]) of one tool at the measured ``q`` (poses of the last tick)."""
        target = self.target_r if side == "right" else self.target_l
        if self._poses is not None:
            pose = self._poses[0] if side == "right" else self._poses[1]
        else:
            pose = self.model.frame_pose(self._tcp_r if side == "right" else self._tcp_l, q)
        return _pose_errors(target, pose)

    def _check_solver(self) -> None:
        if self.solver_failures_in_row >= SOLVER_FAILURE_TICKS:
            self.solver_failures_in_row = 0
            raise _Abandon("solver_failure",
                           f"QP failed for {SOLVER_FAILURE_TICKS} ticks in phase {self.phase}")

    # ---- motions ----------------------------------------------------------------------------
    def _trajectory(self, start: np.ndarray, goal: Pose,
                    angle_scale: float = 1.0) -> CartesianTrajectory:
        lim = self.cfg.limits
        goal_t = np.eye(4)
        goal_t[:3, :3], goal_t[:3, 3] = goal.rotation, goal.position
        return CartesianTrajectory(start, goal_t, lim.v_max_position, lim.a_max_position,
                                   angle_scale * lim.v_max_angle,
                                   angle_scale * lim.a_max_angle)

    def _segment(self, wp: Waypoint, reference: np.ndarray | None) -> _Segment:
        """The Ruckig segments from the current targets to ``wp`` and the reference follower
        (see :meth:`move`)."""
        follow = None
        if reference is not None:
            follow = self._reference_follower(np.asarray(reference, float))
        trajs = {}
        if wp.right is not None:
            trajs["right"] = self._trajectory(self.target_r, wp.right)
        if wp.left is not None:
            # the supporting tool carries nothing: while it takes up its place under the bunch
            # (pre-grasp) or leaves (release) its turn need not be as slow as the right one's
            scale = SUPPORT_ANGLE_LIMIT_FACTOR if wp.name in ("pre_grasp", "release") else 1.0
            trajs["left"] = self._trajectory(self.target_l, wp.left, scale)
        duration = max((tr.duration for tr in trajs.values()), default=0.0)
        return _Segment(trajs, follow, duration)

    def move(self, wp: Waypoint, reference: np.ndarray | None = None,
             timeout_s: float | None = None) -> None:
        """Follow Ruckig segments to ``wp`` and wait until the tools are within its thresholds.

        ``reference``: an IK configuration at ``wp`` (:meth:`references`); the lowest-priority
        posture task and the swivel targets move from the current state towards it along the
        segment, so the redundant joints follow a known-good path instead of drifting."""
        self.phase = wp.name
        self._set_mode(wp.coordinated)
        seg = self._segment(wp, reference)
        t0 = self.t
        deadline = seg.duration + (self.cfg.timeouts.segment_s if timeout_s is None
                                   else timeout_s)
        while True:
            tau = self.t - t0
            if seg.follow is not None:
                self.hqp.set_params(seg.follow(tau, seg.duration))
            targets = seg.targets(tau)
            if "right" in targets:
                self.target_r, self.twist_r = targets["right"]
            if "left" in targets:
                self.target_l, self.twist_l = targets["left"]
            ctx = self.tick()
            self._check_solver()
            if tau >= seg.duration and self._reached(wp, seg, ctx.q):
                return
            if tau > deadline:
                e_p, e_o = self._errors(ctx.q, "right")
                raise _Abandon("timeout", f"{wp.name} not reached within {deadline:.1f} s "
                               f"(|e_P| = {e_p:.3f} m, |e_O| = {e_o:.3f})")

    def _reached(self, wp: Waypoint, seg: _Segment, q: np.ndarray) -> bool:
        """Every tool of the segment within ``wp``'s thresholds at the measured ``q``."""
        return all(wp.within(*self._errors(q, side)) for side in seg.trajs)

    def _roll_out(self, wp: Waypoint, reference: np.ndarray) -> _Rollout:
        """The controller's steps over the segment to ``wp``, before the robot moves.

        The controller integrates its own state q_d and never reads the measured q, so a
        kinematic rollout of q_d with the targets :meth:`move` will set, tick by tick, is
        exactly the motion the robot is about to command (the same floating-point operations:
        tests/harvest_sim/test_episode.py checks it bit for bit). :meth:`move` then replays
        the steps instead of solving them again, so the look-ahead costs only the steps past
        the real segment's end. It stops when the tools are within ``wp``'s thresholds after
        the segment's end (``arrives``), or TRANSIT_STALL_S [s] after it (a stall; the measured
        tools lag q_d by millimetres, so a real segment may still stall where the rollout just
        arrives, and is then finished in joint space as before)."""
        seg = self._segment(wp, reference)
        m, dt, k0 = self.model, self.dt, self.runner.k
        q = np.asarray(self.runner.q_d, float).copy()
        zeta_prev = self._zeta_prev.copy()
        held = {"right": (self.target_r, self.twist_r), "left": (self.target_l, self.twist_l)}
        coordinated = wp.coordinated and not self.single
        goals = [pose for pose, _ in seg.targets(seg.duration).values()]
        frames = [self._tcp_r if side == "right" else self._tcp_l for side in seg.trajs]
        out = _Rollout()
        n_steps = int(math.ceil((seg.duration + TRANSIT_STALL_S) / dt))
        with self.hqp.scratch():
            if not self.single:
                self.hqp.set_params(self._mode_flags(coordinated))
            for k in range(n_steps + 1):
                # tau as move() computes it from the runner's clock (t = k dt)
                tau = (k0 + k) * dt - k0 * dt
                if tau >= seg.duration and all(
                        wp.within(*_pose_errors(goal, pose))
                        for goal, pose in zip(goals, m.frame_poses(frames, q))):
                    out.arrives = True
                    break
                if k == n_steps:
                    break
                if seg.follow is not None:
                    self.hqp.set_params(seg.follow(tau, seg.duration))
                params = self._task_params({**held, **seg.targets(tau)}, coordinated)
                params["joint_acceleration_limits.previous"] = zeta_prev
                counters = (self.hqp.best_effort_steps, self.hqp.fallback_steps)
                res = self.hqp.step(q, params)
                out.q_d.append(q)
                out.results.append(res)
                out.counts.append((self.hqp.best_effort_steps - counters[0],
                                   self.hqp.fallback_steps - counters[1]))
                zeta_prev = np.asarray(res.zeta)[self._accel_idx]
                q = m.integrate(q, res.zeta, dt)  # as the runner does (head, fingers held)
        return out

    def _reference_follower(self, reference: np.ndarray) -> Callable[[float, float], dict]:
        """``f(tau, duration) -> params``: quintic blend of the posture and swivel targets from
        the current q_d to ``reference`` over the segment (then held)."""
        idx = self._rest_idx
        start = np.asarray(self.runner.q_d, float)[idx].copy()
        delta = reference[idx] - start
        psi0 = {s: self._swivel(s, self.runner.q_d) for s in ("left", "right")}
        psi1 = {s: self._swivel(s, reference) for s in ("left", "right")}
        dpsi = {s: math.atan2(math.sin(psi1[s] - psi0[s]), math.cos(psi1[s] - psi0[s]))
                for s in psi0}

        def params(tau: float, duration: float) -> dict:
            span = max(duration, 0.5)
            pos, rate = _quintic(tau / span)
            vel = rate / span if tau < span else 0.0
            out = {"rest.target": start + pos * delta, "rest.velocity": vel * delta}
            for s in psi0:
                out[f"swivel_{s}.psi"] = psi0[s] + pos * dpsi[s]
            return out

        return params

    def _ik_targets(self, wp: Waypoint) -> dict[str, np.ndarray]:
        targets = {}
        for side, pose in (("right", wp.right), ("left", wp.left)):
            if pose is None:
                continue
            t = np.eye(4)
            t[:3, :3], t[:3, 3] = pose.rotation, pose.position
            targets[self._tcp_r if side == "right" else self._tcp_l] = t
        return targets

    def _random_seeds(self, q: np.ndarray) -> list[np.ndarray]:
        """Extra IK starts: the solved joints drawn inside their limits (seeded by the episode
        seed, so the plan is reproducible)."""
        rng = np.random.default_rng([self.seed, 7])
        idx = np.array([self.model.q_index(n) for n in self.ik_joints])
        seeds = []
        for _ in range(IK_RANDOM_STARTS):
            s = np.asarray(q, float).copy()
            s[idx] = rng.uniform(self.model.q_lower[idx], self.model.q_upper[idx])
            seeds.append(s)
        return seeds

    def _solve_waypoint(self, wp: Waypoint, seed_q: np.ndarray, q_preferred: np.ndarray,
                        constraints: Callable[[np.ndarray], tuple], free_left: bool,
                        **options: Any) -> IkResult:
        """Collision-aware IK of the torso and the active arms for ``wp``'s tool poses, with the
        episode's joint margins and speed-scaled steps; ``free_left``: the left tool's
        orientation is free. ``options``: more :func:`control.ik.solve_ik` arguments."""
        return solve_ik(self.model, self._ik_targets(wp), seed_q, self.ik_joints,
                        q_preferred=q_preferred, limit_margin=self._ik_margins,
                        position_only=[self._tcp_l] if free_left and wp.left is not None else [],
                        constraints=constraints, joint_scales=self._ik_scales, **options)

    def _ik_constraints(self, clearance: float) -> Callable[[np.ndarray], tuple]:
        """The safety level's wall and self-collision distances as IK constraints: every
        distance ``clearance`` [m] above its checked minimum, so the HQP can hold the posture
        without its safety level fighting it."""
        n_walls = len(self.wall_points)
        lower = np.r_[np.full(n_walls, self.wall_d_min), self.pair_d_min]
        lower += clearance

        def margins(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            values, jac = self.hqp.task_value_and_jacobian(("deck_wall", "self_collision"), q)
            return values - lower, jac

        return margins

    def plan_bunch(self, estimate: np.ndarray, box: BoxTarget, length: float | None,
                   approach_deg: float | None = None,
                   hints: dict[str, tuple[float, np.ndarray]] | None = None,
                   ) -> tuple[list[Waypoint], list[np.ndarray]]:
        """Waypoints and IK references for one bunch.

        The approach may turn about the vertical by :data:`APPROACH_YAW_OFFSETS_DEG` (the
        fingers still close across the hanging peduncle): the pre-grasp posture of every turn
        is solved, and the turns are tried in the order of their joint time from the current
        posture, so the arm takes the short way and a bunch next to the head is reached from
        the side. ``approach_deg``: a turn to try first, without ranking (the refined estimate
        of a bunch keeps the turn chosen for its first estimate). ``hints``: first IK starts
        (see :meth:`references`)."""
        if approach_deg is not None:
            with contextlib.suppress(_Abandon):
                wps, refs = self.references(self.planner.plan(estimate, box, length,
                                                              math.radians(approach_deg)),
                                            hints=hints)
                self.approach_deg = approach_deg
                return wps, refs
        q_now = np.asarray(self.runner.q_d, float)
        # dual arm: the supporting tool's orientation comes from this solution and is then held
        # relative to the right tool down to the box, which works from the ready branch (and
        # not always from the last release posture)
        q_start = self.ready_q if self.dual else q_now
        constraints = self._ik_constraints(IK_APPROACH_CLEARANCE_M)
        ranked = []
        for k, deg in enumerate(APPROACH_YAW_OFFSETS_DEG):
            wps = self.planner.plan(estimate, box, length, math.radians(deg))
            # a cheap ranking: one start from the current posture (references() then tries
            # the other starts for the turn it uses)
            res = self._solve_waypoint(wps[0], q_start, self.ready_q, constraints,
                                       free_left=True, restarts=0, max_iterations=100)
            cost = self._joint_time(q_now, res.q) if res.converged else math.inf
            ranked.append((cost, k, wps, res))
        ranked.sort(key=lambda item: (item[0], item[1]))
        failure = None
        for _, k, wps, res in ranked:
            try:
                out = self.references(wps, first=res)
                self.approach_deg = APPROACH_YAW_OFFSETS_DEG[k]
                return out
            except _Abandon as exc:
                # dual arm: another turn is another supporting-tool orientation, held down to
                # the box, so a box-side failure may go away with it too
                if exc.failure != "unreachable" or not (exc.vine_side or self.dual):
                    raise
                failure = failure or exc
        raise failure

    def references(self, wps: list[Waypoint], first: IkResult | None = None,
                   hints: dict[str, tuple[float, np.ndarray]] | None = None,
                   ) -> tuple[list[Waypoint], list[np.ndarray]]:
        """An IK configuration for every waypoint, each seeded from the previous one.

        Every solution keeps the controller's wall and self-collision distances a clearance
        above their minima (:meth:`_ik_constraints`). The vine-side waypoints (pre-grasp, grasp,
        post-grasp) must be solvable as planned. Release-side waypoints may turn the tool about
        the vertical (the held bunch hangs the same): the turn chosen for the episode
        (:meth:`_choose_release_yaw`) first, then the other offsets of
        :data:`RELEASE_YAW_OFFSETS_DEG`. ``first``: an already converged solution of the first
        waypoint (from :meth:`plan_bunch`'s ranking). ``hints``: waypoint name → (turn [rad],
        posture), tried first for that turn (the refined plan of a bunch starts from the
        postures of its first plan, a few millimetres away). The solutions are kept in
        :attr:`last_solutions` in the same form. Raises ``_Abandon("unreachable", …)`` when no
        solution exists."""
        q = np.asarray(self.runner.q_d, float).copy()
        out_wps: list[Waypoint] = []
        refs: list[np.ndarray] = []
        if self._release_yaw is None:
            self._release_yaw = self._choose_release_yaw(wps)
        yaw_offset = self._release_yaw  # the offset that worked last time is tried first
        # dual arm: the tools' relative orientation R_r^T R_l, taken from the first coordinated
        # solution (where the left one's orientation is free) and held from then on
        rel_rot: np.ndarray | None = None
        solved: dict[str, tuple[float, np.ndarray]] = {}
        for wp in wps:
            releasing = wp.name in ("transport", "pre_release", "release")
            key = (wp.name, *np.round(wp.right.position, 3)) if wp.right is not None else None
            # a coordinated waypoint's left tool depends on the bunch (rel_rot): not cached
            cached = self._release_cache.get(key) if releasing and wp.left is None else None
            if cached is not None and self._joint_time(q, cached[1]) <= CACHE_MAX_JOINT_TIME_S:
                # the box does not move: its waypoints were solved for an earlier bunch, and that
                # posture is on the arm's current branch (a short joint motion away)
                off, ref = cached
                yaw_offset = off
                out_wps.append(_turn_waypoint(wp, off) if off else wp)
                refs.append(ref)
                solved[wp.name] = (off, ref)
                q = ref
                continue
            offsets = [0.0]
            if releasing:  # the last offset used first, so pre-release and release agree
                offsets = [yaw_offset] + [math.radians(d) for d in RELEASE_YAW_OFFSETS_DEG
                                          if abs(math.radians(d) - yaw_offset) > 1e-9]
            constraints = self._ik_constraints(IK_CLEARANCE_M if releasing
                                               else IK_APPROACH_CLEARANCE_M)
            found, best = None, None
            if first is not None and first.converged and wp is wps[0]:
                # the ranking solved it (from this start, or the ready pose in the dual mode)
                found, offsets = (wp, first, 0.0), []
            for off in offsets:
                cand = _turn_waypoint(wp, off) if off else wp
                if rel_rot is not None and cand.coordinated and cand.left is not None:
                    cand = _with_left_rotation(cand, cand.right.rotation @ rel_rot)
                # seeded from the previous waypoint's solution (a short joint motion), then from
                # the ready pose (another branch of the arm's redundancy), then random starts;
                # a box-side turn other than the first gets the first two only (an unreachable
                # crate pose otherwise costs ~400 LM runs per bunch)
                primary = off == offsets[0]
                hint = (hints or {}).get(wp.name)
                hinted = (hint[1],) if hint is not None and abs(hint[0] - off) < 1e-9 else ()
                starts = (*hinted, q, self.ready_q, *self._random_seeds(q)) if primary \
                    else (*hinted, q, self.ready_q)
                for attempt, seed_q in enumerate(starts):
                    # the supporting left tool only needs its place under the bunch: its
                    # orientation is free and taken from the solution (dual-arm mode) until
                    # the relative orientation is fixed, and when it leaves (release)
                    # a bunch starts from the ready posture's branch; every later waypoint
                    # stays close to the previous one, slow joints (the lift) moving least
                    res = self._solve_waypoint(
                        cand, seed_q, self.ready_q if wp.name == "pre_grasp" else q, constraints,
                        free_left=rel_rot is None or not cand.coordinated,
                        restarts=IK_RESTARTS if primary else 0,
                        rng=np.random.default_rng([self.seed, attempt]))
                    best = res if best is None or res.position_error_m < best.position_error_m \
                        else best
                    if res.converged:
                        found = (cand, res, off)
                        break
                if found is not None:
                    break
            if found is None:
                raise _Abandon("unreachable", f"{wp.name}: no collision-free inverse-kinematics "
                               f"solution inside the joint limits (residual "
                               f"{best.position_error_m:.3f} m, clearance margin "
                               f"{best.min_constraint_margin:.3f} m)", vine_side=not releasing)
            cand, res, off = found
            if releasing:
                yaw_offset = off
                self._release_yaw = off
                # transport depends on where the bunch was, a supporting left tool on the bunch
                if wp.name != "transport" and wp.left is None:
                    self._release_cache[key] = (off, res.q)
            if cand.left is not None and (rel_rot is None or not cand.coordinated):
                left_rot = self.model.frame_pose(self._tcp_l, res.q)[:3, :3]
                cand = _with_left_rotation(cand, left_rot)
                if cand.coordinated:
                    rel_rot = cand.right.rotation.T @ left_rot
            out_wps.append(cand)
            refs.append(res.q)
            solved[wp.name] = (off, res.q)
            q = res.q
        self.last_solutions = solved
        return out_wps, refs

    def _joint_time(self, q_a: np.ndarray, q_b: np.ndarray) -> float:
        """Time of the slowest torso/arm joint to go from ``q_a`` to ``q_b`` at its speed
        limit [s] (the cost of a reference posture)."""
        idx = self._rest_idx
        return float(np.max(np.abs(q_b[idx] - q_a[idx]) / self.model.qdot_max[idx]))

    def _choose_release_yaw(self, wps: list[Waypoint]) -> float:
        """The tool's turn about the vertical over the box [rad], chosen once per episode (the
        box does not move): among the offsets of :data:`RELEASE_YAW_OFFSETS_DEG` whose
        pre-release pose has a collision-free IK solution, the one closest in joint time to
        the ready pose, so the transits vine ↔ box are short."""
        wp = next((w for w in wps if w.name == "pre_release"), None)
        if wp is None:
            return 0.0
        constraints = self._ik_constraints(IK_CLEARANCE_M)
        best_cost, best_off = math.inf, 0.0
        for deg in RELEASE_YAW_OFFSETS_DEG:
            cand = _turn_waypoint(wp, math.radians(deg)) if deg else wp
            res = self._solve_waypoint(cand, self.ready_q, self.ready_q, constraints,
                                       free_left=True, restarts=IK_RESTARTS,
                                       rng=np.random.default_rng([self.seed, deg % 360]))
            if res.converged:
                cost = self._joint_time(self.ready_q, res.q)
                if cost < best_cost:
                    best_cost, best_off = cost, math.radians(deg)
        log.info("box side: tool turned %.0f deg (%.2f s of joint motion from the ready pose)",
                 math.degrees(best_off), best_cost)
        return best_off

    def move_ready(self, timeout_s: float = 10.0) -> None:
        """Joint-space motion of the torso and arms to the ready pose, then Cartesian holding.

        Used at the start and after every bunch, harvested or abandoned, so each bunch starts
        from the same well-conditioned arm configuration (project's choice)."""
        self.move_joints(self.ready_q, "ready", timeout_s)

    def move_joints(self, q_goal: np.ndarray, phase: str, timeout_s: float = 10.0,
                    speed_fraction: float = 0.5, trapezoid: bool = False) -> None:
        """Joint-space motion of the torso and arms to ``q_goal`` (feed-forward + gain in the
        operational level), then Cartesian holding there. Every joint follows one time scaling
        s(t) from 0 to 1: a smooth quintic, or with ``trapezoid`` the shortest trapezoid whose
        acceleration stays below :data:`JOINT_ACCEL_PER_S` × each joint's speed limit per
        second. ``speed_fraction``: the peak speed as a fraction of each joint's limit.

        A stalled transit between the vine and the box finishes with it too
        (:meth:`_move_or_recover`): the IK goal is known to be collision-free."""
        self.phase = phase
        m = self.model
        idx = self._rest_idx
        start = np.asarray(self.runner.q_d, float)[idx].copy()
        goal = np.asarray(q_goal, float)[idx]
        delta = goal - start
        # the slowest joint's time to make its move at its speed limit [s]
        reach = float(np.max(np.abs(delta) / m.qdot_max[idx]))
        if trapezoid:
            reach = max(reach, 1e-9)
            duration, scaling = _trapezoid(speed_fraction / reach, JOINT_ACCEL_PER_S / reach)
        else:
            # a quintic's peak speed is 1.875 × its mean speed
            duration = max(0.5, 1.875 * reach / speed_fraction)

            def scaling(x: float) -> tuple[float, float]:
                pos, slope = _quintic(x / duration)
                return pos, slope / duration
        t0 = self.t

        def params(t: float) -> dict:
            pos, rate = scaling(t - t0)
            return {"ready.target": start + pos * delta, "ready.velocity": rate * delta}

        saved = {k: self.hqp_flags[k] for k in self.hqp_flags}
        off = dict.fromkeys(saved, 0.0)
        off["ready.enabled"] = 1.0
        off["dof_switch.lock_arm_left"] = 0.0
        self.hqp.set_params(off)
        self.joint_motion = params
        try:
            n = int(round((duration + timeout_s) / self.dt))
            for k in range(n):
                ctx = self.tick()
                self._check_solver()
                if self.t - t0 >= duration and \
                        np.max(np.abs(ctx.q[idx] - goal)) < READY_TOLERANCE_RAD:
                    break
                if k == n - 1:
                    log.info("%s: joint goal not reached within %.1f s", phase,
                             duration + timeout_s)
        finally:
            self.joint_motion = None
            self.hqp.set_params(saved)
        q = self._read_q()
        self.target_r, self.target_l = self.model.frame_poses([self._tcp_r, self._tcp_l], q)
        self.twist_r = np.zeros(6)
        self.twist_l = np.zeros(6)
        self._set_swivel_targets(q)
        self.hqp.set_params({"rest.target": np.asarray(q_goal, float)[self._rest_idx],
                             "rest.velocity": np.zeros(len(self._rest_idx))})

    def _set_swivel_targets(self, q: np.ndarray) -> None:
        """Hold each arm's swivel angle ψ at its value in ``q`` (the ready pose's)."""
        self.hqp.set_params({f"swivel_{s}.psi": self._swivel(s, q) for s in ("left", "right")})

    def hold(self, duration_s: float, until: Callable[[TickContext], bool] | None = None) -> bool:
        """Tick with the targets held for ``duration_s`` (or until ``until(ctx)``)."""
        self.twist_l = np.zeros(6)
        self.twist_r = np.zeros(6)
        n = max(1, int(round(duration_s / self.dt)))
        for _ in range(n):
            ctx = self.tick()
            self._check_solver()
            if until is not None and until(ctx):
                return True
        return False

    def set_fingers(self, side: str, opening_m: float) -> None:
        for name in self.model.groups.get("fingers", []):
            if name.startswith(f"gripper_{side}_"):
                self.runner.set_app_joint_target(name, opening_m)

    # ---- perception -------------------------------------------------------------------------
    def _head_angles_for(self, target: np.ndarray, q: np.ndarray) -> tuple[float, float]:
        """Pan/tilt that put ``target`` on the optical axis (Gauss-Newton on the RobotModel)."""
        m = self.model
        i_pan, i_tilt = m.q_index("head_1_joint"), m.q_index("head_2_joint")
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

    def look(self, target: np.ndarray) -> list:
        """Point the head at ``target`` (moving it through the loop), render and detect."""
        q = self._read_q()
        pan, tilt = self._head_angles_for(np.asarray(target, float), q)
        self.runner.set_app_joint_target("head_1_joint", pan)
        self.runner.set_app_joint_target("head_2_joint", tilt)
        i_pan, i_tilt = self.model.q_index("head_1_joint"), self.model.q_index("head_2_joint")

        def arrived(ctx: TickContext) -> bool:
            return (abs(ctx.q[i_pan] - pan) < HEAD_TOLERANCE_RAD
                    and abs(ctx.q[i_tilt] - tilt) < HEAD_TOLERANCE_RAD)

        self.hold(3.0, arrived)
        self.hold(self.cfg.look_time_s)
        try:
            frame = self.world.camera.render()
        except SimulationError as exc:
            # e.g. the arm right in front of the lens: a view with nothing seen, not a crash
            log.warning("t = %.2f s: head camera view unusable (%s); no detections", self.t, exc)
            return []
        detections = self.detector.detect(frame.to_rgbd(self.t))
        if self.video is not None:
            self.video.set_head_view(frame.rgb, detections)
        return detections

    def scan(self) -> list:
        """The look phase: every scan view, detections fused (perception.fuse_detections)."""
        from perception.fusion import fuse_detections

        self.phase = "look"
        views = [self.look(target) for target in self.world.scan_targets()]
        return fuse_detections(views, merge_radius_m=self.scenario.perception.fusion_radius_m)

    # ---- one bunch --------------------------------------------------------------------------
    def _box_target(self) -> BoxTarget:
        box = self.world.box
        centre = box.opening_centre_world(self.client)
        import pybullet as p

        pos, _ = p.getBasePositionAndOrientation(box.body, physicsClientId=self.client)
        half = (0.5 * box.size[0] - box.wall, 0.5 * box.size[1] - box.wall)
        return BoxTarget(centre, float(pos[2] + box.wall), half, spot=len(self.released))

    def _bunch_speed(self, body: int) -> float:
        import pybullet as p

        v, _ = p.getBaseVelocity(body, physicsClientId=self.client)
        return float(np.linalg.norm(v))

    def _grasp(self, truth_id: int) -> bool:
        """Close the right fingers and attach the bunch if they closed on its peduncle."""
        g = self.cfg.gripper
        self.phase = "grasp"
        self.set_fingers("right", g.closed_m)
        self.hold(g.actuation_s)
        tcp = self.robot.link_pose(self._tcp_r)[:3, 3]
        cut = self.world.truth(truth_id).cut_point
        miss = float(np.linalg.norm(tcp - cut))
        if miss > g.grasp_tolerance_m:
            log.info("bunch %d: grasp missed by %.3f m", truth_id, miss)
            self.set_fingers("right", g.open_m)
            self.hold(g.actuation_s)
            return False
        self.world.attach(truth_id, self.robot.body_id, self.robot.link_index(self._tcp_r),
                          collision_links=self._hand_links)
        return True

    def harvest_bunch(self, truth_id: int, estimate: np.ndarray, length: float | None,
                      row: BunchRow) -> None:
        """The waypoints of one bunch (raises _Abandon on a failure)."""
        cfg = self.cfg
        box = self._box_target()
        wps, refs = self.plan_bunch(estimate, box, length)
        self._move_or_recover(wps[0], refs[0])  # pre-grasp
        # look again from the pre-grasp pose and refine the cut point
        self.phase = "look_again"
        refined = None
        for _ in range(1 + cfg.recovery.look_again):
            dets = self.look(estimate)
            near = [d for d in dets
                    if np.linalg.norm(d.peduncle_world - estimate) < cfg.recovery.refine_radius_m]
            if near:
                best = min(near, key=lambda d: np.linalg.norm(d.peduncle_world - estimate))
                # the mean of the two views' estimates: a look-again view with the peduncle
                # partly hidden (by the arm or a leaf) moves the cut point by half its error
                refined = 0.5 * (estimate + np.asarray(best.peduncle_world, float))
                length = float(best.size_m[1])
                break
        if refined is not None:
            row.refined = True
            estimate = refined
            truth = self.world.truth(truth_id).cut_point
            row.localization_error_m = float(np.linalg.norm(estimate - truth))
            wps, refs = self.plan_bunch(estimate, box, length, self.approach_deg,
                                        hints=self.last_solutions)
            self._move_or_recover(wps[0], refs[0])
        attempts = 0
        # the fingers pass round the stem from here on (see World.set_robot_collisions)
        self.world.set_robot_collisions(truth_id, self.robot.body_id, False, self._hand_links)
        while True:
            attempts += 1
            row.grasp_attempts = attempts
            self.move(wps[1], refs[1])
            if self._grasp(truth_id):
                break
            self._move_or_recover(wps[0], refs[0])
            if attempts > cfg.recovery.grasp_retries:
                raise _Abandon("grasp_missed", f"the fingers missed the peduncle {attempts} times")
        row.grasped = True
        self.phase = "cut"
        self.world.cut(truth_id)
        row.cut = True
        for wp, ref in zip(wps[2:], refs[2:]):
            self._move_or_recover(wp, ref)
            if wp.action == "release":
                self.phase = "release"
                self.set_fingers("right", cfg.gripper.open_m)
                self.hold(cfg.gripper.actuation_s)
                self.world.release(truth_id)
                row.released = True
                self.released.append(truth_id)
                # the arm moves on while the bunch settles; it is judged at the end (judge_box)
                self._wait_settle([truth_id], RELEASE_SETTLE_S)

    def _move_or_recover(self, wp: Waypoint, ref: np.ndarray) -> None:
        """A transit waypoint (all but the grasp and the short lift after it): the Cartesian
        segment; when the tools stall short of it (the safety level or a joint limit blocks the
        straight line), the rest of the way in joint space to the waypoint's collision-free IK
        posture, then on. A stall the controller's rollout predicts (:meth:`_roll_out`)
        is not waited for: the whole waypoint is made in joint space to ``ref`` (a stalled
        segment usually ends with the torso lift or an arm joint at a limit, further in joint
        time from the posture than where it started)."""
        if wp.name not in RECOVERABLE_WAYPOINTS:
            self.move(wp, ref)
            return
        rollout = self._roll_out(wp, ref)
        if not rollout.arrives:
            self.stalls_predicted += 1
            log.info("%s: the controller's rollout stalls short of it; joint-space motion to "
                     "its IK posture %.1f s away", wp.name, self._joint_time(self.runner.q_d, ref))
            self.move_joints(ref, f"{wp.name}_joint_space", timeout_s=RECOVERY_TIMEOUT_S,
                             speed_fraction=RECOVERY_SPEED_FRACTION, trapezoid=True)
            return
        self._rollout = rollout
        try:
            self.move(wp, ref, timeout_s=TRANSIT_STALL_S)
            return
        except _Abandon as exc:
            if exc.failure != "timeout":
                raise
            reason = exc.reason
        finally:
            self._rollout = None
        self.stall_recoveries += 1
        goal = self._recovery_posture(wp, ref)
        log.info("%s stalled (%s); joint-space recovery to an IK posture %.1f s away",
                 wp.name, reason, self._joint_time(self.runner.q_d, goal))
        self.move_joints(goal, f"{wp.name}_recovery", timeout_s=RECOVERY_TIMEOUT_S,
                         speed_fraction=RECOVERY_SPEED_FRACTION, trapezoid=True)

    def _recovery_posture(self, wp: Waypoint, ref: np.ndarray) -> np.ndarray:
        """The posture a stalled waypoint is finished in: a collision-free IK solution of ``wp``
        from where the arm stopped when it is nearer in joint time than the planned ``ref``
        (the HQP's path may have left the reference's branch), else ``ref``."""
        q_now = np.asarray(self.runner.q_d, float)
        res = self._solve_waypoint(wp, q_now, q_now, self._ik_constraints(IK_CLEARANCE_M),
                                   free_left=not wp.coordinated, restarts=0)
        if res.converged and self._joint_time(q_now, res.q) < self._joint_time(q_now, ref):
            return res.q
        return ref

    def _wait_settle(self, truth_ids: list[int], timeout_s: float) -> None:
        """Hold until every bunch in ``truth_ids`` has stayed below the settle speed for
        SETTLE_HOLD_S, or ``timeout_s`` [s] passed."""
        if not truth_ids:
            return
        self.phase = "settle"
        bodies = [self.world.bunches[i].body for i in truth_ids]
        calm = {"ticks": 0}
        need = int(round(SETTLE_HOLD_S / self.dt))

        def at_rest(ctx: TickContext) -> bool:
            still = max(self._bunch_speed(b) for b in bodies) < self.cfg.settle_speed_mps
            calm["ticks"] = calm["ticks"] + 1 if still else 0
            return calm["ticks"] >= need

        self.hold(timeout_s, at_rest)

    def judge_box(self) -> None:
        """After the last bunch: wait for the released bunches to come to rest, then count
        each one harvested only if it rests inside the box volume (measured in PyBullet)."""
        self._wait_settle(self.released, self.cfg.timeouts.settle_s)
        for truth_id in self.released:
            row = self.rows[truth_id]
            body = self.world.bunches[truth_id].body
            inside = self.world.box.contains(self.client, self.world.truth(truth_id).centroid)
            at_rest = self._bunch_speed(body) < self.cfg.settle_speed_mps * 5
            row.in_box = bool(inside and at_rest)
            if not row.in_box:
                row.failure = "dropped"
                row.reason = ("the released bunch is outside the box" if not inside else
                              "the released bunch did not come to rest in the box")
                self.harvested -= 1

    def _abandon_cleanup(self, truth_id: int) -> None:
        """After a failure: let go of a held bunch, open the fingers, hold the pose (the
        bunch's collisions with the robot come back after the move to the ready pose)."""
        bunch = self.world.bunches[truth_id]
        if bunch.attach_constraint is not None:
            self.world.release(truth_id)
        self.set_fingers("right", self.cfg.gripper.open_m)
        q = self._read_q()
        self.target_r = self.model.frame_pose(self._tcp_r, q)
        self.target_l = self.model.frame_pose(self._tcp_l, q)
        self._set_mode(False)
        with contextlib.suppress(_Abandon):
            self.hold(0.5)

    def _back_off(self, distance_m: float) -> None:
        """Both tools straight back from the vine by ``distance_m`` [m], horizontally towards
        the right shoulder (uncoordinated, loose thresholds)."""
        back = -self.planner.horizontal_towards(self.target_r[:3, 3], "shoulder")
        poses = [Pose.from_matrix(t[:3, :3], t[:3, 3] + distance_m * back)
                 for t in (self.target_r, self.target_l)]
        th = self.cfg.thresholds
        wp = Waypoint("back_off", poses[0], None if self.single else poses[1], False,
                      3 * th.transit_position_m, th.transit_orientation)
        with contextlib.suppress(_Abandon):
            self.move(wp, timeout_s=TRANSIT_STALL_S)

    # ---- the episode ------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Run the episode; returns the results (rows, summary, safety, stats)."""
        wall0 = time.perf_counter()
        truths = self.world.ground_truth()
        self.rows = {tr.index: BunchRow(tr.index) for tr in truths}
        self.set_fingers("right", self.cfg.gripper.open_m)
        self.set_fingers("left", self.cfg.gripper.open_m)
        fused = self.scan()
        self.on_progress("scanned", {"detections": len(fused), "bunches": len(truths)})
        # match detections to the ground truth (nearest cut point within MATCH_RADIUS_M)
        matched: dict[int, Any] = {}
        for fb in sorted(fused, key=lambda f: -f.confidence):
            dists = {tr.index: float(np.linalg.norm(fb.peduncle_world - tr.cut_point))
                     for tr in truths if tr.index not in matched}
            if dists:
                best = min(dists, key=dists.get)
                if dists[best] < MATCH_RADIUS_M:
                    matched[best] = fb
                    row = self.rows[best]
                    row.detected = True
                    row.localization_error_m = dists[best]
                    continue
            self.false_positives += 1
        for tr in truths:
            if tr.index not in matched:
                self.rows[tr.index].failure = "not_detected"
                self.rows[tr.index].reason = "no detection within " \
                                             f"{MATCH_RADIUS_M:.2f} m of the cut point"
        start = self.model.frame_pose(self._tcp_r, self._read_q())[:3, 3]
        order = self.planner.order({str(i): fb.peduncle_world for i, fb in matched.items()},
                                   start)
        for k, (bid, reach) in enumerate(order):
            i = int(bid)
            row = self.rows[i]
            row.reachable = reach.reachable
            if not reach.reachable:
                row.failure, row.reason = "unreachable", reach.reason
                continue
            if self.t > self.cfg.timeouts.episode_s:
                row.failure, row.reason = "timeout", "episode time limit reached"
                continue
            self.bunch_label = f"{k + 1}/{len(order)} (#{i})"
            self.on_progress("bunch", {"id": i, "k": k})
            t0 = self.t
            before = dict(self.phase_time)
            fb = matched[i]
            try:
                self.harvest_bunch(i, np.asarray(fb.peduncle_world, float), fb.size_m[1], row)
                self.harvested += 1
                row.cycle_time_s = self.t - t0
            except _Abandon as exc:
                row.failure, row.reason = exc.failure, exc.reason
                if exc.failure == "unreachable":
                    row.reachable = False
                log.info("bunch %d: %s (%s)", i, exc.failure, exc.reason)
                vine_side = self.phase in ("pre_grasp", "look_again", "grasp", "post_grasp")
                self._abandon_cleanup(i)
                row.cycle_time_s = self.t - t0
                with contextlib.suppress(_Abandon):
                    if vine_side:  # out of the canopy first: a joint path may sweep bunches
                        self._back_off(BACK_OFF_M)
                    self.move_ready()  # after a failure: back to the well-known ready pose
                # only now, with the fingers away from its stem: turned on where they still
                # overlap, the contact solver would kick the arm out of the bunch
                self.world.set_robot_collisions(i, self.robot.body_id, True)
            row.phase_times_s = {ph: self.phase_time[ph] - before.get(ph, 0.0)
                                 for ph in self.phase_time
                                 if self.phase_time[ph] - before.get(ph, 0.0) > 0}
            self.on_progress("bunch_done", {"id": i, "in_box": row.in_box})
        with contextlib.suppress(_Abandon):
            self.move_ready()
        self.judge_box()
        self.phase = "done"
        self.hold(0.2)
        self.wall_time_s = time.perf_counter() - wall0
        return self.results()

    # ---- results ----------------------------------------------------------------------------
    def results(self) -> dict[str, Any]:
        """Per-bunch rows, summary, safety measured on the simulated robot, controller stats."""
        rows = [self.rows[i].as_dict() for i in sorted(self.rows)]
        n_all = len(rows)
        in_box = sum(r["in_box"] for r in rows)
        reach_det = [r for r in rows if r["detected"] and r["reachable"]]
        cycles = [r["cycle_time_s"] for r in rows if r["in_box"] and r["cycle_time_s"]]
        errs = [r["localization_error_m"] for r in rows if r["localization_error_m"] is not None]
        sim_t = self.t
        wall = getattr(self, "wall_time_s", None)
        summary = {
            "bunches": n_all,
            "detected": sum(r["detected"] for r in rows),
            "reachable_and_detected": len(reach_det),
            "in_box": in_box,
            "false_positives": self.false_positives,
            "success_rate_all": in_box / n_all if n_all else None,
            "success_rate_reachable": in_box / len(reach_det) if reach_det else None,
            "cycle_time_mean_s": float(np.mean(cycles)) if cycles else None,
            "cycle_time_max_s": float(np.max(cycles)) if cycles else None,
            "localization_error_mean_m": float(np.mean(errs)) if errs else None,
            "sim_time_s": sim_t,
            "phase_times_s": dict(self.phase_time),
            "wall_time_s": wall,
            "real_time_factor": sim_t / wall if wall else None,
            "failures": {f: sum(r["failure"] == f for r in rows) for f in FAILURES},
            # transits made in joint space: from the start (the controller's rollout stalled),
            # or after a stall of the Cartesian segment
            "joint_space_transits": {"predicted": self.stalls_predicted,
                                     "after_stall": self.stall_recoveries},
        }
        controller = {**self.runner.stats.summary(),
                      # ticks whose lowest levels failed and used the level above, and ticks
                      # solved by the fallback backend
                      "hqp_best_effort_steps": self.hqp.best_effort_steps,
                      "hqp_fallback_steps": self.hqp.fallback_steps,
                      # level name -> ticks whose ζ skipped that level (it failed)
                      "hqp_level_failures": self.hqp.level_failure_counts()}
        return {"bunches": rows, "summary": summary, "safety": self.safety(),
                "controller": controller, "mode": self.cfg.mode}

    def safety(self) -> dict[str, Any]:
        """Margins measured on the simulated robot over the whole run (runner's monitor)."""
        rec = self.runner.recorder
        arrays = rec.arrays()

        def minimum(key: str) -> float | None:
            a = arrays.get(key)
            return float(np.nanmin(a)) if a is not None and a.size else None

        def maximum(key: str) -> float | None:
            a = arrays.get(key)
            return float(np.nanmax(a)) if a is not None and a.size else None

        margin = minimum("joint_margin")
        vel = maximum("velocity_ratio")
        wall = arrays.get("wall_distance")
        wall_gap = float(np.nanmin(wall - self.runner.monitor.wall_d_min)) if wall is not None \
            and wall.size else None
        pairs = arrays.get("self_collision_distance")
        pair_gap = float(np.nanmin(pairs - self.runner.monitor.pair_d_min)) if pairs is not None \
            and pairs.size else None
        contacts = arrays.get("self_contacts")
        self_contact_ticks = int(np.nansum(contacts > 0)) if contacts is not None else 0
        vine_contacts = self._vine_contacts()
        # project's choice: 1 mm and 1 % tolerances for "violated" (discretization of the checks)
        violations = {
            "joint_limits": int(np.nansum(arrays["joint_margin"] < -1e-3)),
            "velocity_limits": int(np.nansum(arrays["velocity_ratio"] > 1.01)),
            "walls": int(np.nansum(wall < self.runner.monitor.wall_d_min - 1e-3))
            if wall is not None else 0,
            "self_collision": int(np.nansum(pairs < self.runner.monitor.pair_d_min - 1e-3))
            if pairs is not None else 0,
            "self_contacts": self_contact_ticks,
        }
        return {
            "min_joint_limit_margin": margin,
            "max_velocity_ratio": vel,
            "min_wall_distance_minus_d_min_m": wall_gap,
            "min_self_collision_distance_minus_d_min_m": pair_gap,
            "min_wall_distance_m": minimum("wall_distance"),
            "min_self_collision_distance_m": minimum("self_collision_distance"),
            "self_contact_ticks": self_contact_ticks,
            "vine_structure_contacts": vine_contacts,
            "violations": violations,
            "violations_count": int(sum(violations.values())),
        }

    def _vine_contacts(self) -> int:
        """Contacts of the robot with the trellis now (the structure, not the bunches)."""
        bodies = [b for b in (getattr(self.world, "trellis", None),) if b is not None]
        return int(sum(len(self.robot.contacts_with(b)) for b in bodies))

    def write_outputs(self, run_dir: Path) -> list[Path]:
        """timeseries.npz and the plots of seed Figs. 29–31 into ``run_dir``."""
        from harvest_sim import plots

        run_dir = Path(run_dir)
        rec = self.runner.recorder
        out = [rec.write(run_dir)]
        arr = rec.arrays()
        t = arr["t"]
        if t.size < 2:
            return out
        pdir = run_dir / "plots"
        m = self.model
        out.append(plots.component_panels(
            pdir / "desired_pose.png", t,
            [("right TCP desired position (Fig. 29a)", ["x", "y", "z"],
              arr["tcp_right_desired_position"], "m"),
             ("right TCP desired quaternion (Fig. 29b)", ["x", "y", "z", "w"],
              arr["tcp_right_desired_quaternion"], "-")],
            title="Harvest: desired right-tool pose", cols=2))
        out.append(plots.component_panels(
            pdir / "pose_errors.png", t,
            [("position error (Fig. 29c)", ["x", "y", "z"], arr["tcp_right_position_error"], "m"),
             ("orientation error (Fig. 29c)", ["x", "y", "z"],
              arr["tcp_right_orientation_error"], "-")],
            title="Harvest: right-tool errors (spikes at waypoint switches)", cols=2))
        arm = m.groups["arm_right"]
        idx = [m.q_index(n) for n in arm]
        out.append(plots.joint_panels(
            pdir / "joints_right.png", t, arr["q"][:, idx], arm, m.q_lower[idx], m.q_upper[idx],
            title="Right-arm joints (measured) and limits (Fig. 30)", unit="rad",
            reference=arr["q_d"][:, idx]))
        out.append(plots.component_panels(
            pdir / "intermediate_error.png", t,
            [("q_d − q, joints 1–3 (Fig. 31a)", [n.split("_")[2] for n in arm[:3]],
              (arr["q_d"] - arr["q"])[:, idx[:3]], "rad"),
             ("q_d − q, joints 4–7 (Fig. 31b)", [n.split("_")[2] for n in arm[3:]],
              (arr["q_d"] - arr["q"])[:, idx[3:]], "rad")],
            title="Intermediate controller error (right arm)", cols=2))
        return out


def _pose_errors(target: np.ndarray, pose: np.ndarray) -> tuple[float, float]:
    """(‖e_P‖ [m], ‖e_O‖ [-]) of a tool ``pose`` against its ``target`` (world 4×4 each)."""
    e_o = quat_error(matrix_to_quat(target[:3, :3]), matrix_to_quat(pose[:3, :3]))
    return float(np.linalg.norm(target[:3, 3] - pose[:3, 3])), float(np.linalg.norm(e_o))


def _trapezoid(rate_max: float, accel_max: float) -> tuple[float, Callable]:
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


def _quintic(x: float) -> tuple[float, float]:
    """Smooth step s(x) = 10x³ − 15x⁴ + 6x⁵ on x clipped to [0, 1] (zero velocity and
    acceleration at both ends) and its slope ds/dx."""
    x = float(np.clip(x, 0.0, 1.0))
    return 10 * x**3 - 15 * x**4 + 6 * x**5, 30 * x**2 - 60 * x**3 + 30 * x**4


def _turn_waypoint(wp: Waypoint, yaw: float) -> Waypoint:
    """``wp`` with each tool's orientation turned by ``yaw`` [rad] about the world vertical."""
    turn = rot_z(yaw)

    def turned(pose: Pose | None) -> Pose | None:
        return None if pose is None else Pose.from_matrix(turn @ pose.rotation, pose.position)

    return Waypoint(wp.name, turned(wp.right), turned(wp.left), wp.coordinated, wp.eps_position,
                    wp.eps_orientation, wp.action)


def _with_left_rotation(wp: Waypoint, rot: np.ndarray) -> Waypoint:
    """``wp`` with the left tool's orientation replaced by ``rot`` (its position kept)."""
    return dataclasses.replace(wp, left=Pose.from_matrix(rot, wp.left.position))


def ripe_bunch_ids(world) -> list[int]:
    """Every bunch of the section is ripe in this world model."""
    return [b.index for b in world.bunches]


def safe_float(x: Any) -> float | None:
    """float or None (for optional numbers)."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None
