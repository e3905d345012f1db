"""Scenario section ``harvest``: the harvesting plan (owner: harvest loop).

The seed (CANOPIES D5.1 §3.2.1–3.2.2) fixes only the structure of a harvesting motion: waypoints
pre-grasp → grasp (cut + grasp) → pre-release → release joined by trapezoidal velocity profiles, a
waypoint counting as reached when the error falls below a threshold, the right arm active in the
single-arm mode, the left tool kept below the right one by the bunch length in the cooperative mode,
and the left arm going to a preset pose while the right one releases. Every number below is
therefore **the project's own choice** unless its description names a source, and so are the
bounds of every field.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from harvest_sim.config.base import StrictModel, real, vector
from harvest_sim.config.harvest_tuning import (
    HarvestControllerConfig,
    HarvestIkConfig,
    HarvestMotionConfig,
    HarvestSafetyConfig,
    HarvestSensingConfig,
)
from harvest_sim.config.row import RowPlanConfig

#: Project's choice: Ruckig limits of the position DoFs (x, y, z) [m/s], [m/s²]: about a third of the
#: TIAGo arm's Cartesian speed, fast enough for the 5-11 s per-fruit cycles of dual-arm harvesters
#: (shared/reference/simulation-and-perception.md §3).
DEFAULT_V_MAX_POSITION = 0.4
DEFAULT_A_MAX_POSITION = 1.0
#: Project's choice: Ruckig limits of the rotation-angle DoF [rad/s], [rad/s²].
DEFAULT_V_MAX_ANGLE = 0.6
DEFAULT_A_MAX_ANGLE = 1.2


#: Largest magnitude of a joint value in a scenario [rad or m] (project's choice: every joint
#: range of the shipped robots lies within it; the base's planar joints are not set this way).
JOINT_VALUE_MAX = 10.0

#: Project's choice: ready pose of farming_robot (torso lift, and the right arm with the tool at
#: (0.45, −0.25, 1.35) m in the base frame at lift 0.25 m, pointing along the base x axis; IK on
#: the RobotModel with the largest joint-limit margin among random starts).
DEFAULT_READY_POSE = {
    "torso_lift_joint": 0.25, "torso_yaw_joint": 0.0,
    "arm_right_1_joint": -0.033, "arm_right_2_joint": -0.414, "arm_right_3_joint": 0.754,
    "arm_right_4_joint": 1.933, "arm_right_5_joint": -1.845, "arm_right_6_joint": 0.872,
    "arm_right_7_joint": -1.868,
    # the left arm out to its side, elbow at shoulder height and forearm up (elbow, wrist and tool
    # >= 0.5 m above the deck at lift 0.25 m, so the deck wall stays clear over the whole lift
    # range, self-collision margins >= 5 cm, out of the head camera's view; found by sampling
    # the RobotModel for the largest joint-limit margin, 0.58 rad)
    "arm_left_1_joint": -0.58, "arm_left_2_joint": 0.042, "arm_left_3_joint": 0.706,
    "arm_left_4_joint": 1.686, "arm_left_5_joint": 1.511, "arm_left_6_joint": -0.207,
    "arm_left_7_joint": 1.402,
}


class TrajectoryLimits(StrictModel):
    """Ruckig limits per DoF: 3 position DoFs and 1 rotation angle (trapezoid: no jerk limit)."""

    v_max_position: float = Field(
        DEFAULT_V_MAX_POSITION, gt=0.0, le=2.0,
        description="Cruise speed of the x, y, z DoFs [m/s] (project's choice).",
    )
    a_max_position: float = Field(
        DEFAULT_A_MAX_POSITION, gt=0.0, le=10.0,
        description="Acceleration of the x, y, z DoFs [m/s²] (project's choice).",
    )
    v_max_angle: float = Field(
        DEFAULT_V_MAX_ANGLE, gt=0.0, le=5.0,
        description="Cruise speed of the rotation-angle DoF [rad/s] (project's choice).",
    )
    a_max_angle: float = Field(
        DEFAULT_A_MAX_ANGLE, gt=0.0, le=20.0,
        description="Acceleration of the rotation-angle DoF [rad/s²] (project's choice).",
    )
    carry_acceleration_factor: float = Field(
        1.0, gt=0.0, le=1.0,
        description="Both accelerations are scaled by this while the hand carries a cut bunch "
        "(lift, transport, lowering into the crate) [-]: a hanging bunch swings with the "
        "tool's acceleration, and a swinging bunch slips or lands beside the crate "
        "(project's choice).",
    )
    transit_speed_factor: float = Field(
        1.0, ge=1.0, le=3.0,
        description="Both cruise speeds (linear and angular) are scaled by this in the "
        "empty-hand transits: every tool's move to the pre-grasp, and the supporting tool's "
        "move to its park pose while the other releases [-] (the approach, cut, carry and "
        "release keep the scenario's speeds; project's choice).",
    )
    approach_speed_mps: float | None = Field(
        None, gt=0.0, le=2.0,
        description="Cruise speed of the tool on the grasp approach, the last segment from the "
        "pre-grasp to the stem with the fingers open [m/s]; null: the cruise speed "
        "v_max_position. A pad that meets the stem strikes a near-immovable body (a stem pushed "
        "near its hanging point), and the impact backdrives the 3 N m forearm roll: row seed "
        "301 struck at 0.34 m/s and that joint ran at 1.58x its speed limit for a tick; the "
        "same strike capped at 0.20 / 0.18 / 0.15 / 0.12 m/s gave 0.80 / 1.15 / 0.37 / 0.16x "
        "(project's choice where set).",
    )


class ThresholdConfig(StrictModel):
    """Waypoint switching (seed §3.2.2: "a threshold for the errors below which the waypoint is
    considered reached"; the values are the project's choices)."""

    position_m: float = Field(
        0.01, gt=0.0, le=0.2, description="ε_P on ‖e_P‖ [m] (project's choice)."
    )
    orientation: float = Field(
        0.03, gt=0.0, le=0.5,
        description="ε_O on ‖e_O‖, the vector part of the quaternion error [-] (≈ half the angle "
        "in rad; project's choice).",
    )
    transit_position_m: float = Field(
        0.04, gt=0.0, le=0.3,
        description="Looser ε_P for the pre-grasp staging point and the waypoints after the grasp "
        "(post-grasp, transport, pre-release, release), where the held bunch loads the arm [m] "
        "(project's choice).",
    )
    transit_orientation: float = Field(
        0.06, gt=0.0, le=0.5, description="Looser ε_O for the same waypoints [-] (project's choice)."
    )
    grasp_position_m: float = Field(
        0.005, gt=0.0, le=0.1,
        description="Tighter ε_P for the grasp waypoint, where the fingers must land on the "
        "peduncle [m] (project's choice).",
    )


class ReachConfig(StrictModel):
    """The reachability test of the planner (project's choices)."""

    reach_fraction: float = Field(
        1.0, gt=0.1, le=1.0,
        description="Usable fraction of the arm's full reach (shoulder → elbow → wrist → TCP link "
        "lengths) for the coarse workspace-sphere test [-]; the waypoints that pass it are then "
        "checked by inverse kinematics inside the joint limits (control.ik), which decides "
        "(project's choice).",
    )
    min_shoulder_distance_m: float = Field(
        0.25, ge=0.0, le=2.0,
        description="Targets closer than this to the shoulder are refused (the arm cannot fold "
        "onto itself with the tool) [m] (project's choice).",
    )
    height_margin_m: float = Field(
        0.6, ge=0.0, le=3.0,
        description="How far the target may lie below the lowest / above the highest shoulder "
        "height that the torso lift reaches [m] (project's choice).",
    )
    min_forward_m: float = Field(
        0.15, ge=-1.0, le=2.0,
        description="Smallest forward distance of the target in front of the torso axis, along the "
        "reach direction [m] (project's choice; targets behind it are 'behind the robot').",
    )


class DualArmConfig(StrictModel):
    """Cooperative harvesting (seed §3.2.1, Fig. 24; §3.2.2, Fig. 32)."""

    alpha: float = Field(
        0.5, ge=0.0, le=1.0,
        description="Weight α of the absolute frame p_a = α p_l + (1 − α) p_r [-] (seed §3.1.2.2 "
        "uses α = 0.5).",
    )
    support_extra_m: float = Field(
        0.03, ge=0.0, le=0.3,
        description="The left tool sits below the right by the bunch length plus this [m] "
        "(project's choice).",
    )
    support_offset_m: float = Field(
        0.0, ge=-0.2, le=0.2,
        description="Horizontal offset of the left (support) tool along the approach direction "
        "[m] (project's choice).",
    )
    support_share: float = Field(
        0.2, ge=0.0, le=0.9,
        description="While the tools carry a cut bunch together, the supporting tool's height "
        "follows its wrist load towards this share of the load of both hands [-] (an "
        "admittance: the bunch's stiff berries make the share depend on the height to the "
        "millimetre; project's choice).",
    )
    support_admittance_m_per_ns: float = Field(
        0.0005, ge=0.0, le=0.1,
        description="Once it has felt the bunch, rate of the supporting tool's height per newton "
        "of load error [m/(N·s)] (project's choice: 10 N of error moves it 5 mm/s; the berries "
        "are stiff, ~4000 N/m, and a faster one pushed bunches out of the pinch).",
    )
    support_travel_m: tuple[float, float] = Field(
        (-0.05, 0.15),
        description="How far the support's height may move from its plan, down and up [m] (the "
        "plan puts it a planned hang length plus support_extra_m under the right tool, below "
        "the bunch: it rises until it feels the bunch).",
    )
    support_approach_mps: float = Field(
        0.02, ge=0.0, le=0.5,
        description="Rate at which the supporting tool rises while its wrist feels nothing [m/s] "
        "(project's choice).",
    )
    support_max_weight_share: float | None = Field(
        None, gt=0.0, le=10.0,
        description="A force cap on the supporting tool: while its wrist load exceeds this "
        "multiple of the bunch's weight (the harvesting wrist's load just after the cut), its "
        "height drops at support_retreat_mps instead of following the admittance [-] (null: no "
        "cap). The admittance is slow on purpose (support_admittance_m_per_ns), so a bunch "
        "swinging onto the support in a fast transport is squeezed between the tools: dual-arm "
        "seed 963 pushed a 7.3 N bunch with 17.8 N into the right hand, and the right wrist ran "
        "4 % over its speed limit for 0.1 s.",
    )
    support_retreat_mps: float = Field(
        0.2, ge=0.0, le=0.5,
        description="Rate at which the supporting tool's height drops while its wrist load is "
        "above the cap of support_max_weight_share [m/s] (project's choice: on dual-arm seed 963 "
        "0.05 m/s still left the wrist at 1.03x its limit for 4 ticks, 0.2 m/s none).",
    )
    support_drop_m: float = Field(
        0.06, ge=0.0, le=0.3,
        description="Over the crate the supporting tool first drops this far straight down, "
        "away from the bunch, before it leaves for its park pose [m] (leaving sideways from "
        "under the bunch it dragged it out of the pinch; project's choice).",
    )
    support_drop_before_joint_moves: bool = Field(
        False,
        description="With a cut bunch in the hand, before a joint-space move (which holds no "
        "relative pose between the tools) the supporting tool drops support_drop_m straight "
        "down from under the bunch and the move's goal is solved with it that much lower. "
        "On movo_harvest_coordinated seeds 1700 and 1702 the supporting tool of a joint-space "
        "move pushed the bunch out of the pinch and this kept it in; over seeds 0-19 (with "
        "harvest.motion.pre_release_stall_accept_m: 0.06) it harvested 1 bunch fewer and one "
        "episode went 12 % over a speed limit, so no scenario sets it.",
    )
    park_before_release: bool = Field(
        False,
        description="Over the crate the supporting tool goes all the way to its park pose "
        "(after support_drop_m) before the harvesting tool descends to let go; false: it "
        "leaves while the harvesting tool descends. A descent longer than support_drop_m "
        "lowers the bunch onto a supporting tool still under it, and the tool leaving for its "
        "park pose carries the bunch off the crate (movo_harvest_coordinated seed 0, a 0.21 m "
        "descent after a 0.06 m drop; project's choice).",
    )
    left_park_offset: vector(3, -1.5, 1.5) = Field(
        (0.0, 0.35, 0.0),
        description="Where the left TCP goes while the right releases, from its pre-release "
        "position, in the base frame [m] (project's choice: 0.35 m to the robot's left).",
    )


class RecoveryConfig(StrictModel):
    """What the episode does when something goes wrong (project's choices)."""

    grasp_retries: int = Field(1, ge=0, le=5, description="Retries after a missed grasp [-].")
    look_again: int = Field(
        1, ge=0, le=5, description="Extra scans when a detection disappears [-]."
    )
    refine_radius_m: float = Field(
        0.08, gt=0.0, le=0.5,
        description="A detection from the pre-grasp look refines the bunch's estimate when it is "
        "this close to it [m].",
    )
    rescan_lift_m: float | None = Field(
        -0.15, ge=-0.5, le=0.5,
        description="After the candidates of the scan, scan again with the torso lift moved by "
        "this much from the ready pose [m] and harvest what is new: from another height the "
        "camera sees bunches that leaves hid, and the harvested bunches no longer hide others "
        "(project's choice: 15 cm lower, looking up under the leaves); null: one scan only.",
    )
    new_estimate_retries: int = Field(
        0, ge=0, le=5,
        description="A later scan's detection near a candidate that failed before its blade "
        "closed (its bunch still hangs), but farther than retry_radius_m from every estimate "
        "it was tried at, is a new candidate, at most this many times there [-] (a first "
        "estimate 3-4 cm off misses; a later view often sees the stem within 2 mm); 0: a "
        "detection near any earlier candidate is that bunch again.",
    )
    retry_stalled_from_ready: bool = Field(
        False,
        description="After the candidates of a scan, each one given up before the robot moved "
        "(its pre-grasp rollout stopped short, motion.pre_grasp_stall_abandon_m) is tried once "
        "more from the ready posture (project's choice where set: from the release posture of "
        "the bunch before, the arms' start differs from the ready one the plans are solved "
        "from).",
    )
    retry_radius_m: float = Field(
        0.01, gt=0.0, le=0.1,
        description="A detection this close to an estimate that failed is that estimate again "
        "[m] (the scan localizes to a few mm; project's choice).",
    )


class TimeoutConfig(StrictModel):
    """Simulated-time limits (project's choices)."""

    segment_s: float = Field(
        8.0, gt=0.0, le=600.0,
        description="Longest time on one waypoint after its trajectory ends [s].",
    )
    bunch_s: float = Field(
        60.0, gt=0.0, le=3600.0, description="Longest time spent on one bunch [s]."
    )
    episode_s: float = Field(
        900.0, gt=0.0, le=86_400.0,
        description="Longest episode [s] of simulated time (at most a day).",
    )
    settle_s: float = Field(
        3.0, gt=0.0, le=600.0, description="Longest wait for a released bunch to come to rest [s]."
    )


class GripperConfig(StrictModel):
    """Finger commands (project's choices; fingers are prismatic, 0 = closed)."""

    open_m: float = Field(0.04, gt=0.0, le=0.2, description="Open finger position [m].")
    actuation_s: float = Field(
        0.5, gt=0.0, le=5.0, description="Time to close or open the fingers [s]."
    )
    force_n: float = Field(
        20.0, gt=0.0, le=200.0,
        description="Force limit of each finger's motor while closing [N]: the fingers stop on "
        "what is between them (project's choice, a small electric gripper's grip).",
    )


class VideoView(StrictModel):
    """A named camera of ``harvest-sim render --camera NAME`` (project's choices as defaults)."""

    distance_m: float = Field(3.0, gt=0.2, le=30.0, description="Distance from the target [m].")
    yaw_deg: float = Field(
        0.0, ge=-360.0, le=360.0,
        description="Camera yaw [deg]: with relative_to_robot, relative to the robot heading "
        "(0: from behind the robot); otherwise PyBullet's camera yaw in the world.",
    )
    pitch_deg: float = Field(-25.0, ge=-89.0, le=89.0, description="Pitch [deg].")
    target_m: vector(3, -1e3, 1e3) | None = Field(
        None, description="Fixed target point in the world [m]; null: follow the active tool "
        "like the overview camera.",
    )
    relative_to_robot: bool = Field(True, description="Yaw taken relative to the robot heading.")


class VideoConfig(StrictModel):
    """Offscreen video of the run (project's choices)."""

    fps: int = Field(30, ge=1, le=120, description="Frames per second of simulated time [1/s].")
    width: int = Field(960, ge=160, le=3840, description="Frame width [px].")
    height: int = Field(540, ge=120, le=2160, description="Frame height [px].")
    inset_width: int = Field(
        320, ge=0, le=1920, description="Width of the head-camera inset [px] (0 = no inset)."
    )
    distance_m: float = Field(2.2, gt=0.2, le=20.0, description="Overview camera distance [m].")
    yaw_deg: float = Field(
        -40.0, ge=-360.0, le=360.0,
        description="Overview camera yaw relative to the robot heading [deg] (0: from behind; "
        "project's choice -40: from behind the robot's right shoulder, so the right arm is seen "
        "against the vine and the crate beside it; from the vine side the canopy hides the robot).",
    )
    pitch_deg: float = Field(-25.0, ge=-89.0, le=89.0, description="Overview camera pitch [deg].")
    follow_gain: float = Field(
        2.0, gt=0.0, le=100.0,
        description="First-order rate at which the overview camera follows the active tool [1/s].",
    )
    quality: int = Field(7, ge=1, le=10, description="imageio-ffmpeg quality, 10 = best [-].")
    views: dict[str, VideoView] = Field(
        default_factory=dict,
        description="Named cameras for `harvest-sim render RUN --camera NAME` (besides overview, "
        "head and orbit).",
    )


class HarvestConfig(StrictModel):
    """The harvesting plan: mode, waypoint distances, thresholds, limits, recovery, video."""

    mode: Literal["single_arm", "dual_arm"] = Field(
        "single_arm",
        description="single_arm: the right arm harvests, the left holds still (seed §3.2.1/3.2.2); "
        "dual_arm: the cooperative motion (seed §3.2.1, Fig. 32).",
    )
    pregrasp_distance_m: float = Field(
        0.12, gt=0.02, le=0.5,
        description="Pre-grasp TCP position: this far from the peduncle, back along the approach "
        "direction [m] (seed: 'a predefined distance'; value is the project's choice).",
    )
    retreat_m: float = Field(
        0.04, ge=0.0, le=0.3,
        description="After the cut, lift the bunch this far up before leaving the vine [m] "
        "(project's choice).",
    )
    prerelease_height_m: float = Field(
        0.12, gt=0.0, le=1.0,
        description="At pre-release the bottom of the hanging bunch is this far above the box's "
        "top rim [m] (seed: 'a certain distance from the box'; value is the project's choice).",
    )
    release_height_m: float = Field(
        0.03, ge=0.0, le=0.5,
        description="At release the bottom of the hanging bunch is this far above the box's top "
        "rim, so it drops in without touching a wall [m] (project's choice: the arm keeps its "
        "reach; lowering the bunch to the floor would need the arm folded under the shoulder).",
    )
    approach_tilt_deg: float | None = Field(
        None, ge=-60.0, le=60.0,
        description="Upward tilt of the approach direction from the horizontal [deg]; null = the "
        "elevation of the shoulder → peduncle line, clamped to ±max_approach_tilt_deg "
        "(project's choice: the fingers still close horizontally across the hanging peduncle).",
    )
    max_approach_tilt_deg: float = Field(
        40.0, ge=0.0, le=60.0, description="Clamp of the automatic approach tilt [deg]."
    )
    hang_margin_m: float = Field(
        0.03, ge=0.0, le=0.2,
        description="Stem below the cut point added to the bunch length when planning where the "
        "bunch hangs under the tool [m] (project's choice).",
    )
    default_bunch_length_m: float = Field(
        0.22, gt=0.02, le=0.6,
        description="Bunch length used when perception gives none, and the least length planned "
        "with (a partly hidden bunch looks shorter) [m] (project's choice: the longest bunch of "
        "the default world).",
    )
    settle_speed_mps: float = Field(
        0.02, gt=0.0, le=1.0,
        description="A released bunch is at rest below this speed [m/s] (project's choice).",
    )
    look_time_s: float = Field(
        0.3, ge=0.0, le=5.0, description="Head settling time before each view is taken [s]."
    )
    ready_pose: dict[str, real(-JOINT_VALUE_MAX, JOINT_VALUE_MAX)] = Field(
        default_factory=lambda: dict(DEFAULT_READY_POSE),
        description="Joint values of the ready pose [rad or m]: the torso and arms go there in "
        "joint space at the start and after every bunch; joints not named keep their start "
        "value (project's choice: the right tool 0.45 m ahead of the base, 1.35 m high, "
        "pointing at the row, elbow out, found by IK with the largest joint-limit margin). "
        "Each name must be a movable joint of the robot; values within ±10.",
    )
    thresholds: ThresholdConfig = Field(default_factory=ThresholdConfig)
    limits: TrajectoryLimits = Field(default_factory=TrajectoryLimits)
    reach: ReachConfig = Field(default_factory=ReachConfig)
    dual_arm: DualArmConfig = Field(default_factory=DualArmConfig)
    recovery: RecoveryConfig = Field(default_factory=RecoveryConfig)
    timeouts: TimeoutConfig = Field(default_factory=TimeoutConfig)
    gripper: GripperConfig = Field(default_factory=GripperConfig)
    video: VideoConfig = Field(default_factory=VideoConfig)
    row: RowPlanConfig | None = Field(
        None, description="A whole row: drive along it, stop at stations chosen from the "
        "detections, harvest each; crate capacity; a worker (harvest_sim/config/row.py; null: one "
        "station, the base locked).")
    safety: HarvestSafetyConfig = Field(default_factory=HarvestSafetyConfig)
    controller: HarvestControllerConfig = Field(default_factory=HarvestControllerConfig)
    ik: HarvestIkConfig = Field(default_factory=HarvestIkConfig)
    motion: HarvestMotionConfig = Field(default_factory=HarvestMotionConfig)
    sensing: HarvestSensingConfig = Field(default_factory=HarvestSensingConfig)

    @model_validator(mode="after")
    def _consistent(self) -> HarvestConfig:
        if self.video.inset_width >= self.video.width:
            raise ValueError(
                f"video.inset_width {self.video.inset_width} must be below video.width "
                f"{self.video.width}; allowed: 0 ≤ inset_width < width"
            )
        return self

