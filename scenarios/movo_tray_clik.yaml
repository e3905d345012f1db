# Seed §3.1.1 (Figs. 10–11): the MOVO robot carries a 40 cm tray with both hands to a pose behind
# the start, turned by −90°, with the Set-Based CLIK. Numbers marked "project's choice" are ours
# (the seed lost them); see shared/reference/seed-scenarios.md, row 1.
schema: harvest-sim/scenario/1
name: movo_tray_clik
description: >-
  MOVO, Set-Based CLIK: set-based limits on joints 2, 4, 6 of both arms > six walls forming a box
  around each arm base frame > coordinated task (α = 0.5) taking the tray 0.3 m behind its start,
  turned by −90° about the world z axis, relative pose held.
robot: movo
control:
  rate_hz: 100
  physics_substeps: 4
  intermediate_gain: 5.0
  gains: {joint_limit: 5.0, wall: 5.0, task: 5.0}     # project's choice [1/s]
  damping: {epsilon: 0.05, lambda_max: 0.05}          # project's choice
validation:
  case: movo_tray_clik
  duration_s: 10.0              # project's choice
  short_duration_s: 4.0
  alpha: 0.5                    # seed: lost, 0.5 most likely
  tray_length_m: 0.40           # seed: 40 cm
  target_offset_m: [-0.3, 0.0, 0.0]   # project's choice: 0.3 m behind the start (base frame)
  target_rotation_axis: z       # seed: axis lost; project's choice
  target_rotation_deg: -90.0    # seed
  ramp_s: 0.0                   # constant target, as in the seed
  limit_joints: [2, 4, 6]       # seed
  joint_limit_safety_margin_rad: 0.10      # project's choice
  joint_limit_activation_margin_rad: 0.05  # project's choice
  box_lower_m: [-0.25, -0.05, -0.60]       # right arm base frame; left mirrored (project's choice)
  box_upper_m: [0.20, 0.40, -0.25]
  wall_safety_margin_m: 0.02
  wall_activation_margin_m: 0.02
  wall_points: [tcp]
  start_solve_s: 3.0
  set_gain: 5.0
