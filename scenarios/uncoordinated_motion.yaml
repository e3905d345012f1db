# Seed §3.1.2.2, first simulation (Figs. 18–19): each end-effector to its own pose,
# p_d = p_0 + Δp, R_d = R_0 R_rpy(·). Offsets are the project's choices (seed-scenarios.md row 3).
schema: harvest-sim/scenario/1
name: uncoordinated_motion
description: >-
  Farming robot, HQP: joint limits > uncoordinated task moving both end-effectors by 0.1 m and
  0.3 rad from their start poses (constant targets, as in the seed), then both along a
  smooth 2.5 s path to a second pose with the path's twist fed forward.
robot: farming_robot
control:
  rate_hz: 100
  physics_substeps: 4
  intermediate_gain: 5.0
  gains: {task: 5.0}        # project's choice [1/s]
validation:
  case: uncoordinated_motion
  duration_s: 8.0           # project's choice
  short_duration_s: 6.5     # the step, the moving target (ends 5.5 s), the final window
  left:  {delta_p_m: [0.1, 0.0, 0.1], rpy_rad: [0.3, 0.0, 0.0]}    # project's choice
  right: {delta_p_m: [0.1, 0.0, -0.1], rpy_rad: [0.0, -0.3, 0.0]}  # project's choice (collision-free)
  ramp_s: 0.0               # constant target (seed); > 0 gives a quintic ramp
  trajectory:               # then a moving target (issue 16): quintic path, twist fed forward
    start_s: 3.0            # project's choice: the step has converged well before
    duration_s: 2.5
    left:  {delta_p_m: [0.0, 0.08, -0.08], rpy_rad: [0.0, 0.2, 0.0]}   # project's choice
    right: {delta_p_m: [0.0, -0.08, 0.08], rpy_rad: [0.2, 0.0, 0.0]}   # project's choice
    position_error_bound_m: 2.0e-3     # project's choice (no feed-forward: ~14 mm)
    orientation_error_bound: 2.0e-3
