# Seed §3.1.2.2, second simulation (Figs. 20–21): absolute/relative task with α = 0.5 (seed);
# absolute position offset, absolute orientation held, relative offset and RPY rotation
# (project's choices, seed-scenarios.md row 4).
schema: harvest-sim/scenario/1
name: coordinated_motion
description: >-
  Farming robot, HQP: joint limits > coordinated task (α = 0.5) moving the absolute frame by
  0.1 m and the relative frame by 0.1 m and 0.3 rad.
robot: farming_robot
control:
  rate_hz: 100
  physics_substeps: 4
  intermediate_gain: 5.0
  gains: {task: 5.0}
validation:
  case: coordinated_motion
  duration_s: 8.0
  short_duration_s: 3.0
  alpha: 0.5                # seed
  delta_p_abs_m: [0.1, 0.0, 0.1]                               # project's choice
  relative: {delta_p_m: [0.0, 0.1, 0.0], rpy_rad: [0.0, 0.0, 0.3]}   # project's choice
  ramp_s: 0.0
