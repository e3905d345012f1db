"""Issue 16: two-arm joint-space moves of the MOVO planned on its model
(harvest_sim/harvest/joint_paths.py, ``harvest.motion.joint_path_clearance_m``).

The postures are the controller's state at the start and the end of the pre-release joint-space
move of ``movo_harvest_coordinated`` seed 0 (its earlier world): on the straight joint line the
supporting forearm passes 7 cm inside a 5 cm clearance against the right upper arm. Also: the
MOVO scenarios' ready and rescan postures lie outside the CLIK's activation bands."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from control.kinematics import RobotModel
from control.resources import robot_urdf
from harvest_sim.harvest.clik_controller import build_harvest_controller
from harvest_sim.harvest.joint_paths import leg_deficit, plan_joint_path, tool_sweep
from harvest_sim.harvest.skills import quintic
from harvest_sim.robot_profile import RobotProfile
from harvest_sim.scenario import load_scenario
from harvest_sim.sim.robot import LOOP_SOLVER, SimRobot, SolverSettings
from harvest_sim.sim.runner import ControlStep, PairSpec, Runner, SafetySpec, WallSpec

ROOT = Path(__file__).resolve().parents[2]
#: the deck top in the MOVO's base frame [m] (the crate calibration of the episodes)
DECK_IN_BASE_M = 0.415
#: the planning clearance tried (motion.joint_path_clearance_m; the IK's clearance) [m]
CLEARANCE_M = 0.05
START = {"torso_lift_joint": 0.08, "arm_left_1_joint": -0.078, "arm_left_2_joint": -0.258,
         "arm_left_3_joint": -1.252, "arm_left_4_joint": -1.773, "arm_left_5_joint": 1.364,
         "arm_left_6_joint": -2.373, "arm_left_7_joint": 1.635, "arm_right_1_joint": 0.831,
         "arm_right_2_joint": -0.9, "arm_right_3_joint": -1.822, "arm_right_4_joint": -2.004,
         "arm_right_5_joint": -0.878, "arm_right_6_joint": -1.995, "arm_right_7_joint": 0.596}
GOAL = {"torso_lift_joint": 0.287, "arm_left_1_joint": -0.82, "arm_left_2_joint": -1.387,
        "arm_left_3_joint": -0.654, "arm_left_4_joint": -1.694, "arm_left_5_joint": -1.903,
        "arm_left_6_joint": -2.173, "arm_left_7_joint": 2.721, "arm_right_1_joint": 0.866,
        "arm_right_2_joint": -0.41, "arm_right_3_joint": -0.402, "arm_right_4_joint": -1.304,
        "arm_right_5_joint": 2.95, "arm_right_6_joint": -2.205, "arm_right_7_joint": -2.766}


@pytest.fixture(scope="module")
def coordinated():
    sc = load_scenario(ROOT / "scenarios" / "movo_harvest_coordinated.yaml")
    model = RobotModel.load("movo")
    profile = RobotProfile.load(model)
    ctl = build_harvest_controller(model, profile, sc.harvest, sc.control, DECK_IN_BASE_M,
                                   sc.world.box.size_m[2])
    groups = {g: [model.q_index(n) for n in model.groups.get(g, [])]
              for g in ("torso", "arm_left", "arm_right")}
    return sc, model, profile, ctl, groups


def posture(model, joints: dict) -> np.ndarray:
    q = model.home_q()
    for name, value in joints.items():
        q[model.q_index(name)] = value
    return q


def test_every_shipped_harvest_keeps_one_straight_line_per_joint_move() -> None:
    # the default (none of them plans its joint moves: movo_harvest_coordinated measured it
    # slower with no tick nearer the minima, see its scenario file)
    for name in ("harvest_single_arm", "harvest_dual_arm", "harvest_row",
                 "movo_harvest_coordinated", "movo_harvest_single_arm"):
        assert load_scenario(ROOT / "scenarios" / f"{name}.yaml").harvest.motion \
            .joint_path_clearance_m is None


def test_sequenced_arms_keep_the_clearance_the_straight_line_breaks(coordinated) -> None:
    sc, model, _, ctl, groups = coordinated
    clearance = CLEARANCE_M
    margins = ctl.safety_margins(clearance)
    start, goal = posture(model, START), posture(model, GOAL)
    allowed = np.zeros(len(np.asarray(margins(start)[0]).ravel()))
    assert leg_deficit(margins, start, goal, allowed, samples=64) > 0.05
    # the straight line passes below the minima themselves (deeper than the clearance)
    path = plan_joint_path(margins, start, goal, groups, tolerance_m=clearance)
    assert path.order in ("left_first", "right_first") and len(path.postures) == 2
    assert np.array_equal(path.postures[-1], goal)
    # densely along the planned legs: every wall and self-collision distance above its minimum
    at_minimum = ctl.safety_margins(0.0)
    q = start
    for leg in path.postures:
        for s in np.linspace(0.0, 1.0, 65):
            assert float(np.min(at_minimum(q + s * (leg - q))[0])) > 0.0
        q = leg
    # a line tolerated that deep stays straight; one that keeps the clearance too
    assert plan_joint_path(margins, start, goal, groups, tolerance_m=1.0).order == "both"
    ready = posture(model, sc.harvest.ready_pose)
    near = ready.copy()
    near[groups["arm_right"][0]] += 0.1
    assert plan_joint_path(margins, ready, near, groups).order == "both"


def run_joint_path(sc, model, profile, ctl, q0: np.ndarray, legs: list[np.ndarray]):
    """The CLIK harvest controller on the simulated MOVO through ``legs`` (joint-space moves as
    the skills make them: a quintic at half the speed limits each); the runner's measured safety
    distances and the joint error at the end."""
    g = ctl.geometry
    spec = SafetySpec(
        walls=(WallSpec("deck_wall", profile.base_frame, tuple(g.wall_plane[0]), (0.0, 0.0, 1.0),
                        {pt.label: pt for pt in g.wall_points}, g.wall_d_min),),
        pairs=tuple(PairSpec(f"{a.label}|{b.label}", a, b, float(d))
                    for (a, b), d in zip(g.pairs, g.pair_d_min)))
    u = ctl.holding_input(q0)
    idx = ctl.joint_idx

    def controller(q_d, ctx) -> ControlStep:
        res = ctl.step(q_d, u)
        ctl.count(res)
        ctl.next_input(u, res)
        return ControlStep.of(res)

    client = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=client)
        plant = SimRobot(robot_urdf("movo"), client)
        solver = SolverSettings(iterations=int(sc.control.solver_iterations),
                                residual_threshold=LOOP_SOLVER.residual_threshold)
        runner = Runner(plant, model, sc.control, controller, safety=spec, solver=solver)
        runner.reset(q0)
        start = q0[idx].copy()
        for leg in legs:
            delta = leg[idx] - start
            duration = max(0.5, 1.875 * float(np.max(np.abs(delta) / model.qdot_max[idx])) / 0.5)
            for k in range(int(round((duration + 1.0) / runner.dt))):
                pos, slope = quintic(k * runner.dt / duration)
                u.joint_target, u.joint_velocity = start + pos * delta, slope / duration * delta
                runner.tick()
            start = leg[idx].copy()
        data = runner.recorder.arrays()
    finally:
        p.disconnect(physicsClientId=client)
    error = float(np.max(np.abs(data["q"][-1][idx] - legs[-1][idx])))
    return data, runner.monitor, error


def test_the_planned_two_arm_move_keeps_the_minima_on_the_simulated_robot(coordinated) -> None:
    sc, model, profile, ctl, groups = coordinated
    margins = ctl.safety_margins(CLEARANCE_M)
    start, goal = posture(model, START), posture(model, GOAL)
    path = plan_joint_path(margins, start, goal, groups, tolerance_m=CLEARANCE_M)
    data, monitor, error = run_joint_path(sc, model, profile, ctl, start, path.postures)
    pair_gap = data["self_collision_distance"] - monitor.pair_d_min
    wall_gap = data["wall_distance"] - monitor.wall_d_min
    assert float(np.min(pair_gap)) > 0.0, monitor.pair_names[int(np.argmin(np.min(pair_gap, 0)))]
    assert float(np.min(wall_gap)) > 0.0
    assert int(np.sum(data["self_contacts"] > 0)) == 0
    assert error < 0.02  # at the goal, within the skills' ready tolerance [rad, m]


#: movo_harvest_coordinated's ready pose before the coordinated one over the crate, at the lift
#: that put the right elbow 0.02 m above its wall minimum
OLD_COORDINATED_READY = {
    "torso_lift_joint": 0.30, "arm_left_1_joint": -2.398, "arm_left_2_joint": -1.80,
    "arm_left_3_joint": 0.971, "arm_left_4_joint": -2.132, "arm_left_5_joint": -1.171,
    "arm_left_6_joint": -1.5, "arm_left_7_joint": 0.572, "arm_right_1_joint": -1.017,
    "arm_right_2_joint": -1.80, "arm_right_3_joint": 0.135, "arm_right_4_joint": -2.35,
    "arm_right_5_joint": 0.245, "arm_right_6_joint": -0.522, "arm_right_7_joint": -0.701}


def hold_band_m(sc) -> float:
    """How far above its checked minimum a wall or self-collision distance must be for the
    CLIK's set-based task to stay inactive [m]: the controller's margin, the safety threshold
    (where an active task holds it) and the activation band."""
    cc = sc.control.clik
    return (sc.harvest.safety.controller_margin_m + cc.wall_safety_margin_m
            + cc.wall_activation_margin_m)


def limit_band_rad(sc) -> float:
    """How far inside its URDF limits an arm joint must be for the CLIK's set-based joint-limit
    task to stay inactive [rad]: the safety margin and the activation band."""
    cc = sc.control.clik
    return cc.joint_limit_safety_margin_rad + cc.joint_limit_activation_margin_rad


@pytest.mark.parametrize("name", ["movo_harvest_coordinated", "movo_harvest_single_arm"])
def test_the_ready_and_rescan_postures_are_outside_the_clik_activation_band(name) -> None:
    """A ready pose inside a set-based task's band is one the CLIK does not hold: the task pushes
    the arm off it and every ready move runs to its timeout (measured at lift 0.30 m: the right
    elbow 0.02 m above its wall minimum, ready moves of 13-23 s on the coordinated harvest; on
    the single-arm one the wall task active on 86 % of the rescan moves' ticks, seeds 0-19).
    The single-arm harvest keeps its ready lift at 0.30 m all the same (measured, seeds 0-19:
    92 of 94 bunches in the crate against 78 at 0.36 m; the wall task active on 97 % of the
    ready moves' ticks): there only the rescan posture is out of the wall band, and the right
    arm's joints are out of the joint-limit band."""
    sc = load_scenario(ROOT / "scenarios" / f"{name}.yaml")
    model = RobotModel.load("movo")
    ctl = build_harvest_controller(model, RobotProfile.load(model), sc.harvest, sc.control,
                                   DECK_IN_BASE_M, sc.world.box.size_m[2])
    at_minimum = ctl.safety_margins(0.0)
    ready = posture(model, sc.harvest.ready_pose)
    band = hold_band_m(sc)
    single = sc.harvest.mode == "single_arm"
    # the single arm's ready lift is in the band by choice (the test can fail: at 0.36 m it is not)
    assert (float(np.min(at_minimum(ready)[0])) > band) != single
    rescan = ready.copy()
    lift = model.q_index("torso_lift_joint")
    rescan[lift] += sc.harvest.recovery.rescan_lift_m
    assert float(np.min(at_minimum(rescan)[0])) > band
    # and the lift itself stays below its own activation band
    cc = sc.control.clik
    assert rescan[lift] < model.q_upper[lift] - cc.lift_safety_margin_m - cc.lift_activation_margin_m
    if not single:
        # the coordinated ready pose before this one (the home's right arm, the left arm out to
        # its side, lift 0.30 m) was in the wall band: the test can fail
        old = posture(model, OLD_COORDINATED_READY)
        assert float(np.min(at_minimum(old)[0])) < band
        return
    # the old ready lift fails the same check (the test can fail)
    old = ready.copy()
    old[lift] = 0.30
    assert float(np.min(at_minimum(old)[0])) < band
    # the harvesting right arm's bounded joints out of the joint-limit task's band (the home's
    # joint 2 at -1.80 rad was 0.438 rad inside its limit, in the band: the test can fail)
    j2 = model.q_index("arm_right_2_joint")
    gaps = [min(ready[i] - model.q_lower[i], model.q_upper[i] - ready[i])
            for i in (model.q_index(n) for n in sc.harvest.ready_pose if n.startswith("arm_right"))
            if np.isfinite(model.q_lower[i])]
    assert min(gaps) > limit_band_rad(sc)
    assert -1.80 - model.q_lower[j2] < limit_band_rad(sc)


#: movo_harvest_single_arm seed 16 on main: the controller's state at the start and the end of
#: the joint-space descent from the pre-release to the release posture (over the crate both)
RELEASE_START = {"torso_lift_joint": 0.253, "arm_right_1_joint": 1.255, "arm_right_2_joint": 0.604,
                 "arm_right_3_joint": -2.206, "arm_right_4_joint": -1.838,
                 "arm_right_5_joint": 2.34, "arm_right_6_joint": -2.157, "arm_right_7_joint": 1.643}
RELEASE_GOAL = {"torso_lift_joint": 0.423, "arm_right_1_joint": -1.004, "arm_right_2_joint": 0.103,
                "arm_right_3_joint": -1.039, "arm_right_4_joint": 2.01,
                "arm_right_5_joint": -2.124, "arm_right_6_joint": 1.836, "arm_right_7_joint": 1.058}


def _seed16_descent():
    """The single-arm MOVO scenario, its model and profile, and the start and goal postures of
    seed 16's joint-space descent into the crate (the left arm at its ready pose)."""
    sc = load_scenario(ROOT / "scenarios" / "movo_harvest_single_arm.yaml")
    model = RobotModel.load("movo")
    profile = RobotProfile.load(model)
    left = {n: v for n, v in sc.harvest.ready_pose.items() if n.startswith("arm_left")}
    return (sc, model, profile, posture(model, {**left, **RELEASE_START}),
            posture(model, {**left, **RELEASE_GOAL}))


def test_tool_sweep_measures_the_swing_towards_the_row() -> None:
    """The straight joint line of seed 16's descent into the crate swings the hand 0.6 m
    towards the row (through the trunk line: the blade struck a trunk, measured on the
    simulated robot); a short move near the ready pose does not swing it at all."""
    sc, model, profile, start, goal = _seed16_descent()
    frames = [model.tcp_frame(s) for s in ("left", "right")]

    def tools(q):
        return np.array([pose[:3, 3] for pose in model.frame_poses(frames, q)])

    forward = model.frame_pose(profile.base_frame, start)[:3, 0]
    ends = [float(tools(q)[1] @ forward) for q in (start, goal)]
    assert abs(ends[0] - ends[1]) < 0.15  # both over the crate
    assert tool_sweep(tools, forward, start, goal) > 0.5
    ready = posture(model, sc.harvest.ready_pose)
    near = ready.copy()
    near[model.q_index("arm_right_1_joint")] += 0.1
    assert tool_sweep(tools, forward, ready, near) == 0.0
    motion = sc.harvest.motion
    assert motion.max_tool_sweep_m is not None and motion.release_from_above_on_stall
    # the section harvests keep their joint-space moves; the coordinated MOVO harvest checks
    # them too
    for name in ("harvest_single_arm", "harvest_dual_arm"):
        other = load_scenario(ROOT / "scenarios" / f"{name}.yaml").harvest.motion
        assert other.max_tool_sweep_m is None
    coordinated = load_scenario(ROOT / "scenarios" / "movo_harvest_coordinated.yaml")
    assert coordinated.harvest.motion.max_tool_sweep_m is not None


def test_sweep_legs_go_straight_through_the_ready_pose_or_not_at_all() -> None:
    """Skills.sweep_legs on seed 16's descent (straight 0.62 m towards the row, through the
    ready pose 0.27 m): within a limit the straight line; above the straight sweep but not the
    detour's, through the ready pose; above both, None (the caller makes the transit Cartesian
    first); no limit set: always straight."""
    from types import SimpleNamespace

    from harvest_sim.harvest.skills import Skills

    sc, model, profile, start, goal = _seed16_descent()
    ready = posture(model, sc.harvest.ready_pose)
    idx = [model.q_index(n) for n in sc.harvest.ready_pose]

    def legs(limit):
        fake = SimpleNamespace(
            cfg=SimpleNamespace(motion=SimpleNamespace(max_tool_sweep_m=limit)),
            ctl=SimpleNamespace(joint_idx=idx, profile=profile,
                                tcp={s: model.tcp_frame(s) for s in ("left", "right")}),
            ready_q=ready, robot=SimpleNamespace(q_d=start), model=model, sweep_detours=0,
            finish_background=lambda: None)
        return Skills.sweep_legs(fake, goal, "release_joint_space"), fake.sweep_detours

    assert legs(None)[0][0] is not None and len(legs(None)[0]) == 1
    straight, detours = legs(0.7)
    assert len(straight) == 1 and np.array_equal(straight[0], goal) and detours == 0
    through, detours = legs(0.3)
    assert len(through) == 2 and detours == 1
    np.testing.assert_allclose(through[0][idx], ready[idx])
    assert np.array_equal(through[1], goal)
    assert legs(0.05)[0] is None
