# Seed §3.2.1 (Fig. 24) and §3.2.2 (Fig. 32): cooperative dual-arm harvest. The same row as
# harvest_single_arm (world/camera sections of the world engineer, copied); the harvest section:
# coordinated task with alpha = 0.5, the left tool kept below the right one by the bunch length,
# the right tool grasps and cuts, both move to pre-release with the relative pose held, then the
# left tool goes to a preset pose while the right releases. Numbers are the project's choices.
schema: harvest-sim/scenario/1
name: harvest_dual_arm
description: >-
  Farming robot facing a table-grape row section; head-camera scan, detection and a cooperative
  dual-arm harvest (coordinated absolute/relative motion, left tool supporting the bunch).
robot: farming_robot
seed: 0
world:
  # project's choice: the canopy at 1.70-1.80 m (the seed field's tendone height, and above the
  # head at the highest torso lift: the canes and wires are solid) with the bunches hanging
  # 0.20-0.32 m below it, so the cut points stay 0.25-0.45 m above the right shoulder, inside the
  # TIAGo arm's comfortable band
  row: {length_m: 4.0, canopy_height_m: [1.70, 1.80], canopy_width_m: 1.6, post_spacing_m: 2.5,
        vine_spacing_m: 1.0}
  bunches:
    count: [6, 6]
    # project's choice: the cooperative mode works where both arms reach, so the section is
    # 1.0 m long and centred between the shoulders (six bunches 0.17 m apart fit in 0.85 m);
    # bunches 0.55-0.8 m to the right were beyond the supporting left arm (IK-checked)
    span_m: 1.0
    centre_offset_m: 0.0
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
  # project's choice: the 30 x 40 x 16 cm crate in the middle of the front tray, where the
  # right tool holds the bunch over it and the left one stays beneath it without the arms
  # crossing (IK-checked with the safety constraints, control.ik)
  box: {size_m: [0.30, 0.40, 0.16], wall_m: 0.008, offset_m: [0.66, 0.0]}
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
# commands clipped at 94 % of each joint's speed limit: the velocity motors overshoot a
# command at the limit by up to 6 % under a swinging bunch (at 97 %, 1-2 ticks above 1.01 x
# the limit on dual seeds 11 and 13 with the faster accelerations)
control: {rate_hz: 100.0, physics_substeps: 1, intermediate_gain: 5.0,
          command_speed_fraction: 0.94}
harvest:
  mode: dual_arm
  pregrasp_distance_m: 0.12
  retreat_m: 0.04
  prerelease_height_m: 0.18
  release_height_m: 0.04
  # the support never squeezes the bunch with more than its weight (project's choice; dual seed
  # 963: 17.8 N on a 7.3 N bunch in a fast transport, the right wrist 4 % over its speed limit)
  dual_arm: {alpha: 0.5, support_extra_m: 0.03, support_offset_m: 0.0,
             left_park_offset: [0.0, 0.35, 0.0], support_max_weight_share: 1.0}
  thresholds: {position_m: 0.01, orientation: 0.03, grasp_position_m: 0.005}
  # project's choice: the tool turns at up to 1.2 rad/s (at 0.7 rad/s the 2-3 rad turns from the
  # ready pose and between the vine and the crate were the slowest segments, 4-5 s each). Like the
  # single arm, the tools accelerate at 2.4 m/s2 and 4.8 rad/s2 with an empty hand and at half that
  # while they carry a bunch (dual seeds 0-19 with 1.2 m/s2 throughout: 115/120 in the crate,
  # cycle median 8.14 s, max 10.51 s, 3 over 10 s; with this: 115/120, median 7.64 s, max 9.58 s,
  # no bunch lost in transport). With an empty hand the tools move 1.5 times as fast to the
  # pre-grasp and the supporting one to its park pose (the first move from the ready pose turns
  # the right tool 2.9 rad and carries the left one 1.2 m)
  limits: {v_max_position: 0.6, a_max_position: 2.4, v_max_angle: 1.2, a_max_angle: 4.8,
           carry_acceleration_factor: 0.5, transit_speed_factor: 1.5}
  gripper: {open_m: 0.03, actuation_s: 0.35}
  # a refined cut point more than 3 cm from the scan estimate is another object, not a better
  # estimate (the scan localizes to a few mm)
  recovery: {grasp_retries: 1, look_again: 1, refine_radius_m: 0.03}
  # a descent into the crate that the controller's rollout does not finish lets the bunch go from
  # the pre-release pose, 12 cm above the rim over the opening (project's choice; single-arm seed
  # 13: 11.7 s -> 8.1 s for the bunch whose descent needed a 3.6 s joint-space detour)
  # while the fingers close on a stem and the blade cuts, the arm's redundancy is held (project's
  # choice: a wrist roll spinning in the null space at its speed limit was kicked past it when
  # the pads met the stem, dual-arm seed 814)
  motion: {release_from_above_on_stall: true, hold_redundancy_at_stem: true}
  timeouts: {segment_s: 8.0, bunch_s: 60.0, episode_s: 900.0, settle_s: 3.0}
  video: {fps: 30, width: 960, height: 540, inset_width: 320}
