"""Issue 16: the harvest scenarios of the MOVO (Set-Based CLIK) and of the TIAGo++-based robot load
and validate; the CLIK-backed harvest controller moves the simulated MOVO's tool towards a target
while its set-based joint-limit task holds a joint near its limit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from control.kinematics import RobotModel
from control.resources import robot_urdf
from harvest_sim.harvest.clik_controller import (
    STATE_KEY,
    ClikHarvestController,
    build_harvest_controller,
)
from harvest_sim.harvest.controller import HarvestController
from harvest_sim.robot_profile import RobotProfile
from harvest_sim.scenario import load_scenario
from harvest_sim.sim.robot import SimRobot
from harvest_sim.sim.runner import ControlStep, Runner

ROOT = Path(__file__).resolve().parents[2]
NEW = {"movo_harvest_single_arm": ("movo", "clik", "single_arm"),
       "movo_harvest_coordinated": ("movo", "clik", "dual_arm"),
       "harvest_tiago_single_arm": ("tiago_farming", "hqp", "single_arm")}


@pytest.mark.parametrize("name", sorted(NEW))
def test_new_harvest_scenarios_load_and_validate(name: str) -> None:
    sc = load_scenario(ROOT / "scenarios" / f"{name}.yaml")
    robot, controller, mode = NEW[name]
    assert (sc.name, sc.robot, sc.control.controller, sc.harvest.mode) == \
        (name, robot, controller, mode)
    model = RobotModel.load(robot)
    # every ready-pose joint is the robot's (tiago_farming has no torso_yaw_joint)
    assert set(sc.harvest.ready_pose) <= set(model.q_names)
    assert RobotProfile.load(model).hands["right"].blade is not None  # it cuts


def test_the_controller_field_is_validated() -> None:
    from pydantic import ValidationError

    from harvest_sim.config.control import ControlConfig

    assert ControlConfig().controller == "hqp"
    with pytest.raises(ValidationError, match="controller"):
        ControlConfig(controller="mpc")
    with pytest.raises(ValidationError, match="set_gain"):
        ControlConfig(clik={"set_gain": 500.0})


@pytest.fixture(scope="module")
def movo_clik():
    sc = load_scenario(ROOT / "scenarios" / "movo_harvest_single_arm.yaml")
    model = RobotModel.load("movo")
    ctl = build_harvest_controller(model, RobotProfile.load(model), sc.harvest, sc.control,
                                   0.284, sc.world.box.size_m[2])
    return sc, model, ctl


def test_clik_step_is_a_function_of_its_input(movo_clik) -> None:
    """The set-task activation travels in the input: a rollout on a copy is the live motion."""
    sc, model, ctl = movo_clik
    q = model.home_q()
    for name, value in sc.harvest.ready_pose.items():
        q[model.q_index(name)] = value
    j2 = model.q_index("arm_right_2_joint")
    q[j2] = model.q_lower[j2] + 0.12  # inside the activation band: the set task enters
    u = ctl.holding_input(q)
    u.poses["right"] = u.poses["right"].copy()
    u.poses["right"][1, 3] -= 0.10  # to the right: towards joint 2's limit
    first = ctl.step(q, u.copy())
    ctl.next_input(u, first)
    assert u.extra[STATE_KEY]  # the activation is carried
    live, rolled = u.copy(), u.copy()
    ctl.step(q, ctl.holding_input(q))  # a step on another input leaves no trace
    a, b = ctl.step(q, live), ctl.step(q, rolled)
    assert np.array_equal(a.zeta, b.zeta) and a.set_state == b.set_state


def test_clik_harvest_controller_reaches_towards_a_target_with_the_joint_limit_held(
        movo_clik) -> None:
    sc, model, ctl = movo_clik
    assert isinstance(ctl, ClikHarvestController) and isinstance(ctl, HarvestController)
    ctl.activity.clear()
    q0 = model.home_q()
    for name, value in sc.harvest.ready_pose.items():
        q0[model.q_index(name)] = value
    # the right shoulder's joint 2 starts inside its set task's activation band at its lower limit
    j2 = model.q_index("arm_right_2_joint")
    th = sc.control.clik
    q0[j2] = model.q_lower[j2] + th.joint_limit_safety_margin_rad + \
        0.5 * th.joint_limit_activation_margin_rad
    u = ctl.holding_input(q0)
    target = u.poses["right"].copy()
    target[:3, 3] += [0.0, -0.10, 0.0]  # to the right: the arm would swing joint 2 past it
    u.poses["right"] = target
    client = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=client)
        plant = SimRobot(robot_urdf("movo"), client)

        def controller(q_d, ctx) -> ControlStep:
            res = ctl.step(q_d, u)
            ctl.count(res)
            ctl.next_input(u, res)
            return ControlStep.of(res)

        runner = Runner(plant, model, sc.control, controller)
        runner.reset(q0)
        err0 = float(np.linalg.norm(target[:3, 3] - model.frame_pose(ctl.tcp["right"], q0)[:3, 3]))
        runner.run(1.5)
        data = runner.recorder.arrays()
    finally:
        p.disconnect(physicsClientId=client)
    q_end = data["q"][-1]
    err = float(np.linalg.norm(target[:3, 3] - model.frame_pose(ctl.tcp["right"], q_end)[:3, 3]))
    assert err < 0.1 * err0, (err0, err)
    # the set-based joint-limit task was active and held joint 2 near its safety threshold
    assert ctl.activity.get("limit:arm_right_2_joint:lo", 0) > 0, ctl.activity
    k = list(data["q_names"]).index("arm_right_2_joint")
    assert float(np.min(data["q"][:, k])) > model.q_lower[j2] + 0.5 * th.joint_limit_safety_margin_rad
    assert STATE_KEY in u.extra
