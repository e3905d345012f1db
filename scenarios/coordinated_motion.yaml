# Seed §3.1.2.2, second simulation (Figs. 20–21): absolute/relative task with α = 0.5 (seed);
# absolute position offset, absolute orientation held, relative offset and RPY rotation
# (project's choices, seed-scenarios.md row 4).
schema: harvest-sim/scenario/1
name: coordinated_motion
description: >-
  Farming robot, HQP: joint limits > coordinated task (α = 0.5) moving the absolute frame by
  0.1 m and the relative frame by 0.1 m and 0.3 rad (constant targets, as in the seed), then
  both along a smooth 2.5 s path to a second pose with the path's twist fed forward.
robot: farming_robot
control:
  rate_hz: 100
  physics_substeps: 4
  intermediate_gain: 5.0
  gains: {task: 5.0}
validation:
  case: coordinated_motion
  duration_s: 8.0
  short_duration_s: 6.5     # the step, the moving target (ends 5.5 s), the final window
  alpha: 0.5                # seed
  delta_p_abs_m: [0.1, 0.0, 0.1]                               # project's choice
  relative: {delta_p_m: [0.0, 0.1, 0.0], rpy_rad: [0.0, 0.0, 0.3]}   # project's choice
  ramp_s: 0.0
  trajectory:               # then a moving target (issue 16): quintic path, twist fed forward
    start_s: 3.0            # project's choice: the relative orientation takes ~2.5 s
    duration_s: 2.5
    delta_p_abs_m: [0.0, 0.08, -0.08]                                  # project's choice
    relative: {delta_p_m: [0.0, 0.05, 0.0], rpy_rad: [0.2, 0.0, 0.0]}  # project's choice
    position_error_bound_m: 2.0e-3     # project's choice (no feed-forward: ~14 mm)
    orientation_error_bound: 2.0e-3
