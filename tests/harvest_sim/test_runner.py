"""The control loop on the simulated robot (harvest_sim.runner), with a stand-in controller.

The stand-in high-level controller returns a smooth ζ (base turning while driving, torso lift,
a few arm joints oscillating inside their limits), so these tests check the loop itself: no
teleporting, the intermediate controller tracking q_d, integer rate ratios, safe stops, recording.
"""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
from pydantic import ValidationError

from control.kinematics import RobotModel
from control.resources import robot_urdf
from control.tasks.base import Midpoint, Point, SegmentPoint
from harvest_sim.config.control import ControlConfig
from harvest_sim.exceptions import ScenarioError, SimulationError
from harvest_sim.recording import Recorder
from harvest_sim.runner import ControlStep, PairSpec, Runner, SafetySpec, WallSpec
from harvest_sim.sim_robot import SimRobot

ROBOT = "farming_robot"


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


def stand_in(model: RobotModel):
    """ζ(t): v = 0.2 m/s, ω = 0.3 rad/s, lift up, arm joints 1, 2, 4 oscillating (< limits)."""
    idx = {n: model.zeta_index(n) for n in model.zeta_names}

    def controller(q_d, ctx) -> ControlStep:
        zeta = np.zeros(model.nzeta)
        zeta[idx["base_v"]] = 0.2
        zeta[idx["base_omega"]] = 0.3
        zeta[idx["torso_lift_joint"]] = 0.03
        for side, sign in (("left", 1.0), ("right", -1.0)):
            zeta[idx[f"arm_{side}_2_joint"]] = -0.4 * np.sin(2.0 * ctx.t)
            zeta[idx[f"arm_{side}_4_joint"]] = sign * 0.3 * np.sin(1.5 * ctx.t)
            zeta[idx[f"arm_{side}_7_joint"]] = 0.5
        return ControlStep(zeta, solve_time_s=0.0)

    return controller


def test_runner_never_teleports_and_tracks_q_d(model, plant):
    runner = Runner(plant, model, ControlConfig(), stand_in(model))
    runner.reset(model.home_q())
    runner.run(2.0)
    data = runner.recorder.arrays()
    q, q_d, t = data["q"], data["q_d"], data["t"]
    assert q.shape == (200, model.nq) and np.all(np.isfinite(q))
    assert np.allclose(np.diff(t), 0.01)
    # continuity: no tick moves a joint farther than its velocity limit allows (plus 2 %)
    step = np.abs(np.diff(q, axis=0))
    bound = 1.02 * model.qdot_max * runner.dt + 1e-6
    assert np.all(step <= bound[None, :]), np.argwhere(step > bound[None, :])[:3]
    # the base really drove and turned, the lift really rose: the plant follows the commands
    iyaw, ilift = model.q_index("base_yaw"), model.q_index("torso_lift_joint")
    assert q[-1, iyaw] - q[0, iyaw] == pytest.approx(0.3 * 1.99, abs=0.01)
    assert q[-1, ilift] - q[0, ilift] == pytest.approx(0.03 * 1.99, abs=0.002)
    # the intermediate controller keeps the simulated robot on the high-level state (the small
    # lag left is gravity against the URDF efforts: the head tilt motor is the weakest)
    err = np.abs(q_d - q).max(axis=0)
    assert err.max() < 1e-2, model.q_names[int(err.argmax())]
    assert np.median(err) < 1e-4


def test_q_d_is_integrated_not_measured(model, plant):
    # a plant that cannot move a joint (motor force 0) must not drag q_d with it
    seen = []

    def controller(q_d, ctx):
        seen.append((q_d.copy(), ctx.q.copy()))
        zeta = np.zeros(model.nzeta)
        zeta[model.zeta_index("arm_left_2_joint")] = 0.2
        return ControlStep(zeta)

    runner = Runner(plant, model, ControlConfig(motor_force_scale=1e-9), controller)
    runner.reset(model.home_q())
    runner.run(0.5)
    i = model.q_index("arm_left_2_joint")
    q_d_last, q_last = seen[-1]
    assert q_d_last[i] - model.home_q()[i] == pytest.approx(0.2 * 0.49, abs=1e-9)
    # the limp arms fell under gravity; the high level did not follow them
    arms = [model.q_index(n) for n in model.groups["arm_left"] + model.groups["arm_right"]]
    assert np.max(np.abs(q_last[arms] - q_d_last[arms])) > 0.05
    others = [j for j in arms if j != i]
    assert np.allclose(q_d_last[others], model.home_q()[others])


def test_bad_rate_ratio_is_a_scenario_error(model, plant):
    with pytest.raises(ScenarioError, match=r"physics_rate_hz: .*not an integer multiple.*allowed"):
        Runner(plant, model, ControlConfig(), stand_in(model), physics_rate_hz=250.0)
    with pytest.raises(ValidationError, match="physics_rate_hz 350 is not rate_hz 100"):
        ControlConfig(physics_rate_hz=350.0)
    runner = Runner(plant, model, ControlConfig(), stand_in(model), physics_rate_hz=800.0)
    assert runner.substeps == 8
    assert p.getPhysicsEngineParameters(physicsClientId=plant.client)["fixedTimeStep"] == (
        pytest.approx(0.01 / 8))


def test_nonfinite_command_becomes_a_safe_stop(model, plant):
    def controller(q_d, ctx):
        zeta = np.full(model.nzeta, np.nan if ctx.k % 2 else 0.1)
        return ControlStep(zeta, ok=True, status="ok")

    runner = Runner(plant, model, ControlConfig(), controller)
    runner.reset(model.home_q())
    stats = runner.run(0.2)
    data = runner.recorder.arrays()
    assert stats.qp_failures == 10 and stats.nonfinite_commands == 10
    assert np.all(np.isfinite(data["zeta"])) and np.all(np.isfinite(data["q_d"]))
    assert np.all(data["zeta"][1::2] == 0.0)
    assert data["solver_status"][1].startswith("safe_stop")


def test_reset_only_before_the_run(model, plant):
    runner = Runner(plant, model, ControlConfig(), stand_in(model))
    runner.reset(model.home_q())
    runner.run(0.05)
    with pytest.raises(SimulationError, match="only be set before the run starts"):
        runner.reset(model.home_q())


def test_safety_monitor_measures_the_simulated_robot(model, plant, tmp_path):
    elbow, wrist, tcp = (model.elbow_frame("left"), model.wrist_frame("left"),
                         model.tcp_frame("left"))
    spec = SafetySpec(
        walls=(WallSpec("floor", "base_link", (0, 0, 0), (0, 0, 1),
                        {"elbow": Point(elbow), "tcp": Point(tcp)}, 0.5),),
        pairs=(PairSpec("mid_torso", Midpoint(Point(elbow), Point(wrist)),
                        SegmentPoint.from_primitive(model, "torso"), 0.1),),
    )
    runner = Runner(plant, model, ControlConfig(), stand_in(model), safety=spec)
    q0 = model.home_q()
    runner.reset(q0)
    runner.run(0.3)
    data = runner.recorder.arrays()
    base_z = model.frame_pose("base_link", q0)[2, 3]
    expected = [model.frame_pose(f, q0)[2, 3] - base_z for f in (elbow, tcp)]
    assert data["wall_distance"][0] == pytest.approx(expected, abs=1e-6)
    assert list(data["wall_distance_names"]) == ["floor:elbow", "floor:tcp"]
    assert np.all(np.isfinite(data["self_collision_distance"]))
    assert data["joint_margin"].shape[1] == len(data["joint_margin_names"])
    path = runner.recorder.write(tmp_path)
    with np.load(path) as npz:
        for key in ("t", "q", "q_names", "zeta", "zeta_names", "q_d", "solver_status",
                    "solve_time", "phase", "wall_distance", "wall_distance_names"):
            assert key in npz.files, key


def test_recorder_aligns_late_series_and_rejects_changed_names():
    rec = Recorder(["a"], ["z"])
    rec.begin_tick(0.0)
    rec.begin_tick(0.01)
    rec.series("late", ["x", "y"], [1.0, 2.0])
    arrays = rec.arrays()
    assert arrays["late"].shape == (2, 2) and np.all(np.isnan(arrays["late"][0]))
    rec.begin_tick(0.02)
    with pytest.raises(SimulationError, match="names changed"):
        rec.series("late", ["x", "w"], [1.0, 2.0])


def test_application_joints_are_driven_directly(model, plant):
    # the head and fingers are not in ζ: the application moves them (here: pan to 0.5 rad)
    def controller(q_d, ctx):
        if ctx.k == 0:
            ctx.runner.set_app_joint_target("head_1_joint", 0.5)
            ctx.runner.set_app_joint_rate("gripper_left_left_finger_joint", -0.01)
        return ControlStep(np.zeros(model.nzeta))

    runner = Runner(plant, model, ControlConfig(), controller)
    assert set(runner.app_joints) == set(model.groups["head"] + model.groups["fingers"])
    runner.reset(model.home_q())
    runner.run(1.0)
    data = runner.recorder.arrays()
    pan = model.q_index("head_1_joint")
    assert data["q_d"][-1, pan] == pytest.approx(0.5, abs=1e-9)
    assert data["q"][-1, pan] == pytest.approx(0.5, abs=5e-3)
    # never faster than the joint's limit on the way
    assert np.max(np.abs(np.diff(data["q_d"][:, pan]))) <= model.qdot_max[pan] * 0.01 + 1e-12
    finger = model.q_index("gripper_left_left_finger_joint")
    assert data["q_d"][-1, finger] < model.home_q()[finger]
    with pytest.raises(SimulationError, match="not an application joint; allowed: head_1_joint"):
        runner.set_app_joint_rate("arm_left_1_joint", 0.1)
