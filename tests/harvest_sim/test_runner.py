"""The control loop on the simulated robot (harvest_sim.sim.runner), with a stand-in controller.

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
from harvest_sim.sim.robot import SimRobot
from harvest_sim.sim.runner import (
    KINEMATIC_AGREEMENT_M,
    ControlStep,
    PairSpec,
    Runner,
    SafetySpec,
    WallSpec,
)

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


def test_recorder_checks_tuple_names_once_and_list_names_every_tick():
    # the loop passes the same tuple every tick (checked once); a list may change in place
    rec = Recorder(["a"], ["z"])
    names = ("x", "y")
    rec.begin_tick(0.0)
    rec.series("s", names, [1.0, 2.0])
    rec.begin_tick(0.01)
    rec.series("s", names, np.array([3.0, 4.0]))
    assert rec.get("s").tolist() == [[1.0, 2.0], [3.0, 4.0]]
    with pytest.raises(SimulationError, match="names changed"):
        rec.series("s", ("x", "w"), [1.0, 2.0])
    listed = ["x", "y"]
    rec.series("s", listed, [5.0, 6.0])
    listed[1] = "w"
    with pytest.raises(SimulationError, match="names changed"):
        rec.series("s", listed, [5.0, 6.0])
    with pytest.raises(SimulationError, match="3 values for 2 names"):
        rec.series("s", names, [1.0, 2.0, 3.0])
    assert rec.get("s").tolist() == [[1.0, 2.0], [5.0, 6.0]]


def test_a_zero_length_segment_is_measured_as_its_point(model, plant):
    # a degenerate capsule (both ends at one point) is the distance to that point minus radius
    tcp, elbow = model.tcp_frame("left"), model.elbow_frame("left")
    spec = SafetySpec(pairs=(
        PairSpec("tcp_ball", Point(tcp), SegmentPoint(elbow, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                                      0.05), 0.0),
        PairSpec("tcp_torso", Point(tcp), SegmentPoint.from_primitive(model, "torso"), 0.0),
        PairSpec("tcp_elbow", Point(tcp), Point(elbow), 0.0)))
    runner = Runner(plant, model, ControlConfig(), stand_in(model), safety=spec)
    runner.reset(model.home_q())
    runner.run(0.1)
    pairs = runner.recorder.get("self_collision_distance")
    np.testing.assert_allclose(pairs[:, 0], pairs[:, 2] - 0.05, rtol=0, atol=1e-12)
    assert np.all(np.isfinite(pairs[:, 1]))


def test_velocity_commands_leave_out_each_newly_gripped_hand(plant):
    # the loop commands every joint each tick; the joints it may command are kept between
    # calls, and change when another hand's grip starts
    names = list(plant.movable_joints)
    fingers = {side: [j for j in plant.finger_joints if j.startswith(f"gripper_{side}_")]
               for side in ("left", "right")}
    opening = np.array([0.05 if n in plant.finger_joints else 0.0 for n in names])
    plant.reset(dict.fromkeys(plant.finger_joints, 0.02))   # half open, driven by the loop

    def gaps() -> dict[str, float]:
        return {side: float(np.sum(plant.read_q(js))) for side, js in fingers.items()}

    def command_opening(steps: int) -> dict[str, float]:
        before = gaps()
        for _ in range(steps):
            plant.command_velocities(names, opening)
            p.stepSimulation(physicsClientId=plant.client)
        return {side: gap - before[side] for side, gap in gaps().items()}

    plant.grip("left")
    change = command_opening(30)
    assert change["left"] < -1e-3 and change["right"] > 1e-3   # left gripped, right commanded
    plant.reset(dict.fromkeys(fingers["right"], 0.02))
    plant.grip("right")
    change = command_opening(30)
    assert change["right"] < -1e-3                              # now the right grip holds too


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


def _reference_measure(monitor, spec):
    """The monitor's distances one point at a time from ``link_pose`` (the unbatched formulas)."""
    walls, pairs = [], []
    for wall in spec.walls:
        if wall.frame == "world":
            origin, normal = np.asarray(wall.origin, float), np.asarray(wall.normal, float)
        else:
            pose = monitor.plant.link_pose(wall.frame)
            origin = pose[:3, :3] @ np.asarray(wall.origin, float) + pose[:3, 3]
            normal = pose[:3, :3] @ np.asarray(wall.normal, float)
        walls += [float(normal @ (monitor.point(pt) - origin)) for pt in wall.points.values()]
    for pair in spec.pairs:
        pa = monitor.point(pair.a)
        if isinstance(pair.b, SegmentPoint):
            pose = monitor.plant.link_pose(pair.b.link)
            a = pose[:3, :3] @ np.asarray(pair.b.a) + pose[:3, 3]
            b = pose[:3, :3] @ np.asarray(pair.b.b) + pose[:3, 3]
            s = np.clip((pa - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
            pairs.append(np.linalg.norm(pa - (a + s * (b - a))) - pair.b.radius)
        else:
            pairs.append(np.linalg.norm(pa - monitor.point(pair.b)))
    return np.array(walls), np.array(pairs)


def test_batched_safety_monitor_equals_the_per_point_reference(model, plant):
    # every kind of point and wall: world and link walls, Midpoint, segment and point partners
    el, wr, tcp = model.elbow_frame("left"), model.wrist_frame("left"), model.tcp_frame("left")
    torso = SegmentPoint.from_primitive(model, "torso")
    spec = SafetySpec(
        walls=(WallSpec("floor", "world", (0, 0, 0.1), (0, 0, 1),
                        {"elbow": Point(el), "tcp": Point(tcp, (0.0, 0.0, 0.02))}, 0.5),
               WallSpec("side", "base_link", (0.3, 0, 0), (-1, 0, 0),
                        {"wrist": Point(wr), "mid": Midpoint(Point(el), Point(wr))}, 0.05)),
        pairs=(PairSpec("mid_torso", Midpoint(Point(el), Point(wr)), torso, 0.1),
               PairSpec("tcp_torso", Point(tcp), torso, 0.1),
               PairSpec("tcps", Point(tcp), Point(model.tcp_frame("right")), 0.1)),
    )
    worst, worst_links = [], []

    def check(ctx):
        monitor = ctx.runner.monitor
        got = monitor.measure(ctx.q, ctx.qdot)
        walls, pairs = _reference_measure(monitor, spec)
        worst.append(max(np.abs(got["wall_distance"] - walls).max(),
                         np.abs(got["self_collision_distance"] - pairs).max()))
        # the batched link-state path (the fallback) against the same per-point formulas
        links = monitor._link_state_distances()
        worst_links.append(np.abs(links - np.concatenate((walls, pairs))).max())

    runner = Runner(plant, model, ControlConfig(), stand_in(model), safety=spec, on_tick=check)
    # measured through the URDF chain from the encoders: PyBullet's link frames (from its
    # centre-of-mass frames) agree to ~1e-7 m
    assert runner.monitor._kinematic is not None
    runner.reset(model.home_q())
    runner.run(0.5)
    assert len(worst) == 50 and max(worst) < KINEMATIC_AGREEMENT_M
    assert max(worst_links) < 1e-9
    data = runner.recorder.arrays()
    assert data["wall_distance"].shape == (50, 4) and data["self_collision_distance"].shape == (
        50, 3)
    # the per-link poses of one batched query are link_pose's
    names = ["world", "base_link", el, tcp]
    batched = plant.link_poses(names)
    for name, pose in zip(names, batched):
        np.testing.assert_allclose(pose, plant.link_pose(name), atol=1e-12)


def test_runner_uses_the_loop_solver_and_times_each_part(model, plant):
    from harvest_sim.sim.robot import LOOP_SOLVER
    from harvest_sim.sim.runner import TICK_PARTS

    runner = Runner(plant, model, ControlConfig(), stand_in(model))
    params = p.getPhysicsEngineParameters(physicsClientId=plant.client)
    assert params["numSolverIterations"] == LOOP_SOLVER.iterations
    runner.reset(model.home_q())
    runner.run(0.1)
    per = runner.timing.per_tick_ms()
    assert runner.timing.ticks == 10 and set(TICK_PARTS) <= set(per)
    assert per["total"] == pytest.approx(sum(per[k] for k in TICK_PARTS))
    assert runner.stats.wall_time_s > 0.0
    q, qdot = plant.read_state(model.q_names)
    np.testing.assert_array_equal(q, plant.read_q(model.q_names))
    np.testing.assert_array_equal(qdot, plant.read_qdot(model.q_names))


def test_recorder_grows_and_keeps_rows_aligned():
    from harvest_sim.recording import INITIAL_CAPACITY

    rec = Recorder(["a"], ["z"])
    n = INITIAL_CAPACITY + 5
    for k in range(n):
        rec.begin_tick(0.01 * k)
        rec.series("x", ["x0", "x1"], [k, -k])
        if k % 2:
            rec.series("odd", ["v"], [float(k)])
            rec.label("phase", f"p{k}")
    arrays = rec.arrays()
    assert arrays["t"].shape == (n,) and arrays["x"].shape == (n, 2)
    assert arrays["x"][-1].tolist() == [n - 1, -(n - 1)]
    assert np.isnan(arrays["odd"][0, 0]) and arrays["odd"][3, 0] == 3.0
    assert np.isnan(arrays["odd"][-1, 0]) == ((n - 1) % 2 == 0)
    # a tick without a label repeats the previous one ("" before the first)
    assert list(arrays["phase"][:4]) == ["", "p1", "p1", "p3"]
    assert rec.get("x").shape == (n, 2) and rec.names("x") == ["x0", "x1"]
    with pytest.raises(SimulationError, match="3 values for 2 names"):
        rec.series("x", ["x0", "x1"], [1.0, 2.0, 3.0])


def test_monitor_of_a_moved_body_measures_its_link_states(model, plant, caplog):
    # the body's root 0.5 m away from the world origin: the URDF chain (rooted at the origin)
    # puts the elbow 0.5 m off in the world, so with a wall in the world frame the monitor reads
    # the body's link states; distances between links do not move with the root
    p.resetBasePositionAndOrientation(plant.body_id, [0.5, 0.0, 0.0], [0, 0, 0, 1],
                                      physicsClientId=plant.client)
    elbow = Point(model.elbow_frame("left"))
    wall = WallSpec("x", "world", (0, 0, 0), (1, 0, 0), {"elbow": elbow}, 0.0)
    pair = PairSpec("elbows", elbow, Point(model.elbow_frame("right")), 0.0)
    with caplog.at_level("WARNING"):
        moved = Runner(plant, model, ControlConfig(), stand_in(model),
                       safety=SafetySpec(walls=(wall,), pairs=(pair,)))
    assert moved.monitor._kinematic is None and "link states" in caplog.text
    q = np.asarray(plant.read_q(model.q_names))
    got = moved.monitor.measure(q, np.zeros_like(q))
    assert got["wall_distance"][0] == pytest.approx(plant.link_pose(elbow.frame)[0, 3], abs=1e-9)
    pairs_only = Runner(plant, model, ControlConfig(), stand_in(model),
                        safety=SafetySpec(pairs=(pair,)))
    assert pairs_only.monitor._kinematic is not None
    assert pairs_only.monitor.measure(q, np.zeros_like(q))["self_collision_distance"][0] == \
        pytest.approx(got["self_collision_distance"][0], abs=KINEMATIC_AGREEMENT_M)
