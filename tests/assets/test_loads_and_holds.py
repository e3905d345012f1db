"""Each robot loads in PyBullet DIRECT, holds its home pose under zero-velocity motors, and the
SimRobot adapter maps names, frames, velocities and fingers correctly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as p
import pytest
import yaml

from harvest_sim.exceptions import HarvestSimError
from harvest_sim.sim.robot import HOLD_SOLVER, SimRobot

ROOT = Path(__file__).resolve().parents[2]
ROBOTS = ["farming_robot", "tiago_farming", "movo"]
PHYSICS_DT = 1.0 / 240.0
HOLD_STEPS = 2400  # 10 s simulated


def _urdf(name: str) -> Path:
    return ROOT / "assets" / "robots" / name / f"{name}.urdf"


def _home(name: str) -> dict[str, float]:
    return yaml.safe_load((ROOT / "assets" / "robots" / name / "robot.yaml").read_text())["home"]


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    p.setGravity(0, 0, -9.81, physicsClientId=cid)
    p.setTimeStep(PHYSICS_DT, physicsClientId=cid)
    yield cid
    p.disconnect(physicsClientId=cid)


@pytest.mark.parametrize("name", ROBOTS)
def test_holds_home_for_10_s(name, client):
    # open loop (no intermediate controller): the strict solver settings must hold the pose
    robot = SimRobot(_urdf(name), client)
    params = p.getPhysicsEngineParameters(physicsClientId=client)
    assert params["numSolverIterations"] == HOLD_SOLVER.iterations
    robot.reset(_home(name))
    names = robot.movable_joints
    q0 = robot.read_q(names)
    robot.hold()
    for _ in range(HOLD_STEPS):
        p.stepSimulation(physicsClientId=client)
    q = robot.read_q(names)
    robot.check_finite()
    err = np.abs(q - q0)
    worst = names[int(err.argmax())]
    print(f"{name}: max joint error after 10 s = {err.max():.2e} ({worst})")
    assert err.max() < 1e-3, f"{name}: {worst} moved {err.max():.2e}"
    assert np.abs(robot.read_qdot(names)).max() < 1e-3
    assert robot.self_contacts() == [], "home pose must be free of self-contact"


@pytest.mark.parametrize("name", ["farming_robot", "tiago_farming"])
def test_tiago_arm_matches_robots_md_at_home(name, client):
    """Flange, elbow, wrist positions of robots.md A.2 (PAL home, lift 0.15 m).

    robots.md gives them in TIAGo's base_link, where torso_lift_link is at (-0.062, 0, 0.790 + q).
    """
    robot = SimRobot(_urdf(name), client, self_collision=False)
    robot.reset(_home(name))
    carrier = "torso_yaw_link" if name == "farming_robot" else "torso_lift_link"
    world_to_torso = np.linalg.inv(robot.link_pose(carrier))
    offset = np.array([-0.062, 0.0, 0.790 + 0.15])

    def in_tiago_base(link):
        return (world_to_torso @ robot.link_pose(link))[:3, 3] + offset

    np.testing.assert_allclose(in_tiago_base("arm_left_tool_link"), [0.1547, 0.2282, 0.4657],
                               atol=1e-4)
    np.testing.assert_allclose(in_tiago_base("arm_right_tool_link"), [0.1533, -0.2255, 0.4657],
                               atol=1e-4)
    assert in_tiago_base("arm_left_elbow_link")[2] == pytest.approx(0.4251, abs=1e-4)
    assert in_tiago_base("arm_left_wrist_link")[2] == pytest.approx(0.4203, abs=1e-4)
    # camera at zero pan/tilt: (0.2158, 0, 0.968 + q_lift)
    np.testing.assert_allclose(in_tiago_base("xtion_link"), [0.2158, 0.0, 0.968 + 0.15], atol=1e-4)


@pytest.mark.parametrize("name", ROBOTS)
def test_tcp_sits_between_the_fingertips_along_the_approach(name, client):
    robot = SimRobot(_urdf(name), client, self_collision=False)
    robot.reset(_home(name))
    for side in ("left", "right"):
        tcp = robot.link_pose(f"arm_{side}_tcp_link")
        flange = robot.link_pose(f"arm_{side}_tool_link")
        wrist = robot.link_pose(f"arm_{side}_wrist_link")
        lf = robot.link_pose(f"gripper_{side}_left_finger_link")[:3, 3]
        rf = robot.link_pose(f"gripper_{side}_right_finger_link")[:3, 3]
        d = tcp[:3, 3] - flange[:3, 3]
        assert np.linalg.norm(d) == pytest.approx(0.16, abs=1e-6)
        assert tcp[:3, 2] @ d / np.linalg.norm(d) == pytest.approx(1.0, abs=1e-6)
        assert tcp[:3, 2] @ (flange[:3, 3] - wrist[:3, 3]) >= 0.0  # approach points away
        closing = (lf - rf) / np.linalg.norm(lf - rf)
        assert abs(tcp[:3, 0] @ closing) == pytest.approx(1.0, abs=1e-6)
        # the TCP lies on the plane midway between the fingers
        assert tcp[:3, 0] @ (tcp[:3, 3] - (lf + rf) / 2) == pytest.approx(0.0, abs=1e-6)


def test_velocity_command_moves_joint_at_rate(client):
    robot = SimRobot(_urdf("farming_robot"), client)
    robot.reset(_home("farming_robot"))
    names = ["torso_lift_joint", "arm_right_1_joint", "base_x", "base_yaw"]
    q0 = robot.read_q(names)
    rates = np.array([0.05, 0.3, 0.2, -0.25])
    robot.command_velocities(names, rates)
    for _ in range(240):
        p.stepSimulation(physicsClientId=client)
    np.testing.assert_allclose(robot.read_q(names) - q0, rates * 1.0, atol=2e-3)
    np.testing.assert_allclose(robot.read_qdot(names), rates, atol=1e-3)


def test_fingers_open_and_close(client):
    robot = SimRobot(_urdf("farming_robot"), client)
    robot.reset(_home("farming_robot"))
    robot.set_fingers(0.0, side="left")
    for _ in range(240):
        p.stepSimulation(physicsClientId=client)
    left = ["gripper_left_left_finger_joint", "gripper_left_right_finger_joint"]
    right = ["gripper_right_left_finger_joint", "gripper_right_right_finger_joint"]
    np.testing.assert_allclose(robot.read_q(left), 0.0, atol=1e-3)
    np.testing.assert_allclose(robot.read_q(right), 0.04, atol=1e-3)
    assert robot.self_contacts() == []  # closed fingers leave a gap
    with pytest.raises(HarvestSimError, match=r"finger opening 0.1 m outside \[0.0, 0.04\]"):
        robot.set_fingers(0.1)
    with pytest.raises(HarvestSimError, match="no finger joints for side 'middle'"):
        robot.set_fingers(0.01, side="middle")


def test_names_and_errors(client):
    robot = SimRobot(_urdf("movo"), client)
    assert robot.link_index("world") == -1
    assert robot.joint_types["arm_left_1_joint"] == "continuous"
    assert robot.joint_types["arm_left_2_joint"] == "revolute"
    assert robot.joint_lower["arm_left_2_joint"] == pytest.approx(-2.238)
    with pytest.raises(HarvestSimError, match="has no joint 'elbow'; movable joints: base_x"):
        robot.read_q(["elbow"])
    with pytest.raises(HarvestSimError, match="has no link 'hand'"):
        robot.link_pose("hand")
    with pytest.raises(HarvestSimError, match="joint 'arm_left_tool_joint' is fixed"):
        robot.read_q(["arm_left_tool_joint"])
    with pytest.raises(HarvestSimError, match="3 velocities for 2 joints"):
        robot.command_velocities(["base_x", "base_y"], [0.0, 0.0, 0.0])
    with pytest.raises(HarvestSimError, match="needs names of the same length"):
        robot.reset(np.zeros(3))


def test_reset_with_array_in_given_order(client):
    robot = SimRobot(_urdf("tiago_farming"), client)
    names = ["arm_left_4_joint", "torso_lift_joint", "base_yaw"]
    robot.reset(np.array([1.0, 0.2, -0.5]), names=names)
    np.testing.assert_allclose(robot.read_q(names), [1.0, 0.2, -0.5])
    pose = robot.link_pose("base_footprint")
    assert pose[0, 0] == pytest.approx(np.cos(-0.5))


def test_arm_to_arm_contact_is_reported(client):
    """Self-collision is on between the arms: crossing them in front of the body shows up."""
    robot = SimRobot(_urdf("tiago_farming"), client)
    q = _home("tiago_farming")
    q.update({"arm_left_1_joint": 1.5, "arm_right_1_joint": 1.5})  # both swing inwards
    robot.reset(q)
    p.performCollisionDetection(physicsClientId=client)
    pairs = {tuple(sorted((c["link_a"], c["link_b"]))) for c in robot.self_contacts()}
    assert any(a.startswith("arm_left") or a.startswith("gripper_left") for pair in pairs
               for a in pair), pairs
    d = robot.closest_distance("arm_left_7_link", "arm_right_7_link", max_distance=2.0)
    assert np.isfinite(d)
