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


#: The controller's posture at the start of a stalled ready move (movo_harvest_coordinated seed 4,
#: t = 59.26 s, after a Cartesian transit to the ready poses): the left wrist (joint 6) at its
#: safety threshold, the two tools inside their self-collision pair's activation band.
STUCK_BEFORE_READY = {
    "torso_lift_joint": 0.3392, "arm_left_1_joint": -1.1429, "arm_left_2_joint": -1.2908,
    "arm_left_3_joint": -0.9559, "arm_left_4_joint": -1.4362, "arm_left_5_joint": -1.9561,
    "arm_left_6_joint": -2.38, "arm_left_7_joint": 0.0036, "arm_right_1_joint": 0.0197,
    "arm_right_2_joint": -1.2414, "arm_right_3_joint": 0.3118, "arm_right_4_joint": -2.2424,
    "arm_right_5_joint": -0.2446, "arm_right_6_joint": 0.6025, "arm_right_7_joint": 0.4998,
}


def _ready_rollout(ctl, model, sc, q0: np.ndarray, seconds: float):
    """The controller's joint-space move from ``q0`` to the ready posture (a quintic over 2.4 s,
    then held), integrated on the model; returns (final error [rad], smallest margin of every
    set row to its safety threshold over the move [task units])."""
    from harvest_sim.harvest.skills import quintic

    ready = q0.copy()
    for name, value in sc.harvest.ready_pose.items():
        ready[model.q_index(name)] = value
    idx = ctl.joint_idx
    start, delta = q0[idx].copy(), ready[idx] - q0[idx]
    duration, dt = 2.4, sc.control.dt
    u = ctl.holding_input(q0)
    q = q0.copy()
    clik = ctl.clik
    worst = np.inf
    for k in range(int(round(seconds / dt))):
        x = min(k * dt / duration, 1.0)
        pos, slope = quintic(x)
        u.joint_target = start + pos * delta
        u.joint_velocity = (slope / duration if x < 1.0 else 0.0) * delta
        res = ctl.step(q, u)
        ctl.next_input(u, res)
        q = model.integrate(q, res.zeta, dt)
        vals = [np.asarray(v) for v in clik._fun.call([q, clik._p])]
        for items in clik._layout:
            for kind, _name, slot, _m, th in items:
                if kind != "set":
                    continue
                sigma, lo, hi = (vals[slot + i].ravel() for i in (0, 2, 3))
                worst = min(worst, float(np.min(np.minimum(sigma - lo, hi - sigma) - th.safety)))
    return float(np.max(np.abs(q[idx] - ready[idx]))), worst


def test_set_rows_left_out_when_no_row_is_needed_the_ready_move_arrives(monkeypatch) -> None:
    """Removing the active set rows one at a time left a mode in which the posture stood still
    0.29 rad short of the ready posture (a row pulling its σ to its threshold kept another one
    active); the smallest mode in which every row left out moves inward is taken instead
    (math.md §B.7), and the move arrives without a set row passing its safety threshold."""
    import control.clik as clik_module

    sc = load_scenario(ROOT / "scenarios" / "movo_harvest_coordinated.yaml")
    model = RobotModel.load("movo")
    q0 = model.home_q()
    q0[model.q_index("base_y")] = -sc.world.placement.distance_from_row_m
    q0[model.q_index("base_yaw")] = np.pi / 2
    for name, value in STUCK_BEFORE_READY.items():
        q0[model.q_index(name)] = value

    def controller():
        return build_harvest_controller(model, RobotProfile.load(model), sc.harvest, sc.control,
                                        0.284, sc.world.box.size_m[2])

    err, worst = _ready_rollout(controller(), model, sc, q0, 4.0)
    assert err < 0.01, err
    assert worst > -0.005, worst  # the safety thresholds held (to the 100 Hz step)
    monkeypatch.setattr(clik_module, "MODE_SEARCH_MAX_ROWS", 0)  # the one-by-one tests only
    err_greedy, _ = _ready_rollout(controller(), model, sc, q0, 4.0)
    assert err_greedy > 0.2, err_greedy
