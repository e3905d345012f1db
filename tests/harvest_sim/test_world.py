"""The vineyard world: deterministic from a seed, bunches hang, cut, attach and release."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from harvest_sim.config.camera import CameraConfig
from harvest_sim.config.world import WorldConfig
from harvest_sim.exceptions import HarvestSimError, ScenarioError
from harvest_sim.scenario import load_scenario
from harvest_sim.world import World
from harvest_sim.world.grapes import sample_bunch

SMALL_CAMERA = CameraConfig(width=160, height=120)


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(cid)


def _small_world(client: int, seed: int, **kw) -> World:
    return World.build(client, WorldConfig(**kw), SMALL_CAMERA, seed=seed)


def test_same_seed_same_bunches_and_same_image() -> None:
    results = []
    for _ in range(2):
        cid = p.connect(p.DIRECT)
        try:
            world = _small_world(cid, seed=7)
            cuts = np.array([t.cut_point for t in world.ground_truth()])
            world.camera.look_at(world.scan_targets()[0])
            results.append((cuts, world.camera.render().rgb))
        finally:
            p.disconnect(cid)
    np.testing.assert_array_equal(results[0][0], results[1][0])
    np.testing.assert_array_equal(results[0][1], results[1][1])


def test_different_seeds_differ(client: int) -> None:
    a = np.array([t.cut_point for t in _small_world(client, seed=1).ground_truth()])
    p.resetSimulation(physicsClientId=client)
    b = np.array([t.cut_point for t in _small_world(client, seed=2).ground_truth()])
    assert a.shape != b.shape or not np.allclose(a, b)


def test_bunches_follow_the_config_ranges(client: int) -> None:
    cfg = WorldConfig()
    world = World.build(client, cfg, SMALL_CAMERA, seed=3)
    bc = cfg.bunches
    assert bc.count[0] <= len(world.bunches) <= bc.count[1]
    xs = sorted(t.cut_point[0] for t in world.ground_truth())
    assert np.min(np.diff(xs)) >= bc.min_spacing_m - 1e-9
    for t in world.ground_truth():
        assert bc.mass_kg[0] <= t.mass <= bc.mass_kg[1]
        assert t.variety in bc.varieties
        # The cut point hangs below the canopy, above the berries' centroid.
        assert t.cut_point[2] < world.layout.canopy_height
        assert t.centroid[2] < t.cut_point[2] - 0.03
        assert bc.lateral_offset_m[0] - 1e-9 <= t.cut_point[1] <= bc.lateral_offset_m[1] + 1e-9


def test_bunch_geometry_is_tapered_and_sized() -> None:
    rng = np.random.default_rng(0)
    g = sample_bunch(rng, length=0.2, width=0.12, berry_radius=0.01, berries=90, variety="red",
                     colour_jitter=0.05, peduncle_length=0.04, peduncle_radius=0.003)
    assert len(g.centres) >= 60
    assert g.length <= 0.2 + 1e-9 and g.width <= 0.12 + 1e-9
    top = g.centres[g.centres[:, 2] > -0.07]
    tip = g.centres[g.centres[:, 2] < -0.14]
    spread = lambda c: np.max(np.linalg.norm(c[:, :2], axis=1))  # noqa: E731
    assert spread(top) > spread(tip)
    gaps = np.linalg.norm(g.centres[:, None] - g.centres[None], axis=2) + np.eye(len(g.centres))
    assert np.min(gaps) > 1.5 * 0.0092  # berries do not sink into each other


def test_hanging_bunch_stays_and_cut_bunch_falls(client: int) -> None:
    world = _small_world(client, seed=4)
    before = [world.truth(i).cut_point for i in range(len(world.bunches))]
    for _ in range(120):
        p.stepSimulation(physicsClientId=client)
    still = [world.truth(i).cut_point for i in range(len(world.bunches))]
    np.testing.assert_allclose(still, before, atol=2e-3)
    world.cut(0)
    with pytest.raises(HarvestSimError, match="already cut"):
        world.cut(0)
    for _ in range(120):  # 0.5 s at the default 240 Hz
        p.stepSimulation(physicsClientId=client)
    assert world.truth(0).cut_point[2] < before[0][2] - 0.5
    assert not world.truth(0).attached
    np.testing.assert_allclose(world.truth(1).cut_point, before[1], atol=2e-3)


def test_attach_holds_the_bunch_and_release_drops_it(client: int) -> None:
    world = _small_world(client, seed=5)
    # A kinematic "hand": a static sphere body at the cut point of bunch 0.
    cut = world.truth(0).cut_point
    hand = p.createMultiBody(0.0, -1, -1, cut.tolist(), physicsClientId=client)
    world.attach(0, hand, -1)
    world.cut(0)
    for _ in range(120):
        p.stepSimulation(physicsClientId=client)
    np.testing.assert_allclose(world.truth(0).cut_point, cut, atol=3e-3)
    with pytest.raises(HarvestSimError, match="already attached"):
        world.attach(0, hand, -1)
    world.release(0)
    for _ in range(120):
        p.stepSimulation(physicsClientId=client)
    assert world.truth(0).cut_point[2] < cut[2] - 0.5


def test_unknown_bunch_id_names_the_allowed_ones(client: int) -> None:
    world = _small_world(client, seed=6)
    with pytest.raises(HarvestSimError, match=r"no bunch 99; allowed: 0\.\."):
        world.cut(99)


def _box_floor(world: World, client: int) -> float:
    return p.getAABB(world.box.body, -1, physicsClientId=client)[0][2]


def _robot_world(client: int, monkeypatch, follow: bool, frame: str) -> World:
    from harvest_sim.world import scene

    monkeypatch.setattr(scene, "BOX_FOLLOWS_BASE", follow)
    monkeypatch.setattr(scene, "BOX_OFFSET_FRAME", frame)
    return World.build(client, WorldConfig(), SMALL_CAMERA, seed=0, robot="farming_robot")


def _deck_top(world: World, client: int) -> float:
    base = world.robot.link_index("base_link")
    return p.getAABB(world.robot.body_id, base, physicsClientId=client)[1][2]


@pytest.mark.parametrize("follow", [False, True])
def test_box_on_the_deck_top_stays_where_it_was_placed(client: int, monkeypatch,
                                                       follow: bool) -> None:
    world = _robot_world(client, monkeypatch, follow, "link")
    assert world.box.follows_base == follow
    assert abs(_box_floor(world, client) - _deck_top(world, client)) < 0.01
    start = np.array(p.getBasePositionAndOrientation(world.box.body, physicsClientId=client)[0])
    for _ in range(240):
        p.stepSimulation(physicsClientId=client)
    # the constraint refers to base_link's centre-of-mass frame: the box must not jump to it
    end = np.array(p.getBasePositionAndOrientation(world.box.body, physicsClientId=client)[0])
    np.testing.assert_allclose(end, start, atol=2e-3)
    mass = p.getDynamicsInfo(world.box.body, -1, physicsClientId=client)[0]
    assert (mass > 0.0) == follow


def test_default_box_is_static_where_the_old_constraint_held_it(client: int,
                                                                monkeypatch) -> None:
    from harvest_sim.world import scene

    world = _robot_world(client, monkeypatch, scene.BOX_FOLLOWS_BASE, scene.BOX_OFFSET_FRAME)
    assert not world.box.follows_base and world.box.constraint is None
    base = world.robot.link_index("base_link")
    com_z = p.getDynamicsInfo(world.robot.body_id, base, physicsClientId=client)[3][2]
    gap = _box_floor(world, client) - _deck_top(world, client)
    assert gap == pytest.approx(com_z + scene.BOX_DECK_GAP, abs=2e-3)


def test_box_follows_the_base_through_its_constraint(client: int, monkeypatch) -> None:
    world = _robot_world(client, monkeypatch, True, "link")
    robot = world.robot
    start = np.array(p.getBasePositionAndOrientation(world.box.body, physicsClientId=client)[0])
    robot.command_velocities(["base_x"], [0.2])
    for _ in range(240):
        p.stepSimulation(physicsClientId=client)
    moved = np.array(p.getBasePositionAndOrientation(world.box.body, physicsClientId=client)[0])
    base_moved = robot.read_q(["base_x"])[0] - world.base_pose()[0]
    assert base_moved > 0.1
    assert abs((moved - start)[0] - base_moved) < 0.01
    assert world.box.contains(client, world.box.opening_centre_world(client) - [0, 0, 0.05])


def test_bunch_dropped_into_the_static_box_comes_to_rest_inside(client: int,
                                                                 monkeypatch) -> None:
    world = _robot_world(client, monkeypatch, False, "inertial")
    bunch = world.bunches[0]
    above = world.box.opening_centre_world(client) + [0.0, 0.0, 0.05]
    # put the bunch's berry top 5 cm above the opening centre, then let it fall
    top_in_com = -world.bunches[0].geometry.centroid
    p.resetBasePositionAndOrientation(bunch.body, (above - top_in_com).tolist(), [0, 0, 0, 1],
                                      physicsClientId=client)
    world.cut(0)
    for _ in range(480):  # 2 s at 240 Hz
        p.stepSimulation(physicsClientId=client)
    speed = np.linalg.norm(p.getBaseVelocity(bunch.body, physicsClientId=client)[0])
    assert world.box.contains(client, world.truth(0).centroid)
    assert speed < 0.01


def test_build_is_fast_enough_for_a_section(client: int) -> None:
    # Not a wall-clock assert on CI: the build time is reported, and must merely be finite.
    world = _small_world(client, seed=8)
    assert 0.0 < world.build_time_s < 60.0


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("world:\n  bunches: {length_m: [0.3, 0.1]}\n",
         r"world\.bunches\.length_m: .*low <= high"),
        ("world:\n  bunches: {varieties: [green]}\n", r"world\.bunches\.varieties\.0: .*'white'"),
        ("world:\n  row: {lenght_m: 3}\n",
         r"world\.row\.lenght_m: unknown field; allowed: .*length_m"),
        ("camera:\n  renderer: opengl\n", r"camera\.renderer: .*'tiny' or 'egl'"),
        ("camera:\n  near_m: 2.0\n  far_m: 1.0\n",
         r"camera: .*far_m .* must be greater than near_m"),
    ],
)
def test_bad_world_or_camera_config_names_the_field(tmp_path, text: str, pattern: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("name: bad\n" + text)
    with pytest.raises(ScenarioError, match=pattern):
        load_scenario(path)


def test_held_bunch_passes_through_the_hand_links_only(client: int) -> None:
    """attach(collision_links=...): the held bunch does not touch the hand's links, but still
    touches the other links of the same body (the rest of the arm)."""
    world = _small_world(client, seed=5)
    truth = world.truth(0)
    sphere = p.createCollisionShape(p.GEOM_SPHERE, radius=0.03, physicsClientId=client)
    slab = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.15, 0.15, 0.01],
                                  physicsClientId=client)
    # a static two-link "arm": the hand at the cut point, a slab through the bunch's centroid
    arm = p.createMultiBody(0.0, sphere, -1, truth.cut_point.tolist(), linkMasses=[0.0],
                            linkCollisionShapeIndices=[slab], linkVisualShapeIndices=[-1],
                            linkPositions=[(truth.centroid - truth.cut_point).tolist()],
                            linkOrientations=[[0, 0, 0, 1]], linkInertialFramePositions=[[0, 0, 0]],
                            linkInertialFrameOrientations=[[0, 0, 0, 1]], linkParentIndices=[0],
                            linkJointTypes=[p.JOINT_FIXED], linkJointAxis=[[0, 0, 1]],
                            physicsClientId=client)
    body = world.bunches[0].body
    world.attach(0, arm, -1, collision_links=[-1])
    p.stepSimulation(physicsClientId=client)
    assert not p.getContactPoints(bodyA=body, bodyB=arm, linkIndexB=-1, physicsClientId=client)
    assert p.getContactPoints(bodyA=body, bodyB=arm, linkIndexB=0, physicsClientId=client)
