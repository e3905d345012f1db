"""A whole row on the robot's senses (issue 17): stations chosen from detections, the drive
between them, a person guard that freezes the base and torso near a worker.

- :class:`PersonGuard`: from the sensed person range (``robot.person_range()``; in simulation a
  stand-in for a person detector, see harvest_sim/sim/robot_io.py) decides ``free``, ``freeze``
  (inside ``freeze_distance_m``: the base and torso DoFs switch off, the arms slow to
  ``arm_speed_fraction``) or ``stop`` (inside ``stop_distance_m``: every HQP DoF switches off),
  with a hysteresis on the way out.
- :class:`GuardedRobot`: the robot's interface as the skills see it, with the guard applied to
  every tick: it sets the DoF switches of the controller input, scales the feed-forward rates,
  runs the skills' clock at the arms' speed fraction (0 while stopped: the trajectories wait),
  and waits out a stop inside one tick. A person who keeps the robot stopped (or, while it
  drives, frozen) longer than ``person.timeout_s`` raises :class:`WorkerTimeout` (an Abandon:
  the candidate, then the station, ends with that reason).
- :class:`RowPolicy`: station after station: scan (the station's views), candidates in the
  station's window are harvested by the :class:`~harvest_sim.harvest.policy.HarvestPolicy`, the
  ones ahead are kept for later stations; a look ahead then picks the next stop so that the first
  detection not yet harvested sits at the near end of the next window (a candidate first seen
  behind the window and out of the arm's reach from there sends the robot back to a stop that
  covers it, once, before it goes on); the drive
  (:mod:`harvest_sim.harvest.drive`) takes the base there with the arms in the transport (ready)
  posture. It ends at the end of the row, when the crate is full (bunches, or kg estimated from
  the wrist load before each release), on the episode time limit, or on a worker timeout.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harvest_sim.harvest.drive import PurePursuit, drive_params, parked_params, turn_rate
from harvest_sim.harvest.planning import HarvestPlanning, PlanCache
from harvest_sim.harvest.policy import Candidate, crate_target
from harvest_sim.harvest.skills import Abandon
from harvest_sim.planner import HarvestPlanner

log = logging.getLogger(__name__)

#: Guard states.
FREE, FREEZE, STOP = "free", "freeze", "stop"
#: The parameters the guard owns in ControlInput.extra.
GUARD_KEYS = ("dof_switch.lock_torso_lift", "dof_switch.lock_torso_yaw", "dof_switch.lock_arm_left",
              "dof_switch.lock_arm_right", "joint_velocity_limits.scale")
#: Phases counted as driving, scanning and waiting for the worker (the rest is picking).
DRIVE_PHASES = ("drive", "turn")
SCAN_PHASES = ("look", "scan_ahead")
WAIT_PHASES = ("wait_worker",)
#: The base counts as blocked when its odometry lags the controller's state this much [m].
BLOCKED_M = 0.10


class WorkerTimeout(Abandon):  # noqa: N818 (an Abandon: control flow)
    """A person kept the robot stopped (frozen while driving) longer than the timeout."""

    def __init__(self, reason: str) -> None:
        super().__init__("worker_timeout", reason)


class PersonGuard:
    """The freeze / stop decision from the sensed person range (see the module docstring)."""

    def __init__(self, cfg, velocity_limit_scale: float) -> None:
        self.cfg = cfg
        self.scale = float(velocity_limit_scale)
        self.state = FREE
        self.driving = False
        self.frozen_s = 0.0       # time inside the freeze range (freeze or stop) [s]
        self.stopped_s = 0.0      # time stopped [s]
        self.restricted_since: float | None = None
        self.stopped_since: float | None = None
        self.events: list[dict[str, Any]] = []
        self.closest_range_m = math.inf
        self.timeouts = 0

    @property
    def restricted(self) -> bool:
        return self.state != FREE

    def update(self, range_m: float, t: float) -> str:
        c = self.cfg
        self.closest_range_m = min(self.closest_range_m, float(range_m))
        h = c.resume_hysteresis_m
        if self.state == STOP:
            new = STOP if range_m < c.stop_distance_m + h else \
                FREEZE if range_m < c.freeze_distance_m + h else FREE
        elif self.state == FREEZE:
            new = STOP if range_m < c.stop_distance_m else \
                FREEZE if range_m < c.freeze_distance_m + h else FREE
        else:
            new = STOP if range_m < c.stop_distance_m else \
                FREEZE if range_m < c.freeze_distance_m else FREE
        if new != self.state:
            self.events.append({"t": t, "from": self.state, "to": new,
                                "range_m": float(range_m)})
            log.info("t = %.2f s: person at %.2f m: %s -> %s", t, range_m, self.state, new)
        self.restricted_since = None if new == FREE else \
            (t if self.restricted_since is None else self.restricted_since)
        self.stopped_since = None if new != STOP else \
            (t if self.stopped_since is None else self.stopped_since)
        self.state = new
        return new

    def timed_out(self, t: float) -> bool:
        """Stopped (or frozen while driving) longer than the timeout."""
        since = self.restricted_since if self.driving else self.stopped_since
        return since is not None and t - since > self.cfg.timeout_s

    def params(self) -> dict[str, float]:
        """The guard's ControlInput.extra entries for the current state (every parameter it
        owns, also when free: the compiled problem keeps a parameter's last value)."""
        if self.state == FREE:
            return {"dof_switch.lock_torso_lift": 0.0, "dof_switch.lock_torso_yaw": 0.0,
                    "dof_switch.lock_arm_right": 0.0, "joint_velocity_limits.scale": self.scale}
        out = {"dof_switch.lock_torso_lift": 1.0, "dof_switch.lock_torso_yaw": 1.0,
               "dof_switch.lock_base": 1.0, "base_command.velocity": np.zeros(2),
               "dof_switch.lock_arm_right": 0.0}
        if self.state == FREEZE:
            out["joint_velocity_limits.scale"] = self.scale * self.cfg.arm_speed_fraction
        else:
            out.update({"dof_switch.lock_arm_left": 1.0, "dof_switch.lock_arm_right": 1.0,
                        "joint_velocity_limits.scale": self.scale})
        return out

    def rate(self) -> float:
        """The skills' clock rate [-]: 1 free, the arm fraction frozen, 0 stopped."""
        return {FREE: 1.0, FREEZE: self.cfg.arm_speed_fraction, STOP: 0.0}[self.state]


class GuardedRobot:
    """The robot interface with the :class:`PersonGuard` on every tick (module docstring).

    Everything not defined here is the wrapped RobotIO's. ``skills`` is set once the skills
    exist (their input is what the guard adjusts; their observers see the waiting ticks)."""

    def __init__(self, robot, guard: PersonGuard) -> None:
        self._robot = robot
        self.guard = guard
        self.skills = None
        #: True: the guard's DoF switches apply, but a stop does not wait (the robot only
        #: holds still: the end of the episode, while the world settles)
        self.passive = False
        self._clock = float(robot.t)
        #: (skills' clock, simulated time) after every tick: the candidates' times are turned
        #: into simulated time for the report (:meth:`to_sim_time`)
        self._clocks: list[float] = [self._clock]
        self._sims: list[float] = [float(robot.t)]

    def __getattr__(self, name: str):
        return getattr(self._robot, name)

    @property
    def t(self) -> float:
        """The skills' clock [s]: simulated time at the speed the guard allows."""
        return self._clock

    @property
    def sim_t(self) -> float:
        """Simulated time [s]."""
        return self._robot.t

    def _apply(self, u) -> None:
        for key in GUARD_KEYS:
            u.extra.pop(key, None)
        params = self.guard.params()
        if self.guard.restricted and self.guard.driving:
            u.extra.update(parked_params())
        u.extra.update(params)
        rate = self.guard.rate()
        if rate < 1.0:
            u.twists = {s: rate * np.asarray(w, float) for s, w in u.twists.items()}
            if u.joint_velocity is not None:
                u.joint_velocity = rate * np.asarray(u.joint_velocity, float)
            if u.rest_velocity is not None:
                u.rest_velocity = rate * np.asarray(u.rest_velocity, float)

    def tick(self, phase: str):
        robot, guard, skills = self._robot, self.guard, self.skills
        dt = robot.dt
        state = guard.update(robot.person_range(), robot.t)
        while state == STOP and not self.passive:
            if guard.timed_out(robot.t):
                guard.timeouts += 1
                raise WorkerTimeout(f"a person stood {robot.person_range():.2f} m from the robot "
                                    f"for more than {guard.cfg.timeout_s:.0f} s")
            self._apply(skills.u)
            ctx = robot.tick("wait_worker")
            guard.frozen_s += dt
            guard.stopped_s += dt
            skills.phase_time["wait_worker"] = skills.phase_time.get("wait_worker", 0.0) + dt
            for observe in skills.observers:
                observe(skills, ctx)
            state = guard.update(robot.person_range(), robot.t)
        if guard.driving and guard.timed_out(robot.t) and not self.passive:
            guard.timeouts += 1
            raise WorkerTimeout(f"a person kept the base frozen ({robot.person_range():.2f} m "
                                f"away) for more than {guard.cfg.timeout_s:.0f} s")
        rate = guard.rate()
        self._apply(skills.u)
        ctx = robot.tick(phase)
        if state != FREE:
            guard.frozen_s += dt
        self._clock += rate * dt
        self._clocks.append(self._clock)
        self._sims.append(float(robot.t))
        return ctx

    def to_sim_time(self, clock: float) -> float:
        """The simulated time [s] at which the skills' clock first read ``clock``."""
        k = int(np.searchsorted(np.asarray(self._clocks), float(clock) - 1e-9, side="left"))
        return float(self._sims[min(k, len(self._sims) - 1)])


@dataclass
class Station:
    """One stop: where, what was harvested, how it ended."""

    index: int
    base: tuple[float, float, float]
    t_arrive_s: float
    t_leave_s: float | None = None
    candidates: list[int] = field(default_factory=list)
    released: int = 0
    ended: str = "done"
    reason: str | None = None
    rescanned: int | None = None  # new detections of the station's rescan (None: no rescan)

    def as_dict(self) -> dict[str, Any]:
        return {"index": self.index, "base": list(self.base), "t_arrive_s": self.t_arrive_s,
                "t_leave_s": self.t_leave_s, "candidates": list(self.candidates),
                "released": self.released, "ended": self.ended, "reason": self.reason,
                "rescan_new_detections": self.rescanned}


class RowPolicy:
    """Harvest a row station after station (see the module docstring).

    Args:
        skills: the episode's Skills (over a :class:`GuardedRobot`).
        policy: the HarvestPolicy whose station parts (planning, planner, crate, scan targets)
            are set per station; its candidates list is the row's.
        harvest: the scenario's HarvestConfig (with ``row``).
        reach: the right arm's ArmReach (base-relative).
        crate_in_base: the crate calibration in the base frame: opening centre (3,), floor
            height, inner half sizes.
        path: the drive route [(x, y)] (the robot's navigation plan).
        scan_height_m, scan_offset_m: the scan's look-at height and its offset from the trunk
            line across the row (the robot's scan numbers) [m].
        fusion_radius_m: perception's multi-view merge radius [m].
        seed: IK seed.
        on_progress: (event, info) at phase changes.
    """

    def __init__(self, skills, policy, harvest, reach, crate_in_base, path, scan_height_m: float,
                 scan_offset_m: float, fusion_radius_m: float, seed: int,
                 on_progress=None) -> None:
        self.s, self.hp, self.cfg, self.row = skills, policy, harvest, harvest.row
        self.reach = reach
        self.crate_in_base = crate_in_base
        self.path = [tuple(map(float, p)) for p in path]
        self.pursuit_cfg = self.row.drive
        self.scan_height_m, self.scan_offset_m = float(scan_height_m), float(scan_offset_m)
        self.fusion_radius_m = float(fusion_radius_m)
        self.seed = int(seed)
        self.on_progress = on_progress or (lambda event, info: None)
        self.stations: list[Station] = []
        self.ended: str | None = None
        self.end_reason: str | None = None
        self.pending: list[Candidate] = []
        #: candidates first seen behind a station's window and out of reach from there
        self.behind: list[Candidate] = []
        self._went_back: set[int] = set()
        #: where the row goes on after a drive back: (x,) with x None at the row's end
        self._resume: tuple[float | None] | None = None
        self.released_kg_estimate = 0.0
        #: releases and kg before the current crate (crate exchanges)
        self.released_before, self.kg_before = 0, 0.0
        self.exchanges: list[dict[str, Any]] = []
        self.release_loads: list[float] = []
        self._load_samples: list[float] = []
        self.drive_m = 0.0
        self.face_yaw = float(skills.ready_q[skills.model.q_index("base_yaw")])
        #: the picking distance from the trunk line (the start pose's) [m]
        self.station_distance = -float(skills.ready_q[skills.model.q_index("base_y")])
        self.transport_q = np.asarray(skills.ready_q, float).copy()
        skills.observers.append(self._watch_release)
        ctl = skills.ctl
        m = ctl.model
        self._i_base = [m.q_index(n) for n in ("base_x", "base_y", "base_yaw")]
        vmax = dict(zip(m.zeta_names, m.zeta_max))
        scale = 0.9 * harvest.controller.velocity_limit_scale
        self.v_max = min(self.row.drive.speed_mps, scale * vmax.get("base_v", math.inf))
        self.w_max = min(self.row.drive.turn_rate_rad_s, scale * vmax.get("base_omega", math.inf))

    # ---- the robot's own state --------------------------------------------------------------
    def base_pose(self) -> np.ndarray:
        """(x, y, yaw) of the base from odometry (the planar base encoders) [m, rad]."""
        return np.asarray(self.s.robot.joint_state(), float)[self._i_base]

    def _watch_release(self, skills, ctx) -> None:
        """While the hand is over the crate (phase release), sample the wrist load: the bunch's
        weight before the fingers open (the crate's kg, estimated)."""
        if skills.phase == "release":
            load = skills.robot.gripper(self.hp.side).wrist_load_n
            if load >= self.cfg.sensing.min_load_n:
                self._load_samples.append(load)
        elif self._load_samples:
            kg = float(np.median(self._load_samples)) / 9.81
            self.release_loads.append(kg)
            self.released_kg_estimate += kg
            self._load_samples = []

    # ---- stations ---------------------------------------------------------------------------
    def _set_station(self) -> np.ndarray:
        """Make the station's planning from the base pose the controller holds now: the ready
        posture there, the planner, the crate's place, the scan views."""
        s, hp = self.s, self.hp
        q = np.asarray(s.ready_q, float).copy()
        q[self._i_base] = np.asarray(s.robot.q_d, float)[self._i_base]
        s.ready_q = q
        base = s.model.frame_pose(s.ctl.profile.base_frame, q)
        planner = HarvestPlanner(self.cfg, self.reach, base)
        planning = HarvestPlanning(planner, s.ctl, q, self.seed)
        s.planning = planning
        hp.planning, hp.planner, hp.cache = planning, planner, PlanCache()
        centre, floor_dz, half = self.crate_in_base
        opening = (base @ np.append(centre, 1.0))[:3]
        hp.crate = crate_target(opening, float(base[2, 3] + floor_dz), half)
        lo, hi = self.row.stations.window_m
        x0 = float(q[self._i_base[0]])
        n = self.row.stations.scan_views
        xs = [x0 + 0.5 * (lo + hi)] if n == 1 else np.linspace(x0 + lo, x0 + hi, n)
        hp.scan_targets = [self._look_point(x) for x in xs]
        return q

    def _look_point(self, x: float) -> np.ndarray:
        y_trunk = float(self.base_pose()[1]) + self.station_distance
        return np.array([float(x), y_trunk + self.scan_offset_m, self.scan_height_m])

    def _lateral(self) -> float:
        """The base's distance from the trunk line (from its route: the row is at y = 0 of the
        navigation map, the route lateral_m from it) [m]."""
        return -float(self.path[0][1])

    def _in_window(self, c: Candidate, x0: float) -> str:
        lo, hi = self.row.stations.window_m
        dx = float(c.estimate[0]) - x0
        return "behind" if dx < lo else "ahead" if dx > hi else "here"

    def _take(self, st: Station, candidates: list[Candidate], x0: float) -> list[Candidate]:
        """The ``candidates`` this station harvests, marked pending and listed on ``st``: those
        in its window, or behind it (first seen now: the planner's reach check decides); the
        ones ahead wait in ``self.pending`` for their station."""
        todo = []
        for c in candidates:
            (self.pending if self._in_window(c, x0) == "ahead" else todo).append(c)
        st.candidates += [c.index for c in todo]
        for c in todo:
            c.outcome = "pending"
        return todo

    def _harvest_station(self, st: Station) -> None:
        s, hp = self.s, self.hp
        x0 = float(s.ready_q[self._i_base[0]])
        fused = hp.scan()
        fresh = hp.make_candidates(fused, first_index=len(hp.candidates), earlier=hp.candidates)
        hp.candidates.extend(fresh)
        waiting, self.pending = self.pending + fresh, []
        todo = self._take(st, waiting, x0)
        self.on_progress("scanned", {"detections": len(fresh), "station": st.index})
        before = hp.releases
        self._harvest_until_full(todo)
        self._rescan_station(st, x0)
        st.released = hp.releases - before

    def _rescan_station(self, st: Station, x0: float) -> None:
        """With ``row.rescan``: after the station's candidates, scan its views again with the
        torso lift moved by ``recovery.rescan_lift_m`` from the ready pose (lower: the camera
        looks up under the leaves, and the bunches just harvested no longer hide others) and
        harvest the new detections in the window; new ones ahead wait for their station."""
        hp, s = self.hp, self.s
        lift, offset = s.ctl.profile.lift, self.cfg.recovery.rescan_lift_m
        if not self.row.rescan or lift is None or offset is None or \
                s.t > self.cfg.timeouts.episode_s:
            return
        fresh = hp.rescan(lift, offset)
        todo = self._take(st, fresh, x0)
        st.rescanned = len(fresh)
        self.on_progress("rescanned", {"detections": len(fresh), "station": st.index})
        if todo:
            self._harvest_until_full(todo)

    def _harvest_until_full(self, todo: list[Candidate]) -> None:
        hp, s = self.hp, self.s
        by_index = {c.index: c for c in todo}
        order = hp.planner.order({str(c.index): c.estimate for c in todo},
                                 s.tool_pose(hp.side)[:3, 3])
        for key, _ in order:
            c = by_index[int(key)]
            if self._crate_full():
                c.outcome, c.reason = "crate_full", "the crate was full"
                continue
            if self.s.t > self.cfg.timeouts.episode_s:
                c.outcome, c.reason = "episode_timeout", "episode time limit reached"
                continue
            hp._harvest_all([c])
        self.s.move_ready()

    def _crate_full(self) -> bool:
        cap = self.row.crate_capacity
        full = (cap.bunch_count is not None
                and self.hp.releases - self.released_before >= cap.bunch_count) or \
            (cap.kg is not None and self.released_kg_estimate - self.kg_before >= cap.kg)
        if full and cap.exchange_s is not None:
            self._exchange()
            return False
        return full

    def _exchange(self) -> None:
        """A worker exchanges the full crate: the robot holds still meanwhile."""
        s = self.s
        log.info("t = %.1f s: the crate is full; a worker exchanges it", s.robot.sim_t)
        self.exchanges.append({"t_s": s.robot.sim_t, "bunches": self.hp.releases -
                               self.released_before,
                               "kg_estimated": self.released_kg_estimate - self.kg_before})
        s.phase = "wait_worker"
        s.hold(self.row.crate_capacity.exchange_s)
        s.robot.exchange_crate()
        self.released_before, self.kg_before = self.hp.releases, self.released_kg_estimate

    def _collect_behind(self, st: Station) -> None:
        """With ``stations.go_back``: the station's candidates behind its window that the
        planner found out of reach from here wait for a stop behind (once each)."""
        if not self.row.stations.go_back:
            return
        by_index = {c.index: c for c in self.hp.candidates}
        for i in st.candidates:
            c = by_index[i]
            if c.outcome == "unreachable" and c.index not in self._went_back and \
                    self._in_window(c, st.base[0]) == "behind":
                c.outcome, c.reason = "pending", None
                self.behind.append(c)

    def _next_stop(self, x0: float) -> float | None:
        """The next station's base x (None: the row is done): behind, for candidates out of
        reach behind the last window (then on where the row was going); else ahead, from the
        pending candidates and a look ahead."""
        if self.behind:
            lo, hi = self.row.stations.window_m
            if self._resume is None:
                self._resume = (self._stop_ahead(x0),)
            due, self.behind = self.behind, []
            self._went_back.update(c.index for c in due)
            self.pending += due
            # the nearest of them in the middle of the window behind
            x_back = max(float(c.estimate[0]) for c in due) - 0.5 * (lo + hi)
            log.info("driving back to x = %.2f m for %d candidates behind", x_back, len(due))
            return max(x_back, float(self.path[0][0]))
        if self._resume is not None:
            (x_next,), self._resume = self._resume, None
            lo = self.row.stations.window_m[0]
            ahead = [float(c.estimate[0]) for c in self.pending]
            if ahead:  # seen from the stop behind, before where the row was going
                first = min(ahead) - lo - self.row.stations.margin_m
                x_next = first if x_next is None else min(x_next, first)
            return None if x_next is None else max(x_next, x0 + 0.1)
        return self._stop_ahead(x0)

    def _stop_ahead(self, x0: float) -> float | None:
        """The next station ahead from the pending candidates and a look ahead (None: the row
        is done)."""
        s, hp = self.s, self.hp
        st = self.row.stations
        lo, hi = st.window_m
        from perception.fusion import fuse_detections

        s.phase = "scan_ahead"
        views = [s.look(self._look_point(x0 + d)) for d in st.scan_ahead_m]
        s.phase = "scan_ahead"
        fused = fuse_detections(views, merge_radius_m=self.fusion_radius_m)
        done = [c.estimate for c in hp.candidates]
        ahead = [float(f.peduncle_world[0]) for f in fused
                 if np.all(np.isfinite(f.peduncle_world))
                 and float(f.peduncle_world[0]) > x0 + hi
                 and not any(np.linalg.norm(np.asarray(f.peduncle_world) - e)
                             < self.cfg.sensing.dedupe_radius_m for e in done)]
        ahead += [float(c.estimate[0]) for c in self.pending]
        end_x = self.row.end_x_m
        if ahead:
            x_next = min(ahead) - lo - st.margin_m
        else:
            x_next = x0 + st.blind_step_m
        x_next = max(x_next, x0 + 0.1)
        if x_next > end_x:
            if x0 >= end_x - 1e-3 or not ahead and x0 + st.blind_step_m > end_x + hi:
                return None
            if ahead and min(ahead) > end_x + hi:
                return None
            x_next = end_x
        return x_next

    # ---- the drive --------------------------------------------------------------------------
    def _transport_input(self) -> None:
        u, idx = self.s.u, self.s.ctl.joint_idx
        u.joint_target = np.asarray(self.s.ready_q, float)[idx].copy()
        u.joint_velocity = np.zeros(len(idx))
        u.rest_target = u.joint_target.copy()
        u.rest_velocity = None

    def _drive_tick(self, v: float, w: float, phase: str) -> None:
        """One tick of the drive: the transport posture, the base command (v, ω)."""
        s = self.s
        gap = np.abs(np.asarray(s.robot.q_d, float)[self._i_base[:2]] - self.base_pose()[:2])
        if float(np.max(gap)) > BLOCKED_M:
            raise Abandon("base_blocked", f"the base lags its command by {np.max(gap):.2f} m "
                          "(blocked)")
        self._transport_input()
        s.u.extra.update(drive_params(v, w))
        s.phase = "wait_worker" if s.robot.guard.restricted else phase
        s.tick()

    def _timed(self, t0: float, what: str) -> None:
        if self.s.robot.sim_t - t0 > self.row.drive.timeout_s:
            raise Abandon("timeout", f"{what} not done in {self.row.drive.timeout_s:.0f} s")

    def _turn_to(self, yaw_goal: float) -> None:
        s, d = self.s, self.row.drive
        w = 0.0
        t0 = s.robot.sim_t
        while True:
            err = _wrap(yaw_goal - float(self.base_pose()[2]))
            if abs(err) < d.yaw_tolerance_rad and abs(w) < 0.05:
                return
            self._timed(t0, f"the turn to {yaw_goal:.2f} rad")
            w = 0.0 if s.robot.guard.restricted else w
            w = turn_rate(err, w, self.w_max, d.turn_accel_rad_s2, s.dt)
            self._drive_tick(0.0, w, "turn")

    def _straight(self, distance_m: float) -> None:
        """Forward (> 0) or back along the base's heading, the heading held [m]."""
        s, d = self.s, self.row.drive
        start = self.base_pose()
        heading = float(start[2])
        direction = np.array([math.cos(heading), math.sin(heading)])
        goal = start[:2] + distance_m * direction
        v, t0 = 0.0, s.robot.sim_t
        while True:
            pose = self.base_pose()
            left = float(np.dot(goal - pose[:2], direction))
            if abs(left) < d.position_tolerance_m:
                break
            self._timed(t0, f"the {abs(distance_m):.2f} m straight leg")
            v = 0.0 if s.robot.guard.restricted else v
            mag = min(self.v_max, math.sqrt(2.0 * d.accel_mps2 * abs(left)),
                      abs(v) + d.accel_mps2 * s.dt)
            v = math.copysign(mag, left)
            w = float(np.clip(2.0 * _wrap(heading - float(pose[2])), -self.w_max, self.w_max))
            self._drive_tick(v, w, "drive")
            self.drive_m += abs(v) * s.dt
        self._drive_tick(0.0, 0.0, "drive")

    def _pursue(self, x_goal: float) -> None:
        """Pure pursuit along the route to the stop at ``x_goal`` (back along it, turned round,
        when the stop is behind)."""
        s, d = self.s, self.row.drive
        route = self.path if x_goal >= float(self.base_pose()[0]) else self.path[::-1]
        pp = PurePursuit(route, d.lookahead_m, self.v_max, d.accel_mps2, self.w_max)
        y_goal = float(np.interp(x_goal, [p[0] for p in self.path], [p[1] for p in self.path]))
        s_stop = pp.project(np.array([x_goal, y_goal]))
        self._turn_to(pp.heading_at(pp.project(self.base_pose()[:2])))
        t0 = s.robot.sim_t
        while True:
            pose = self.base_pose()
            if s.robot.guard.restricted:
                pp.v = 0.0
            v, w, left = pp.command(pose, s_stop, s.dt)
            if left < d.position_tolerance_m:
                break
            self._timed(t0, f"the drive to x = {x_goal:.2f} m")
            self._drive_tick(v, w, "drive")
            self.drive_m += abs(v) * s.dt
        self._drive_tick(0.0, 0.0, "drive")

    def drive_to(self, x_goal: float) -> None:
        """Back out to the drive line, turn along the route, pure pursuit to the stop at
        ``x_goal``, turn to face the vine, forward to the picking distance; the base is locked
        again at the end. (The base reaches 0.86 m ahead of its centre: it turns on the spot
        only on the drive line, ``lateral_m`` from the trunk line.)"""
        s = self.s
        approach = self._lateral() - self.station_distance
        s.robot.guard.driving = True
        try:
            if approach > 0:
                self._straight(-approach)
            self._pursue(x_goal)
            self._turn_to(self.face_yaw)
            if approach > 0:
                self._straight(approach)
        finally:
            s.robot.guard.driving = False
            s.u.extra.update(parked_params())
            s.u.joint_target = s.u.joint_velocity = None
        q = s.robot.joint_state()
        held = s.ctl.holding_input(q)
        s.u.poses, s.u.twists, s.u.swivel = held.poses, held.twists, held.swivel

    # ---- the row ----------------------------------------------------------------------------
    def run(self) -> list[Candidate]:
        s, hp = self.s, self.hp
        s.u.extra.update(parked_params())
        for side in ("left", "right"):
            s.open_fingers(side, wait=False)
        hp.candidates = []
        while True:
            q = self._set_station()
            st = Station(len(self.stations), tuple(float(v) for v in q[self._i_base]),
                         s.robot.sim_t)
            self.stations.append(st)
            self.on_progress("station", {"index": st.index, "x": st.base[0]})
            try:
                self._harvest_station(st)
            except Abandon as exc:  # a worker timeout outside a candidate (the scan)
                st.ended, st.reason = exc.outcome, exc.reason
            self._collect_behind(st)
            if s.robot.guard.timeouts and st.ended == "done" and any(
                    hp.candidates[i].outcome == "worker_timeout" for i in st.candidates
                    if i < len(hp.candidates)):
                st.ended, st.reason = "worker_timeout", "a worker stood next to the robot " \
                    "beyond the timeout"
            st.t_leave_s = s.robot.sim_t
            if self._crate_full():
                self._end("crate_full", f"the crate is full ({hp.releases} bunches, "
                          f"{self.released_kg_estimate:.1f} kg estimated)")
                break
            if s.t > self.cfg.timeouts.episode_s:
                self._end("episode_timeout", "episode time limit reached")
                break
            if len(self.stations) >= self.row.stations.max_stations:
                self._end("max_stations", f"{len(self.stations)} stations")
                break
            try:
                x_next = self._next_stop(st.base[0])
                if x_next is None:
                    self._end("row_end", "the end of the row")
                    break
                self.on_progress("drive", {"to_x": x_next})
                self.drive_to(x_next)
            except Abandon as exc:
                self._end(exc.outcome, exc.reason)
                break
        for c in self.pending + self.behind:
            if c.outcome == "pending":
                c.outcome, c.reason = "not_attempted", f"the row ended ({self.ended})"
        try:
            s.move_ready()
        except Abandon as exc:
            log.info("final ready move: %s", exc.reason)
        return hp.candidates

    def _end(self, ended: str, reason: str | None) -> None:
        self.ended, self.end_reason = ended, reason
        log.info("row ended: %s (%s)", ended, reason)
        self.on_progress("row_end", {"ended": ended, "reason": reason})

    def summary(self) -> dict[str, Any]:
        """The robot's own account of the row (stations, drive, crate, the guard)."""
        g = self.s.robot.guard
        return {"ended": self.ended, "end_reason": self.end_reason,
                "stations": [st.as_dict() for st in self.stations],
                "driven_m": self.drive_m,
                "crate": {"bunches": self.hp.releases, "exchanges": list(self.exchanges),
                          "kg_estimated_from_wrist_load": self.released_kg_estimate,
                          "capacity": self.row.crate_capacity.model_dump()},
                "person_guard": {"frozen_s": g.frozen_s, "stopped_s": g.stopped_s,
                                 "closest_sensed_range_m": None if math.isinf(g.closest_range_m)
                                 else g.closest_range_m,
                                 "timeouts": g.timeouts, "events": list(g.events)}}


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))
