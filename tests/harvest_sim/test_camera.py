"""Head camera: metric depth, intrinsics, segmentation decoding, pointing and depth noise."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from harvest_sim.config.camera import CameraConfig
from harvest_sim.config.world import DepthNoiseConfig, WorldConfig
from harvest_sim.sim.camera import (
    HeadCamera,
    apply_depth_noise,
    decode_segmentation,
    look_at_pose,
    resolve_renderer,
)
from harvest_sim.world import World

CFG = CameraConfig(width=160, height=120, vertical_fov_deg=58.0, near_m=0.1, far_m=6.0)


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(cid)


def _wall(client: int, distance: float) -> int:
    """A big box whose face is the plane x = distance (camera at the origin looking along +x)."""
    half = [0.05, 3.0, 3.0]
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.8, 0.8, 0.8, 1],
                              physicsClientId=client)
    return p.createMultiBody(0.0, -1, vis, [distance + 0.05, 0.0, 0.0], physicsClientId=client)


def _free_camera(client: int, pose: np.ndarray) -> HeadCamera:
    cam = HeadCamera(client, CFG)
    cam.set_free_pose(pose)
    return cam


def test_depth_is_planar_metres_against_a_wall(client: int) -> None:
    _wall(client, 1.25)
    cam = _free_camera(client, look_at_pose([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]))
    frame = cam.render()
    # Planar depth: the same 1.25 m at the centre and at the corners (not the ray length).
    assert np.nanmax(np.abs(frame.depth - 1.25)) < 2e-3
    assert not np.any(np.isnan(frame.depth))


def test_background_depth_is_missing(client: int) -> None:
    _wall(client, 1.0)
    cam = _free_camera(client, look_at_pose([0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]))
    _wall(client, 1.0)
    wall_behind = cam.render(look_at_pose([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]))
    assert np.all(np.isfinite(wall_behind.depth))
    p.resetSimulation(physicsClientId=client)
    tiny = p.createVisualShape(p.GEOM_SPHERE, radius=0.05, physicsClientId=client)
    p.createMultiBody(0.0, -1, tiny, [1.0, 0.0, 0.0], physicsClientId=client)
    frame = HeadCamera(client, CFG).render(look_at_pose([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]))
    assert np.isnan(frame.depth[0, 0]) and np.isfinite(frame.depth[60, 80])
    assert frame.seg_body[0, 0] == -1


def test_intrinsics_from_vertical_fov_project_a_point_where_it_renders(client: int) -> None:
    k = HeadCamera(client, CFG).intrinsics.matrix
    f = (CFG.height / 2) / math.tan(math.radians(CFG.vertical_fov_deg) / 2)
    # TinyRenderer: the optical axis lands half a pixel right of and above the image centre.
    np.testing.assert_allclose(k, [[f, 0, 80.5], [0, f, 59.5], [0, 0, 1]])
    # A small sphere off-axis, in front of a camera with a tilted, rotated pose.
    pose = look_at_pose([0.2, -0.3, 1.1], [1.5, 0.4, 1.5])
    point_cam = np.array([0.12, -0.07, 1.0])  # right and up of the axis
    point_world = pose[:3, :3] @ point_cam + pose[:3, 3]
    ball = p.createVisualShape(p.GEOM_SPHERE, radius=0.03, physicsClientId=client)
    body = p.createMultiBody(0.0, -1, ball, point_world.tolist(), physicsClientId=client)
    frame = HeadCamera(client, CFG).render(pose)
    rows, cols = np.nonzero(frame.seg_body == body)
    assert rows.size > 20
    u = k[0, 0] * point_cam[0] / point_cam[2] + k[0, 2]
    v = k[1, 1] * point_cam[1] / point_cam[2] + k[1, 2]
    assert abs((cols + 0.5).mean() - u) < 0.2
    assert abs((rows + 0.5).mean() - v) < 0.2
    # Back-projecting the rendered depth at the blob gives the sphere's front surface.
    z = np.nanmin(frame.depth[rows, cols])
    assert abs(z - (point_cam[2] - 0.03)) < 4e-3


def test_segmentation_decodes_body_and_link() -> None:
    raw = np.array([[-1, 5, 5 + (1 << 24), 7 + (3 << 24)]])
    body, link = decode_segmentation(raw)
    np.testing.assert_array_equal(body, [[-1, 5, 5, 7]])
    np.testing.assert_array_equal(link, [[-1, -1, 0, 2]])


def test_rendered_segmentation_separates_berries_and_peduncle(client: int) -> None:
    world = World.build(client, WorldConfig(), CFG, seed=2)
    t = world.truth(0)
    eye = t.cut_point + np.array([0.0, -0.5, -0.05])
    frame = world.camera.render(look_at_pose(eye, t.cut_point - [0, 0, 0.05]))
    links = set(frame.seg_link[frame.seg_body == t.body].tolist())
    assert links == {-1, 0}


def test_head_look_at_puts_the_target_on_the_optical_axis(client: int) -> None:
    world = World.build(client, WorldConfig(), CFG, seed=0, robot="farming_robot")
    target = world.truth(2).cut_point
    residual = world.camera.look_at(target)
    assert residual < 1e-3
    pose = world.camera.pose()
    pc = pose[:3, :3].T @ (target - pose[:3, 3])
    assert pc[2] > 0.2 and np.hypot(pc[0], pc[1]) / pc[2] < 2e-3
    # Out of reach of the tilt limit (straight up): the solver stops at the limit.
    up = pose[:3, 3] + [0.05, 0.0, 3.0]
    pan, tilt, res = world.camera.solve_look_at(up)
    tilt_limits = (world.robot.joint_lower["head_2_joint"], world.robot.joint_upper["head_2_joint"])
    assert tilt_limits[0] - 1e-9 <= tilt <= tilt_limits[1] + 1e-9
    assert res > 0.1


def test_head_render_hides_only_the_camera_housing_and_sees_the_same_image(client: int) -> None:
    world = World.build(client, WorldConfig(), CFG, seed=0, robot="farming_robot")
    cam, robot = world.camera, world.robot
    hidden = {robot.link_name(link) for link, _, _ in cam._own_visuals}
    # the links that move rigidly with the optical frame: the tilting head and the camera
    assert hidden == {"head_2_link", "xtion_link"}
    cam.look_at(world.truth(2).cut_point)
    eye = cam.pose()[:3, 3] + np.array([0.0, -0.6, 0.0])
    outside_pose = look_at_pose(eye, cam.pose()[:3, 3])
    outside_before = cam.render(outside_pose, noise=False)
    with_housing_hidden = cam.render(noise=False)
    own = cam._own_visuals
    cam._own_visuals = []
    try:
        with_housing = cam.render(noise=False)
    finally:
        cam._own_visuals = own
    np.testing.assert_array_equal(with_housing_hidden.rgb, with_housing.rgb)
    np.testing.assert_array_equal(with_housing_hidden.seg_body, with_housing.seg_body)
    np.testing.assert_array_equal(with_housing_hidden.depth_clean, with_housing.depth_clean)
    # a render from another pose hides nothing (from outside, the head is seen), and the
    # colours are back after the head renders (the video and the GUI show the head)
    outside = cam.render(outside_pose, noise=False)
    np.testing.assert_array_equal(outside.rgb, outside_before.rgb)
    head_links = {robot.link_index(n) for n in hidden}
    seen = set(outside.seg_link[outside.seg_body == robot.body_id].tolist())
    assert head_links & seen


def test_head_ground_fill_gives_the_rasterized_image(client: int) -> None:
    """The plain ground's pixels computed instead of rasterized (harvest_sim.fast_render): the
    same RGB and segmentation, depth within 0.1 mm, from scan views and a view down at the
    ground; the field preset (textured ground, shadows) rasterizes it."""
    world = World.build(client, WorldConfig(), CFG, seed=3, robot="farming_robot")
    cam = world.camera
    assert cam.ground_fill is not None and cam.ground_fill[0] == world.ground
    fill = cam.ground_fill
    ground_share = []
    for target in [*world.scan_targets()[::2], cam.pose()[:3, 3] + [0.8, 0.3, -1.5]]:
        cam.look_at(target)
        filled = cam.render(noise=False)
        cam.ground_fill = None
        try:
            rasterized = cam.render(noise=False)
        finally:
            cam.ground_fill = fill
        ground_share.append(float(np.mean(rasterized.seg_body == world.ground)))
        np.testing.assert_array_equal(filled.rgb, rasterized.rgb)
        np.testing.assert_array_equal(filled.seg_body, rasterized.seg_body)
        np.testing.assert_array_equal(filled.seg_link, rasterized.seg_link)
        np.testing.assert_array_equal(np.isnan(filled.depth_clean), np.isnan(rasterized.depth_clean))
        np.testing.assert_allclose(filled.depth_clean, rasterized.depth_clean, atol=1e-4,
                                   equal_nan=True)
    assert max(ground_share) > 0.2  # the view down has the ground in it
    field = World.build(p.connect(p.DIRECT), WorldConfig(appearance="field"), CFG, seed=3,
                        robot="farming_robot")
    try:
        assert field.camera.ground_fill is None
    finally:
        p.disconnect(field.client)


def test_depth_noise_grows_with_z_squared_and_drops_pixels() -> None:
    rng = np.random.default_rng(0)
    cfg = DepthNoiseConfig(enabled=True, quantization_m=0.0, random_dropout=0.01)
    near = apply_depth_noise(np.full((200, 200), 0.5, np.float32), cfg, rng)
    far = apply_depth_noise(np.full((200, 200), 2.0, np.float32), cfg, rng)
    s_near, s_far = np.nanstd(near), np.nanstd(far)
    assert s_near == pytest.approx(0.001 * 0.25, rel=0.1)
    assert s_far == pytest.approx(0.001 * 4.0, rel=0.1)
    assert 0.005 < np.mean(np.isnan(far)) < 0.02
    step = np.full((50, 50), 1.0, np.float32)
    step[:, 25:] = 2.0
    edged = apply_depth_noise(step, DepthNoiseConfig(enabled=True, edge_dropout=1.0,
                                                     random_dropout=0.0), rng)
    assert np.all(np.isnan(edged[:, 24:26])) and not np.any(np.isnan(edged[:, :23]))
    q = apply_depth_noise(step, DepthNoiseConfig(enabled=True, sigma_z2_per_m=0.0,
                                                 random_dropout=0.0, edge_dropout=0.0), rng)
    np.testing.assert_allclose(q, step)


def test_egl_request_renders_or_falls_back_with_a_name(client: int) -> None:
    renderer, name = resolve_renderer(client, "egl")
    assert name in ("egl", "tiny")
    assert renderer in (p.ER_TINY_RENDERER, p.ER_BULLET_HARDWARE_OPENGL)
