# Seed §3.2.2 (Fig. 26, left): the TIAGo++-based farming robot (assets/robots/tiago_farming: the
# farming robot's base, torso lift and TIAGo++ arms, no torso yaw) harvesting with the HQP in the
# small-scale vineyard of the seed's lab field. Same perception, policy, evaluation and report as
# harvest_single_arm; the row geometry and every number not named in the seed are the project's
# choices (labelled below).
schema: harvest-sim/scenario/1
name: harvest_tiago_single_arm
description: >-
  TIAGo++-based farming robot (no torso yaw) in a row of the small-scale vineyard of the seed's lab
  field (UNICLAM, planted 2021); head-camera scan, detection and a single-arm harvest with the HQP.
robot: tiago_farming
seed: 0
world:
  # project's choice: the canopy at 1.70-1.80 m (the seed field's tendone height, and above the
  # head at the highest torso lift: the canes and wires are solid) with the bunches hanging
  # 0.20-0.32 m below it, so the cut points stay 0.25-0.45 m above the right shoulder, inside the
  # TIAGo arm's comfortable band
  # project's choice (the seed gives no geometry of the UNICLAM small-scale vineyard, planted in
  # 2021): a short 3 m section of young vines, posts 2.0 m apart, trunks 0.8 m apart, a narrower
  # 1.2 m canopy with the tendone wires at the same 1.70-1.80 m (above the head at its highest
  # lift), fewer bunches (4-5) over 1.0 m in front of the right arm
  row: {length_m: 3.0, canopy_height_m: [1.70, 1.80], canopy_width_m: 1.2, post_spacing_m: 2.0,
        vine_spacing_m: 0.8}
  bunches:
    count: [4, 5]
    span_m: 1.0
    # the section is centred 0.15 m to the robot's right, in front of the harvesting right arm
    centre_offset_m: 0.15
    min_spacing_m: 0.17
    lateral_offset_m: [-0.24, -0.12]
    drop_m: [0.20, 0.32]
    peduncle_length_m: [0.035, 0.055]
    length_m: [0.15, 0.22]
    width_m: [0.09, 0.13]
    berry_radius_m: [0.0085, 0.011]
    berries: [70, 110]
    mass_kg: [0.3, 1.0]
    varieties: [white, red, black]
  # young vines: a sparser canopy (project's choice)
  leaves: {canopy_density_per_m2: 20.0, near_bunch: [0, 1], size_m: [0.10, 0.17]}
  # project's choice: a 30 x 40 x 16 cm crate (holds the six bunches of a section) on the
  # robot's front tray, ahead of the right shoulder, where the right arm lowers a held bunch with
  # the torso turned little from the vine (IK-checked with the safety constraints, control.ik)
  box: {size_m: [0.30, 0.40, 0.16], wall_m: 0.008, offset_m: [0.62, -0.17]}
  lighting: {azimuth_deg: [-180, 180], elevation_deg: [35, 80], ambient: [0.55, 0.70],
             diffuse: [0.35, 0.55]}
  depth_noise: {enabled: true, sigma_z2_per_m: 0.001, quantization_m: 0.001}
  # project's choice: 0.95 m from the trunk line keeps the cut points (1.45-1.65 m high) inside
  # the right arm's IK-reachable band while the head camera still sees the bunches
  placement: {distance_from_row_m: 0.95, along_row_m: 0.0}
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
control: {rate_hz: 100.0, physics_substeps: 1, intermediate_gain: 5.0}
harvest:
  mode: single_arm
  # tiago_farming has no torso_yaw_joint: the ready pose of harvest_single_arm without it
  ready_pose: {torso_lift_joint: 0.25,
               arm_right_1_joint: -0.033, arm_right_2_joint: -0.414, arm_right_3_joint: 0.754,
               arm_right_4_joint: 1.933, arm_right_5_joint: -1.845, arm_right_6_joint: 0.872,
               arm_right_7_joint: -1.868,
               arm_left_1_joint: -0.58, arm_left_2_joint: 0.042, arm_left_3_joint: 0.706,
               arm_left_4_joint: 1.686, arm_left_5_joint: 1.511, arm_left_6_joint: -0.207,
               arm_left_7_joint: 1.402}
  pregrasp_distance_m: 0.12
  retreat_m: 0.04
  prerelease_height_m: 0.12
  release_height_m: 0.04
  thresholds: {position_m: 0.01, orientation: 0.03, grasp_position_m: 0.005}
  # project's choice: the tool turns at up to 1.2 rad/s (at 0.7 rad/s the 2-3 rad turns from the
  # ready pose and between the vine and the crate were the slowest segments, 4-5 s each)
  limits: {v_max_position: 0.6, a_max_position: 1.2, v_max_angle: 1.2, a_max_angle: 2.4}
  gripper: {open_m: 0.03, actuation_s: 0.35}
  # a refined cut point more than 3 cm from the scan estimate is another object, not a better
  # estimate (the scan localizes to a few mm)
  recovery: {grasp_retries: 1, look_again: 1, refine_radius_m: 0.03}
  timeouts: {segment_s: 8.0, bunch_s: 60.0, episode_s: 900.0, settle_s: 3.0}
  video: {fps: 30, width: 960, height: 540, inset_width: 320}
