"""The static vine row: ground, posts, trunks, the overhead wire grid, canes, shoots and leaves.

Layout (world frame): the row runs along x, its trunk-and-post line is ``y = 0``; the tendone
(overhead pergola) canopy spreads across the row at the canopy height. Everything static is merged
into three bodies so a scene stays cheap to build and render:

- ``ground``: a large brown box with its top at z = 0 (collision);
- ``trellis``: one visual mesh for posts, trunks, wires, canes and shoots (palette colours);
- the vine's collision (:func:`create_vine_collision`): static bodies of primitives matching the
  visual pieces, a cylinder per post and a capsule per straight piece of trunk, wire and cane
  (Bullet keeps 16 shapes of a compound, so each body holds at most 16); the green shoots that
  carry the bunches have no collision (soft, like the leaves);
- ``leaves``: one visual mesh of lobed discs, no collision (foliage is soft).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from harvest_sim.config.world import WorldConfig
from harvest_sim.world.meshes import (
    MeshBuilder,
    Palette,
    apply_palette,
    leaf_polygon,
    mesh_visual,
    polyline_tube,
    segment_cylinder,
)

#: Colours, RGB in [0, 1] (project's choices).
GROUND_RGB = (0.42, 0.33, 0.22)
POST_RGB = (0.55, 0.52, 0.48)
WIRE_RGB = (0.62, 0.63, 0.65)
WOOD_RGB = (0.36, 0.25, 0.15)
SHOOT_RGB = (0.40, 0.45, 0.16)
LEAF_RGB = (0.22, 0.45, 0.12)
#: Wire and cane radii [m] (project's choices).
WIRE_RADIUS = 0.002
CANE_RADIUS = 0.008
SHOOT_RADIUS = 0.004


@dataclass(frozen=True)
class RowLayout:
    """Sampled geometry of the row section [m]."""

    x_min: float
    x_max: float
    canopy_height: float
    post_x: np.ndarray
    trunk_x: np.ndarray


def sample_layout(cfg: WorldConfig, rng: np.random.Generator, centre_x: float) -> RowLayout:
    """Sample the row section around ``centre_x`` (canopy height, post and trunk positions)."""
    row = cfg.row
    x_min, x_max = centre_x - 0.5 * row.length_m, centre_x + 0.5 * row.length_m
    height = float(rng.uniform(*row.canopy_height_m))
    phase = float(rng.uniform(0.0, row.post_spacing_m))
    post_x = np.arange(x_min + phase, x_max, row.post_spacing_m)
    trunk_phase = float(rng.uniform(0.0, row.vine_spacing_m))
    trunk_x = np.arange(x_min + trunk_phase, x_max, row.vine_spacing_m)
    return RowLayout(x_min, x_max, height, post_x, trunk_x)


def create_ground(client: int) -> int:
    """A 40 m × 40 m brown slab, top face at z = 0."""
    half = [20.0, 20.0, 0.05]
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[*GROUND_RGB, 1.0],
                              physicsClientId=client)
    return int(p.createMultiBody(0.0, col, vis, [0.0, 0.0, -0.05], physicsClientId=client))


def _jitter(rgb: tuple, rng: np.random.Generator, amount: float = 0.06) -> np.ndarray:
    return np.clip(np.asarray(rgb) * (1.0 + rng.normal(0.0, amount)) + rng.normal(0, 0.01, 3), 0, 1)


def build_trellis_mesh(
    cfg: WorldConfig,
    layout: RowLayout,
    rng: np.random.Generator,
    palette: Palette,
    shoot_segments: list[tuple[np.ndarray, np.ndarray]],
    solid: list[SolidPiece] | None = None,
) -> MeshBuilder:
    """Posts, trunks, wires, canes and the shoots that carry the bunches, as one mesh.

    ``solid``, when given, receives the collision piece of every post, trunk, wire and cane
    segment (the same end points and radii as the visual pieces).
    """
    solid = [] if solid is None else solid
    row = cfg.row
    h = layout.canopy_height
    builder = MeshBuilder(palette)
    for x in layout.post_x:
        builder.add_trimesh(segment_cylinder([x, 0.0, 0.0], [x, 0.0, h + 0.06], row.post_radius_m,
                                             10), _jitter(POST_RGB, rng), "post")
        solid.append(SolidPiece("post", [x, 0.0, 0.0], [x, 0.0, h + 0.06], row.post_radius_m))
    for x in layout.trunk_x:
        # A trunk bends a little on its way up, then splits into arms along the wires.
        z = np.linspace(0.0, h, 6)
        wobble = rng.normal(0.0, 0.015, size=(6, 2))
        wobble[0] = 0.0
        pts = np.column_stack([x + wobble[:, 0], wobble[:, 1], z])
        for mesh in polyline_tube(pts, row.trunk_radius_m, 8):
            builder.add_trimesh(mesh, _jitter(WOOD_RGB, rng), "bark")
        solid.extend(polyline_pieces("trunk", pts, row.trunk_radius_m))
    half_w = 0.5 * row.canopy_width_m
    wire_y = np.linspace(-half_w, half_w, row.wires_across) if row.wires_across > 1 else [0.0]
    for y in wire_y:
        builder.add_trimesh(segment_cylinder([layout.x_min, y, h], [layout.x_max, y, h],
                                             WIRE_RADIUS, 6), WIRE_RGB)
        solid.append(SolidPiece("wire", [layout.x_min, y, h], [layout.x_max, y, h], WIRE_RADIUS))
    for x in layout.trunk_x:
        for _ in range(row.canes_per_vine):
            # A cane runs from the trunk head along a wire, waving slightly (project's choice).
            y = float(rng.choice(wire_y)) + rng.normal(0.0, 0.03)
            direction = rng.choice([-1.0, 1.0])
            length = rng.uniform(0.6, 1.2) * row.vine_spacing_m
            t = np.linspace(0.0, 1.0, 7)
            xs = np.clip(x + direction * length * t, layout.x_min, layout.x_max)
            ys = y * np.minimum(1.0, 3.0 * t) + rng.normal(0.0, 0.015, 7)
            zs = h + 0.01 + rng.normal(0.0, 0.008, 7)
            for mesh in polyline_tube(np.column_stack([xs, ys, zs]), CANE_RADIUS, 6):
                builder.add_trimesh(mesh, _jitter(WOOD_RGB, rng), "bark")
            solid.extend(polyline_pieces("cane", np.column_stack([xs, ys, zs]), CANE_RADIUS))
    for top, bottom in shoot_segments:
        builder.add_trimesh(segment_cylinder(top, bottom, SHOOT_RADIUS, 6), _jitter(SHOOT_RGB, rng),
                            "shoot")
    return builder


def create_trellis(client: int, cfg: WorldConfig, layout: RowLayout, builder: MeshBuilder,
                   palette: Palette, collision: bool = True) -> int:
    """The static trellis body: merged visual mesh, and (``collision``) posts and trunks as
    straight collision cylinders; the world builds the vine's full collision apart
    (:func:`create_vine_collision`) and passes ``collision=False``."""
    h = layout.canopy_height
    radii, lengths, positions = [], [], []
    for x in layout.post_x:
        radii.append(cfg.row.post_radius_m)
        lengths.append(h + 0.06)
        positions.append([float(x), 0.0, 0.5 * (h + 0.06)])
    for x in layout.trunk_x:
        radii.append(cfg.row.trunk_radius_m)
        lengths.append(h)
        positions.append([float(x), 0.0, 0.5 * h])
    col = -1
    if radii and collision:
        col = p.createCollisionShapeArray(
            [p.GEOM_CYLINDER] * len(radii), radii=radii, lengths=lengths,
            collisionFramePositions=positions, physicsClientId=client,
        )
    vis = mesh_visual(client, builder)
    body = int(p.createMultiBody(0.0, col, vis, [0.0, 0.0, 0.0], physicsClientId=client))
    apply_palette(client, body, -1, palette)
    return body


@dataclass(frozen=True, eq=False)
class SolidPiece:
    """One collision piece of the vine: a post, or a straight piece of trunk, wire or cane.

    Attributes:
        kind: "post", "trunk", "wire" or "cane".
        start, end: the piece's axis end points (world, array-like of 3) [m].
        radius: [m].
    """

    kind: str
    start: np.ndarray
    end: np.ndarray
    radius: float


def polyline_pieces(kind: str, points: np.ndarray, radius: float) -> list[SolidPiece]:
    """The straight pieces of a polyline (the segments :func:`polyline_tube` draws)."""
    pts = np.asarray(points, dtype=float)
    return [SolidPiece(kind, pts[i], pts[i + 1], radius) for i in range(len(pts) - 1)
            if np.linalg.norm(pts[i + 1] - pts[i]) > 1e-6]


#: Bullet keeps at most 16 child shapes of a compound made by createCollisionShapeArray (a 17th
#: is dropped without a word; measured), so the vine is split into bodies of 16 pieces.
MAX_COMPOUND_SHAPES = 16


def _z_to(direction: np.ndarray) -> list[float]:
    """Quaternion [x, y, z, w] turning the z axis onto ``direction``."""
    d = direction / np.linalg.norm(direction)
    axis = np.cross([0.0, 0.0, 1.0], d)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return [0.0, 0.0, 0.0, 1.0] if d[2] > 0 else [1.0, 0.0, 0.0, 0.0]
    angle = np.arctan2(s, d[2])
    return [*(axis / s * np.sin(0.5 * angle)), float(np.cos(0.5 * angle))]


def create_vine_collision(client: int, pieces: list[SolidPiece]) -> dict[int, str]:
    """Static, invisible collision bodies of the vine's pieces; returns body id -> kind.

    A post is a cylinder (its flat top as drawn); trunk, wire and cane pieces are capsules
    (round joints between the pieces of a bent cane). Each body holds pieces of one kind.
    """
    bodies: dict[int, str] = {}
    # PyBullet draws a body without a visual shape from its collision shapes (TinyRenderer
    # included, measured): give each one a speck of a visual, transparent and under the ground
    hidden = p.createVisualShape(p.GEOM_SPHERE, radius=1e-4, rgbaColor=[0.0, 0.0, 0.0, 0.0],
                                 visualFramePosition=[0.0, 0.0, -1.0], physicsClientId=client)
    for kind in ("post", "trunk", "wire", "cane"):
        group = [piece for piece in pieces if piece.kind == kind]
        for k in range(0, len(group), MAX_COMPOUND_SHAPES):
            chunk = group[k:k + MAX_COMPOUND_SHAPES]
            starts = np.array([piece.start for piece in chunk], dtype=float)
            ends = np.array([piece.end for piece in chunk], dtype=float)
            shape = p.GEOM_CYLINDER if kind == "post" else p.GEOM_CAPSULE
            col = p.createCollisionShapeArray(
                [shape] * len(chunk), radii=[float(piece.radius) for piece in chunk],
                lengths=np.linalg.norm(ends - starts, axis=1).tolist(),
                collisionFramePositions=(0.5 * (starts + ends)).tolist(),
                collisionFrameOrientations=[_z_to(e - s) for s, e in zip(starts, ends)],
                physicsClientId=client)
            body = int(p.createMultiBody(0.0, col, hidden, [0.0, 0.0, 0.0],
                                         physicsClientId=client))
            bodies[body] = kind
    return bodies


def _leaf_mesh(builder: MeshBuilder, centre: np.ndarray, normal_euler: np.ndarray, size: float,
               rgb: np.ndarray) -> None:
    verts, faces = leaf_polygon(size)
    rot = np.asarray(p.getMatrixFromQuaternion(p.getQuaternionFromEuler(normal_euler.tolist())))
    builder.add(verts @ rot.reshape(3, 3).T + centre, faces, rgb, "leaf")


def build_leaves_mesh(
    cfg: WorldConfig,
    layout: RowLayout,
    rng: np.random.Generator,
    palette: Palette,
    bunch_tops: list[np.ndarray],
    bunch_lengths: list[float],
) -> MeshBuilder:
    """Canopy leaves (mostly horizontal, at the canopy height) and leaves hanging by the bunches."""
    leaves = cfg.leaves
    builder = MeshBuilder(palette)
    area = (layout.x_max - layout.x_min) * cfg.row.canopy_width_m
    count = int(rng.poisson(leaves.canopy_density_per_m2 * area))
    half_w = 0.5 * cfg.row.canopy_width_m
    for _ in range(count):
        centre = np.array([rng.uniform(layout.x_min, layout.x_max), rng.uniform(-half_w, half_w),
                           layout.canopy_height + rng.normal(0.02, 0.03)])
        euler = np.array([rng.normal(0.0, 0.45), rng.normal(0.0, 0.45), rng.uniform(0, 2 * np.pi)])
        size = rng.uniform(*leaves.size_m)
        _leaf_mesh(builder, centre, euler, size, _jitter(LEAF_RGB, rng, 0.15))
    for top, length in zip(bunch_tops, bunch_lengths):
        for _ in range(int(rng.integers(leaves.near_bunch[0], leaves.near_bunch[1] + 1))):
            size = rng.uniform(*leaves.size_m)
            # Beside or in front of the bunch, in its upper part, facing the robot's side (-y).
            side = rng.choice([-1.0, 1.0])
            centre = np.array([
                top[0] + side * rng.uniform(0.45, 0.9) * size,
                top[1] - rng.uniform(*leaves.near_bunch_offset_m),
                top[2] - rng.uniform(0.25, 0.6) * length,
            ])
            euler = np.array([np.pi / 2 + rng.normal(0.0, 0.35), 0.0, rng.normal(0.0, 0.5)])
            _leaf_mesh(builder, centre, euler, size, _jitter(LEAF_RGB, rng, 0.15))
    return builder


def create_leaves(client: int, builder: MeshBuilder, palette: Palette) -> int | None:
    """The static, collision-free leaves body (None when there are no leaves)."""
    if builder.vertex_count == 0:
        return None
    vis = mesh_visual(client, builder)
    body = int(p.createMultiBody(0.0, -1, vis, [0.0, 0.0, 0.0], physicsClientId=client))
    apply_palette(client, body, -1, palette)
    return body
