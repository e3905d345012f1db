"""The snapshot-strip maker (harvest_sim.snapshots): frames, framing, markers, state restored."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from control.kinematics import RobotModel
from control.resources import robot_urdf
from harvest_sim.exceptions import HarvestSimError
from harvest_sim.sim.robot import SimRobot
from harvest_sim.snapshots import (
    CAPTION_LINE_PX,
    CAPTION_LINES,
    GAP_PX,
    TITLE_PX,
    Marker,
    SnapshotTaker,
    StripCamera,
    apply_joint_state,
    make_view,
    read_joint_state,
    render_frame,
    robot_boxes,
)

SMALL = StripCamera(frame_width=160, frame_height=192)


@pytest.fixture
def robot():
    client = p.connect(p.DIRECT)
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    model = RobotModel.load("farming_robot")
    sim = SimRobot(robot_urdf("farming_robot"), client)
    sim.reset(model.home_q(), names=model.q_names)
    yield sim, model
    p.disconnect(physicsClientId=client)


def _frames(strip: np.ndarray, n: int, camera: StripCamera, title: bool) -> list[np.ndarray]:
    top = TITLE_PX if title else 0
    w, h = camera.frame_width, camera.frame_height
    return [strip[top:top + h, GAP_PX + i * (w + GAP_PX):GAP_PX + i * (w + GAP_PX) + w]
            for i in range(n)]


def test_strip_has_one_frame_per_instant_and_shows_the_kept_states(robot):
    sim, model = robot
    home = model.home_q()
    raised = home.copy()
    raised[model.q_index("arm_left_1_joint")] += 1.0
    raised[model.q_index("arm_right_4_joint")] -= 0.8
    taker = SnapshotTaker(sim, SMALL)
    taker.add(0.0, "home", home, model.q_names)
    taker.add(1.0, "arms moved", raised, model.q_names)
    taker.add(2.0, "home again", home, model.q_names)
    strip = taker.strip_image("a title")
    caption = CAPTION_LINES * CAPTION_LINE_PX + 8
    assert strip.shape == (TITLE_PX + SMALL.frame_height + caption,
                           3 * SMALL.frame_width + 4 * GAP_PX, 3)
    assert strip.dtype == np.uint8
    a, b, c = _frames(strip, 3, SMALL, title=True)
    changed = np.any(np.abs(a.astype(int) - b.astype(int)) > 20, axis=2).mean()
    assert changed > 0.01  # the moved arms change the picture
    assert np.array_equal(a, c)  # same state, same fixed view: the same picture
    assert [s["label"] for s in taker.summary()] == ["home", "arms moved", "home again"]


def test_rendering_restores_the_robot_state_and_the_world(robot):
    sim, model = robot
    other = p.connect(p.DIRECT)  # a twin that never renders
    try:
        twin = SimRobot(robot_urdf("farming_robot"), other)
        rng = np.random.default_rng(3)
        for s in (sim, twin):
            p.setGravity(0, 0, -9.81, physicsClientId=s.client)
        state = read_joint_state(sim)
        state.positions = model.home_q()[[model.q_index(n) for n in state.names]]
        state.velocities = rng.uniform(-0.2, 0.2, len(state.names))
        apply_joint_state(sim, state)
        apply_joint_state(twin, state)
        before = read_joint_state(sim)
        bodies = p.getNumBodies(physicsClientId=sim.client)
        taker = SnapshotTaker(sim, SMALL)
        for k, joint in enumerate(("arm_left_2_joint", "torso_lift_joint")):
            q = model.home_q()
            q[model.q_index(joint)] += 0.1
            taker.add(float(k), joint, q, model.q_names)
        taker.take(2.0, "now")
        taker.render()
        after = read_joint_state(sim)
        assert after.names == before.names
        assert np.array_equal(after.positions, before.positions)
        assert np.array_equal(after.velocities, before.velocities)
        assert p.getNumBodies(physicsClientId=sim.client) == bodies  # temporary ground removed
        # the run goes on exactly as without the snapshots
        for s in (sim, twin):
            for _ in range(5):
                p.stepSimulation(physicsClientId=s.client)
        np.testing.assert_array_equal(read_joint_state(sim).positions,
                                      read_joint_state(twin).positions)
    finally:
        p.disconnect(physicsClientId=other)


def test_automatic_framing_keeps_the_robot_inside_and_fills_the_frame(robot):
    sim, _ = robot
    points = robot_boxes(sim)
    view = make_view(SMALL, points)
    px = view.project(points)
    w, h = SMALL.frame_width, SMALL.frame_height
    assert np.all(px[:, 0] >= 0) and np.all(px[:, 0] <= w)
    assert np.all(px[:, 1] >= 0) and np.all(px[:, 1] <= h)
    span = max((px[:, 0].max() - px[:, 0].min()) / w, (px[:, 1].max() - px[:, 1].min()) / h)
    assert span > 0.8 / SMALL.fit_margin  # tight: the box corners nearly reach the border
    centre = 0.5 * (px.min(axis=0) + px.max(axis=0))
    np.testing.assert_allclose(centre, [w / 2, h / 2], atol=0.05 * h)
    # framing the upper body only (the torso's subtree) gives a closer view
    upper = robot_boxes(sim, sim.link_name(sim.joint_index("torso_lift_joint")))
    assert 0 < len(upper) < len(points)
    closer = make_view(SMALL, upper)
    assert np.linalg.norm(closer.eye - closer.target) < 0.9 * np.linalg.norm(view.eye - view.target)
    assert upper[:, 2].min() > points[:, 2].min() + 0.2  # the wheels are not in the subtree


def test_a_fixed_camera_projects_its_target_to_the_image_centre_and_markers_land_there(robot):
    sim, _ = robot
    cam = StripCamera(frame_width=200, frame_height=160, target=(0.4, 0.0, 1.0), distance_m=2.5,
                      ground=False)
    view = make_view(cam)
    np.testing.assert_allclose(view.project(np.array([cam.target]))[0], [100.0, 80.0], atol=1e-3)  # float32 matrices
    plain = render_frame(sim.client, view)
    taker = SnapshotTaker(sim, cam)
    marked = taker.take(0.0, "marked", [Marker((cam.target,), "", (255, 0, 0))], render=True).image
    diff = np.any(plain != marked, axis=2)
    ys, xs = np.nonzero(diff)
    assert diff.any() and abs(xs.mean() - 100.0) < 2.0 and abs(ys.mean() - 80.0) < 2.0
    assert np.all(np.hypot(xs - 100.0, ys - 80.0) < 9.0)  # only the marker's circle changed


def test_rendering_at_the_instant_needs_a_fixed_camera(robot):
    sim, _ = robot
    with pytest.raises(HarvestSimError, match="render=True needs a camera with target and "):
        SnapshotTaker(sim, SMALL).take(0.0, "now", render=True)


@pytest.mark.parametrize(
    ("fields", "message"),
    [({"pitch_deg": 95.0}, "pitch_deg 95.0: allowed -89..89"),
     ({"frame_width": 4}, "too small; allowed: at least 16"),
     ({"distance_m": -1.0}, "distance_m -1.0: allowed > 0")],
)
def test_bad_camera_settings_are_refused(fields, message):
    with pytest.raises(HarvestSimError, match=message):
        StripCamera(**fields)


def test_unknown_joint_in_a_recorded_state_names_the_allowed_ones(robot):
    sim, _ = robot
    with pytest.raises(HarvestSimError, match="'elbow' is not a movable joint; allowed: base_x"):
        SnapshotTaker(sim, SMALL).add(0.0, "bad", [0.3], ["elbow"])
