"""The render workers' faster overview frames (harvest_sim.fast_render): PyBullet's default mesh
normals reproduced, a split mesh shaded like the original, the row-wise ground mask equal to the
per-pixel one."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from harvest_sim.fast_render import (
    FAR_M,
    GROUND_HALF_M,
    NEAR_M,
    GroundFill,
    pybullet_default_normals,
    split_long_edges,
)

W, H, FOV = 320, 180, 50.0
LIGHT = {"shadow": 0, "lightDirection": [0.4, -0.6, 1.0], "lightAmbientCoeff": 0.55,
         "lightDiffuseCoeff": 0.55, "lightSpecularCoeff": 0.05}


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(cid)


def _wire(length: float = 4.0, radius: float = 0.02, sections: int = 6):
    """A long thin tube (like a trellis wire) as one mesh: vertices, faces, uvs."""
    import trimesh

    mesh = trimesh.creation.cylinder(radius=radius, segment=[[-0.5 * length, 2.0, 1.2],
                                                             [0.5 * length, 2.6, 1.5]],
                                     sections=sections)
    return (np.asarray(mesh.vertices), np.asarray(mesh.faces),
            np.tile([0.5, 0.5], (len(mesh.vertices), 1)))


def _render(client: int, vertices, faces, uvs, normals=None) -> np.ndarray:
    kwargs = {} if normals is None else {"normals": np.asarray(normals).tolist()}
    shape = p.createVisualShape(p.GEOM_MESH, vertices=np.asarray(vertices).tolist(),
                                indices=np.asarray(faces).ravel().astype(int).tolist(),
                                uvs=np.asarray(uvs).tolist(), rgbaColor=[0.7, 0.5, 0.3, 1.0],
                                physicsClientId=client, **kwargs)
    body = p.createMultiBody(0.0, -1, shape, [0.0, 0.0, 0.0], physicsClientId=client)
    view = p.computeViewMatrixFromYawPitchRoll([0.0, 2.3, 1.35], 1.2, 20.0, -15.0, 0.0, 2,
                                               physicsClientId=client)
    proj = p.computeProjectionMatrixFOV(FOV, W / H, NEAR_M, FAR_M, physicsClientId=client)
    _, _, rgba, _, _ = p.getCameraImage(W, H, viewMatrix=view, projectionMatrix=proj,
                                        renderer=p.ER_TINY_RENDERER,
                                        flags=p.ER_NO_SEGMENTATION_MASK,
                                        physicsClientId=client, **LIGHT)
    p.removeBody(body, physicsClientId=client)
    return np.asarray(rgba, np.uint8).reshape(H, W, 4)[..., :3].astype(int)


def test_default_normals_are_what_pybullet_shades_a_mesh_without_normals_with(client) -> None:
    v, f, uv = _wire()
    plain = _render(client, v, f, uv)
    given = _render(client, v, f, uv, pybullet_default_normals(v))
    assert (plain != 255).any(axis=2).sum() > 1000, "the wire must fill part of the image"
    assert np.array_equal(plain, given)


def test_split_mesh_keeps_the_shading_and_new_vertices_get_mean_normals(client) -> None:
    v, f, uv = _wire()
    sv, sf, suv, sn = split_long_edges(v, f, uv, 0.25)
    assert len(sf) > 10 * len(f)
    assert np.allclose(sn[:len(v)], pybullet_default_normals(v))
    # a new vertex's normal is the mean of its edge's two: the linear interpolation of the
    # original unit normals, so no longer than 1
    assert np.all(np.linalg.norm(sn, axis=1) <= 1.0 + 1e-12)
    assert np.linalg.norm(sn, axis=1).min() < 0.999
    unit = sn / np.linalg.norm(sn, axis=1, keepdims=True)
    original = _render(client, v, f, uv)
    with_normals = _render(client, sv, sf, suv, unit)
    pybullet_normals = _render(client, sv, sf, suv)   # PyBullet's own normals for the new ones
    d_ours = np.abs(with_normals - original).max(axis=2)
    d_default = np.abs(pybullet_normals - original).max(axis=2)
    # measured: 6 of the wire's 1,991 pixels by 1 level; with PyBullet's normals at the new
    # vertices (their positions), 1,027 pixels, 620 of them by 2 levels
    wire = int((original != 255).any(axis=2).sum())
    assert np.count_nonzero(d_ours) <= 0.02 * wire, np.count_nonzero(d_ours)
    assert d_ours.max() <= 1
    assert np.count_nonzero(d_default) > 10 * max(1, np.count_nonzero(d_ours))


def _view(target, distance, yaw, pitch, roll=0.0):
    return p.computeViewMatrixFromYawPitchRoll(list(target), distance, yaw, pitch, roll, 2)


@pytest.mark.parametrize("target, distance, yaw, pitch, roll", [
    ((0.0, 0.0, 1.0), 3.0, 30.0, -25.0, 0.0),    # the whole slab's edge beyond the far plane
    ((15.0, 12.0, 1.0), 4.0, 40.0, -8.0, 0.0),   # near a corner: rows reach the slab's edges
    ((0.0, 0.0, 0.5), 2.0, 200.0, -60.0, 0.0),   # looking down
    ((0.0, 0.0, 1.0), 3.0, 30.0, -25.0, 12.0),   # rolled: the per-pixel mask
    ((0.0, 0.0, 1.0), 3.0, 30.0, 10.0, 0.0),     # looking up: the horizon low in the image
])
def test_row_wise_ground_mask_equals_the_per_pixel_mask(target, distance, yaw, pitch,
                                                         roll) -> None:
    fill = GroundFill([0.4, 0.3, 0.2, 1.0], NEAR_M, FAR_M)
    view = _view(target, distance, yaw, pitch, roll)
    rng = np.random.default_rng(0)
    # a z-buffer with the far plane (1.0) and surfaces at random depths, some of them right at
    # the ground's own value
    zbuf = np.where(rng.random((H, W)) < 0.5, 1.0, rng.uniform(0.9, 1.0, (H, W)))
    zbuf = zbuf.astype(np.float32)
    full, z_ground = fill.mask(view, zbuf, W, H, FOV)
    ties = rng.random((H, W)) < 0.05
    zbuf[ties] = z_ground[ties]
    full, _ = fill.mask(view, zbuf, W, H, FOV)
    fast = fill.overview_mask(view, zbuf, W, H, FOV)
    assert full.any() and not full.all()
    assert np.array_equal(fast, full)


def test_ground_mask_rows_reaching_the_slab_edge_are_tested_per_pixel() -> None:
    """Near a corner of the slab some rows are part ground, part beyond it."""
    fill = GroundFill([0.4, 0.3, 0.2, 1.0], NEAR_M, FAR_M)
    view = _view((GROUND_HALF_M - 2.0, GROUND_HALF_M - 3.0, 1.0), 4.0, 40.0, -8.0)
    zbuf = np.ones((H, W), np.float32)
    mask = fill.overview_mask(view, zbuf, W, H, FOV)
    partial = [j for j in range(H) if mask[j].any() and not mask[j].all()]
    assert partial, "the view must show the slab's edge"
    assert np.array_equal(mask, fill.mask(view, zbuf, W, H, FOV)[0])
