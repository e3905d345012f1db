# Seed §3.1.2.3 (Figs. 22–23): end-effector poses held while both swivel angles follow a smooth
# reference from their start values (final offset and profile: project's choices,
# seed-scenarios.md row 5).
schema: harvest-sim/scenario/1
name: swivel_angle
description: >-
  Farming robot, HQP: joint limits > both end-effector poses held > swivel angles following a
  quintic profile of ±0.5 rad over 5 s (pure internal motion).
robot: farming_robot
control:
  rate_hz: 100
  physics_substeps: 4
  intermediate_gain: 5.0
  gains: {task: 5.0, swivel: 5.0}
validation:
  case: swivel_angle
  duration_s: 8.0
  short_duration_s: 6.0     # the ramp itself lasts 5 s
  delta_psi_left_rad: -0.5  # project's choice (this sign keeps arm_6 off its limit)
  delta_psi_right_rad: 0.5  # project's choice (mirrored)
  ramp_s: 5.0               # project's choice
  max_ee_drift_m: 0.002     # project's choice
