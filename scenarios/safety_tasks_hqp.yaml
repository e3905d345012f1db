# Seed §3.1.2.1 (Figs. 12–17): the HQP safety tasks against a joint-velocity sinusoid that
# deliberately drives the arm joints past their limits. Numbers marked "project's choice" are ours
# (the seed lost them); see shared/reference/seed-scenarios.md, row 2.
schema: harvest-sim/scenario/1
name: safety_tasks_hqp
description: >-
  Farming robot, HQP: joint position/velocity limits > horizontal wall on the base (elbows,
  wrists, tools at least 0.5 m above it) > self-collision pairs > a sinusoidal joint velocity on
  every arm joint that would break the limits.
robot: farming_robot
control:
  rate_hz: 100              # seed: 100 Hz command rate
  physics_substeps: 4       # project's choice: 400 Hz physics
  intermediate_gain: 5.0    # project's choice [1/s]
  gains: {joint_limit: 5.0, wall: 5.0, self_collision: 5.0, task: 5.0, swivel: 5.0}  # project's choice [1/s]
validation:
  case: safety_tasks_hqp
  duration_s: 30.0          # project's choice: three periods of the sinusoid
  short_duration_s: 6.0     # CI: long enough for the limits, wall and self-collision to activate
  wall_height_m: 0.0        # seed: at base height (base_link); home points are 0.54–0.74 m above it
  wall_d_min_m: 0.5         # seed
  wall_points: [elbow, wrist, tcp]          # seed: elbows, wrists, end-effectors
  self_collision_d_min_m: 0.10              # project's choice
  sinusoid_amplitude_rad_s: 0.3             # project's choice
  sinusoid_frequency_hz: 0.1                # project's choice
  sinusoid_phase_rad: 1.5707963267948966    # project's choice: π/2 centres the motion on the start
  sinusoid_phase_step_rad: 0.0
