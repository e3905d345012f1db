"""Scenario sections ``harvest.safety``, ``harvest.controller``, ``harvest.ik``, ``harvest.motion``
and ``harvest.sensing``: the harvest's tunables (owner: harvest_sim/harvest/).

Every value here is the project's choice (the seed gives none of them); the defaults are the
values the harvesting scenarios were tuned with on seeds 0–49. Each field says what it trades.
"""

from __future__ import annotations

from pydantic import Field

from harvest_sim.config.base import StrictModel


class HarvestSafetyConfig(StrictModel):
    """Safety distances of the harvesting hierarchy (checked on the simulated robot)."""

    wall_clearance_above_box_m: float = Field(
        0.04, ge=0.0, le=0.5,
        description="The wall over the base deck keeps elbows, wrists and tools this far above the "
        "crate's height [m] (4 cm over the 0.16 m crate).")
    controller_margin_m: float = Field(
        0.01, ge=0.0, le=0.1,
        description="The HQP's wall and self-collision minima exceed the checked ones by this much "
        "[m]: the simulated arm lags the controller's state q_d by millimetres.")
    tool_pair_d_min_m: float = Field(
        0.16, gt=0.0, le=0.5,
        description="Dual arm: checked minimum distance between the two TCP points [m] (the "
        "grippers reach ~0.08 m round their TCPs; the seed's 0.10 m let the two tools touch).")
    palm_pair_d_min_m: float = Field(
        0.14, gt=0.0, le=0.5,
        description="Dual arm: checked minimum distance between the two palm centres [m] (the "
        "flange's 7 x 10 x 6 cm collision box, 4.5 cm along the flange axis: half-diagonal 6.8 "
        "cm; the TCP points alone let the palms touch in a joint-space recovery, dual seed 17).")
    head_clearance_m: float = Field(
        0.02, ge=0.0, le=0.2,
        description="A head view is taken only where every self-collision distance of the head "
        "stays this far above its minimum along the whole head motion [m]: the head moves outside "
        "the HQP, so its distances are checked on the robot's own model before it turns.")
    upper_arm_radius_m: float | None = Field(
        None, gt=0.0, le=0.2,
        description="Upper-arm capsules of this radius [m] (shoulder to elbow of each arm) "
        "against the other arm's mid-upper-arm, elbow, mid-forearm and wrist points and the own "
        "arm's tool point, checked at the seed's 0.10 m; null: the seed's points only. Needed "
        "where an elbow can fold across the chest onto the other shoulder, or a hand back onto "
        "its own shoulder, which none of the seed's points sees (MOVO single arm seeds 1 and 3: "
        "the right elbow and upper arm on the left upper arm; seed 8: the right fingers on the "
        "right shoulder in a joint-space move from the crate).")


class HarvestControllerConfig(StrictModel):
    """The harvesting HQP (hierarchy, band, gains of its lowest levels)."""

    hqp_band: float = Field(
        1e-7, ge=0.0, le=1e-3,
        description="Tolerance band of the HQP's frozen equality rows [task units/s] (with the "
        "library's 1e-9 DAQP called the posture level infeasible on 59 of 217 sampled dual-arm "
        "ticks; with 1e-7 on 22, for a ζ that moves by a median 2e-6).")
    rest_posture_gain: float = Field(
        1.0, ge=0.0, le=50.0,
        description="Gain of the lowest-priority posture task towards each segment's IK reference "
        "[1/s] (slow: it only steers the redundancy).")
    velocity_limit_scale: float = Field(
        0.95, gt=0.0, le=1.0,
        description="The HQP plans with this fraction of each joint's speed limit (the loaded "
        "velocity motors overshoot a command at the limit by a few per cent).")
    joint_acceleration_limit: float = Field(
        10.0, gt=0.0, le=1000.0,
        description="Largest change of a torso or arm joint's velocity command per second "
        "[rad/s², m/s²] (0.1 rad/s per 100 Hz tick, several times what the segments need).")
    joint_limit_margin: float = Field(
        0.03, ge=0.0, le=0.2,
        description="The HQP keeps every revolute torso and arm joint this far inside its URDF "
        "limits [rad] (project's choice: the cut bunch's weight backdrives the farming robot's "
        "3 N·m forearm roll, arm_*_5_joint, up to 0.02 rad from q_d: at 0.01 harvest_row seed "
        "211 read 0.010 rad past the limit for 34 ticks after a cut).")
    prismatic_limit_margin_m: float = Field(
        0.01, ge=0.0, le=0.2,
        description="The same for prismatic joints (the torso lift) [m]: less than the IK's "
        "lift margin (ik.lift_margin_m), so the lift reaches every posture the IK plans.")
    use_swivel: bool = Field(True, description="The swivel level (lowest task priority, seed §2.3).")
    solver_failure_ticks: int = Field(
        20, ge=1, le=10_000,
        description="Consecutive safe-stop ticks that abandon the current candidate [-].")


class HarvestIkConfig(StrictModel):
    """The collision-aware IK that gives each waypoint its reference posture (control.ik)."""

    clearance_m: float = Field(
        0.03, ge=0.0, le=0.3,
        description="Margin of a box-side reference posture above every wall and self-collision "
        "minimum [m].")
    approach_clearance_m: float = Field(
        0.02, ge=0.0, le=0.3,
        description="The same margin for the vine-side waypoints, where the tool works close to "
        "the head [m] (twice the controller's own margin).")
    approach_yaw_offsets_deg: tuple[float, ...] = Field(
        (0.0, 25.0, -25.0), min_length=1, max_length=12,
        description="Turns of the approach direction about the vertical solved for each "
        "candidate; the one closest in joint time to the current posture is used [deg].")
    release_yaw_offsets_deg: tuple[float, ...] = Field(
        (0.0, 45.0, -45.0, 90.0, -90.0, 135.0, -135.0, 180.0), min_length=1, max_length=16,
        description="Turns of the tool about the vertical over the crate; the one whose "
        "pre-release posture is closest to the ready pose is chosen once per episode [deg].")
    random_starts: int = Field(
        4, ge=0, le=64, description="Random IK starts for a box-side waypoint [-].")
    restarts: int = Field(2, ge=0, le=64, description="Random restarts inside one IK solve [-].")
    limit_margin_rad: float = Field(
        0.2, ge=0.0, le=1.0,
        description="Distance the reference postures keep from every revolute joint limit [rad].")
    lift_margin_m: float = Field(
        0.02, ge=0.0, le=0.2,
        description="Distance the reference postures keep from the torso lift's limits [m].")
    lift_held_alternative: bool = Field(
        True,
        description="Each crate-side posture (transport, pre-release, release) is also solved "
        "with the torso lift held where the previous waypoint's posture has it, and that one is "
        "used when it is nearer in joint time: the lift is the slowest joint (0.07 m/s on the "
        "farming robot), and the IK otherwise often moved it 0.1-0.17 m on the way to the crate "
        "(a 2-2.6 s joint-space transport; single-arm seed 0, its rightmost bunch).")
    approach_max_joint_time_s: float | None = Field(
        0.5, gt=0.0, le=10.0,
        description="When the grasp posture is farther than this in joint time from the "
        "pre-grasp posture [s], the pre-grasp is solved again with the torso lift where the "
        "grasp has it, and used when the approach is then shorter (project's choice: a 0.12 m "
        "approach takes about 0.5 s; near the arm's reach the grasp posture raised the lift "
        "0.12 m, 1.7 s at its 0.07 m/s, single-arm seeds 0, 1 and 6); null: never.")
    cache_max_joint_time_s: float = Field(
        1.5, gt=0.0, le=60.0,
        description="A cached box-side posture is reused only this close in joint time to the "
        "previous waypoint's posture [s], so the arm stays on its branch.")


class HarvestMotionConfig(StrictModel):
    """Transits, joint-space moves, stall handling and settling."""

    transit_stall_s: float = Field(
        1.0, gt=0.0, le=30.0,
        description="A transit waypoint not reached this long after its segment ends is finished "
        "in joint space; one the controller's rollout does not reach by then is made in joint "
        "space from the start [s].")
    recovery_speed_fraction: float = Field(
        0.8, gt=0.0, le=1.0,
        description="A joint-space recovery moves at up to this fraction of the speed limits.")
    carrying_recovery_speed_fraction: float | None = Field(
        None, gt=0.0, le=1.0,
        description="A joint-space recovery with a cut bunch in the hand moves at up to this "
        "fraction of the speed limits; null: recovery_speed_fraction. At 0.8 the MOVO's wrist "
        "roll (joint 7) turned a held bunch at 0.81 of its limit and the fingers let it go "
        "(movo_harvest_coordinated seeds 2, 3 and 8).")
    joint_space_from_here: bool = Field(
        True,
        description="A transit the controller's rollout does not reach is made in joint space "
        "to the nearer (in joint time) of its planned IK posture and one solved from where the "
        "arm is (as after a real stall); false: always the planned one.")
    predict_regulated_stalls: bool = Field(
        True,
        description="Dual arm: a transit while the supporting tool follows its wrist load is "
        "also rolled out (without that regulator, which moves the support by centimetres: "
        "harvest.dual_arm.support_travel_m) and made in joint space from the start when the "
        "rollout stalls; false: it is only ever finished in joint space after a real stall, "
        "which costs its segment and transit_stall_s first (dual-arm seeds 13 and 17: 2-2.5 s "
        "of a stalled Cartesian transport before a 2.7-3.4 s joint-space recovery).")
    pre_release_stall_accept_m: float | None = Field(
        None, gt=0.0, le=0.2,
        description="A pre-release (the bunch over the crate) that stalls with the harvesting "
        "tool within this distance of its pose [m] is left where the tool stopped and the "
        "descent to let go starts from there, instead of a joint-space recovery with the bunch "
        "in the hand (which can turn the whole arm); null: always the recovery. On "
        "movo_harvest_coordinated seed 1707 a 3.9 s recovery from 5 cm short swung a tool 0.31 m "
        "towards the row and lost the bunch; with 0.06 m that bunch went in (see "
        "harvest.dual_arm.support_drop_before_joint_moves for the 0-19 sweep: no scenario sets "
        "it).")
    release_from_above_on_stall: bool = Field(
        False,
        description="When the controller's rollout of the descent into the crate (the release "
        "waypoint) stalls, the bunch is let go from the pre-release pose, prerelease_height_m "
        "above the rim over the opening's centre, instead of after a joint-space motion to the "
        "release posture (which can be a reconfiguration of the whole arm: 3.6 s on single-arm "
        "seed 13); false: the joint-space motion.")
    hold_redundancy_at_stem: bool = Field(
        False,
        description="While the fingers close on a stem and the blade cuts it, the arm's "
        "redundancy is held where it is (the rest posture and swivel targets at the "
        "controller's state: no null-space motion); false: the posture blend of the grasp "
        "segment goes on. A wrist roll spinning in the null space at its speed limit when the "
        "pads met the stem was kicked past that limit (the 3 N m joint 7, 1.03x for 2 ticks: "
        "dual-arm seed 814).")
    joint_path_clearance_m: float | None = Field(
        None, ge=0.0, le=0.3,
        description="Joint-space moves planned on the robot's model (harvest_sim/harvest/"
        "joint_paths.py): the straight joint line is checked against the controller's wall and "
        "self-collision distances with this clearance above their minima [m]; one that passes "
        "below the minima themselves is made with the arms in sequence when that keeps them "
        "better. None: every joint-space move is one straight line.")
    max_tool_sweep_m: float | None = Field(
        None, ge=0.0, le=1.0,
        description="A joint-space move to a posture other than the ready pose whose straight "
        "joint line takes a tool more than this nearer the row (along the base's forward axis) "
        "than at both of its ends is made through the ready pose instead, when that keeps "
        "within it; a transit whose rollout stalls and for which neither does is made as its "
        "Cartesian segment first, then recovered in joint space from where it stops (the "
        "transport, a pass-through, is not recovered when that would sweep too) [m] (a "
        "straight line between two IK branches can swing the hand through the vine: "
        "movo_harvest_single_arm seeds 1 and 16, a post and a trunk struck). None: never "
        "checked.")
    pre_grasp_stall_abandon_m: float | None = Field(
        None, gt=0.0, le=1.0,
        description="A candidate whose pre-grasp transit the controller's rollout stops more "
        "than this short of [m] is given up before the robot moves (outcome timeout): the "
        "joint-space way there is a straight joint line from an unrelated posture, which for "
        "two arms working one above the other can cross them and leave them tangled in the "
        "safety level's sets for the candidates after it (movo_harvest_coordinated seed 0: a "
        "pre-grasp stalled 4 cm short, every later grasp and ready move timed out). None: "
        "every stalled pre-grasp is made in joint space.")
    ready_cartesian_first: bool = Field(
        False,
        description="Every move to the ready posture first takes the tools to their ready poses "
        "as a Cartesian transit (when the controller's rollout of it arrives), then finishes "
        "in joint space; false: one straight joint-space line. From a posture with the "
        "supporting tool under the harvesting one the joint line can bring the tools closer "
        "than their safety distance on the way, and the safety level then holds the move "
        "short of the ready pose until its timeout (movo_harvest_coordinated seed 0: ready "
        "moves of 15-21 s stuck at the tool pair's set).")
    recovery_timeout_s: float = Field(
        2.0, gt=0.0, le=60.0,
        description="A joint-space recovery gives up this long after its motion ends [s].")
    joint_accel_per_s: float = Field(
        2.0, gt=0.0, le=100.0,
        description="Acceleration of a trapezoidal joint motion: this many times each joint's "
        "speed limit per second (full speed in 0.5 s).")
    support_angle_limit_factor: float = Field(
        1.5, gt=0.0, le=10.0,
        description="Dual arm: the supporting tool's angular limits are the scenario's times this "
        "where it does not hold its pose relative to the right tool (pre-grasp, release).")
    back_off_m: float = Field(
        0.15, ge=0.0, le=0.5,
        description="After a failure at the vine the tools back off this far before the joint "
        "move to the ready pose [m] (clear of bunches hanging 0.17 m apart).")
    head_tolerance_rad: float = Field(
        0.01, gt=0.0, le=0.5, description="Head joint error that counts as arrived [rad].")
    ready_tolerance: float = Field(
        0.02, gt=0.0, le=0.5,
        description="Joint error that counts as arrived at the ready pose [rad or m].")
    settle_hold_s: float = Field(
        0.3, gt=0.0, le=10.0,
        description="A released bunch must stay below settle_speed_mps this long to rest [s].")
    release_steady_s: float = Field(
        0.2, gt=0.0, le=5.0,
        description="Over the crate the fingers open once the wrist load has been steady this "
        "long [s] (a swinging bunch, let go, flew over the crate's wall).")
    release_steady_timeout_s: float = Field(
        1.5, ge=0.0, le=10.0,
        description="The longest wait for a steady wrist load before the fingers open [s].")
    release_settle_s: float = Field(
        0.25, ge=0.0, le=10.0,
        description="Wait after a release before the arm moves on [s] (the bunch clears the "
        "fingers; whether it rests in the crate is judged at the end).")


class HarvestSensingConfig(StrictModel):
    """How the robot reads its own senses (finger gap, touch, wrist load) and its detections."""

    stem_gap_m: tuple[float, float] = Field(
        (0.0041, 0.012),
        description="Finger gap after closing, with touch on the pads, that means 'a stem is "
        "between the fingers' [m]: above the farming robot's closed, empty gap (0.004 m; closed "
        "on nothing the pads feel no touch) and below a cane (0.016 m); the scenario's "
        "peduncles are 0.007 m thick, and one pressed at the pads' edge reads down to 4.2 mm "
        "(project's choice).")
    min_touch_force_n: float = Field(
        0.5, ge=0.0, le=100.0,
        description="Least normal force on the finger pads that counts as touch [N].")
    finger_overtravel_m: float = Field(
        0.00075, ge=0.0, le=0.01,
        description="A finger farther than this past its closed stop (its encoder below 0) is "
        "on the stop, not on a stem [m]: with a stem's gap, the other finger pushes the stem "
        "against the vine onto it and nothing is pinched (project's choice: half of the "
        "1.5-1.8 mm the stops yield under the 20 N finger force; fingers pinching a stem "
        "read >= 0 mm, one pushed onto its stop by the other read -1.6 mm).")
    min_load_n: float = Field(
        1.0, ge=0.0, le=100.0,
        description="Least wrist load of a cut, held bunch [N] (the lightest bunch weighs ~3 N): "
        "below it after the cut the stem was not cut, in transport the bunch is lost.")
    steady_load_fraction: float = Field(
        0.1, gt=0.0, le=1.0,
        description="The wrist load is steady when it stays within this fraction of its mean "
        "[-] (a bunch swinging 0.2 rad changes it by ~4 %, one swinging 0.6 rad by ~35 %).")
    dedupe_radius_m: float = Field(
        0.04, gt=0.0, le=0.5,
        description="Two candidates whose estimates are this close are one [m].")
    max_range_m: float = Field(
        3.0, gt=0.1, le=20.0,
        description="A detection farther than this from the camera (or behind it) is refused "
        "[m] (the head camera's useful depth range).")
