"""The harvest's whole-body controller: the HQP hierarchy and its typed inputs.

Hierarchy (highest first, seed §2.3 with the project's additions): joint position/velocity
limits and the locked base > the wall over the base deck and the crate + self-collision >
joint-acceleration smoothness > the operational task (the right tool's pose in the single-arm
mode; uncoordinated or coordinated in the dual-arm mode; a joint-space posture for the ready
moves) > the swivel angles > the rest posture towards each segment's IK reference.

:meth:`HarvestController.step` is a function of its inputs: every parameter of the compiled
problem is set from a :class:`ControlInput` on every call (the coordinated task's targets only
while it is on: a task that is off has zero rows whatever they hold), so a rollout (a look-ahead
over a segment) is just the same calls on a copy of the input, with no state to save and restore.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from control.hqp import Hierarchy, HqpController, Level, check_quaternion
from control.solution import HqpResult
from control.spatial import matrix_to_quat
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
    TargetCache,
    Uncoordinated,
    VirtualWall,
    coordinated_targets,
    seed_self_collision_pairs,
    swivel_angle,
    uncoordinated_targets,
    upper_arm_capsule,
    upper_arm_pairs,
)
from control.tasks.self_collision import DEFAULT_COLLISION_DMIN

SIDES = ("left", "right")
#: the pose tasks' parameter prefixes (an input's ``extra`` naming one sets every target)
_POSE_TASKS = ("right_pose.", "uncoordinated.", "coordinated.")
_F64 = np.dtype(np.float64)


@dataclass
class ControlInput:
    """Everything one controller step depends on besides q_d (world frame, SI units).

    Attributes:
        poses: side → tool target pose (4×4, world).
        twists: side → feed-forward twist (6,) [m/s, rad/s], world-aligned [v; ω].
        coordinated: dual arm: the coordinated task (absolute/relative frames) instead of the
            uncoordinated one.
        joint_target, joint_velocity: set for a joint-space move: the torso/arm posture target
            [rad, m] and its rate, held by the operational level instead of the tool poses.
        rest_target, rest_velocity: the lowest level's posture reference and its rate.
        swivel: side → swivel angle target ψ [rad].
        zeta_prev: the previous command of the torso/arm joints (acceleration level).
    """

    poses: dict[str, np.ndarray]
    twists: dict[str, np.ndarray]
    rest_target: np.ndarray
    swivel: dict[str, float]
    zeta_prev: np.ndarray
    coordinated: bool = False
    joint_target: np.ndarray | None = None
    joint_velocity: np.ndarray | None = None
    rest_velocity: np.ndarray | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def copy(self) -> ControlInput:
        return dataclasses.replace(self, poses=dict(self.poses), twists=dict(self.twists),
                                   swivel=dict(self.swivel), extra=dict(self.extra))


@dataclass(frozen=True)
class SafetyGeometry:
    """The wall and self-collision geometry the controller keeps and the runner checks.

    ``deck_height_m``: the deck top in the base frame [m] (the crate stands on it: the robot's
    own calibration of its crate, not a world measurement)."""

    wall_plane: np.ndarray           # three points of the deck plane in the base frame [m]
    wall_points: list                # control.tasks.Point of elbows, wrists, tools
    wall_d_min: float                # checked minimum above the deck [m]
    pairs: list                      # (a, b) self-collision point pairs
    pair_d_min: np.ndarray           # checked minimum of each pair [m]


class HarvestController:
    """Build the harvest's HQP for ``model`` and step it from a :class:`ControlInput`.

    Args:
        model: control.RobotModel.
        profile: harvest_sim.robot_profile.RobotProfile.
        harvest: the scenario's HarvestConfig (safety, controller sections, mode, alpha).
        control: the scenario's ControlConfig (rate, gains, QP solver).
        deck_height_m: the deck top in the base frame [m].
        crate_height_m: the crate's height [m].
    """

    def __init__(self, model, profile, harvest, control, deck_height_m: float,
                 crate_height_m: float) -> None:
        self.model, self.profile, self.cfg = model, profile, harvest
        self.dual = harvest.mode == "dual_arm"
        self.active_sides = SIDES if self.dual else ("right",)
        self.tcp = {s: model.tcp_frame(s) for s in SIDES}
        gains, safety, ctl = control.gains, harvest.safety, harvest.controller
        margin = safety.controller_margin_m
        wall_d_min = crate_height_m + safety.wall_clearance_above_box_m
        wall_points = [Point(f) for s in SIDES
                       for f in (model.elbow_frame(s), model.wrist_frame(s), model.tcp_frame(s))]
        plane = np.array([[0.0, 0.0, deck_height_m], [1.0, 0.0, deck_height_m],
                          [0.0, 1.0, deck_height_m]])
        wall = VirtualWall("deck_wall", plane.tolist(), wall_points, frame=profile.base_frame,
                           d_min=wall_d_min + margin, gain=gains.wall)
        # the seed's points (robots.md A.5: elbow, mid-forearm, wrist, tool) also see the
        # supporting forearm under the harvesting arm (no forearm capsules needed: measured
        # >= 0.166 m against a checked 0.10 m on dual-arm seeds 0-4); the palms need a pair
        pairs = seed_self_collision_pairs(model)
        tcps = set(self.tcp.values())
        pair_d_min = [
            safety.tool_pair_d_min_m if self.dual and {getattr(a, "frame", None),
                                                       getattr(b, "frame", None)} == tcps
            else DEFAULT_COLLISION_DMIN for a, b in pairs]
        if self.dual:
            # the seed's points miss the palms: measured in contact (dual seed 17) while the TCP
            # points stayed 0.11 m apart; one extra pair, palm centre to palm centre
            pairs.append(tuple(Point(model.flange_frame(s),
                                     profile.hands[s].palm_centre_in_flange_m) for s in SIDES))
            pair_d_min.append(safety.palm_pair_d_min_m)
        if safety.upper_arm_radius_m is not None:
            extra = upper_arm_pairs(model, safety.upper_arm_radius_m)
            if self.dual:
                # each palm against the other arm's upper arm: the seed's points and the
                # capsules' partners miss it (movo_harvest_coordinated seed 5: the left palm
                # pressed on the right upper arm through a joint-space move, 3,861 contact ticks)
                extra += [(Point(model.flange_frame(s), profile.hands[s].palm_centre_in_flange_m),
                           upper_arm_capsule(model, other, safety.upper_arm_radius_m))
                          for s, other in (("left", "right"), ("right", "left"))]
            pairs += extra
            pair_d_min += [DEFAULT_COLLISION_DMIN] * len(extra)
        pair_d_min = np.array(pair_d_min)
        self.geometry = SafetyGeometry(plane, wall_points, wall_d_min, pairs, pair_d_min)
        self_col = SelfCollision("self_collision", [(a, b, d + margin) for (a, b), d
                                                    in zip(pairs, pair_d_min)],
                                 gain=gains.self_collision)
        #: the torso and arm joints (the posture tasks, the acceleration level, the IK's space)
        self.joints = [n for n in model.zeta_names if n in model.q_names and not n.startswith("base_")]
        self.joint_idx = np.array([model.q_index(n) for n in self.joints])
        self.accel_idx = np.array([model.zeta_index(n) for n in self.joints])
        levels = [
            Level([JointPositionLimits(gain=gains.joint_limit, joints=self.joints,
                                       margin=self._limit_margins(model, ctl)),
                   JointVelocityLimits(scale=ctl.velocity_limit_scale),
                   DofSwitch(locked=("base",)), *self.extra_limit_tasks()], name="limits"),
            Level([wall, self_col], name="safety"),
            # the command of a joint changes by at most joint_acceleration_limit · dt per tick,
            # so no task can make it chatter between its velocity bounds
            Level([JointAccelerationLimits(names=self.joints, a_max=ctl.joint_acceleration_limit)],
                  name="smoothness"),
            Level([PoseTask("right_pose", self.tcp["right"], gain=gains.task),
                   Uncoordinated("uncoordinated", gain=gains.task),
                   Coordinated("coordinated", alpha=harvest.dual_arm.alpha, gain=gains.task),
                   Posture("ready", joints=self.joints, gain=gains.task)], name="operational"),
        ]
        if ctl.use_swivel:
            levels.append(Level([Swivel(f"swivel_{s}", s, psi=0.0, gain=gains.swivel)
                                 for s in SIDES], name="swivel"))
        levels.append(Level([Posture("rest", joints=self.joints, gain=ctl.rest_posture_gain)],
                            name="posture"))
        operational = next(k for k, lv in enumerate(levels) if lv.name == "operational")
        # the swivel and posture levels only choose among the motions the tasks above leave: a
        # tick on which DAQP misses one of them keeps the operational level's solution
        # (best effort, counted in the report) instead of a re-solve of the whole cascade
        self.hqp = HqpController(model, Hierarchy(levels), dt=control.dt,
                                 mu=control.qp_regularization if control.qp_regularization > 0
                                 else 1e-6, solver=control.qp_solver,
                                 fallback_solver=control.fallback_qp_solver,
                                 best_effort_from=operational + 1, band=ctl.hqp_band, native=True)
        self.hqp.track_active_rows = False  # the harvest never reads them
        self.best_effort_steps = 0
        self.fallback_steps = 0
        self.steps = 0
        #: level name -> steps sent to the robot whose ζ skipped that level (it failed)
        self.level_failures = dict.fromkeys(self.hqp.level_names, 0)
        self._targets = TargetCache()
        self._layout = self._layouts()
        self._zeros = [0.0] * len(self.joints)

    def _limit_margins(self, model, ctl) -> np.ndarray:
        """The joint-limit margin of each of ``self.joints`` [rad or m]: revolute joints
        ``joint_limit_margin``, prismatic ones (the lift) ``prismatic_limit_margin_m``."""
        return np.array([ctl.prismatic_limit_margin_m if model.urdf.joint(n).type == "prismatic"
                         else ctl.joint_limit_margin for n in self.joints])

    def extra_limit_tasks(self) -> list:
        """Tasks added to the top (limits) level; none here (a subclass's hook: the row's base
        command, harvest_sim/harvest/drive.py)."""
        return []

    # ---- inputs -----------------------------------------------------------------------------
    def swivel(self, side: str, q: np.ndarray) -> float:
        """Swivel angle ψ of one arm at ``q`` [rad] (seed §2.3.4)."""
        m = self.model
        pts = [m.frame_pose(f, q)[:3, 3] for f in (m.mount_frame(side), m.shoulder_frame(side),
                                                    m.elbow_frame(side), m.wrist_frame(side))]
        return float(swivel_angle(*pts))

    def holding_input(self, q: np.ndarray, q_ref: np.ndarray | None = None) -> ControlInput:
        """An input that holds the tools where they are at ``q`` (zero twist), the rest posture
        and the swivel angles at ``q_ref`` (default ``q``)."""
        q_ref = q if q_ref is None else q_ref
        poses = dict(zip(SIDES, self.model.frame_poses([self.tcp[s] for s in SIDES], q)))
        return ControlInput(poses=poses, twists={s: np.zeros(6) for s in SIDES},
                            rest_target=np.asarray(q_ref, float)[self.joint_idx].copy(),
                            swivel={s: self.swivel(s, q_ref) for s in SIDES},
                            zeta_prev=np.zeros(len(self.joints)))

    def params(self, u: ControlInput) -> dict[str, np.ndarray | float]:
        """Every parameter of the compiled problem for input ``u`` (by name; :meth:`step` writes
        the same numbers straight into the HQP's parameter vector, :meth:`_write_params`)."""
        joint_move = u.joint_target is not None
        single = not self.dual
        coordinated = self.dual and u.coordinated and not joint_move
        n = len(self.joints)
        out: dict[str, np.ndarray | float] = {
            "right_pose.enabled": 1.0 if single and not joint_move else 0.0,
            "uncoordinated.enabled": 1.0 if self.dual and not coordinated and not joint_move
            else 0.0,
            "coordinated.enabled": 1.0 if coordinated else 0.0,
            "ready.enabled": 1.0 if joint_move else 0.0,
            "rest.enabled": 1.0,
            # single arm: the left arm is kept still (seed §3.2.1), except in joint-space moves
            "dof_switch.lock_arm_left": 1.0 if single and not joint_move else 0.0,
            "ready.target": u.joint_target if joint_move else u.rest_target,
            "ready.velocity": u.joint_velocity if joint_move and u.joint_velocity is not None
            else np.zeros(n),
            "rest.target": u.rest_target,
            "rest.velocity": u.rest_velocity if u.rest_velocity is not None else np.zeros(n),
            "joint_acceleration_limits.previous": u.zeta_prev,
        }
        if self.cfg.controller.use_swivel:
            out.update({f"swivel_{s}.psi": float(u.swivel[s]) for s in SIDES})
        pose_r, pose_l = u.poses["right"], u.poses["left"]
        twist_r, twist_l = u.twists["right"], u.twists["left"]
        out.update({"right_pose.position": pose_r[:3, 3],
                    "right_pose.quaternion": matrix_to_quat(pose_r[:3, :3]),
                    "right_pose.twist": twist_r})
        if self.dual:
            out.update(coordinated_targets("coordinated", pose_l, pose_r, self.cfg.dual_arm.alpha,
                                           twist_l, twist_r))
            out.update(uncoordinated_targets("uncoordinated", pose_l, pose_r, twist_l, twist_r))
        out.update(u.extra)
        return out

    def _layouts(self) -> dict[bool, np.ndarray]:
        """Where :meth:`_write_params` writes, by whether it writes the coordinated task's
        targets: the indices in the HQP's parameter vector of the values it lists, in its
        order."""
        names = ["right_pose.enabled", "uncoordinated.enabled", "coordinated.enabled",
                 "ready.enabled", "rest.enabled", "dof_switch.lock_arm_left", "ready.target",
                 "ready.velocity", "rest.target", "rest.velocity",
                 "joint_acceleration_limits.previous"]
        if self.cfg.controller.use_swivel:
            names += [f"swivel_{s}.psi" for s in SIDES]
        names += ["right_pose.position", "right_pose.quaternion", "right_pose.twist"]
        if self.dual:
            names += ["coordinated.alpha"] + [f"uncoordinated.{s}_{f}" for s in SIDES
                                              for f in ("position", "quaternion", "twist")]
        coordinated = [f"coordinated.{f}" for f in ("abs_position", "abs_quaternion", "abs_twist",
                                                    "rel_position", "rel_quaternion",
                                                    "rel_twist")] if self.dual else []
        return {False: self.hqp.param_index(names),
                True: self.hqp.param_index(names + coordinated)}

    def _plain(self, u: ControlInput) -> bool:
        """Every array of ``u`` that :meth:`_write_params` lists is a float64 ndarray of its
        parameter's shape (anything else takes :meth:`params`, its conversions and errors)."""
        joints, pose, twist = (len(self.joints),), (4, 4), (6,)
        arrays = [(u.rest_target, joints), (u.zeta_prev, joints), (u.poses["right"], pose),
                  (u.twists["right"], twist)]
        if u.joint_target is not None:
            arrays.append((u.joint_target, joints))
            if u.joint_velocity is not None:
                arrays.append((u.joint_velocity, joints))
        if u.rest_velocity is not None:
            arrays.append((u.rest_velocity, joints))
        if self.dual:
            arrays += [(u.poses["left"], pose), (u.twists["left"], twist)]
        return all(type(a) is np.ndarray and a.dtype == _F64 and a.shape == shape
                   for a, shape in arrays)

    def _write_params(self, u: ControlInput) -> None:
        """:meth:`params` of ``u`` written into the HQP's stored parameters: the same numbers
        (bit for bit; tests/harvest_sim/test_controller_params.py), listed in Python floats
        and written by one indexed assignment, the pose targets' conversions only when a
        target changed since the last call (:class:`control.tasks.TargetCache`): a tick's
        numpy calls, each slow after the compiled step has filled the caches, down from ~60 to
        ~12.

        One difference: while the coordinated task is off, its targets (the absolute/relative
        frames, the costliest of the conversions) keep their last values. A task that is off
        contributes zero rows whatever its parameters hold (``Task.build`` gates them with
        ``if_else``), so the step is the same bit for bit; an ``extra`` that names a pose
        task's parameter (it might switch the task on) sets them all as :meth:`params` does. A
        non-finite target rotation is still refused while it is off: the tools' own
        quaternions, from the same rotations, are checked on every call."""
        if not self._plain(u):
            self.hqp.set_params(self.params(u))
            return
        joint_move = u.joint_target is not None
        single = not self.dual
        coordinated = self.dual and u.coordinated and not joint_move
        pos_r, quat_r = self._targets.pose("right", u.poses["right"])
        check_quaternion("right_pose.quaternion", quat_r)  # as set_params checks them
        rest = u.rest_target.tolist()
        values = [1.0 if single and not joint_move else 0.0,
                  1.0 if self.dual and not coordinated and not joint_move else 0.0,
                  1.0 if coordinated else 0.0,
                  1.0 if joint_move else 0.0,
                  1.0,
                  1.0 if single and not joint_move else 0.0]
        values += u.joint_target.tolist() if joint_move else rest
        values += u.joint_velocity.tolist() if joint_move and u.joint_velocity is not None \
            else self._zeros
        values += rest
        values += u.rest_velocity.tolist() if u.rest_velocity is not None else self._zeros
        values += u.zeta_prev.tolist()
        if self.cfg.controller.use_swivel:
            values += [float(u.swivel[s]) for s in SIDES]
        twist_r = u.twists["right"].tolist()
        values += pos_r
        values += quat_r
        values += twist_r
        with_coordinated = False
        if self.dual:
            pos_l, quat_l = self._targets.pose("left", u.poses["left"])
            check_quaternion("uncoordinated.left_quaternion", quat_l)
            twist_l = u.twists["left"].tolist()
            alpha = self.cfg.dual_arm.alpha
            values.append(alpha)
            values += pos_l
            values += quat_l
            values += twist_l
            values += pos_r
            values += quat_r
            values += twist_r
            with_coordinated = coordinated or (
                bool(u.extra) and any(k.startswith(_POSE_TASKS) for k in u.extra))
            if with_coordinated:
                p_a, quat_a, p_rel, quat_rel = self._targets.coordinated(
                    u.poses["left"], u.poses["right"], alpha)
                check_quaternion("coordinated.abs_quaternion", quat_a)
                check_quaternion("coordinated.rel_quaternion", quat_rel)
                # α t_l + (1 − α) t_r and t_r − t_l element by element, as numpy forms them
                values += p_a
                values += quat_a
                values += [alpha * a + (1 - alpha) * b for a, b in zip(twist_l, twist_r)]
                values += p_rel
                values += quat_rel
                values += [b - a for a, b in zip(twist_l, twist_r)]
        self.hqp.set_param_values(self._layout[with_coordinated], values)
        if u.extra:
            self.hqp.set_params(u.extra)

    # ---- stepping ---------------------------------------------------------------------------
    def step(self, q_d: np.ndarray, u: ControlInput) -> HqpResult:
        """One HQP step from the controller's state ``q_d`` with input ``u`` (no counting)."""
        self._write_params(u)
        return self.hqp.step(q_d)

    def count(self, result: HqpResult) -> None:
        """Count a step that is sent to the robot (best effort / fallback solves)."""
        self.steps += 1
        if result.failed_level is not None:
            self.level_failures[self.hqp.level_names[result.failed_level]] += 1
        if "best effort" in result.status:
            self.best_effort_steps += 1
        if "fallback" in result.status:
            self.fallback_steps += 1

    def next_input(self, u: ControlInput, result: HqpResult) -> None:
        """Carry the step's torso/arm command into ``u`` (the acceleration level's memory)."""
        u.zeta_prev = np.asarray(result.zeta)[self.accel_idx]

    # ---- for planning -----------------------------------------------------------------------
    def safety_margins(self, clearance_m: float):
        """``f(q) -> (margins, jacobian)``: the safety level's wall and self-collision distances
        minus their checked minima plus ``clearance_m`` [m] (IK constraints: a posture the HQP
        can hold without its safety level fighting it)."""
        g = self.geometry
        lower = np.r_[np.full(len(g.wall_points), g.wall_d_min), g.pair_d_min] + clearance_m
        names = ("deck_wall", "self_collision")

        def margins(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            values, jac = self.hqp.task_value_and_jacobian(names, q)
            return values - lower, jac

        return margins

    def self_collision_margins(self, q: np.ndarray) -> dict[str, float]:
        """Each self-collision pair's distance minus its checked minimum at ``q`` [m], by label."""
        values = np.asarray(self.hqp.task_values("self_collision", q), float).reshape(-1)
        g = self.geometry
        return {f"{a.label}|{b.label}": float(v - d)
                for (a, b), d, v in zip(g.pairs, g.pair_d_min, values)}

    def joint_time(self, q_a: np.ndarray, q_b: np.ndarray) -> float:
        """Time of the slowest torso/arm joint from ``q_a`` to ``q_b`` at its speed limit [s]."""
        idx = self.joint_idx
        return float(np.max(np.abs(q_b[idx] - q_a[idx]) / self.model.qdot_max[idx]))
