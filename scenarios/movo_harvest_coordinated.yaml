# Seed §3.2.1 (Fig. 24): coordinated dual-arm harvesting with the MOVO and the Set-Based CLIK:
# absolute/relative waypoints (α = 0.5), the left tool kept below the right one by the bunch
# length, the right tool grasps and cuts, both go to a pre-release near the base with the
# relative pose held, then the left tool goes to a predefined pose while the right one releases
# (the same policy as harvest_dual_arm; perception, evaluation and report as every harvest).
# The vine row is lowered for the MOVO's reach and every
# number not named in the seed is the project's choice (labelled below).
schema: harvest-sim/scenario/1
name: movo_harvest_coordinated
description: >-
  MOVO, Set-Based CLIK, coordinated dual arm (seed §3.2.1, Fig. 24): absolute/relative
  waypoints, the left tool under the bunch, both to a pre-release near the base, then the left
  tool to a preset pose while the right releases; vine row lowered for the MOVO's reach.
robot: movo
seed: 0
world:
  # project's choice for the MOVO's reach (its shoulders are 0.75-1.22 m high, the Jaco arm
  # reaches 0.88 m): a lower pergola at 1.55-1.65 m (above the head, 1.53 m at the highest lift;
  # the canes and wires are solid), a 1.2 m wide canopy (its edge 0.3 m ahead of the base) and
  # the bunches 0.18-0.26 m below it, so the cut points are 1.25-1.45 m high, 0.2-0.4 m above
  # the right shoulder at the ready lift
  row: {length_m: 4.0, canopy_height_m: [1.55, 1.65], canopy_width_m: 1.2, post_spacing_m: 2.5,
        vine_spacing_m: 1.0}
  bunches:
    # project's choice: 4-5 bunches per section (the seed's MOVO experiments harvest one; a
    # shorter section keeps the numpy CLIK's episodes short)
    count: [4, 5]
    # project's choice: the cooperative mode works where both arms reach: 1.0 m centred
    # between the shoulders (as harvest_dual_arm)
    span_m: 1.0
    centre_offset_m: 0.0
    min_spacing_m: 0.17
    lateral_offset_m: [-0.24, -0.12]
    drop_m: [0.18, 0.26]
    peduncle_length_m: [0.035, 0.055]
    length_m: [0.15, 0.22]
    width_m: [0.09, 0.13]
    berry_radius_m: [0.0085, 0.011]
    berries: [70, 110]
    mass_kg: [0.3, 1.0]
    varieties: [white, red, black]
  leaves: {canopy_density_per_m2: 28.0, near_bunch: [0, 1], size_m: [0.10, 0.17]}
  # project's choice: the MOVO has no tray; the seed's experiment "simulates the presence of a
  # box" near the base: a 30 x 40 x 16 cm crate at deck height just ahead of the base, 0.12 m
  # right of its middle, where the right tool holds the bunch over it and the left one stays
  # beneath it (IK-checked with the safety constraints, control.ik). In the base's middle the
  # left elbow of the release posture (left tool parked) hung 0.74 m high over the crate's left
  # half and bunches let go there fell on it and off the crate (seeds 0 and 1, 3 of 13 bunches
  # of seeds 0-2); 0.12 m to the right it is 0.4 m left of the crate
  box: {size_m: [0.30, 0.40, 0.16], wall_m: 0.008, offset_m: [0.58, -0.12]}
  lighting: {azimuth_deg: [-180, 180], elevation_deg: [35, 80], ambient: [0.55, 0.70],
             diffuse: [0.35, 0.55]}
  depth_noise: {enabled: true, sigma_z2_per_m: 0.001, quantization_m: 0.001}
  # project's choice: 1.12 m from the trunk line (the cut points 0.88-1.00 m ahead of the base
  # origin). Measured with the controller's own rollouts (no physics) of every waypoint of a
  # candidate from the ready pose: at 0.90 m (the value before) 1 of 5 test points went through
  # (the pre-grasps stalled against the lift's upper limit, the right elbow's limit and the
  # arms' mutual sets, and their joint-space recoveries swept the arms through the vine and each
  # other); at 1.06 m 12 of 20 points (0.5 m left to 0.5 m right, 1.25-1.45 m high), the near
  # high ones (0.83 m ahead, 1.38 m) 4 cm short; at 1.12 m those went through. IK plans of a
  # 54-point grid (0.6 m left to 0.6 m right, 1.25-1.45 m high, 0.12-0.24 m before the trunks):
  # 30 at 0.90 m, 43 at 1.12 m (every point 0.45 m left to 0.45 m right but one)
  placement: {distance_from_row_m: 1.12, along_row_m: 0.0}
camera:
  width: 640
  height: 480
  vertical_fov_deg: 58.0
  near_m: 0.1
  far_m: 6.0
  renderer: tiny
  # five views: a bunch hidden behind a near leaf from one pan angle is often seen from the next
  scan: {views: 5, span_m: 1.4, target_height_m: 1.40}
# control and harvest sections: the harvest engineer (project's choices; units and sources in
# harvest_sim/config/control.py and harvest_sim/config/harvest.py).
# the Set-Based CLIK (seed §2.2, §3.2.1): set-based joint limits > set-based deck wall and
# self-collision > the tool task(s) > the rest posture; thresholds: project's choices
control:
  rate_hz: 100.0
  physics_substeps: 1
  # 500 solver iterations at 100 Hz physics: near the Jaco's coaxial joints 1 and 3 fewer let a
  # joint run past its limit (measured on movo_harvest_single_arm)
  solver_iterations: 500
  intermediate_gain: 5.0
  controller: clik
  # the wall and self-collision sets are held 3 cm above their minima: the simulated arm lags
  # the controller's state by up to 2.5 cm at the elbow in fast joint-space moves (measured)
  # the arm joints are held 0.40 rad inside their URDF limits: beyond |q6| = 2.45 rad the Jaco's
  # hand touches its forearm in PyBullet (measured); joints 2 and 4 keep the same margin
  clik: {joint_limit_safety_margin_rad: 0.40, joint_limit_activation_margin_rad: 0.05,
         lift_safety_margin_m: 0.03, lift_activation_margin_m: 0.02,
         wall_safety_margin_m: 0.03, wall_activation_margin_m: 0.03, set_gain: 5.0}
  damping: {epsilon: 0.05, lambda_max: 0.05}
harvest:
  mode: dual_arm
  # project's choice: the ready pose is a coordinated posture over the front of the deck, the
  # right tool 0.58 m ahead of the base on its centre line, 1.07 m high, pointing at the row, the
  # left one 0.28 m under it (a planned pre-release posture 8 cm lower, IK with the wall and
  # self-collision distances 9 cm above their minima, out of the CLIK's 7 cm band, and the arm
  # joints 0.5 rad inside their limits; head 1.39 m, below the canes; the arms below the head
  # camera's view of the bunches). The ready pose before, the right tool low ahead of the base
  # and the left arm out to its side, left every first pre-grasp 1-1.2 m away: its Cartesian
  # rollout stalled on all 10 test points at 1.12 m and the joint-space moves swept the arms
  # through the vine (seed 1: trunk and post contacts up to 1.8 kN, 2,420 self-collision ticks)
  ready_pose: {torso_lift_joint: 0.372,
               arm_left_1_joint: -0.985, arm_left_2_joint: -1.501, arm_left_3_joint: -0.511,
               arm_left_4_joint: -1.268, arm_left_5_joint: -2.018, arm_left_6_joint: -2.093,
               arm_left_7_joint: 0.461,
               arm_right_1_joint: -0.046, arm_right_2_joint: -1.258, arm_right_3_joint: 0.232,
               arm_right_4_joint: -2.240, arm_right_5_joint: -0.046, arm_right_6_joint: 0.587,
               arm_right_7_joint: 0.258}
  pregrasp_distance_m: 0.12
  retreat_m: 0.04
  # project's choice: the bunch 0.25 m above the rim at pre-release (0.18 m before: IK plans for
  # 30 of 54 grid points at 0.90 m, 37 at 0.25 m, the crate side the one that failed)
  prerelease_height_m: 0.25
  # the supporting tool goes all the way to its park pose (0.30 m to the left) before the right
  # tool descends 0.21 m to let go (project's choice: it left during the descent after its 6 cm
  # drop, the bunch came down on it and it carried the bunch off the crate, seed 0)
  dual_arm: {alpha: 0.5, support_extra_m: 0.03, support_offset_m: 0.0,
             left_park_offset: [0.0, 0.30, 0.0], park_before_release: true}
  release_height_m: 0.04
  thresholds: {position_m: 0.01, orientation: 0.03, grasp_position_m: 0.005}
  # the upper-arm capsules against the other arm's points (as movo_harvest_single_arm); in the
  # dual arm each palm against the other upper arm too (seeds 5, 9 and 14: a palm pressed on it)
  safety: {upper_arm_radius_m: 0.04}
  # project's choice: the tool turns at up to 1.2 rad/s (at 0.7 rad/s the 2-3 rad turns from the
  # ready pose and between the vine and the crate were the slowest segments, 4-5 s each)
  limits: {v_max_position: 0.6, a_max_position: 1.2, v_max_angle: 1.2, a_max_angle: 2.4}
  gripper: {open_m: 0.03, actuation_s: 0.35}
  # a refined cut point more than 3 cm from the scan estimate is another object, not a better
  # estimate (the scan localizes to a few mm)
  # the second scan 4 cm higher (project's choice: the lift at 0.412 m, below its activation
  # band from 0.42 m; head 1.43 m, below the canes)
  # a candidate given up before the robot moved is tried once more from the ready pose
  # (project's choice: seeds 0-4, 15 of 23 bunches in the crate against 12 without, no
  # violation; the 0-19 sweep of 640aca5 without it: 49 of 93)
  recovery: {grasp_retries: 1, look_again: 1, refine_radius_m: 0.03, rescan_lift_m: 0.04,
             retry_stalled_from_ready: true}
  # the IK's reference postures outside the CLIK's hold bands (they are held 0.04 m above the
  # safety minima, the lift 0.03 m and the arm joints 0.40 rad inside their limits).
  # Transits (project's choices, as movo_harvest_single_arm: a stalled descent into the crate
  # lets go from the pre-release pose; a joint-space move that swings a tool more than 5 cm
  # towards the row goes through the ready pose or is made Cartesian first). Measured on seeds
  # 0-4: a pre-grasp whose controller rollout stopped 2-24 cm short, made in joint space (or
  # Cartesian first, then in joint space from 4 cm short), crossed the arms and every later
  # grasp and ready move of the episode timed out; given up before the robot moves (more than
  # 2 cm short, after the other approach turns) the episodes ran clean. The ready moves go
  # Cartesian first (a straight joint line brought the tools inside their pair set and stopped
  # there for 15-36 s). Joint-space moves stay one straight line each (planned with the arms in
  # sequence, motion.joint_path_clearance_m: 0.05, seeds 0-2 harvested the same 7 of 13 with
  # rescan and ready moves as long, 12-22 s: not used)
  # A joint-space recovery with the bunch in the hand at 0.4 of the speed limits (project's
  # choice: at 0.8 the wrist roll turned it at 0.81 of its limit and the fingers let it go,
  # seeds 2, 3 and 8 of the 0-19 sweep)
  motion: {release_from_above_on_stall: true, hold_redundancy_at_stem: true, max_tool_sweep_m: 0.05,
           ready_cartesian_first: true, pre_grasp_stall_abandon_m: 0.02,
           carrying_recovery_speed_fraction: 0.4}
  ik: {clearance_m: 0.05, approach_clearance_m: 0.05, lift_margin_m: 0.05, limit_margin_rad: 0.45}
  timeouts: {segment_s: 8.0, bunch_s: 60.0, episode_s: 900.0, settle_s: 3.0}
  video: {fps: 30, width: 960, height: 540, inset_width: 320}
