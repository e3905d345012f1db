# Issue 17, a whole row: the farming robot starts at one end of a 12 m inter-row, drives along it
# (pure pursuit, the HQP's base DoFs unlocked while driving, locked while picking), stops at
# stations it chooses from its head camera's detections, harvests what the right arm reaches, and
# drives on to the end of the row. The world and camera sections are the single-arm scenario's,
# the bunches spread over 10 m (30-34 of them, the single-arm scenario's density). A worker walks
# down the far side of the inter-row (harvest.row.worker); within freeze_distance_m the base and
# torso stop and the arms slow, within stop_distance_m everything stops.
schema: harvest-sim/scenario/1
name: harvest_row
description: >-
  Farming robot driving along a 12 m table-grape row with 30-34 bunches, stopping at stations it
  picks from its detections and harvesting each, a worker walking past in the inter-row.
robot: farming_robot
seed: 0
world:
  # project's choice: the canopy at 1.70-1.80 m (the seed field's tendone height, and above the
  # head at the highest torso lift: the canes and wires are solid) with the bunches hanging
  # 0.20-0.32 m below it, so the cut points stay 0.25-0.45 m above the right shoulder, inside the
  # TIAGo arm's comfortable band
  row: {length_m: 12.0, centre_offset_m: 5.6, canopy_height_m: [1.70, 1.80], canopy_width_m: 1.6, post_spacing_m: 2.5,
        vine_spacing_m: 1.0}
  bunches:
    count: [30, 34]
    span_m: 10.0
    # the bunches hang from x = 0.6 m to 10.6 m: the first ones in front of the right arm at the start
    centre_offset_m: 5.6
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
  leaves: {canopy_density_per_m2: 28.0, near_bunch: [0, 1], size_m: [0.10, 0.17]}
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
  scan: {views: 3, span_m: 1.0, target_height_m: 1.40}
# control and harvest sections: the harvest engineer (project's choices; units and sources in
# harvest_sim/config/control.py and harvest_sim/config/harvest.py).
control: {rate_hz: 100.0, physics_substeps: 1, intermediate_gain: 5.0}
harvest:
  mode: single_arm
  pregrasp_distance_m: 0.12
  retreat_m: 0.04
  prerelease_height_m: 0.12
  release_height_m: 0.04
  thresholds: {position_m: 0.01, orientation: 0.03, grasp_position_m: 0.005}
  # project's choice: the tool turns at up to 1.2 rad/s (at 0.7 rad/s the 2-3 rad turns from the
  # ready pose and between the vine and the crate were the slowest segments, 4-5 s each)
  # the grasp approach at 0.12 m/s: a pad that meets the stem at cruise speed kicks the 3 N m
  # forearm roll past its speed limit (limits.approach_speed_mps; project's choice)
  limits: {v_max_position: 0.6, a_max_position: 1.2, v_max_angle: 1.2, a_max_angle: 2.4,
           approach_speed_mps: 0.12}
  gripper: {open_m: 0.03, actuation_s: 0.35}
  # a refined cut point more than 3 cm from the scan estimate is another object, not a better
  # estimate (the scan localizes to a few mm)
  timeouts: {segment_s: 8.0, bunch_s: 60.0, episode_s: 1800.0, settle_s: 3.0}
  # a whole row is 10 min of simulated time: 8 frames per simulated second keep the video to
  # about 5000 frames (each a TinyRenderer view of the overview camera)
  video: {fps: 8, width: 640, height: 360, inset_width: 200, distance_m: 2.8}
  # each station scans again 15 cm lower after its candidates (leaves hid some bunches from the
  # first height), and a new estimate near a candidate that missed before its blade closed is
  # tried once more (a first estimate 3-4 cm off misses; a later view sees the stem within 2 mm)
  recovery: {grasp_retries: 1, look_again: 1, refine_radius_m: 0.03, rescan_lift_m: -0.15,
             new_estimate_retries: 1}
  # the row keeps the planning its unseen seeds 400-419 were judged on (620/634 in the crate, no
  # safety violation): the lift-held crate postures, the re-solved pre-grasp and the joint-space
  # goal solved from where the arm is (the sections' cycle-time fixes) are off here
  ik: {lift_held_alternative: false, approach_max_joint_time_s: null}
  motion: {joint_space_from_here: false, predict_regulated_stalls: false}
  row:
    end_x_m: 10.3
    rescan: true
    lateral_m: 1.55
    inter_row_width_m: 2.8
    drive: {speed_mps: 0.3, accel_mps2: 0.3, turn_rate_rad_s: 0.5, lookahead_m: 0.5}
    stations: {window_m: [-0.45, 0.75], scan_ahead_m: [1.0, 2.2], scan_views: 3}
    # the 30 x 40 x 16 cm crate holds the six bunches of a section (world.box); a worker exchanges
    # a full one in 20 s (null exchange_s: a full crate ends the row)
    crate_capacity: {bunch_count: 6, kg: 5.0, exchange_s: 20.0}
    person: {freeze_distance_m: 1.5, stop_distance_m: 0.4, arm_speed_fraction: 0.4, timeout_s: 30.0}
    # a worker comes from the far end down the aisle side of the inter-row, stops to look at a
    # vine for 8 s on the way, and walks past the robot
    worker:
      path: [[11.5, -2.3], [-1.5, -2.3]]
      speed_mps: 0.9
      start_s: 40.0
      pauses: [{at_m: 4.0, duration_s: 8.0}]
      side: aisle
