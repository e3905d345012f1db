# Seed §3.2.1 (Fig. 25): single-arm harvesting with the MOVO and the Set-Based CLIK. The right
# arm is active, the left one kept still; the same perception, policy, evaluation and report as
# every harvest (harvest_single_arm). The vine row is lowered for the MOVO's reach and every
# number not named in the seed is the project's choice (labelled below).
schema: harvest-sim/scenario/1
name: movo_harvest_single_arm
description: >-
  MOVO, Set-Based CLIK, single arm (seed §3.2.1, Fig. 25): the right arm harvests (pre-grasp,
  grasp and cut, pre-release over the crate, release), the left arm is kept still; head-camera
  scan and detection in a vine row lowered for the MOVO's reach.
robot: movo
seed: 0
world:
  # project's choice for the MOVO's reach (its shoulders are 0.75-1.22 m high, the Jaco arm
  # reaches 0.88 m): a lower pergola at 1.55-1.65 m (above the head, 1.53 m at the highest lift;
  # the canes and wires are solid), a 1.2 m wide canopy and
  # the bunches 0.18-0.26 m below it, so the cut points are 1.25-1.45 m high, 0.2-0.4 m above
  # the right shoulder at the ready lift (the canopy's edge 0.46 m ahead of the base)
  row: {length_m: 4.0, canopy_height_m: [1.55, 1.65], canopy_width_m: 1.2, post_spacing_m: 2.5,
        vine_spacing_m: 1.0}
  bunches:
    # project's choice: 4-5 bunches per section (the seed's MOVO experiments harvest one; a
    # shorter section keeps the numpy CLIK's episodes short)
    count: [4, 5]
    # project's choice: the section is 0.8 m long, centred 0.15 m to the robot's right, in front
    # of the harvesting right arm (0.25 m left to 0.55 m right of the base). On main 1.3 m from
    # 0.5 m left, where the right elbow folded across the chest onto the left upper arm; at 1.1 m
    # (0.35 m left to 0.75 m right) the grasps 0.70-0.74 m right of the base stopped 1.3-1.8 cm
    # short with the lift at its upper set (seeds 4, 6, 7, 9) and one 0.34 m left of it, with
    # both upper-arm pairs active, 0.41 m short (seed 9)
    span_m: 0.8
    centre_offset_m: 0.15
    min_spacing_m: 0.17
    # 0.12-0.24 m in front of the trunk line, as the farming robots' (tried 0.10-0.20 m: a cut
    # point 0.107 m before it put a finger on a post, seed 1: 5 cm posts, fingers 2 cm past the
    # TCP)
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
  # box" near the base: a 30 x 40 x 16 cm crate at deck height just ahead of the base, in front
  # of the right shoulder (IK-checked with the safety constraints, control.ik)
  box: {size_m: [0.30, 0.40, 0.16], wall_m: 0.008, offset_m: [0.56, -0.15]}
  lighting: {azimuth_deg: [-180, 180], elevation_deg: [35, 80], ambient: [0.55, 0.70],
             diffuse: [0.35, 0.55]}
  depth_noise: {enabled: true, sigma_z2_per_m: 0.001, quantization_m: 0.001}
  # project's choice: 1.06 m from the trunk line puts the cut points 0.82-0.94 m ahead of the
  # base origin (0.54-0.66 m ahead of the shoulders): at 0.66-0.78 m (0.90 m from the row, on
  # main) the pre-grasp 0.12 m nearer folds the arm in front of the head, and 8 of 18 bunches of
  # seeds 0-3 had no collision-free IK (residual 5-10 cm); a grid of collision-aware plans
  # (heights 1.15-1.52 m, 0.35 m left to 0.75 m right of the base) reached every point 0.80-0.98
  # m ahead but one (0.78 m ahead, 0.2 m right, 1.25-1.35 m high: 4-5 cm short)
  placement: {distance_from_row_m: 1.06, along_row_m: 0.0}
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
  # project's choice: 500 solver iterations. Every joint-velocity violation of the MOVO runs on
  # main and on this branch (single arm seeds 2, 6, 8, 9; coordinated seed 0) came with the
  # moving arm's joint 2 within 0.08 rad of 0, where joints 1 and 3 are coaxial: there the
  # default 60 iterations leave the motor rows unconverged and a joint runs away from its command
  # (seed 6's recorded commands replayed open loop: joint 1 at 1.17 x its limit; 0.67 with 300
  # iterations, 0.58 at 300 Hz); near it (joint 2 at 0.15 rad) joint 1 stalls against a
  # 0.07 rad/s command, which left two grasps 8-9 mm short (seeds 4, 9: in 0.3 s it moves
  # -0.001 rad of the commanded 0.021; 0.018 with 300 iterations, 0.021 with 500; -0.001 at
  # 300 Hz)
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
  mode: single_arm
  # project's choice: the right arm as the MOVO's home with joint 4 0.46 rad inside its limit and
  # joint 2 at -1.75 rad, 0.49 rad inside it, outside the CLIK's 0.40-0.45 rad joint-limit band
  # (the home's -1.80 rad is in it; tool ahead of the base, pointing at the row, 0.86 m high,
  # head 1.36 m); the left arm out to its side (elbow 0.4 m left of the base, tool at
  # (0.21, 0.64, 1.14) m, clear of the right arm's paths: IK with the safety distances 6 cm above
  # their minima, then joint 6 opened to -1.5 rad, where the hand no longer touches the forearm
  # in PyBullet, and joint 2 to -1.80 rad; locked in this mode); the lift at 0.30 m. Measured,
  # seeds 0-19: at 0.36 m (the right elbow 0.08 m above its wall minimum, out of the wall task's
  # band) 78 of 94 bunches in the crate, seeds 4, 8, 9 and 10 losing bunches (8-10 with the
  # right upper arm wedged between torso and left arm), 5/5 each at 0.30 m; at 0.30 m with joint 2 at
  # -1.75 rad 92 of 94 (two never detected), no violation, cycle median 9.1 s. The known cost:
  # at 0.30 m the right elbow is 0.016 m above its wall minimum, inside the wall task's 0.07 m
  # band, so the ready moves end at their timeout (the wall active on 97 % of their ticks,
  # 21.6-34.1 s of ready moves an episode). An IK-raised right elbow (0.08 m above, same tool
  # pose: ready moves 2-5 s) slowed the cycles (per-seed medians up to 15.1 s, seeds 0-9) and
  # seed 5 broke self-collision limits (7,846 violation ticks): not taken
  ready_pose: {torso_lift_joint: 0.30,
               arm_left_1_joint: -2.398, arm_left_2_joint: -1.80, arm_left_3_joint: 0.971,
               arm_left_4_joint: -2.132, arm_left_5_joint: -1.171, arm_left_6_joint: -1.5,
               arm_left_7_joint: 0.572,
               arm_right_1_joint: -1.017, arm_right_2_joint: -1.75, arm_right_3_joint: 0.135,
               arm_right_4_joint: -2.35, arm_right_5_joint: 0.245, arm_right_6_joint: -0.522,
               arm_right_7_joint: -0.701}
  pregrasp_distance_m: 0.12
  retreat_m: 0.04
  prerelease_height_m: 0.12
  release_height_m: 0.04
  thresholds: {position_m: 0.01, orientation: 0.03, grasp_position_m: 0.005}
  # project's choice: capsules round the upper arms (the links' cylinders are 3.6-3.8 cm in
  # radius): the seed's points miss an elbow or upper arm folded across the chest onto the other
  # shoulder, or a hand folded back onto its own shoulder (single arm seeds 1 and 3 on main: the
  # right elbow and upper arm in contact with the left upper arm, arm_left_2_link, while every
  # seed pair kept its minimum; seed 8: the right fingers on arm_right_1/2_link in a joint-space
  # move from the crate)
  safety: {upper_arm_radius_m: 0.04}
  # project's choice: the tool turns at up to 1.2 rad/s (at 0.7 rad/s the 2-3 rad turns from the
  # ready pose and between the vine and the crate were the slowest segments, 4-5 s each)
  limits: {v_max_position: 0.6, a_max_position: 1.2, v_max_angle: 1.2, a_max_angle: 2.4}
  gripper: {open_m: 0.03, actuation_s: 0.35}
  # a refined cut point more than 3 cm from the scan estimate is another object, not a better
  # estimate (the scan localizes to a few mm)
  # the second scan 6 cm higher (project's choice, as movo_harvest_coordinated: 10 cm lower put
  # the right elbow in the wall task's band; at 0.36 m it is 0.076 m above its minimum, out of
  # the band, head 1.42 m, below the canes)
  recovery: {grasp_retries: 1, look_again: 1, refine_radius_m: 0.03, rescan_lift_m: 0.06}
  # a stalled descent into the crate lets the bunch go from the pre-release pose (as
  # harvest_single_arm), and a joint-space move whose straight joint line swings the hand more
  # than 5 cm nearer the row than both its ends goes through the ready pose, or a stalled
  # transit is made Cartesian first (project's choices: on main seed 16's joint-space descent
  # from the pre-release to the release posture swept the hand 0.62 m towards the row, through
  # the trunk line, and the blade struck a trunk; seed 1's joint-space transport from the vine
  # 0.20 m (0.19 m through the ready pose), a finger on a post, the bunch lost; made Cartesian,
  # then on to the pre-release from where it stalled, seed 1 harvested 5/5 with no vine contact)
  motion: {release_from_above_on_stall: true, max_tool_sweep_m: 0.05}
  # the IK's reference postures outside the CLIK's hold bands (they are held 0.04 m above the
  # safety minima, the lift 0.03 m and the arm joints 0.40 rad inside their limits)
  ik: {clearance_m: 0.05, approach_clearance_m: 0.05, lift_margin_m: 0.05, limit_margin_rad: 0.45}
  timeouts: {segment_s: 8.0, bunch_s: 60.0, episode_s: 900.0, settle_s: 3.0}
  video: {fps: 30, width: 960, height: 540, inset_width: 320}
