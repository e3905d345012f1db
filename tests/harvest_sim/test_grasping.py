"""The grasp physics: stems the fingers stop on, a grip found from contacts, a blade that cuts
the stem it crosses, and what the hand senses (harvest_sim/world/grasping.py, sensing.py).

Every test runs on the real world of ``harvest_single_arm`` (seed 0) with the farming robot, at
the harvest scenarios' physics step (10 ms) and the closed loop's solver settings, every joint
held as the loop holds it (:class:`Scene`). The hand is put in place by resetting the joints to
an IK solution (control.ik.solve_ik) with the torso lift at home, so the head stays under the
pergola; the fingers grip and open through ``world.grasping``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import pybullet as p
import pytest

from control import RobotModel
from control.ik import solve_ik
from harvest_sim.config.camera import CameraConfig
from harvest_sim.robot_profile import RobotProfile
from harvest_sim.scenario import load_scenario
from harvest_sim.sensing import GripperState, SensingThresholds, is_holding, is_loaded
from harvest_sim.sim.robot import LOOP_SOLVER, configure_solver
from harvest_sim.sim.robot_io import RobotIO
from harvest_sim.world import World
from harvest_sim.world.grapes import PEDUNCLE_LINK
from harvest_sim.world.grasping import GraspSettings, _segment_distance
from harvest_sim.world.hands import com_frame
from harvest_sim.world.vineyard import CANE_RADIUS, SolidPiece, create_vine_collision

SMALL_CAMERA = CameraConfig(width=160, height=120)
DT = 0.01            # the harvest scenarios' physics step [s] (100 Hz control, 1 substep)
TARGET = 2           # seed 0: a bunch in front of the right arm; its neighbour is bunch 3
NEIGHBOUR = 3
APPROACH = np.array([0.0, 1.0, 0.0])   # towards the row (the robot faces +y)
SENSE = SensingThresholds()
G = 9.81


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.load("farming_robot")


#: the harvest scenarios' intermediate gain K of q_ref = q_d_dot + K (q_d - q) [1/s]
GAIN = 5.0


@dataclass
class Scene:
    """The world, with its joints held as the closed loop holds them (harvest_sim.sim.runner):
    before each physics step the velocity motors (at their force limits) get K (q_d - q); the
    fingers are the grasp model's (world.grasping.close / open: the simulated robot leaves them
    out of those commands)."""

    client: int
    world: World
    model: RobotModel
    q_d: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        configure_solver(self.client, LOOP_SOLVER)
        joints = self.robot.movable_joints
        self.q_d = dict(zip(joints, self.robot.read_q(joints)))

    @property
    def robot(self):
        return self.world.robot

    @property
    def grasping(self):
        return self.world.grasping

    def _drive(self) -> None:
        names = list(self.q_d)
        q = self.robot.read_q(names)
        self.robot.command_velocities(names, [GAIN * (self.q_d[n] - qi)
                                              for n, qi in zip(names, q)])

    def step(self, n: int) -> None:
        for _ in range(n):
            self._drive()
            p.stepSimulation(physicsClientId=self.client)
            self.grasping.update()
            self.world.contacts.update()

    def solve(self, poses: dict[str, np.ndarray], torso: bool = True) -> dict[str, float]:
        """IK of the arms of ``poses`` (side -> TCP pose) and, with ``torso``, the torso yaw
        (the lift stays at home); returns joint name -> value."""
        model = self.model
        joints = (["torso_yaw_joint"] if torso else []) + [
            f"arm_{side}_{i}_joint" for side in poses for i in range(1, 8)]
        q = self.robot.read_q(model.q_names)
        res = solve_ik(model, {model.tcp_frame(side): pose for side, pose in poses.items()}, q,
                       joints, limit_margin=0.02)
        assert res.converged, f"IK for {sorted(poses)}: {res.position_error_m:.4f} m"
        return {name: float(res.q[model.q_index(name)]) for name in joints}

    def set_joints(self, solved: dict[str, float]) -> None:
        """Reset these joints and hold them there (before the loop runs on, as
        ``Runner.reset`` does)."""
        self.robot.reset(solved)
        self.q_d.update(solved)

    def place_hand(self, side: str, pose: np.ndarray) -> None:
        """Reset the arm of ``side`` and the torso yaw to an IK solution for its TCP."""
        self.set_joints(self.solve({side: pose}))

    def close(self, side: str) -> None:
        """Grip with the fingers of ``side`` and let them settle (0.8 s)."""
        self.grasping.close(side)
        self.step(80)

    def state(self, side: str = "right") -> GripperState:
        return self.grasping.gripper_state(side)

    def cut_point(self, index: int) -> np.ndarray:
        return self.world.truth(index).cut_point

    def tcp(self, side: str = "right") -> np.ndarray:
        return self.robot.link_pose(f"arm_{side}_tcp_link")[:3, 3]


def grasp_pose(point: np.ndarray, closing_vertical: bool = False,
               approach: np.ndarray = APPROACH) -> np.ndarray:
    """TCP pose at ``point``: a horizontal approach (default towards the row), the fingers
    closing horizontally (across a hanging stem) with the blade up, or closing vertically
    (across a horizontal cane)."""
    z = np.array([approach[0], approach[1], 0.0]) / np.linalg.norm(approach[:2])
    x = np.array([0.0, 0.0, 1.0]) if closing_vertical else np.cross([0.0, 0.0, 1.0], z)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    pose[:3, 3] = point
    return pose


@pytest.fixture
def scene(model: RobotModel):
    client = p.connect(p.DIRECT)
    world = World.build(client, _low_canopy_world(), SMALL_CAMERA, seed=0, robot="farming_robot")
    p.setTimeStep(DT, physicsClientId=client)
    yield Scene(client, world, model)
    p.disconnect(client)


def _low_canopy_world():
    """harvest_single_arm's world with the canopy at 1.50-1.62 m and bunches 2-12 cm below it:
    every cane, stem and bunch side these tests place a hand at is in the arms' easy reach."""
    world = load_scenario("harvest_single_arm").world
    return world.model_copy(update={
        "row": world.row.model_copy(update={"canopy_height_m": (1.50, 1.62)}),
        "bunches": world.bunches.model_copy(update={"drop_m": (0.02, 0.12)})})


def _stem_contacts_off_the_pads(scene: Scene, index: int) -> list[str]:
    pads = scene.grasping.pad_links()
    body = scene.world.bunches[index].body
    return [scene.robot.link_name(c[3]) for c in p.getContactPoints(
        bodyA=scene.robot.body_id, bodyB=body, physicsClientId=scene.client)
        if c[4] == PEDUNCLE_LINK and c[3] not in pads]


def test_stem_between_the_fingers_is_sensed_held_cut_and_carried(scene: Scene) -> None:
    world, grasping = scene.world, scene.grasping
    scene.place_hand("right", grasp_pose(scene.cut_point(TARGET)))
    scene.step(5)
    assert not scene.state().touch
    scene.close("right")
    state = scene.state()
    diameter = 2.0 * world.bunches[TARGET].geometry.peduncle_radius
    assert abs(state.gap_m - diameter) < 1.0e-3, state
    # the grip was made when both pads pressed with the finger force limit (stalled motors);
    # holding, the pads keep a preload on the stem
    hold = [e for e in grasping.events if e["event"] == "hold"]
    assert len(hold) == 1
    limit = 2 * scene.robot.finger_force_n
    assert 0.75 * limit < hold[0]["squeeze_n"] < 1.05 * limit
    assert state.touch and state.touch_force_n > SENSE.min_touch_force_n
    assert is_holding(state, SENSE)
    assert grasping.held_bunch("right") == TARGET
    # the stem touches the pads only, though the blade plate crosses it
    assert _stem_contacts_off_the_pads(scene, TARGET) == []
    assert grasping.cut("right")
    assert [b.on_vine for b in world.bunches] == [i != TARGET for i in range(len(world.bunches))]
    scene.step(100)
    # carried: the cut point stays in the fingers, the wrist feels the bunch's weight
    assert np.linalg.norm(scene.cut_point(TARGET) - scene.tcp()) < 0.01
    weight = (world.bunches[TARGET].mass + 0.005) * G   # berries + stem
    state = scene.state()
    assert abs(state.wrist_load_n - weight) < 0.15 * weight, (state.wrist_load_n, weight)
    assert is_holding(state, SENSE) and is_loaded(state, SENSE)
    # opening releases: the bunch falls, the hand senses nothing
    grasping.open("right")
    scene.step(60)
    assert grasping.held_bunch("right") is None
    assert scene.cut_point(TARGET)[2] < scene.tcp()[2] - 0.2
    assert not scene.state().touch and scene.state().wrist_load_n < 0.1


def test_nothing_between_the_fingers_is_a_sensed_miss(scene: Scene) -> None:
    closed_gap = scene.grasping.hands["right"].closed_gap_m
    scene.place_hand("right", grasp_pose(scene.cut_point(TARGET) - 0.15 * APPROACH))
    scene.close("right")
    state = scene.state()
    assert abs(state.gap_m - closed_gap) < 5e-4, state        # closed fully: on nothing
    assert not state.touch and state.touch_force_n == 0.0
    assert not is_holding(state, SENSE) and not is_loaded(state, SENSE)
    assert scene.grasping.held_bunch("right") is None
    assert not scene.grasping.cut("right")                    # and the blade crosses no stem
    assert all(b.on_vine for b in scene.world.bunches)


@pytest.mark.parametrize(("offset_m", "held"), [(-0.04, False), (0.04, True)])
def test_a_stem_4cm_off_along_the_approach(scene: Scene, offset_m: float, held: bool) -> None:
    """4 cm short, the stem is 2 cm beyond the fingertips: a sensed miss; 4 cm too deep, it is
    still between the 10 cm fingers: held."""
    scene.place_hand("right", grasp_pose(scene.cut_point(TARGET) + offset_m * APPROACH))
    scene.close("right")
    state = scene.state()
    assert is_holding(state, SENSE) is held
    assert (scene.grasping.held_bunch("right") == TARGET) is held
    if not held:
        assert state.gap_m < scene.grasping.hands["right"].closed_gap_m + 5e-4
        assert not state.touch


def test_fingers_round_a_neighbours_stem_take_and_cut_that_bunch(scene: Scene) -> None:
    """The robot aimed at TARGET with an estimate that was on the neighbour's stem."""
    world = scene.world
    scene.place_hand("right", grasp_pose(scene.cut_point(NEIGHBOUR)))
    scene.close("right")
    assert scene.grasping.held_bunch("right") == NEIGHBOUR
    assert is_holding(scene.state(), SENSE)
    assert scene.grasping.cut("right")
    assert not world.bunches[NEIGHBOUR].on_vine and world.bunches[TARGET].on_vine
    assert sum(not b.on_vine for b in world.bunches) == 1


@pytest.mark.parametrize(("lateral_m", "cut"), [(0.0045, True), (0.008, False)])
def test_blade_cuts_only_a_stem_its_edge_crosses(scene: Scene, lateral_m: float,
                                                  cut: bool) -> None:
    """Open fingers, the stem beside the blade's edge line: crossed within its radius (3.5 mm)
    plus the 2 mm tolerance, it is cut; 8 mm from it, not."""
    along_row = np.array([1.0, 0.0, 0.0])
    scene.place_hand("right", grasp_pose(scene.cut_point(TARGET) + lateral_m * along_row))
    scene.step(2)
    a, b = scene.grasping.blade_edge("right")
    top, bottom = scene.grasping.stem_segment(TARGET)
    assert _segment_distance(a, b, top, bottom) == pytest.approx(lateral_m, abs=5e-4)
    assert scene.grasping.cut("right") is cut
    assert scene.world.bunches[TARGET].on_vine is not cut
    assert sum(not b.on_vine for b in scene.world.bunches) == int(cut)


@pytest.mark.parametrize(("mass_kg", "slips"), [(1.0, False), (3.0, True)])
def test_a_bunch_heavier_than_the_grip_slips_out(scene: Scene, mass_kg: float,
                                                   slips: bool) -> None:
    """The grip's cap is 0.5 x 2 x 20 N = 20 N: the heaviest bunch of the scenarios (1 kg,
    9.8 N) is carried, a 3 kg one (29 N) slips out and falls."""
    bunch = scene.world.bunches[TARGET]
    p.changeDynamics(bunch.body, -1, mass=mass_kg, physicsClientId=scene.client)
    bunch.mass = mass_kg
    cap = GraspSettings().grip_friction * 2.0 * scene.robot.finger_force_n
    assert (mass_kg * G > cap) is slips
    scene.place_hand("right", grasp_pose(scene.cut_point(TARGET)))
    scene.close("right")
    assert scene.grasping.held_bunch("right") == TARGET
    scene.grasping.cut("right")
    scene.step(100)
    kinds = [e["event"] for e in scene.grasping.events]
    assert ("slip" in kinds) is slips
    dropped = bool(np.linalg.norm(scene.cut_point(TARGET) - scene.tcp()) > 0.1)
    assert dropped is slips
    state = scene.state()
    assert is_holding(state, SENSE) is not slips
    assert is_loaded(state, SENSE) is not slips


def test_a_bunch_lost_in_transport_is_sensed(scene: Scene) -> None:
    """Carried, then snagged (a 40 N pull for 0.1 s, more than the 20 N grip): the fingers
    close on nothing and the wrist load goes, which is what the robot reads."""
    grasping = scene.grasping
    scene.place_hand("right", grasp_pose(scene.cut_point(TARGET)))
    scene.close("right")
    grasping.cut("right")
    scene.step(30)
    before = scene.state()
    assert is_holding(before, SENSE) and is_loaded(before, SENSE)
    body = scene.world.bunches[TARGET].body
    for _ in range(10):
        pos, _ = p.getBasePositionAndOrientation(body, physicsClientId=scene.client)
        p.applyExternalForce(body, -1, [0.0, 0.0, -40.0], pos, p.WORLD_FRAME,
                             physicsClientId=scene.client)
        scene.step(1)
    scene.step(60)
    after = scene.state()
    assert grasping.held_bunch("right") is None
    assert not is_holding(after, SENSE) and not is_loaded(after, SENSE)
    assert after.gap_m < grasping.hands["right"].closed_gap_m + 5e-4 < before.gap_m
    assert after.wrist_load_n < 0.1 * before.wrist_load_n


def test_closing_on_a_cane_is_a_sensed_miss(scene: Scene) -> None:
    """A cane (16 mm thick) between the fingers: the pads touch it, the gap is a cane's, not a
    stem's, there is no hold, and the contact is counted as a contact with the vine (the pads,
    and the blade plate across the jaws' mouth that the cane runs through)."""
    world = scene.world
    centre = scene.cut_point(TARGET) + np.array([0.0, -0.15, -0.05])   # clear of the bunches
    piece = SolidPiece("cane", centre - [0.3, 0.0, 0.0], centre + [0.3, 0.0, 0.0], CANE_RADIUS)
    cane = create_vine_collision(scene.client, [piece])
    world.vine.update(cane)
    world.contacts.vine_bodies.update(cane)
    scene.place_hand("right", grasp_pose(centre, closing_vertical=True))
    scene.close("right")
    state = scene.state()
    assert state.touch
    assert abs(state.gap_m - 2 * CANE_RADIUS) < 1e-3, state
    assert not is_holding(state, SENSE)
    assert scene.grasping.held_bunch("right") is None
    vine = world.contacts.summary()["vine"]
    assert vine["ticks"] > 0 and set(vine["parts"]) == {"cane"}
    assert {"gripper_right_left_finger_link", "gripper_right_right_finger_link"} <= \
        set(vine["links"]) <= {"gripper_right_left_finger_link",
                               "gripper_right_right_finger_link", "gripper_right_blade_link"}
    assert vine["peak_force_n"] > scene.robot.finger_force_n


def test_supporting_hand_carries_part_of_the_weight(scene: Scene) -> None:
    """Dual arm: the left hand raised under the held bunch (its blade plate, the hand's top,
    against the lowest berries) in 0.5 mm steps until its wrist feels the bunch, as a robot
    does with its wrist sensor: it then carries part of the weight, the right wrist feels the
    rest, and the forces on the two hands add up to the weight."""
    world, grasping = scene.world, scene.grasping
    hand_top = 0.016   # the blade plate's top above the TCP (farming_robot URDF)
    shoulders = {side: scene.robot.link_pose(f"arm_{side}_1_link")[:3, 3]
                 for side in ("left", "right")}

    def pose(side: str, point: np.ndarray) -> np.ndarray:   # approached from its shoulder
        return grasp_pose(point, approach=point - shoulders[side])

    def under_the_bunch(gap_m: float) -> np.ndarray:
        lo, hi = p.getAABB(world.bunches[TARGET].body, -1, physicsClientId=scene.client)
        bottom = np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2]])
        return pose("left", bottom - [0.0, 0.0, hand_top + gap_m])

    both = scene.solve({"right": pose("right", scene.cut_point(TARGET)),
                        "left": under_the_bunch(0.0)})
    scene.set_joints({k: v for k, v in both.items() if not k.startswith("arm_left")})
    scene.close("right")
    grasping.cut("right")
    grasping.close("left")
    scene.step(50)
    alone = scene.state("right").wrist_load_n
    weight = (world.bunches[TARGET].mass + 0.005) * G
    assert alone == pytest.approx(weight, rel=0.15)
    target_pose = under_the_bunch(0.004)   # from 4 mm below, once, as the bunch hangs now
    for k in range(20):
        lift = target_pose.copy()
        lift[2, 3] += 0.0005 * k
        scene.set_joints(scene.solve({"left": lift}, torso=False))
        scene.step(20)
        if scene.state("left").wrist_load_n > 0.3 * weight:
            break
    left, right = scene.state("left"), scene.state("right")
    assert 0.3 * weight < left.wrist_load_n, (left, right, weight)
    assert right.wrist_load_n < alone - 0.2 * weight
    # the bunch at rest between the hands: the forces on them add up to its weight
    on_hands = sum(grasping._hold_force(side) + grasping._contact_force_on_hand(
        grasping.hands[side]) for side in ("left", "right"))
    np.testing.assert_allclose(on_hands, [0.0, 0.0, -weight], atol=0.1 * weight)
    assert grasping.held_bunch("right") == TARGET and grasping.held_bunch("left") is None
    # the held bunch's contacts with the hands are not counted as knocks
    assert world.contacts.summary()["bunches_not_held"]["bunches"].get(str(TARGET)) is None


def test_hand_pushed_into_berries_is_counted_and_the_bunch_knocked(scene: Scene) -> None:
    """The open supporting hand put 2 cm into a bunch's side (one finger inside its berries):
    counted as a contact with a bunch not held, and the bunch swings away (knocked). The
    cutting hand passes through berries (the collision table), so this is the left hand."""
    world = scene.world
    scene.step(1)
    # the bunch furthest to the robot's left (-x: the robot faces +y), in the left arm's reach
    target = min(range(len(world.bunches)), key=lambda i: world.truth(i).centroid[0])
    start = world.contacts.bunch_displacements()[target]["now_m"]
    truth = world.truth(target)
    side = truth.centroid + [0.5 * truth.width + 0.03, 0.0, 0.0]
    scene.place_hand("left", grasp_pose(side))
    scene.step(50)
    hits = world.contacts.summary()["bunches_not_held"]
    assert hits["ticks"] > 0 and str(target) in hits["bunches"]
    assert hits["peak_force_n"] > 0.0
    moved = world.contacts.bunch_displacements()[target]
    assert moved["on_vine"] and moved["peak_free_m"] > 0.02 > start
    others = [d["peak_free_m"] for i, d in world.contacts.bunch_displacements().items()
              if i != target]
    assert max(others) < 0.01


def test_collision_table_is_by_kind() -> None:
    """Leaves and shoots have no collision; the vine's solid parts are posts, trunks, wires and
    canes; every bunch's stem gets the same filter and no friction."""
    client = p.connect(p.DIRECT)
    try:
        scenario = load_scenario("harvest_single_arm")
        world = World.build(client, scenario.world, SMALL_CAMERA, seed=0, robot="farming_robot")
        assert p.getCollisionShapeData(world.leaves, -1, physicsClientId=client) == ()
        assert p.getCollisionShapeData(world.trellis, -1, physicsClientId=client) == ()
        assert set(world.vine.values()) == {"post", "trunk", "wire", "cane"}
        assert {piece.kind for piece in world.vine_pieces} == {"post", "trunk", "wire", "cane"}
        for bunch in world.bunches:
            shapes = p.getCollisionShapeData(bunch.body, PEDUNCLE_LINK, physicsClientId=client)
            assert shapes[0][2] == p.GEOM_CAPSULE
            assert shapes[0][3][1] == pytest.approx(bunch.geometry.peduncle_radius)
            info = p.getDynamicsInfo(bunch.body, PEDUNCLE_LINK, physicsClientId=client)
            assert info[1] == 0.0   # lateral friction: the grip is the hold constraint
    finally:
        p.disconnect(client)


def test_segment_distance() -> None:
    o = np.zeros(3)
    x = np.array([1.0, 0.0, 0.0])
    assert _segment_distance(o, x, np.array([0.5, 0.3, -1.0]), np.array([0.5, 0.3, 1.0])) \
        == pytest.approx(0.3)
    # closest points clamped to the ends
    assert _segment_distance(o, x, np.array([2.0, 0.0, 0.0]), np.array([3.0, 0.0, 0.0])) \
        == pytest.approx(1.0)
    assert _segment_distance(o, x, np.array([-1.0, 1.0, 0.0]), np.array([-1.0, 2.0, 0.0])) \
        == pytest.approx(np.sqrt(2.0))


def test_sensing_thresholds() -> None:
    stem = GripperState(gap_m=0.007, touch=True, touch_force_n=40.0, wrist_load_n=5.0)
    assert is_holding(stem, SENSE) and is_loaded(stem, SENSE)
    empty = GripperState(gap_m=0.004, touch=False, touch_force_n=0.0, wrist_load_n=0.0)
    assert not is_holding(empty, SENSE) and not is_loaded(empty, SENSE)
    cane = GripperState(gap_m=0.016, touch=True, touch_force_n=40.0, wrist_load_n=2.0)
    assert not is_holding(cane, SENSE)
    # a stem's gap and touch, but one finger pressed 1.6 mm past its closed stop (harvest_row
    # seed 1: the other finger pushed the stem against the vine; cut, the bunch fell)
    pushed = GripperState(gap_m=0.0085, touch=True, touch_force_n=21.4, wrist_load_n=18.5,
                          finger_positions_m=(0.0045, -0.0016))
    assert not is_holding(pushed, SENSE)
    pinched = GripperState(gap_m=0.0072, touch=True, touch_force_n=4.0, wrist_load_n=5.0,
                           finger_positions_m=(0.0032, -0.0001))
    assert is_holding(pinched, SENSE)
    with pytest.raises(ValueError, match="finger_positions_m"):
        GripperState(gap_m=0.007, touch=True, touch_force_n=1.0, wrist_load_n=0.0,
                     finger_positions_m=(0.001, float("inf")))
    with pytest.raises(ValueError, match="gap_m"):
        GripperState(gap_m=float("nan"), touch=False, touch_force_n=0.0, wrist_load_n=0.0)


def test_the_loops_velocity_commands_do_not_undo_a_grip(scene: Scene) -> None:
    """The runner commands every joint each tick; a grip keeps the fingers it drives, and the
    finger motors' force bound is the finger force limit (20 N), not the URDF effort (40 N)."""
    robot = scene.robot
    joints = scene.grasping.hands["right"].finger_joints
    assert [robot.motor_force(j) for j in joints] == [robot.finger_force_n] * 2
    assert robot.finger_force_n < robot.joint_effort[joints[0]]
    scene.close("right")
    closed = robot.read_q(joints)
    for _ in range(30):
        robot.command_velocities(joints, [0.1, 0.1])   # "open" from a loop that still drives them
        scene.step(1)
    np.testing.assert_allclose(robot.read_q(joints), closed, atol=1e-4)
    scene.grasping.open("right")
    scene.step(60)
    assert scene.state().gap_m > 0.08


def test_fingers_opened_by_the_robot_directly_let_go(scene: Scene) -> None:
    """A hold lasts while the grasp model holds the fingers: opened by any other command (the
    simulated robot's own set_fingers here), the grip ends and the cut bunch falls."""
    scene.place_hand("right", grasp_pose(scene.cut_point(TARGET)))
    scene.close("right")
    scene.grasping.cut("right")
    scene.step(10)
    assert scene.grasping.held_bunch("right") == TARGET
    scene.robot.set_fingers(0.04, side="right")
    scene.step(60)
    assert scene.grasping.held_bunch("right") is None
    assert scene.grasping.events[-1]["event"] == "release"
    assert scene.cut_point(TARGET)[2] < scene.tcp()[2] - 0.2


def test_held_bunch_striking_a_surface_is_tallied(scene: Scene) -> None:
    """A held, cut bunch pressed onto a crate-like surface: its contacts (not the robot's) are
    counted under safety.contacts.held_bunches, by what it touches."""
    world, grasping = scene.world, scene.grasping
    scene.place_hand("right", grasp_pose(scene.cut_point(TARGET)))
    scene.step(5)
    scene.close("right")
    assert grasping.held_bunch("right") == TARGET and grasping.cut("right")
    scene.step(60)
    assert "crate" not in world.contacts.summary()["held_bunches"]["against"]
    body = world.bunches[TARGET].body
    lo, hi = (np.asarray(v) for v in p.getAABB(body, -1, physicsClientId=scene.client))
    centre = 0.5 * (lo + hi)
    half = [0.15, 0.15, 0.02]
    shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=scene.client)
    # the slab's top 1 cm above the bunch's bottom: the bunch rests on it
    slab = p.createMultiBody(0.0, shape, -1, [centre[0], centre[1], lo[2] + 0.01 - half[2]],
                             physicsClientId=scene.client)
    world.contacts.surfaces[slab] = "crate"
    scene.step(20)
    held = world.contacts.summary()["held_bunches"]
    assert held["against"]["crate"]["ticks"] > 0 and held["against"]["crate"]["peak_force_n"] > 0
    assert held["peak_force_n"] >= held["against"]["crate"]["peak_force_n"]


def _position(scene: Scene, index: int) -> np.ndarray:
    body = scene.world.bunches[index].body
    return np.asarray(p.getBasePositionAndOrientation(body, physicsClientId=scene.client)[0])


def test_peak_free_displacement_is_the_largest_per_tick_distance_from_the_start(
        scene: Scene) -> None:
    """The contact monitor's knock measure, checked tick by tick against the bunch's pose read
    here: the largest distance of its centre of mass from where it hung at the start while it
    hangs and no hand holds it (the left hand pushed 3 cm into its side)."""
    world = scene.world
    target = min(range(len(world.bunches)), key=lambda i: world.truth(i).centroid[0])
    start = _position(scene, target)
    truth = world.truth(target)
    scene.place_hand("left", grasp_pose(truth.centroid + [0.5 * truth.width + 0.03, 0.0, 0.0]))
    peak = 0.0
    for _ in range(60):
        scene.step(1)
        peak = max(peak, float(np.linalg.norm(_position(scene, target) - start)))
    assert peak > 0.02
    assert world.contacts.bunch_displacements()[target]["peak_free_m"] == pytest.approx(
        peak, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("lateral_mm", [-10.0, -4.0, 0.0, 3.0, 7.0, 12.0])
def test_the_sensed_grasp_agrees_with_the_grip_across_the_fingers(scene: Scene,
                                                                  lateral_mm: float) -> None:
    """The hand closed with the stem off its centre line, across the fingers: the robot's
    verdict (gap, touch, each finger's encoder) says "holding" exactly when the grip holds the
    stem. Up to 12 mm off, one finger pushes the stem onto the other, which closes to within
    0.1 mm of its stop: that is a pinch (the rule's 0.75 mm past the stop is not too tight)."""
    along_row = np.array([1.0, 0.0, 0.0])   # the fingers close along the row
    scene.place_hand("right", grasp_pose(scene.cut_point(TARGET) + 1e-3 * lateral_mm
                                         * along_row))
    scene.close("right")
    state = scene.state()
    held = scene.grasping.held_bunch("right") == TARGET
    assert is_holding(state, SENSE) is held, (state, held)


class _SceneTicks:
    """The runner as RobotIO uses it, over a Scene: ``tick()`` runs ``hook`` (the runner's
    controller callback), one physics step with the loop's hold, ``hook`` again (the runner's
    bookkeeping after physics), then counts the tick."""

    def __init__(self, scene: Scene, model: RobotModel) -> None:
        self.scene, self.model = scene, model
        self.k, self.dt, self.phase = 0, DT, ""
        self.hook = None

    def tick(self) -> None:
        self.hook()
        self.scene._drive()
        p.stepSimulation(physicsClientId=self.scene.client)
        self.hook()
        self.k += 1


def test_robot_io_reads_a_hand_once_between_steps_and_never_stale(scene: Scene,
                                                                  model: RobotModel) -> None:
    """RobotIO.gripper keeps a hand's state between physics steps: closing on a stem (the pads
    touch it, the grip is made), cutting and letting go, every read, also two inside one tick
    on either side of its physics step, equals the grasp model's fresh reading; a second read
    between two steps is the same reading."""
    world = scene.world
    runner = _SceneTicks(scene, model)
    robot = RobotIO(world, runner, RobotProfile.load(model))
    robot.after_physics(world.grasping.update)
    robot.after_physics(world.contacts.update)
    fresh = world.grasping.gripper_state
    inside: list[bool] = []
    runner.hook = lambda: inside.append(robot.gripper("right") == fresh("right"))
    scene.place_hand("right", grasp_pose(scene.cut_point(TARGET)))
    scene.step(5)
    before = robot.gripper("right")
    robot.close_fingers("right")
    states = []
    for _ in range(80):
        robot.tick("grasp")
        state = robot.gripper("right")
        assert state == fresh("right") and robot.gripper("right") is state
        assert robot.gripper("left") == fresh("left")
        states.append(state)
    assert not before.touch and states[-1].touch and is_holding(states[-1], SENSE)
    assert world.grasping.held_bunch("right") == TARGET
    assert states[0].gap_m > states[-1].gap_m + 0.02   # the reads followed the closing
    robot.actuate_blade("right")
    hook = runner.hook
    for i in range(30):
        if i % 10 == 9:   # a tick of the runner itself (the validation cases' loop)
            runner.hook = lambda: None
            runner.tick()
            runner.hook = hook
        else:
            robot.tick("cut")
        assert robot.gripper("right") == fresh("right")
    loaded = robot.gripper("right")
    assert is_loaded(loaded, SENSE)
    # let go between two ticks: the grip's pull is gone at once (the pads' last contacts stay
    # until the next step), and so it is from the reading
    robot.open_fingers("right", 0.04)
    let_go = robot.gripper("right")
    assert let_go == fresh("right") and let_go.wrist_load_n != loaded.wrist_load_n
    assert len(inside) == 2 * (110 - 3) and all(inside)


def test_the_touch_sensor_reads_the_pad_contacts_the_grip_uses(scene: Scene) -> None:
    """gripper_state's touch and touch force are those of the grip's pad contacts
    (Grasping._pad_contacts) while closing on a stem and holding it, and for a contact whose
    normal lies exactly on the inner-face cone's edge (pad_normal_cos), also where the sensor's
    products in floats round differently from numpy's."""
    grasping = scene.grasping
    hand = grasping.hands["right"]
    scene.place_hand("right", grasp_pose(scene.cut_point(TARGET)))
    grasping.close("right")
    both = 0
    for _ in range(80):
        scene.step(1)
        points = grasping._robot_contacts()
        a, b = grasping._pad_contacts(hand, points)
        state = scene.state()
        assert (state.touch, state.touch_force_n) == (a.touched or b.touched, a.total_n + b.total_n)
        both += bool(a.force and b.force)
    assert both > 10 and grasping.held_bunch("right") == TARGET
    # the farming robot's pads open along a link axis, where products in floats and numpy's
    # agree; along a skew axis (another robot's pads) they may round differently: the cone's
    # edge between the two takes the exact fallback
    points = grasping._robot_contacts()
    pad = hand.pads[0]
    contact = next(c for c in points if c[3] == pad.link)
    _, rot = com_frame(scene.client, scene.robot.body_id, pad.link)
    m, normal = rot.reshape(9).tolist(), contact[7]
    rng = np.random.default_rng(0)
    for _ in range(1000):
        skew = pad.open_axis + rng.normal(scale=0.3, size=3)
        skew /= np.linalg.norm(skew)
        along = float(np.dot(normal, rot @ skew))
        x = skew.tolist()
        in_floats = [m[3 * i] * x[0] + m[3 * i + 1] * x[1] + m[3 * i + 2] * x[2] for i in range(3)]
        along_floats = normal[0] * in_floats[0] + normal[1] * in_floats[1] + normal[2] * in_floats[2]
        if along != along_floats:
            break
    else:
        pytest.fail("no skew axis rounds differently in floats")
    hand = dataclasses.replace(hand, pads=(dataclasses.replace(pad, open_axis=skew), hand.pads[1]))
    for cone in (along, along_floats):
        grasping.settings = dataclasses.replace(grasping.settings, pad_normal_cos=cone)
        a, b = grasping._pad_contacts(hand, points)
        assert grasping._pad_touch(hand, points) == (a.touched or b.touched,
                                                     a.total_n + b.total_n), cone
