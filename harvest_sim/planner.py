"""Harvest planner: from a peduncle estimate to the waypoints of seed §3.2.1–3.2.2.

Single arm (seed §3.2.2, Fig. 28), right tool:

1. ``pre_grasp``: the TCP ``pregrasp_distance_m`` back from the cut point along the approach;
2. ``grasp``: the TCP on the cut point (fingers close, the grasp is checked, the blade cuts);
3. ``post_grasp``: lifted ``retreat_m`` (the "post-grasping position" of Fig. 32);
4. ``transport``: half-way from the vine to the box, ``TRANSPORT_RAISE_M`` above pre-release, so
   the hanging bunch clears the rim and the deck (a via point: its ε_P is loose); after the
   release the tool goes straight on to the next bunch's pre-grasp;
5. ``pre_release``: the hanging bunch ``prerelease_height_m`` above the box rim;
6. ``release``: the bunch ``release_height_m`` above the box rim, over the next of
   :data:`RELEASE_SPOTS` (fingers open; it drops in).

Dual arm (seed §3.2.1, Fig. 24; §3.2.2, Fig. 32): the same right-tool waypoints, reached with the
coordinated task (absolute pose with weight α, relative pose held) and the left tool kept below the
right one by the bunch length to support it; at ``release`` the motion is uncoordinated again: the
left tool goes to a preset pose while the right one releases.

Tool orientation: the TCP z axis is the approach direction, x the finger closing direction (kept
horizontal, so the fingers close across the hanging peduncle), y = z × x points up for a
horizontal approach, which puts the blade (TCP +y on the farming robot) above the fingers: the cut
falls between the vine and the grasp. The approach is horizontal from the active shoulder (in the
ready pose) towards the target, optionally turned about the vertical, tilted up or down by the
elevation of the shoulder → target line (clamped), unless the scenario fixes the tilt.

Reachability is a sufficient-looking, cheap test with reasons, not an IK solution: the target must
lie within ``reach_fraction`` of the arm's full reach from some shoulder position that the torso
lift and yaw can produce, within the lift's height band, and not behind the robot.
All numbers are the scenario's (``harvest:``); see :mod:`harvest_sim.config.harvest`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from control.spatial import exp_so3, log_so3, matrix_to_quat, quat_to_matrix
from harvest_sim.config.harvest import HarvestConfig
from harvest_sim.exceptions import HarvestSimError

UP = np.array([0.0, 0.0, 1.0])
#: Height of the transport waypoint above the pre-release one [m] (project's choice).
TRANSPORT_RAISE_M = 0.15
#: The transport waypoint's ε_P is this multiple of the transit one (project's choice).
TRANSPORT_EPS_FACTOR = 2.0
#: Where the transport waypoint sits between the box (0) and the post-grasp point (1) [-]
#: (project's choice).
TRANSPORT_FRACTION = 0.5
#: Release spots over the box opening, as fractions of the room a bunch has to each side of
#: the centre (the inner half-size less BUNCH_HALF_WIDTH_M), in base-frame (x, y); the k-th
#: released bunch drops on spot k mod 6 (project's choice: bunches dropped on one spot, or on
#: the centre after the corners, pile up above the rim; a section has six bunches).
RELEASE_SPOTS = ((-0.8, -0.8), (0.8, 0.8), (-0.8, 0.8), (0.8, -0.8), (-0.8, 0.0), (0.8, 0.0))
#: Half the width of the widest bunch the scenarios grow [m] (bunches.width_m ≤ 0.13).
BUNCH_HALF_WIDTH_M = 0.065
#: Project's choice: grid of torso positions sampled by the reachability test.
_LIFT_SAMPLES = 6
_YAW_SAMPLES = 13


class PlanningError(HarvestSimError):
    """The planner got inputs it cannot plan with (non-finite target, unknown side...)."""


@dataclass(frozen=True)
class Pose:
    """A pose in the world frame: position [m] and quaternion [x, y, z, w]."""

    position: np.ndarray
    quat: np.ndarray

    @classmethod
    def from_matrix(cls, rot: np.ndarray, position: Sequence[float]) -> Pose:
        """From a rotation matrix and a position [m]."""
        return cls(np.asarray(position, float).copy(), matrix_to_quat(np.asarray(rot, float)))

    @classmethod
    def from_transform(cls, transform: np.ndarray) -> Pose:
        """From a 4×4 ``frame_to_world`` transform."""
        t = np.asarray(transform, float)
        return cls.from_matrix(t[:3, :3], t[:3, 3])

    @property
    def rotation(self) -> np.ndarray:
        """3×3 rotation matrix."""
        return quat_to_matrix(self.quat)

    def error_to(self, other: Pose) -> tuple[float, float]:
        """(‖e_P‖ [m], ‖e_O‖ [-]) of this pose as the desired one and ``other`` as the current
        one; e_O is the vector part of Q_d ⊗ Q⁻¹ (math.md §B.3)."""
        e_p = float(np.linalg.norm(self.position - other.position))
        rel = self.rotation @ other.rotation.T
        angle = float(np.linalg.norm(log_so3(rel)))
        return e_p, abs(math.sin(0.5 * angle))


@dataclass(frozen=True)
class Waypoint:
    """One waypoint of a harvesting plan.

    Attributes:
        name: ``pre_grasp``, ``grasp``, ``post_grasp``, ``transport``, ``pre_release``,
            ``release``.
        right, left: desired TCP poses (world); None = hold that tool where it is.
        coordinated: True = reach it with the coordinated task (absolute + relative pose).
        eps_position: ε_P of this waypoint [m].
        eps_orientation: ε_O of this waypoint [-].
        action: what happens on arrival: ``grasp`` (close, check, attach, cut), ``release``
            (open, detach) or None.
    """

    name: str
    right: Pose | None
    left: Pose | None
    coordinated: bool
    eps_position: float
    eps_orientation: float
    action: str | None = None

    def within(self, e_position: float, e_orientation: float) -> bool:
        """Both tool errors (‖e_P‖ [m], ‖e_O‖ [-]) below this waypoint's thresholds."""
        return e_position < self.eps_position and e_orientation < self.eps_orientation


@dataclass(frozen=True)
class BoxTarget:
    """Where the box is: opening centre (world) [m], rim and floor heights [m], inner half-size
    (base-frame x, y) [m]; ``spot``: which of :data:`RELEASE_SPOTS` the next bunch drops on."""

    opening_centre: np.ndarray
    floor_z: float
    inner_half: tuple[float, float] = (0.15, 0.1)
    spot: int = 0

    @property
    def rim_z(self) -> float:
        """Height of the top rim [m]."""
        return float(self.opening_centre[2])


@dataclass(frozen=True)
class Reachability:
    """Result of the reachability test; ``reason`` is None when reachable."""

    reachable: bool
    reason: str | None
    shoulder_distance_m: float
    torso_lift: float | None = None
    torso_yaw: float | None = None


@dataclass
class ArmReach:
    """Workspace of one arm over the torso's lift and yaw range, measured on the RobotModel.

    Attributes:
        side: ``left`` or ``right``.
        reach_m: full reach shoulder → elbow → wrist → TCP (link lengths) [m].
        shoulders_base: sampled shoulder positions in the base frame (N, 3) [m].
        torso_samples: (lift, yaw) of each sample.
        torso_axis_base: a point on the torso yaw axis in the base frame [m].
        shoulder_z_range: lowest / highest shoulder height in the base frame [m].
    """

    side: str
    reach_m: float
    shoulders_base: np.ndarray
    torso_samples: list[tuple[float, float]]
    torso_axis_base: np.ndarray
    shoulder_z_range: tuple[float, float]
    home_shoulder_base: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @classmethod
    def from_model(cls, model, side: str, q_ref: np.ndarray | None = None) -> ArmReach:
        """Measure the arm on ``model`` (``control.RobotModel``) with the base at the origin."""
        if side not in ("left", "right"):
            raise PlanningError(f"arm side {side!r}; allowed: left, right")
        q = np.array(model.home_q() if q_ref is None else q_ref, dtype=float)
        for name in ("base_x", "base_y", "base_yaw"):
            if name in model.q_names:
                q[model.q_index(name)] = 0.0
        s_f, e_f = model.shoulder_frame(side), model.elbow_frame(side)
        w_f, t_f = model.wrist_frame(side), model.tcp_frame(side)
        s, e, w, t = (model.frame_pose(f, q)[:3, 3] for f in (s_f, e_f, w_f, t_f))
        reach = float(np.linalg.norm(e - s) + np.linalg.norm(w - e) + np.linalg.norm(t - w))
        home_shoulder = s.copy()
        lift_name = next((n for n in model.q_names if n == "torso_lift_joint"), None)
        yaw_name = next((n for n in model.q_names if n == "torso_yaw_joint"), None)
        lifts = _joint_samples(model, lift_name, _LIFT_SAMPLES)
        yaws = _joint_samples(model, yaw_name, _YAW_SAMPLES)
        shoulders, samples = [], []
        for lift in lifts:
            for yaw in yaws:
                qs = q.copy()
                if lift_name is not None:
                    qs[model.q_index(lift_name)] = lift
                if yaw_name is not None:
                    qs[model.q_index(yaw_name)] = yaw
                shoulders.append(model.frame_pose(s_f, qs)[:3, 3])
                samples.append((float(lift), float(yaw)))
        shoulders = np.asarray(shoulders)
        axis_frame = "torso_lift_link" if "torso_lift_link" in model.frame_names else s_f
        axis = model.frame_pose(axis_frame, q)[:3, 3].copy()
        return cls(side, reach, shoulders, samples, axis,
                   (float(shoulders[:, 2].min()), float(shoulders[:, 2].max())), home_shoulder)


def _joint_samples(model, name: str | None, n: int) -> np.ndarray:
    if name is None:
        return np.array([0.0])
    i = model.q_index(name)
    lo, hi = float(model.q_lower[i]), float(model.q_upper[i])
    return np.linspace(lo, hi, n)


def grasp_rotation(approach: np.ndarray) -> np.ndarray:
    """TCP rotation for an approach direction: z = approach, x horizontal (fingers close across
    a vertical peduncle), y = z × x (up for a horizontal approach)."""
    z = np.asarray(approach, float)
    z = z / np.linalg.norm(z)
    x = np.cross(UP, z)
    nx = np.linalg.norm(x)
    if nx < 1e-6:
        raise PlanningError("approach direction is vertical; allowed: tilt within ±60°")
    x /= nx
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def absolute_relative(left: Pose, right: Pose, alpha: float) -> tuple[Pose, Pose]:
    """Absolute and relative poses of math.md §B.4: p_a = α p_l + (1 − α) p_r,
    R_a = R_l Rot(k_rel, (1 − α) θ_rel); p_rel = p_r − p_l (world), R_rel = R_lᵀ R_r."""
    r_l, r_r = left.rotation, right.rotation
    r_rel = r_l.T @ r_r
    rotvec = log_so3(r_rel)
    r_a = r_l @ exp_so3((1.0 - alpha) * rotvec)
    p_a = alpha * left.position + (1.0 - alpha) * right.position
    return Pose.from_matrix(r_a, p_a), Pose.from_matrix(r_rel, right.position - left.position)


class HarvestPlanner:
    """Plans waypoints for the bunches of one section, with the base standing still.

    Args:
        config: the scenario's ``harvest:`` section.
        reach: the active (right) arm's workspace (:meth:`ArmReach.from_model`).
        base_to_world: 4×4 pose of the base frame while picking.
    """

    def __init__(self, config: HarvestConfig, reach: ArmReach, base_to_world: np.ndarray) -> None:
        self.config = config
        self.reach = reach
        self.base_to_world = np.asarray(base_to_world, float)
        self._world_to_base = np.linalg.inv(self.base_to_world)

    # -- geometry ------------------------------------------------------------------------------
    def to_base(self, p_world: Sequence[float]) -> np.ndarray:
        """A world point in the base frame [m]."""
        p = np.append(np.asarray(p_world, float), 1.0)
        return (self._world_to_base @ p)[:3]

    def _torso_axis_world(self) -> np.ndarray:
        return (self.base_to_world @ np.append(self.reach.torso_axis_base, 1.0))[:3]

    def _shoulder_world(self) -> np.ndarray:
        return (self.base_to_world @ np.append(self.reach.home_shoulder_base, 1.0))[:3]

    def horizontal_towards(self, p_world: Sequence[float], origin: str = "torso") -> np.ndarray:
        """Unit horizontal direction from the torso axis (``origin="torso"``) or the active
        arm's shoulder in the ready pose (``"shoulder"``) to a world point."""
        start = self._torso_axis_world() if origin == "torso" else self._shoulder_world()
        d = np.asarray(p_world, float) - start
        d[2] = 0.0
        n = np.linalg.norm(d)
        if n < 1e-6:  # on the axis: use the base's forward direction
            d = self.base_to_world[:3, 0].copy()
            d[2] = 0.0
            n = np.linalg.norm(d)
        return d / n

    def approach_direction(self, peduncle_world: Sequence[float],
                           yaw_offset_rad: float = 0.0) -> np.ndarray:
        """Unit approach direction (world) for a cut point, turned by ``yaw_offset_rad`` about
        the vertical from the line shoulder (ready pose) → cut point."""
        p = np.asarray(peduncle_world, float)
        # from the shoulder, not the torso axis: the wrist then passes beside the head
        h = self.horizontal_towards(p, "shoulder")
        if yaw_offset_rad:
            c, s = math.cos(yaw_offset_rad), math.sin(yaw_offset_rad)
            h = np.array([c * h[0] - s * h[1], s * h[0] + c * h[1], 0.0])
        if self.config.approach_tilt_deg is not None:
            tilt = math.radians(self.config.approach_tilt_deg)
        else:
            best = self._best_shoulder(self.to_base(p))
            rel = self.to_base(p) - self.reach.shoulders_base[best]
            horiz = math.hypot(rel[0], rel[1])
            tilt = math.atan2(rel[2], max(horiz, 1e-6))
            lim = math.radians(self.config.max_approach_tilt_deg)
            tilt = float(np.clip(tilt, -lim, lim))
        return math.cos(tilt) * h + math.sin(tilt) * UP

    def _best_shoulder(self, p_base: np.ndarray) -> int:
        d = np.linalg.norm(self.reach.shoulders_base - p_base, axis=1)
        inside = d <= self.config.reach.reach_fraction * self.reach.reach_m
        if np.any(inside):
            # among the shoulders that reach, the one that leaves the most margin to both bounds
            lo = self.config.reach.min_shoulder_distance_m
            hi = self.config.reach.reach_fraction * self.reach.reach_m
            score = np.where(inside, np.minimum(d - lo, hi - d), -np.inf)
            return int(np.argmax(score))
        return int(np.argmin(d))

    # -- reachability and order ----------------------------------------------------------------
    def check(self, peduncle_world: Sequence[float]) -> Reachability:
        """Reachability of a cut point and of its pre-grasp point, with the first failed reason."""
        p = np.asarray(peduncle_world, float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            return Reachability(False, "no finite peduncle estimate", math.nan)
        res = self._check_point(p, "cut point")
        if not res.reachable:
            return res
        pre = p - self.config.pregrasp_distance_m * self.approach_direction(p)
        res_pre = self._check_point(pre, "pre-grasp point")
        if not res_pre.reachable:
            return res_pre
        return res

    def _check_point(self, p_world: np.ndarray, what: str) -> Reachability:
        cfg = self.config.reach
        pb = self.to_base(p_world)
        axis = self.reach.torso_axis_base
        forward = pb[0] - axis[0]
        z_lo, z_hi = self.reach.shoulder_z_range
        d = np.linalg.norm(self.reach.shoulders_base - pb, axis=1)
        k = self._best_shoulder(pb)
        dist = float(d[k])
        r_max = cfg.reach_fraction * self.reach.reach_m
        lift, yaw = self.reach.torso_samples[k]
        if forward < cfg.min_forward_m:
            return Reachability(False, f"{what} behind the robot ({forward:.2f} m in front of the "
                                f"torso axis; needs ≥ {cfg.min_forward_m:.2f} m)", dist)
        if pb[2] < z_lo - cfg.height_margin_m:
            return Reachability(False, f"{what} below the torso range (z = {pb[2]:.2f} m in the "
                                f"base frame; lowest {z_lo - cfg.height_margin_m:.2f} m)", dist)
        if pb[2] > z_hi + cfg.height_margin_m:
            return Reachability(False, f"{what} above the torso range (z = {pb[2]:.2f} m in the "
                                f"base frame; highest {z_hi + cfg.height_margin_m:.2f} m)", dist)
        if dist > r_max:
            return Reachability(False, f"{what} outside the arm's workspace sphere ({dist:.2f} m "
                                f"from the nearest shoulder position; reach {r_max:.2f} m)", dist)
        if dist < cfg.min_shoulder_distance_m:
            return Reachability(False, f"{what} too close to the shoulder ({dist:.2f} m; needs "
                                f"≥ {cfg.min_shoulder_distance_m:.2f} m)", dist)
        return Reachability(True, None, dist, lift, yaw)

    def order(self, peduncles: Mapping[str, Sequence[float]],
              start_world: Sequence[float]) -> list[tuple[str, Reachability]]:
        """Harvest order: reachable bunches first, nearest to ``start_world`` (the active tool)
        first, each next one nearest to the previous; then the unreachable ones (by id)."""
        checks = {bid: self.check(p) for bid, p in peduncles.items()}
        todo = [b for b, r in checks.items() if r.reachable]
        out: list[tuple[str, Reachability]] = []
        here = np.asarray(start_world, float)
        while todo:
            nxt = min(todo, key=lambda b: (float(np.linalg.norm(np.asarray(peduncles[b]) - here)),
                                           b))
            out.append((nxt, checks[nxt]))
            here = np.asarray(peduncles[nxt], float)
            todo.remove(nxt)
        out.extend((b, checks[b]) for b in sorted(checks) if not checks[b].reachable)
        return out

    # -- waypoints -----------------------------------------------------------------------------
    def hang_length(self, bunch_length_m: float | None) -> float:
        """Distance from the TCP (on the cut point) to the bottom of the hanging bunch [m]."""
        # a bunch seen partly hidden looks shorter than it is: never plan with less than the
        # default length, or the bunch would hit the box on the way down
        length = self.config.default_bunch_length_m if bunch_length_m is None else \
            max(bunch_length_m, self.config.default_bunch_length_m)
        return float(length) + self.config.hang_margin_m

    def _release_poses(self, box: BoxTarget, hang: float,
                       start: np.ndarray) -> list[tuple[str, Pose]]:
        """Transport, pre-release and release poses from the post-grasp position ``start``."""
        cfg = self.config
        # aim at the centre of the opening: the box sits in front of the active shoulder
        # (scenario's choice), and a bunch 9-13 cm wide needs the whole opening to drop clear
        centre = np.asarray(box.opening_centre, float)
        a_box = self.horizontal_towards(centre)
        r_box = grasp_rotation(a_box)
        poses: list[tuple[str, Pose]] = []
        z_pre = box.rim_z + cfg.prerelease_height_m + hang
        # transport: half-way from the vine to the box and TRANSPORT_RAISE_M above the
        # pre-release height, so the hanging bunch clears the rim and the deck; from there the
        # tool goes down to the box (project's choice: a single diagonal from the vine passes
        # the torso and the head, and straight above the box the arm would have to fold
        # under its own shoulder)
        above = centre + TRANSPORT_FRACTION * (np.asarray(start, float) - centre)
        above[2] = z_pre + TRANSPORT_RAISE_M
        poses.append(("transport", Pose.from_matrix(r_box, above)))
        pre = centre.copy()
        pre[2] = z_pre
        poses.append(("pre_release", Pose.from_matrix(r_box, pre)))
        rel = self.release_point(box)
        rel[2] = min(box.rim_z + cfg.release_height_m + hang, z_pre)
        poses.append(("release", Pose.from_matrix(r_box, rel)))
        return poses

    def release_point(self, box: BoxTarget) -> np.ndarray:
        """World point on the opening's plane above which bunch number ``box.spot`` is let
        go (:data:`RELEASE_SPOTS`) [m]."""
        fx, fy = RELEASE_SPOTS[box.spot % len(RELEASE_SPOTS)]
        room = [max(h - BUNCH_HALF_WIDTH_M, 0.0) for h in box.inner_half]
        offset_base = np.array([fx * room[0], fy * room[1], 0.0])
        return np.asarray(box.opening_centre, float) + self.base_to_world[:3, :3] @ offset_base

    def single_arm_plan(self, peduncle_world: Sequence[float], box: BoxTarget,
                        bunch_length_m: float | None = None,
                        approach_yaw_rad: float = 0.0) -> list[Waypoint]:
        """Waypoints for the right tool; the left one holds still (seed §3.2.2).
        ``approach_yaw_rad`` turns the approach about the vertical (see
        :meth:`approach_direction`)."""
        cfg = self.config
        th = cfg.thresholds
        p = np.asarray(peduncle_world, float)
        a = self.approach_direction(p, approach_yaw_rad)
        r = grasp_rotation(a)
        hang = self.hang_length(bunch_length_m)
        wps = [
            # the pre-grasp pose is a staging point (the tool may stop a little short of it
            # when it works close to the head): only the grasp needs millimetres
            Waypoint("pre_grasp", Pose.from_matrix(r, p - cfg.pregrasp_distance_m * a), None,
                     False, th.transit_position_m, th.orientation),
            Waypoint("grasp", Pose.from_matrix(r, p), None, False, th.grasp_position_m,
                     th.orientation, action="grasp"),
            Waypoint("post_grasp", Pose.from_matrix(r, p + cfg.retreat_m * UP
                                                    - 0.5 * cfg.retreat_m * a), None, False,
                     th.transit_position_m, th.transit_orientation),
        ]
        for name, pose in self._release_poses(box, hang, wps[-1].right.position):
            # the transport point is only a via point: passing near it is enough
            eps = th.transit_position_m * (TRANSPORT_EPS_FACTOR if name == "transport" else 1.0)
            wps.append(Waypoint(name, pose, None, False, eps, th.transit_orientation,
                                action="release" if name == "release" else None))
        return wps

    def dual_arm_plan(self, peduncle_world: Sequence[float], box: BoxTarget,
                      bunch_length_m: float | None = None,
                      approach_yaw_rad: float = 0.0) -> list[Waypoint]:
        """Cooperative waypoints (seed §3.2.1, Fig. 24/32): the right tool's single-arm waypoints
        with the left tool below it by the bunch length (relative pose held, coordinated task),
        then an uncoordinated release while the left tool goes to its preset pose."""
        cfg = self.config
        dual = cfg.dual_arm
        single = self.single_arm_plan(peduncle_world, box, bunch_length_m, approach_yaw_rad)
        gap = self.hang_length(bunch_length_m) + dual.support_extra_m
        a0 = single[0].right.rotation[:, 2]
        # the relative position p_r − p_l, fixed in the world for the whole coordinated motion
        p_rel = gap * UP - dual.support_offset_m * a0
        out: list[Waypoint] = []
        for wp in single:
            right = wp.right
            if wp.name == "release":
                prev = out[-1].left
                park_base = self.base_to_world[:3, :3] @ np.asarray(dual.left_park_offset, float)
                left = Pose(prev.position + park_base, prev.quat)
                out.append(Waypoint("release", right, left, False, wp.eps_position,
                                    wp.eps_orientation, action="release"))
                continue
            left = Pose(right.position - p_rel, right.quat)
            out.append(Waypoint(wp.name, right, left, True, wp.eps_position, wp.eps_orientation,
                                wp.action))
        return out

    def plan(self, peduncle_world: Sequence[float], box: BoxTarget,
             bunch_length_m: float | None = None, approach_yaw_rad: float = 0.0) -> list[Waypoint]:
        """The waypoints of the scenario's mode."""
        if self.config.mode == "dual_arm":
            return self.dual_arm_plan(peduncle_world, box, bunch_length_m, approach_yaw_rad)
        return self.single_arm_plan(peduncle_world, box, bunch_length_m, approach_yaw_rad)
