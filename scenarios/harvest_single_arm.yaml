# Seed §3.2.2 (FR field, single-arm harvest with HQP): the farming robot in a table-grape row
# (tendone/pergola canopy at ~1.7-1.85 m, bunches hanging below it), perceiving the bunches with the
# head RGB-D camera. world and camera sections: the world engineer (project's choices; see
# harvest_sim/config/world.py and camera.py for units and sources). The lead and the harvest engineer
# add the control and harvest sections.
schema: harvest-sim/scenario/1
name: harvest_single_arm
description: >-
  Farming robot facing a table-grape row section with six bunches of mixed varieties, partly
  hidden by leaves; head-camera scan, detection and a single-arm harvest.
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
    span_m: 1.3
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
  scan: {views: 5, span_m: 1.4, target_height_m: 1.40}
# control and harvest sections: the harvest engineer (project's choices; units and sources in
# harvest_sim/config/control.py and harvest_sim/config/harvest.py).
# commands clipped at 92 % of each joint's speed limit: the velocity motors overshoot a
# command at the limit by up to 6 % under a swinging bunch (at 97 %, 1-2 ticks above 1.01 x
# the limit on dual seeds 11 and 13 with the faster accelerations), and the 3 N m wrist roll by
# 7.5 % in a fast empty-hand transit (at 94 %, 1.011 x for a tick on unseen single seed 919)
control: {rate_hz: 100.0, physics_substeps: 1, intermediate_gain: 5.0,
          command_speed_fraction: 0.92}
harvest:
  mode: single_arm
  pregrasp_distance_m: 0.12
  retreat_m: 0.04
  prerelease_height_m: 0.12
  release_height_m: 0.04
  thresholds: {position_m: 0.01, orientation: 0.03, grasp_position_m: 0.005}
  # project's choice: the tool turns at up to 1.2 rad/s (at 0.7 rad/s the 2-3 rad turns from the
  # ready pose and between the vine and the crate were the slowest segments, 4-5 s each); it
  # accelerates at 2.4 m/s2 and 4.8 rad/s2 with an empty hand (top speed within 0.25 s: most
  # segments are 0.1-0.4 m, where at 1.2 m/s2 the ramps took most of the time), at half that while
  # it carries a bunch (at full acceleration two bunches of dual seeds 0-19 swung out of the hand
  # and one of single seed 1 landed beside the crate)
  # and it moves 1.5 times as fast with an empty hand to the pre-grasp (0.9 m/s, 1.8 rad/s: the
  # first move from the ready pose turns the tool 2.9 rad; the joints' speed limits still hold)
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
