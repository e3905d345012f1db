"""The intermediate controller's per-joint gain (seed Eq. 6: q̇_ref = q̇_d + K_c (q_d − q), K_c a
diagonal matrix) on the simulated robot: ``control.intermediate_gain`` as one number or as a
mapping joint name → gain."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
from pydantic import ValidationError

from control.kinematics import RobotModel
from control.resources import robot_urdf
from harvest_sim.config.control import DEFAULT_INTERMEDIATE_GAIN, ControlConfig
from harvest_sim.exceptions import ScenarioError
from harvest_sim.scenario import load_scenario
from harvest_sim.sim.robot import SimRobot
from harvest_sim.sim.runner import ControlStep, Runner

ROBOT = "farming_robot"
FAST, SLOW = "arm_left_2_joint", "arm_right_2_joint"  # mirrored joints, same load


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.load(ROBOT)


@pytest.fixture()
def plant():
    client = p.connect(p.DIRECT)
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    robot = SimRobot(robot_urdf(ROBOT), client)
    yield robot
    p.disconnect(physicsClientId=client)


def hold(model):
    """A high level that holds its state (ζ = 0): only the intermediate controller acts."""
    return lambda q_d, ctx: ControlStep(np.zeros(model.nzeta))


def offset_run(model, plant, config, offset=0.05, seconds=0.3):
    """q_d of FAST and SLOW moved ``offset`` [rad] from the robot's q at t = 0; returns the
    recorded arrays and the runner."""
    runner = Runner(plant, model, config, hold(model))
    runner.reset(model.home_q())
    for name in (FAST, SLOW):
        runner.q_d[model.q_index(name)] += offset
    runner.run(seconds)
    return runner.recorder.arrays(), runner


def test_each_joint_converges_at_its_own_gain_on_the_simulated_robot(model, plant):
    gains = {FAST: 20.0, SLOW: 2.0}
    data, runner = offset_run(model, plant, ControlConfig(intermediate_gain=gains))
    i_fast, i_slow = model.q_index(FAST), model.q_index(SLOW)
    names = list(data["qdot_ref_names"])
    # the first command is exactly K_i (q_d − q) of each joint; every other joint keeps 5 1/s
    first = data["qdot_ref"][0]
    error0 = data["q_d"][0] - data["q"][0]
    assert first[names.index(FAST)] == pytest.approx(20.0 * error0[i_fast], rel=1e-12)
    assert first[names.index(SLOW)] == pytest.approx(2.0 * error0[i_slow], rel=1e-12)
    expected = np.full(model.nq, DEFAULT_INTERMEDIATE_GAIN)
    expected[[i_fast, i_slow]] = 20.0, 2.0
    np.testing.assert_array_equal(runner.intermediate_gains, expected)
    # the simulated joints close the gap like (1 − K T)^k: after 0.1 s the fast joint has closed
    # 1 − 0.8^10 = 89 % of it, the slow one 1 − 0.98^10 = 18 % (the motors lag by one step)
    err = np.abs(data["q_d"] - data["q"])
    k = 10
    closed_fast = 1.0 - err[k, i_fast] / err[0, i_fast]
    closed_slow = 1.0 - err[k, i_slow] / err[0, i_slow]
    assert closed_fast == pytest.approx(1.0 - 0.8**k, abs=0.03)
    assert closed_slow == pytest.approx(1.0 - 0.98**k, abs=0.01)
    assert err[-1, i_fast] < 0.01 * err[0, i_fast] < err[-1, i_slow]


def test_one_gain_still_applies_to_every_joint(model, plant):
    data, runner = offset_run(model, plant, ControlConfig(intermediate_gain=8.0), seconds=0.05)
    np.testing.assert_array_equal(runner.intermediate_gains, np.full(model.nq, 8.0))
    names = list(data["qdot_ref_names"])
    error0 = data["q_d"][0] - data["q"][0]
    for name in (FAST, SLOW):
        assert data["qdot_ref"][0][names.index(name)] == pytest.approx(
            8.0 * error0[model.q_index(name)], rel=1e-12)


def test_unknown_joint_names_and_bad_gains_are_one_line_errors(model, plant, tmp_path):
    config = ControlConfig(intermediate_gain={"arm_left_9_joint": 3.0})
    with pytest.raises(ScenarioError, match=r"^control\.intermediate_gain: unknown joint "
                                            r"arm_left_9_joint; allowed: base_x, base_y"):
        Runner(plant, model, config, hold(model))
    with pytest.raises(ValidationError, match=r"intermediate_gain\.arm_left_1_joint = 200 1/s"):
        ControlConfig(intermediate_gain={"arm_left_1_joint": 200.0})
    path = tmp_path / "gain.yaml"
    path.write_text("schema: harvest-sim/scenario/1\nname: gain\n"
                    "validation: {case: uncoordinated_motion}\n"
                    "control: {intermediate_gain: [1, 2]}\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{path}: control.intermediate_gain: ")
    assert "allowed: a number [1/s] or a mapping joint name → number" in message
    path.write_text(path.read_text().replace("[1, 2]", "{arm_left_4_joint: 12.5}"))
    assert load_scenario(path).control.intermediate_gain == {"arm_left_4_joint": 12.5}
