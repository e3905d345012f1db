"""Issue 16, MOVO harvests: the upper-arm capsules (harvest.safety.upper_arm_radius_m) see the
right arm folded across the chest onto the left upper arm, which none of the seed's points sees,
and the Set-Based CLIK holds them on the simulated MOVO during the motion that touched it; the
scenarios' physics rate keeps a joint on its command where the Jaco's joints 1 and 3 are
coaxial (joint 2 through 0), where one physics step per tick let it run past its limit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from control.kinematics import RobotModel
from control.resources import robot_urdf
from control.tasks import seed_self_collision_pairs, upper_arm_capsule, upper_arm_pairs
from harvest_sim.harvest.clik_controller import build_harvest_controller
from harvest_sim.robot_profile import RobotProfile
from harvest_sim.scenario import load_scenario
from harvest_sim.sim.robot import SimRobot
from harvest_sim.sim.runner import ControlStep, Runner

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "movo_harvest_single_arm.yaml"
#: The posture in contact on main (movo_harvest_single_arm seed 1, release phase, t = 24.3 s): the
#: right upper arm (arm_right_3_link) on the left upper arm (arm_left_2_link); lift [m], joints
#: [rad]; the left arm at the scenario's ready pose.
CROSSED = {"torso_lift_joint": 0.235, "arm_right_1_joint": 3.237, "arm_right_2_joint": -1.338,
           "arm_right_3_joint": 0.266, "arm_right_4_joint": -1.872, "arm_right_5_joint": -0.072,
           "arm_right_6_joint": 1.361, "arm_right_7_joint": -2.833}
TOUCHING = [("arm_left_2_link", f"arm_right_{k}_link") for k in (3, 4, 5)]


def ready_q(model, sc) -> np.ndarray:
    q = model.home_q()
    for name, value in sc.harvest.ready_pose.items():
        q[model.q_index(name)] = value
    return q


def crossed_q(model, sc) -> np.ndarray:
    q = ready_q(model, sc)
    for name, value in CROSSED.items():
        q[model.q_index(name)] = value
    return q


def pybullet_gap(model, q: np.ndarray, links: list[tuple[str, str]]) -> float:
    """The smallest PyBullet distance between the link pairs ``links`` of the MOVO at ``q`` [m]."""
    client = p.connect(p.DIRECT)
    try:
        robot = SimRobot(robot_urdf("movo"), client)
        robot.reset(q, names=model.q_names)
        return min(robot.closest_distance(a, b) for a, b in links)
    finally:
        p.disconnect(physicsClientId=client)


def test_upper_arm_capsule_ends_at_the_elbow() -> None:
    model = RobotModel.load("movo")
    q = model.home_q()
    q[model.q_index("arm_right_3_joint")] = 1.3  # joint 3 turns about the upper arm's axis
    cap = upper_arm_capsule(model, "right", 0.04)
    link = model.frame_pose(cap.link, q)
    end = link[:3, :3] @ np.asarray(cap.b) + link[:3, 3]
    assert np.allclose(end, model.frame_pose("arm_right_4_link", q)[:3, 3], atol=1e-9)
    assert np.linalg.norm(cap.b) == pytest.approx(0.41, abs=1e-3)  # the Jaco's upper arm
    assert len(upper_arm_pairs(model, 0.04)) == 10


def test_the_capsules_see_the_contact_the_seed_points_miss() -> None:
    sc = load_scenario(SCENARIO)
    model = RobotModel.load("movo")
    q = crossed_q(model, sc)
    assert pybullet_gap(model, q, TOUCHING) < 0.005  # PyBullet: the two upper arms touch
    ctl = build_harvest_controller(model, RobotProfile.load(model), sc.harvest, sc.control,
                                   0.284, sc.world.box.size_m[2])
    margins = ctl.self_collision_margins(q)
    seed = {f"{a.label}|{b.label}" for a, b in seed_self_collision_pairs(model)}
    assert min(v for k, v in margins.items() if k in seed) > 0.0  # every seed pair is clear
    assert margins["arm_right_3_link|upper_arm_left"] < -0.03  # the capsule pair is not


def drive_to_crossed(upper_arm_radius_m: float | None) -> tuple[float, float]:
    """Joint-space move (the ready level) from the ready pose to CROSSED in 8 s on the simulated
    MOVO with the scenario's CLIK; returns (the smallest PyBullet distance of the touching links
    [m], the smallest upper-arm pair distance minus its minimum the monitor measured [m])."""
    sc = load_scenario(SCENARIO)
    harvest = sc.harvest.model_copy(update={"safety": sc.harvest.safety.model_copy(
        update={"upper_arm_radius_m": upper_arm_radius_m})})
    model = RobotModel.load("movo")
    ctl = build_harvest_controller(model, RobotProfile.load(model), harvest, sc.control,
                                   0.284, sc.world.box.size_m[2])
    q0, goal = ready_q(model, sc), crossed_q(model, sc)
    idx = ctl.joint_idx
    start, delta, duration = q0[idx], (goal - q0)[idx], 8.0
    u = ctl.holding_input(q0)
    gaps: list[float] = []
    client = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=client)
        plant = SimRobot(robot_urdf("movo"), client)

        def controller(q_d, ctx) -> ControlStep:
            s = min(ctx.t / duration, 1.0)
            u.joint_target = start + s * delta
            u.joint_velocity = delta / duration if s < 1.0 else np.zeros(len(idx))
            res = ctl.step(q_d, u)
            ctl.next_input(u, res)
            gaps.append(min(plant.closest_distance(a, b) for a, b in TOUCHING))
            return ControlStep.of(res)

        from harvest_sim.sim.runner import PairSpec, SafetySpec

        check = upper_arm_pairs(model, 0.04)
        spec = SafetySpec(pairs=tuple(PairSpec(f"{a.label}|{b.label}", a, b, 0.10)
                                      for a, b in check))
        runner = Runner(plant, model, sc.control, controller, safety=spec)
        runner.reset(q0)
        runner.run(duration + 1.0)
        data = runner.recorder.arrays()
    finally:
        p.disconnect(physicsClientId=client)
    return min(gaps), float(np.min(data["self_collision_distance"]) - 0.10)


def test_clik_holds_the_upper_arm_pairs_on_the_simulated_movo() -> None:
    gap, margin = drive_to_crossed(0.04)
    # the controller's sets are held 0.01 m (controller margin) above the checked 0.10 m
    assert margin > -1e-3, margin
    assert gap > 0.02, gap  # PyBullet: the upper arms never touch
    gap_seed, margin_seed = drive_to_crossed(None)
    assert gap_seed < 0.005 and margin_seed < -0.03, (gap_seed, margin_seed)  # the seed's set


#: A posture on the way to a pre-grasp (single arm seed 6, t = 26.3 s on this branch at 100 Hz
#: physics) and the commands of that motion [m/s, rad/s]: joint 2 passes through 0, where the
#: Jaco's joints 1 and 3 are coaxial.
ALIGNMENT_START = {"torso_lift_joint": 0.251, "arm_right_1_joint": -2.012,
                   "arm_right_2_joint": -0.384, "arm_right_3_joint": 0.293,
                   "arm_right_4_joint": -1.74, "arm_right_5_joint": 1.708,
                   "arm_right_6_joint": -1.402, "arm_right_7_joint": 1.364}
ALIGNMENT_COMMAND = {"torso_lift_joint": 0.056, "arm_right_1_joint": -0.257,
                     "arm_right_2_joint": 0.657, "arm_right_3_joint": -0.558,
                     "arm_right_4_joint": 0.536, "arm_right_5_joint": -0.413,
                     "arm_right_6_joint": 0.871, "arm_right_7_joint": 0.181}


def joint1_motion(iterations: int | None, command: dict[str, float], start: dict[str, float],
                  duration_s: float) -> tuple[float, float, float]:
    """(peak |q̇_1| / limit, joint 1's travel [rad], final joint 2 [rad]) of the simulated MOVO
    under a constant joint-velocity ``command`` from ``start`` for ``duration_s`` at one physics
    step per 100 Hz tick, with ``iterations`` solver iterations (None: the runner's default)."""
    from harvest_sim.sim.robot import LOOP_SOLVER, SolverSettings, configure_solver

    model = RobotModel.load("movo")
    names = list(model.q_names)
    q0 = model.home_q()
    for name, value in start.items():
        q0[model.q_index(name)] = value
    qdot_cmd = np.array([command.get(n, 0.0) for n in names])
    i1 = model.q_index("arm_right_1_joint")
    solver = LOOP_SOLVER if iterations is None else SolverSettings(
        iterations, LOOP_SOLVER.residual_threshold)
    client = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=client)
        robot = SimRobot(robot_urdf("movo"), client)
        p.setTimeStep(0.01, physicsClientId=client)
        configure_solver(client, solver)
        robot.reset(q0, names=names)
        forces = [robot.motor_force(n) for n in names]
        peak = 0.0
        for _ in range(int(round(duration_s / 0.01))):
            robot.command_velocities(names, qdot_cmd, forces)
            p.stepSimulation(physicsClientId=client)
            q, qdot = robot.read_state(names)
            peak = max(peak, abs(float(qdot[i1])) / float(model.qdot_max[i1]))
    finally:
        p.disconnect(physicsClientId=client)
    return peak, float(q[i1] - q0[i1]), float(q[model.q_index("arm_right_2_joint")])


#: Near the alignment (joint 2 at -0.149 rad): the right arm of a grasp posture of single arm
#: seed 4 where the simulated joint 1 stayed 0.014 rad from the controller's state under a
#: 0.071 rad/s command (the rest of the robot here at its home posture).
STALL_START = {"torso_lift_joint": 0.283, "arm_right_1_joint": 0.509, "arm_right_2_joint": -0.149,
               "arm_right_3_joint": -2.45, "arm_right_4_joint": -1.297,
               "arm_right_5_joint": 0.953, "arm_right_6_joint": -1.068,
               "arm_right_7_joint": 1.623}


def test_the_scenarios_solver_keeps_joint_1_on_its_command_through_the_alignment() -> None:
    sc = load_scenario(SCENARIO)
    assert sc.control.physics_substeps == 1
    iterations = sc.control.solver_iterations
    peak, _, q2_end = joint1_motion(iterations, ALIGNMENT_COMMAND, ALIGNMENT_START, 0.8)
    assert q2_end > 0.1  # joint 2 went through 0
    # commanded: 0.37 of the limit; the monitor counts a violation above 1.01
    assert peak < 0.85, peak
    peak_default, _, _ = joint1_motion(None, ALIGNMENT_COMMAND, ALIGNMENT_START, 0.8)
    assert peak_default > 1.01, peak_default  # 60 iterations: joint 1 runs away
    stall = {"arm_right_1_joint": 0.071}
    _, travel, _ = joint1_motion(iterations, stall, STALL_START, 0.3)
    assert travel == pytest.approx(0.0213, rel=0.1), travel
    _, travel_default, _ = joint1_motion(None, stall, STALL_START, 0.3)
    # 60 iterations: it does not follow (in the episode it stalled; here it drifts back)
    assert abs(travel_default - 0.0213) > 0.01, travel_default


#: Postures in contact on the coordinated MOVO (movo_harvest_coordinated, measured q): seed 5,
#: t = 55.0 s, the left palm on the right upper arm; seed 14, t = 40.0 s, the right palm on the
#: left elbow's end of the left upper arm. Lift [m], joints [rad]; the touching links.
PALM_CONTACTS = {
    "left palm on the right upper arm": (
        {"torso_lift_joint": 0.0344, "arm_left_1_joint": -0.1674, "arm_left_2_joint": -0.8037,
         "arm_left_3_joint": -0.921, "arm_left_4_joint": -2.409, "arm_left_5_joint": 1.2286,
         "arm_left_6_joint": -2.1765, "arm_left_7_joint": -0.6826, "arm_right_1_joint": 1.7825,
         "arm_right_2_joint": -1.118, "arm_right_3_joint": -1.1256, "arm_right_4_joint": -1.6189,
         "arm_right_5_joint": -2.0804, "arm_right_6_joint": -2.3789, "arm_right_7_joint": -0.688},
        [("arm_left_tool_link", f"arm_right_{k}_link") for k in (2, 3)],
        "arm_left_tool_link+(0.045, 0.0, 0.0)|upper_arm_right"),
    "right palm on the left elbow": (
        {"torso_lift_joint": 0.0344, "arm_left_1_joint": -2.2976, "arm_left_2_joint": 1.0628,
         "arm_left_3_joint": -1.9487, "arm_left_4_joint": -1.6819, "arm_left_5_joint": 2.3874,
         "arm_left_6_joint": -2.0945, "arm_left_7_joint": 1.8321, "arm_right_1_joint": 0.5513,
         "arm_right_2_joint": -1.3941, "arm_right_3_joint": -0.5833, "arm_right_4_joint": -1.9111,
         "arm_right_5_joint": -0.4867, "arm_right_6_joint": 0.7949, "arm_right_7_joint": -0.278},
        [("arm_right_tool_link", "arm_left_4_link")],
        "arm_right_tool_link+(0.045, 0.0, 0.0)|upper_arm_left"),
}


@pytest.mark.parametrize("case", sorted(PALM_CONTACTS))
def test_the_dual_arm_palm_pairs_see_a_palm_on_the_other_upper_arm(case: str) -> None:
    """Every other pair of the coordinated MOVO reads clear where PyBullet has a palm on the
    other arm's upper arm; the palm-to-capsule pair (dual arm only) reads it inside its minimum."""
    posture, touching, pair = PALM_CONTACTS[case]
    sc = load_scenario(ROOT / "scenarios" / "movo_harvest_coordinated.yaml")
    model = RobotModel.load("movo")
    q = model.home_q()
    for name, value in posture.items():
        q[model.q_index(name)] = value
    assert pybullet_gap(model, q, touching) < 0.005
    profile = RobotProfile.load(model)
    margins = build_harvest_controller(model, profile, sc.harvest, sc.control, 0.284,
                                       sc.world.box.size_m[2]).self_collision_margins(q)
    assert min(v for k, v in margins.items() if k != pair) > 0.0, \
        min(margins.items(), key=lambda kv: kv[1] if kv[0] != pair else np.inf)
    assert margins[pair] < -0.01
    single = build_harvest_controller(model, profile, load_scenario(SCENARIO).harvest,
                                      sc.control, 0.284, sc.world.box.size_m[2])
    assert pair not in single.self_collision_margins(q)  # the single arm keeps its pairs
