"""Scenario section ``validation``: one of the seed's validation cases (owner: validation).

Five cases reproduce the simulations of the seed's §3.1 (CANOPIES D5.1, Figs. 10–22). The seed
lost most of their numbers; every default here is the project's own choice unless the description
names the seed, and the suggested values come from ``shared/reference/seed-scenarios.md``.
Positions are in metres, angles in radians (``*_deg`` fields in degrees), durations in seconds.
The bounds of the fields are the project's choices (generous ranges round the seed's cases).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from harvest_sim.config.base import StrictModel, real, vector
from harvest_sim.config.harvest import JOINT_VALUE_MAX

#: An offset or a point near the robot [m] (each coordinate within ±3 m).
Vec3 = vector(3, -3.0, 3.0)
#: Roll, pitch, yaw [rad].
Rpy = vector(3, -2.0 * math.pi, 2.0 * math.pi)
#: A joint value by URDF name [rad or m].
JointValues = dict[str, real(-JOINT_VALUE_MAX, JOINT_VALUE_MAX)]
#: A phase [rad] (project's choice: ±100 rad is any phase).
PHASE_MAX_RAD = 100.0


class CheckTolerances(StrictModel):
    """Pass thresholds of the checks measured on the simulated robot (project's choices)."""

    position_error_m: float = Field(
        1e-3, gt=0.0, le=1.0,
        description="Final position error below which a pose task has converged [m].",
    )
    orientation_error: float = Field(
        1e-3, gt=0.0, le=1.0,
        description="Final orientation error ‖vec(Q_d ⊗ Q⁻¹)‖ (≈ half the angle) below which a "
        "pose "
        "task has converged [-].",
    )
    swivel_error_rad: float = Field(
        1e-3, gt=0.0, le=math.pi, description="Final swivel-angle error [rad]."
    )
    final_window_s: float = Field(
        0.5, gt=0.0, le=600.0,
        description="Convergence is judged on the largest error over this last window [s]."
    )
    joint_limit_rad: float = Field(
        0.0, ge=0.0, le=1.0,
        description="How far a measured joint may pass its URDF limit [rad or m] (0: not at all).",
    )
    velocity_ratio: float = Field(
        1.01, gt=0.0, le=10.0,
        description="Largest allowed |q̇|/q̇_max measured on the simulated joints [-]: the limit "
        "plus 1 % for the physics engine (project's choice). The commanded q̇_ref is clipped to "
        "the limit; the overshoot is PyBullet's iterative motor solver, which stops short of "
        "convergence. With the loop's solver iterations (harvest_sim.sim.robot.LOOP_SOLVER) the "
        "stretched-arm test measures 1.0026 at 400 Hz physics (the validation scenarios) and "
        "1.0048 at 200 Hz (the harvest scenarios).",
    )
    distance_m: float = Field(
        2e-3, ge=0.0, le=1.0,
        description="How far a measured wall or self-collision distance may fall below its minimum "
        "[m]: the intermediate controller tracks q_d with a small lag (project's choice).",
    )


class CaseBase(StrictModel):
    """Fields shared by every validation case."""

    duration_s: float = Field(10.0, gt=0.0, le=600.0, description="Simulated duration [s].")
    short_duration_s: float = Field(
        3.0, gt=0.0, le=600.0, description="Duration with `validate --short` (CI) [s]."
    )
    base_pose: tuple[real(-50.0, 50.0), real(-50.0, 50.0), real(-2 * math.pi, 2 * math.pi)] = Field(
        (0.0, 0.0, 0.0), description="Initial base pose (x [m], y [m], yaw [rad]) in the world."
    )
    start_joints: JointValues = Field(
        default_factory=dict,
        description="Start joint values that replace the robot's home pose [rad or m], by URDF "
        "name.",
    )
    controller_limit_margin_rad: float = Field(
        0.01, ge=0.0, le=0.2,
        description="HQP joint limits sit this far inside the URDF limits [rad or m], so the "
        "simulated joints, which lag q_d slightly, stay inside the URDF limits (project's choice).",
    )
    tolerances: CheckTolerances = Field(
        default_factory=CheckTolerances, description="Pass thresholds."
    )


class MovoTrayClikCase(CaseBase):
    """Seed §3.1.1 (Figs. 10–11): MOVO carries a tray with both hands, Set-Based CLIK.

    Hierarchy: (1) joint limits of joints 2, 4, 6 of both arms as set-based tasks, (2) six virtual
    walls forming a box around each arm base frame (set-based), (3) the coordinated task.
    """

    case: Literal["movo_tray_clik"] = Field("movo_tray_clik", description="Which validation case this is.")
    alpha: float = Field(
        0.5, ge=0.0, le=1.0,
        description="Weight of the left EE in the absolute frame [-] (seed: value lost, 0.5 "
        "assumed).",
    )
    tray_length_m: float = Field(0.40, gt=0.0, le=1.0, description="Tray length [m] (seed: 40 cm).")
    target_offset_m: Vec3 = Field(
        (-0.3, 0.0, 0.0),
        description="Absolute-frame target minus start, in the initial base frame [m] (project's "
        "choice: 0.3 m behind).",
    )
    target_rotation_axis: Literal["x", "y", "z"] = Field(
        "z", description="World axis of the target rotation (seed: axis lost; project's choice z)."
    )
    target_rotation_deg: float = Field(
        -90.0, ge=-180.0, le=180.0,
        description="Target rotation of the absolute frame [deg] (seed)."
    )
    ramp_s: float = Field(
        0.0, ge=0.0, le=600.0,
        description="0: constant target as in the seed; > 0: smooth (quintic) ramp to it over "
        "ramp_s [s].",
    )
    limit_joints: list[int] = Field(
        [2, 4, 6], description="Arm joints (1..7) with set-based limit tasks (seed: 2, 4, 6)."
    )
    joint_limit_safety_margin_rad: float = Field(
        0.10, ge=0.0, le=1.0,
        description="Safety threshold inside each URDF joint limit, where an active set-based "
        "task holds the joint [rad] (project's choice).",
    )
    joint_limit_activation_margin_rad: float = Field(
        0.05, gt=0.0, le=1.0,
        description="Activation threshold beyond the safety threshold (further inside) [rad] "
        "(project's choice).",
    )
    box_lower_m: Vec3 = Field(
        (-0.25, -0.05, -0.60),
        description="Lower corner of the virtual box in the RIGHT arm's base (mount) frame [m]; "
        "the "
        "left arm's box is its mirror image (mount x negated) (project's choice).",
    )
    box_upper_m: Vec3 = Field(
        (0.20, 0.40, -0.25),
        description="Upper corner of the virtual box in the right arm's mount frame [m] (project's "
        "choice).",
    )
    wall_safety_margin_m: float = Field(
        0.02, ge=0.0, le=1.0, description="Safety threshold inside each wall of the box [m]."
    )
    wall_activation_margin_m: float = Field(
        0.02, gt=0.0, le=1.0, description="Activation threshold beyond the safety threshold [m]."
    )
    wall_points: list[Literal["tcp", "wrist", "elbow"]] = Field(
        ["tcp"], description="Arm points kept inside the box (project's choice: the end-effector)."
    )
    start_solve_s: float = Field(
        3.0, ge=0.0, le=60.0,
        description="Before t = 0, the start pose is solved kinematically from home so the hands "
        "hold the tray (relative distance = tray_length_m, orientations kept) [s of integration].",
    )
    set_gain: float = Field(
        5.0, gt=0.0, le=1000.0,
        description="K_s pulling an active set task to its safety threshold [1/s].",
    )

    @field_validator("limit_joints")
    @classmethod
    def _joints_1_to_7(cls, value: list[int]) -> list[int]:
        bad = [j for j in value if j < 1 or j > 7]
        if bad:
            raise ValueError(f"arm joint numbers {bad} out of range; allowed: 1..7")
        return value


class SafetyTasksHqpCase(CaseBase):
    """Seed §3.1.2.1 (Figs. 12–17): HQP safety tasks against a sinusoid that pushes past limits.

    Hierarchy: (1) joint position + velocity limits, (2) a horizontal wall fixed to the base at
    ``wall_height_m`` for the elbows, wrists and end-effectors, (3) self-collision pairs,
    (4) q̇_i(t) = A sin(2π f t + φ_i) on every arm joint.
    """

    case: Literal["safety_tasks_hqp"] = Field("safety_tasks_hqp", description="Which validation case this is.")
    wall_height_m: float = Field(
        0.0, ge=-2.0, le=3.0,
        description="Height of the horizontal wall above base_link [m] (seed: at base height). "
        "On farming_robot the home elbows, wrists and tools are 0.54–0.74 m above base_link, so "
        "0.5 m is feasible; on a TIAGo-height base lower the plane (seed-scenarios.md warning).",
    )
    wall_d_min_m: float = Field(
        0.5, gt=0.0, le=3.0, description="Minimum wall distance [m] (seed: 0.5 m)."
    )
    wall_points: list[Literal["elbow", "wrist", "tcp", "flange"]] = Field(
        ["elbow", "wrist", "tcp"],
        description="Arm points kept above the wall (seed: elbow, wrist, EE)."
    )
    self_collision_d_min_m: float = Field(
        0.10, gt=0.0, le=1.0, description="Minimum self-collision distance [m] (project's choice)."
    )
    sinusoid_amplitude_rad_s: float = Field(
        0.3, ge=0.0, le=10.0, description="Amplitude A of the test velocity [rad/s] (project's choice)."
    )
    sinusoid_frequency_hz: float = Field(
        0.1, gt=0.0, le=100.0, description="Frequency f of the test velocity [Hz] (project's choice)."
    )
    sinusoid_phase_rad: float = Field(
        math.pi / 2, ge=-PHASE_MAX_RAD, le=PHASE_MAX_RAD,
        description="Phase φ_1 of joint 1 [rad]: π/2 centres the motion on the start.",
    )
    sinusoid_phase_step_rad: float = Field(
        0.0, ge=-PHASE_MAX_RAD, le=PHASE_MAX_RAD,
        description="φ_i = φ_1 + (i − 1)·step for arm joint i [rad] (project's choice).",
    )
    sinusoid_scale: dict[str, real(-10.0, 10.0)] = Field(
        default_factory=dict,
        description="Per-joint factors on A, by URDF joint name [-] (default 1; project's choice).",
    )


class PoseOffsets(StrictModel):
    """A pose offset: p_d = p_0 + delta_p (world), R_d = R_0 R_rpy(rpy) (RPY about the current "
    "axes)."""

    delta_p_m: Vec3 = Field((0.0, 0.0, 0.0), description="Position offset in the world frame [m].")
    rpy_rad: Rpy = Field((0.0, 0.0, 0.0), description="Roll, pitch, yaw of R_rpy [rad].")


class TrajectoryPhase(StrictModel):
    """A second phase after the step: the targets move from the step's target along a smooth
    (quintic, rest-to-rest) path to a second target, with the path's twist fed forward.

    The seed's §3.1.2.2 says the tasks "track the desired trajectory"; its targets are steps.
    This phase adds a moving target (issue 16): the error must stay bounded while the target
    moves and go to zero at its end. Every number is the project's choice.
    """

    start_s: float = Field(
        3.0, gt=0.0,
        description="When the targets start to move [s]; the step has converged by then (judged "
        "over the `tolerances.final_window_s` before it) (project's choice).",
    )
    duration_s: float = Field(
        2.5, gt=0.0, description="Duration of the quintic motion [s] (project's choice)."
    )
    position_error_bound_m: float = Field(
        2e-3, gt=0.0,
        description="Largest position error allowed while the targets move [m] (project's "
        "choice; without the feed-forward twist the lag would be about peak speed / task gain).",
    )
    orientation_error_bound: float = Field(
        2e-3, gt=0.0,
        description="Largest orientation error ‖vec(Q_d ⊗ Q⁻¹)‖ allowed while the targets move "
        "[-] (project's choice). The coordinated case's absolute orientation reaches about 1.3e-3 "
        "while the relative frame turns: its Jacobian α J_l + (1 − α) J_r is the first-order rate "
        "of the absolute frame, and the task gain corrects the rest (the controller's own state "
        "shows the same error).",
    )

    @property
    def end_s(self) -> float:
        """When the targets stop [s]."""
        return self.start_s + self.duration_s


class UncoordinatedTrajectory(TrajectoryPhase):
    """The uncoordinated case's moving targets: each end-effector from its step target by a
    further offset (position in the world, RPY about the current axes)."""

    left: PoseOffsets = Field(
        default_factory=lambda: PoseOffsets(delta_p_m=(0.0, 0.08, -0.08), rpy_rad=(0.0, 0.2, 0.0)),
        description="Left EE motion (project's choice).",
    )
    right: PoseOffsets = Field(
        default_factory=lambda: PoseOffsets(delta_p_m=(0.0, -0.08, 0.08), rpy_rad=(0.2, 0.0, 0.0)),
        description="Right EE motion (project's choice).",
    )


class CoordinatedTrajectory(TrajectoryPhase):
    """The coordinated case's moving targets: the absolute position and the relative pose move
    from their step targets by further offsets; the absolute orientation stays held."""

    delta_p_abs_m: Vec3 = Field(
        (0.0, 0.08, -0.08), description="Absolute position motion, world [m] (project's choice)."
    )
    relative: PoseOffsets = Field(
        default_factory=lambda: PoseOffsets(delta_p_m=(0.0, 0.05, 0.0), rpy_rad=(0.2, 0.0, 0.0)),
        description="Relative motion (p_rel in the world; RPY about the relative frame's axes) "
        "(project's choice).",
    )


class _TrackingCase(CaseBase):
    """A pose case with an optional trajectory phase: its timeline must fit the run."""

    ramp_s: float = Field(
        0.0, ge=0.0, description="0: constant target (seed); > 0: quintic ramp over ramp_s [s]."
    )

    @model_validator(mode="after")
    def _trajectory_fits(self):
        traj = getattr(self, "trajectory", None)
        if traj is None:
            return self
        window = self.tolerances.final_window_s
        if self.ramp_s + window > traj.start_s:
            raise ValueError(
                f"trajectory.start_s {traj.start_s:g} s leaves no {window:g} s window after the "
                f"step's ramp ({self.ramp_s:g} s); allowed: start_s >= ramp_s + "
                "tolerances.final_window_s")
        for name in ("duration_s", "short_duration_s"):
            if getattr(self, name) < traj.end_s + window - 1e-9:
                raise ValueError(
                    f"{name} {getattr(self, name):g} s ends before the trajectory and its final "
                    f"window ({traj.end_s + window:g} s); allowed: {name} >= trajectory.start_s "
                    "+ trajectory.duration_s + tolerances.final_window_s")
        return self


class UncoordinatedMotionCase(_TrackingCase):
    """Seed §3.1.2.2 (Figs. 18–19): each end-effector to its own offset pose, HQP; optionally a
    second phase tracking a moving target."""

    case: Literal["uncoordinated_motion"] = Field("uncoordinated_motion", description="Which validation case this is.")
    left: PoseOffsets = Field(
        default_factory=lambda: PoseOffsets(delta_p_m=(0.1, 0.0, 0.1), rpy_rad=(0.3, 0.0, 0.0)),
        description="Left EE offset (project's choice: 0.1 m, 0.3 rad).",
    )
    right: PoseOffsets = Field(
        default_factory=lambda: PoseOffsets(delta_p_m=(0.1, 0.0, -0.1), rpy_rad=(0.0, -0.3, 0.0)),
        description="Right EE offset (project's choice: 0.1 m, 0.3 rad).",
    )
    trajectory: UncoordinatedTrajectory | None = Field(
        None, description="A second phase with moving targets after the step (null: step only)."
    )


class CoordinatedMotionCase(_TrackingCase):
    """Seed §3.1.2.2 (Figs. 20–21): absolute/relative motion with α = 0.5, HQP; optionally a
    second phase tracking a moving target."""

    case: Literal["coordinated_motion"] = Field("coordinated_motion", description="Which validation case this is.")
    alpha: float = Field(0.5, ge=0.0, le=1.0, description="Absolute-frame weight [-] (seed: 0.5).")
    delta_p_abs_m: Vec3 = Field(
        (0.1, 0.0, 0.1), description="Absolute position offset, world [m] (project's choice)."
    )
    relative: PoseOffsets = Field(
        default_factory=lambda: PoseOffsets(delta_p_m=(0.0, 0.1, 0.0), rpy_rad=(0.0, 0.0, 0.3)),
        description="Relative offset (p_rel = p_r − p_l in the world; R_rel = R_lᵀ R_r).",
    )
    trajectory: CoordinatedTrajectory | None = Field(
        None, description="A second phase with moving targets after the step (null: step only)."
    )


class SwivelAngleCase(CaseBase):
    """Seed §3.1.2.3 (Figs. 22–23): EE poses held, both swivel angles follow a smooth reference."""

    case: Literal["swivel_angle"] = Field("swivel_angle", description="Which validation case this is.")
    delta_psi_left_rad: float = Field(
        -0.5, ge=-1.5, le=1.5, description="ψ_d(end) − ψ(0), left arm [rad] (project's choice)."
    )
    delta_psi_right_rad: float = Field(
        0.5, ge=-1.5, le=1.5, description="ψ_d(end) − ψ(0), right arm [rad] (project's choice)."
    )
    ramp_s: float = Field(
        5.0, gt=0.0, le=600.0,
        description="Duration of the quintic ψ_d(t) profile [s] (project's choice).",
    )
    max_ee_rotation_drift: float = Field(
        2e-3, gt=0.0, le=1.0,
        description="Largest allowed end-effector quaternion error during the run [-] (project's "
        "choice).",
    )
    max_ee_drift_m: float = Field(
        2e-3, gt=0.0, le=1.0,
        description="Largest allowed end-effector displacement during the run [m] (project's "
        "choice).",
    )


ValidationConfig = Annotated[
    MovoTrayClikCase | SafetyTasksHqpCase | UncoordinatedMotionCase | CoordinatedMotionCase
    | SwivelAngleCase,
    Field(discriminator="case"),
]
"""The ``validation:`` section: one case, chosen by its ``case`` field."""
