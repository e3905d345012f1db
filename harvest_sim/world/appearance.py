"""The ``field`` appearance preset: images closer to a vineyard's than the clean flat colours.

``world.appearance: field`` changes only what the camera sees, never where the bunches are: the
bunches, trellis and scenario leaves are sampled from the world's generator exactly as in the
clean preset, and everything below draws from a second generator seeded from the episode seed
(:data:`APPEARANCE_STREAM`), so the same seed gives the same bunches in both presets.

- **Textures** (:class:`FieldPalette`): every leaf, bark segment, post and berry gets its own tile
  of one texture atlas (PyBullet takes one texture per body, TinyRenderer samples it): leaves with
  mottling, a lighter midrib and veins, a share of them yellow-green (young or sunlit leaves, whose
  hue is close to white grapes'); bark with streaks and cracks; berries with bloom (the waxy,
  whitish-grey haze that makes white grapes pale and black ones dusty blue); a soil-and-grass
  ground tiled every :data:`GROUND_TILE_M`.
- **Background**: a painted far wall of the next rows (trunks, canopy, soil) and a sky overhead.
  The sky gives no depth (a depth camera measures nothing there), :attr:`Backdrop.no_depth`.
- **Light**: the preset's defaults for ``world.lighting`` (a low sun, 5-35 degrees, from the far
  side of the row: backlight to side light; less ambient, more diffuse; coarse TinyRenderer
  shadows, the light placed at ``harvest_sim.sim.camera.SHADOW_LIGHT_DISTANCE_M``), used when
  the scenario does not set ``world.lighting`` itself
  (:data:`FIELD_LIGHTING`, applied in :class:`harvest_sim.config.world.WorldConfig`).
- **Occlusion**: more leaves hang round each bunch and a layer of shoots with leaves hangs from the
  canopy among the bunches (:data:`FIELD_FOLIAGE`).

Every number here is the project's choice (by eye against photos of table-grape pergolas; the
Coll-Ribes et al. 2023 CANOPIES images show white bunches under a dense pergola canopy,
backlit through leaf gaps), kept in this one place.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pybullet as p

from harvest_sim.exceptions import SimulationError
from harvest_sim.world.meshes import Palette

#: Stream id mixed into the episode seed for the appearance generator.
APPEARANCE_STREAM = 0xF1E1D
#: Side of the field texture atlas [texels].
ATLAS_SIDE = 1024
#: Tile side per surface [texels]; anything else is a flat 4x4 tile.
TILE_SIDE = {"leaf": 32, "bark": 32, "post": 16, "berry": 8, "shoot": 8}
#: World lighting defaults of the field preset (the scenario's ``world.lighting`` wins).
FIELD_LIGHTING = {
    "azimuth_deg": (0.0, 180.0),    # the light on the far side of the row (+y): back/side light
    "elevation_deg": (5.0, 35.0),   # a low sun
    "ambient": (0.25, 0.45),
    "diffuse": (0.55, 0.85),
    "specular": (0.05, 0.20),
    "shadows": True,
}
#: Extra occluders of the field preset.
FIELD_FOLIAGE = {
    "near_bunch": (1, 3),            # extra leaves round each bunch [-]
    "hanging_per_m2": 9.0,           # shoots with leaves hanging from the canopy [1/m^2]
    "hanging_drop_m": (0.08, 0.45),  # how far below the canopy they reach [m]
    "leaves_per_shoot": (2, 4),
    "corridor_margin_m": 0.08,       # they start this far in front of the nearest bunch [m]
}
#: Share of leaves drawn yellow-green, and that colour (RGB in [0, 1]).
YELLOW_LEAF_SHARE = 0.3
YELLOW_LEAF_RGB = (0.55, 0.62, 0.24)
#: Berry bloom: the haze colour and how much of it covers a berry (min, max share).
BLOOM_RGB = (0.80, 0.84, 0.86)
BLOOM_SHARE = (0.15, 0.40)
#: Ground texture tile size [m] and backdrop geometry [m].
GROUND_TILE_M = 1.5
BACKDROP_RADIUS_M = 4.6  # round the robot: inside the head camera's 6 m far plane
SKY_HEIGHT_M = 3.6


class FieldPalette(Palette):
    """A texture atlas: a procedural tile per leaf, bark segment, berry; flat tiles otherwise."""

    def __init__(self, rng: np.random.Generator, side: int = ATLAS_SIDE) -> None:
        super().__init__(side)
        self.rng = rng
        self.atlas = np.full((side, side, 3), 128, dtype=np.uint8)
        self._shelves: dict[int, list[int]] = {}  # tile side -> [x, y] of the next free slot
        self._next_y = 0

    def _allocate(self, size: int) -> tuple[int, int]:
        shelf = self._shelves.get(size)
        if shelf is None or shelf[0] + size > self.side:
            if self._next_y + size > self.side:
                raise SimulationError(f"field texture atlas full ({self.side}x{self.side} "
                                      "texels); fewer leaves or berries, or a larger ATLAS_SIDE")
            shelf = [0, self._next_y]
            self._shelves[size] = shelf
            self._next_y += size
        x, y = shelf
        shelf[0] += size
        return x, y

    def _uv_of(self, x: int, y: int, size: int, local: np.ndarray) -> np.ndarray:
        # texel centres of the tile's interior; v runs from the bottom row up (PyBullet)
        tu = (x + 0.5 + np.clip(local[:, 0], 0.0, 1.0) * (size - 1)) / self.side
        tv = 1.0 - (y + 0.5 + np.clip(local[:, 1], 0.0, 1.0) * (size - 1)) / self.side
        return np.column_stack([tu, tv])

    def uv(self, rgb) -> tuple[float, float]:
        """A flat 4x4 tile of ``rgb``; its centre."""
        x, y = self._allocate(4)
        self.atlas[y:y + 4, x:x + 4] = _rgb8(rgb)
        return (x + 2.0) / self.side, 1.0 - (y + 2.0) / self.side

    def surface_uvs(self, rgb, surface: str | None, vertices: np.ndarray) -> np.ndarray:
        """A textured tile for the part, the vertices mapped onto it (see the module docstring)."""
        size = TILE_SIDE.get(surface or "")
        if size is None:
            return np.tile(np.asarray(self.uv(rgb), dtype=np.float64), (len(vertices), 1))
        x, y = self._allocate(size)
        self.atlas[y:y + size, x:x + size] = _tile(surface, np.asarray(rgb, float), size,
                                                   self.rng)
        mapping = _berry_uv if surface == "berry" else _leaf_uv if surface == "leaf" else _tube_uv
        return self._uv_of(x, y, size, mapping(np.asarray(vertices, float)))

    def image(self) -> np.ndarray:
        return self.atlas


def make_palette(appearance: str, seed: int) -> Palette:
    """The palette of a preset: flat texels (clean) or the field atlas."""
    if appearance == "field":
        return FieldPalette(np.random.default_rng([int(seed), APPEARANCE_STREAM]))
    return Palette()


def _rgb8(rgb) -> np.ndarray:
    return np.clip(np.round(np.asarray(rgb, float) * 255.0), 0, 255).astype(np.uint8)


def _smooth_noise(rng: np.random.Generator, size: int, scale: float) -> np.ndarray:
    """Zero-mean noise of unit std, blurred to features of about ``scale`` texels."""
    n = rng.standard_normal((size, size)).astype(np.float32)
    if scale > 0.5:
        n = cv2.GaussianBlur(n, (0, 0), scale, borderType=cv2.BORDER_REFLECT)
    std = float(n.std())
    return n / std if std > 0 else n


def _tile(surface: str, rgb: np.ndarray, size: int, rng: np.random.Generator) -> np.ndarray:
    """One procedural texture tile (size, size, 3) uint8 of a surface."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / max(size - 1, 1)
    shade = np.ones((size, size), np.float32)
    base = np.broadcast_to(rgb.astype(np.float32), (size, size, 3)).copy()
    if surface == "leaf":
        if rng.random() < YELLOW_LEAF_SHARE:
            w = rng.uniform(0.5, 1.0)
            base = base * (1 - w) + np.asarray(YELLOW_LEAF_RGB, np.float32) * w
        shade += 0.10 * _smooth_noise(rng, size, size / 6)
        cx, cy = 0.5, 0.5
        ang = np.arctan2(yy - cy, xx - cx)
        r = np.hypot(xx - cx, yy - cy)
        veins = np.zeros_like(shade)
        for a0 in rng.uniform(0, 2 * np.pi) + np.arange(5) * 2 * np.pi / 5:
            d = np.abs(np.angle(np.exp(1j * (ang - a0))))
            veins = np.maximum(veins, np.exp(-(d * r * size / 1.2) ** 2))
        shade += 0.16 * veins * (r < 0.48)
        shade -= 0.12 * np.clip((r - 0.38) / 0.12, 0, 1)  # darker rim
    elif surface in ("bark", "post"):
        streak = rng.standard_normal((1, size)).astype(np.float32)
        streak = cv2.GaussianBlur(streak, (0, 0), 0.8).repeat(size, 0)
        shade += 0.14 * streak + 0.06 * _smooth_noise(rng, size, 1.0)
        if surface == "bark":
            cracks = rng.random((1, size)) < 0.12
            shade -= 0.30 * cracks.repeat(size, 0).astype(np.float32)
    elif surface == "berry":
        share = rng.uniform(*BLOOM_SHARE)
        haze = np.clip(share + 0.25 * _smooth_noise(rng, size, 1.0) * share, 0.0, 0.9)
        base = base * (1 - haze[..., None]) + np.asarray(BLOOM_RGB, np.float32) * haze[..., None]
        shade += 0.05 * rng.standard_normal((size, size)).astype(np.float32)
    else:
        shade += 0.05 * _smooth_noise(rng, size, 1.0)
    return _rgb8(np.clip(base * shade[..., None], 0.0, 1.0))


def _plane_axes(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    centred = v - v.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    return centred, vt


def _leaf_uv(v: np.ndarray) -> np.ndarray:
    """Planar map of a flat leaf: its two principal axes, centred on its first vertex."""
    centred, vt = _plane_axes(v)
    local = (v - v[0]) @ vt[:2].T
    half = max(float(np.max(np.abs(local))), 1e-9)
    return 0.5 + 0.5 * local / half


def _tube_uv(v: np.ndarray) -> np.ndarray:
    """Cylindrical map of a straight segment: around the axis (u) and along it (v)."""
    centred, vt = _plane_axes(v)
    along = centred @ vt[0]
    span = max(float(along.max() - along.min()), 1e-9)
    around = np.arctan2(centred @ vt[2], centred @ vt[1])
    return np.column_stack([(around + np.pi) / (2 * np.pi), (along - along.min()) / span])


def _berry_uv(v: np.ndarray) -> np.ndarray:
    """Planar map of a berry (no seam): its x and z across the sphere."""
    centred = v - v.mean(axis=0)
    radius = max(float(np.max(np.linalg.norm(centred, axis=1))), 1e-9)
    return 0.5 + 0.5 * centred[:, [0, 2]] / radius


def add_foliage(builder, layout, rng: np.random.Generator, leaf_size_m: tuple[float, float],
                leaf_rgb: tuple[float, float, float], bunch_tops: list[np.ndarray],
                bunch_lengths: list[float], canopy_width_m: float) -> None:
    """The field preset's extra occluders, added to the leaves mesh (no collision)."""
    from harvest_sim.world.meshes import leaf_polygon, segment_cylinder

    def leaf(centre: np.ndarray, euler: tuple[float, float, float], size: float) -> None:
        verts, faces = leaf_polygon(size)
        rot = np.asarray(p.getMatrixFromQuaternion(p.getQuaternionFromEuler(euler))).reshape(3, 3)
        rgb = np.clip(np.asarray(leaf_rgb) * (1.0 + rng.normal(0.0, 0.15)), 0, 1)
        builder.add(verts @ rot.T + centre, faces, rgb, "leaf")

    lo, hi = FIELD_FOLIAGE["near_bunch"]
    for top, length in zip(bunch_tops, bunch_lengths):
        for _ in range(int(rng.integers(lo, hi + 1))):
            size = rng.uniform(*leaf_size_m)
            centre = np.asarray(top) + [rng.uniform(-0.9, 0.9) * size,
                                        -rng.uniform(0.02, 0.10),
                                        -rng.uniform(0.0, 0.8) * length]
            leaf(centre, (math.pi / 2 + rng.normal(0.0, 0.5), rng.normal(0.0, 0.4),
                          rng.normal(0.0, 0.6)), size)
    # hanging shoots from the bunches' line back across the canopy: the robot's side of the row
    # is kept clear (a harvesting corridor is trimmed), so they occlude, not blind the camera
    half_w = 0.5 * canopy_width_m
    y_near = min(float(t[1]) for t in bunch_tops) - FIELD_FOLIAGE["corridor_margin_m"] \
        if bunch_tops else -half_w
    y_near = max(y_near, -half_w)
    area = (layout.x_max - layout.x_min) * (half_w - y_near)
    n = int(rng.poisson(FIELD_FOLIAGE["hanging_per_m2"] * area))
    shoot_rgb = (0.40, 0.45, 0.16)
    for _ in range(n):
        base = np.array([rng.uniform(layout.x_min, layout.x_max), rng.uniform(y_near, half_w),
                         layout.canopy_height])
        tip = base - [0.0, 0.0, rng.uniform(*FIELD_FOLIAGE["hanging_drop_m"])]
        tip[:2] += rng.normal(0.0, 0.04, 2)
        builder.add_trimesh(segment_cylinder(base, tip, 0.003, 5), shoot_rgb, "shoot")
        k0, k1 = FIELD_FOLIAGE["leaves_per_shoot"]
        for t in rng.uniform(0.2, 1.0, int(rng.integers(k0, k1 + 1))):
            centre = base + t * (tip - base) + rng.normal(0.0, 0.03, 3)
            leaf(centre, (math.pi / 2 + rng.normal(0.0, 0.7), rng.normal(0.0, 0.5),
                          rng.uniform(0, 2 * math.pi)), rng.uniform(*leaf_size_m))


@dataclass
class Backdrop:
    """Bodies of the field background: ground overlay, far wall, sky (no depth)."""

    bodies: list[int]
    no_depth: list[int]


def _texture(client: int, image: np.ndarray) -> int:
    tmp = Path(tempfile.mkdtemp(prefix="harvest_sim_field_"))
    try:
        path = tmp / "texture.png"
        cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        tex = p.loadTexture(str(path), physicsClientId=client)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if tex < 0:
        raise SimulationError(f"PyBullet could not load a field texture (id {tex})")
    return int(tex)


def _quad(client: int, corners: np.ndarray, uv_max: tuple[float, float], image: np.ndarray,
          normal: tuple[float, float, float], cells: tuple[int, int] = (16, 8)) -> int:
    """A visual-only textured quad (corners counter-clockwise seen from ``normal``), split
    into a grid of cells: TinyRenderer drops a triangle that reaches behind the camera, so one
    big triangle would vanish from a view it partly fills."""
    nu, nv = cells
    a, b, _, d = (np.asarray(c, float) for c in corners)
    su, sv = np.meshgrid(np.linspace(0.0, 1.0, nu + 1), np.linspace(0.0, 1.0, nv + 1))
    su, sv = su.ravel(), sv.ravel()
    vertices = a + su[:, None] * (b - a) + sv[:, None] * (d - a)
    uvs = np.column_stack([su * uv_max[0], sv * uv_max[1]])
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nv + 1, nu + 1)
    quads = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1, 4)
    faces = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    shape = p.createVisualShape(
        p.GEOM_MESH, vertices=vertices.tolist(), indices=faces.ravel().astype(int).tolist(),
        uvs=uvs.tolist(), normals=[list(normal)] * len(vertices), physicsClientId=client)
    body = int(p.createMultiBody(0.0, -1, shape, [0.0, 0.0, 0.0], physicsClientId=client))
    p.changeVisualShape(body, -1, textureUniqueId=_texture(client, image),
                        rgbaColor=[1.0, 1.0, 1.0, 1.0], physicsClientId=client)
    return body


def _ground_image(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    soil = np.array([0.40, 0.31, 0.21], np.float32)
    grass = np.array([0.30, 0.40, 0.15], np.float32)
    cover = np.clip(0.5 + 0.6 * _smooth_noise(rng, size, 10.0), 0, 1)
    tufts = (rng.random((size, size)) < 0.08).astype(np.float32) * (cover > 0.45)
    mix = np.clip(0.25 * cover + 0.6 * tufts, 0, 1)[..., None]
    img = soil * (1 - mix) + grass * mix
    img *= (1.0 + 0.10 * _smooth_noise(rng, size, 1.5))[..., None]
    stones = rng.random((size, size)) < 0.01
    img[stones] = (0.62, 0.60, 0.56)
    return _rgb8(np.clip(img, 0, 1))


def _far_rows_image(rng: np.random.Generator, w: int = 512, h: int = 256) -> np.ndarray:
    """Rows far away, as seen under a pergola: soil, trunks, a dark canopy band, sky above."""
    img = np.zeros((h, w, 3), np.float32)
    sky = np.array([0.78, 0.85, 0.93], np.float32)
    img[:] = sky
    canopy_top, canopy_bottom, ground_top = int(0.25 * h), int(0.55 * h), int(0.80 * h)
    leaves = np.array([0.20, 0.33, 0.12], np.float32)
    band = (1.0 + 0.25 * _smooth_noise(rng, max(w, h), 3.0)[:h, :w])[..., None]
    gaps = _smooth_noise(rng, max(w, h), 2.0)[:h, :w] > 1.4  # sky through the leaves
    img[canopy_top:canopy_bottom] = (leaves * band)[canopy_top:canopy_bottom]
    img[canopy_top:canopy_bottom][gaps[canopy_top:canopy_bottom]] = sky
    img[canopy_bottom:ground_top] = np.array([0.30, 0.34, 0.22], np.float32)  # haze, far leaves
    for x in rng.uniform(0, w, 14).astype(int):
        img[canopy_top:ground_top, max(x - 2, 0):x + 2] = (0.28, 0.20, 0.13)
    img[ground_top:] = np.array([0.40, 0.33, 0.23], np.float32) * band[ground_top:]
    return _rgb8(np.clip(img, 0, 1))


def _sky_image(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    clouds = np.clip(0.5 + 0.5 * _smooth_noise(rng, size, 18.0), 0, 1)[..., None]
    blue, white = np.array([0.55, 0.72, 0.95], np.float32), np.array([0.96, 0.97, 0.98])
    return _rgb8(np.clip(blue * (1 - clouds) + white * clouds, 0, 1))


def _mesh_body(client: int, vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray,
               normals: np.ndarray, image: np.ndarray) -> int:
    shape = p.createVisualShape(
        p.GEOM_MESH, vertices=vertices.tolist(), indices=faces.ravel().astype(int).tolist(),
        uvs=uvs.tolist(), normals=normals.tolist(), physicsClientId=client)
    body = int(p.createMultiBody(0.0, -1, shape, [0.0, 0.0, 0.0], physicsClientId=client))
    p.changeVisualShape(body, -1, textureUniqueId=_texture(client, image),
                        rgbaColor=[1.0, 1.0, 1.0, 1.0], physicsClientId=client)
    return body


def _grid_faces(rows: int, cols: int) -> np.ndarray:
    idx = np.arange((rows + 1) * (cols + 1)).reshape(rows + 1, cols + 1)
    quads = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], -1).reshape(-1, 4)
    return np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])


def build_backdrop(client: int, layout, centre_xy: tuple[float, float],
                   rng: np.random.Generator) -> Backdrop:
    """Ground texture overlay, the far rows (an arc round the robot) and the sky (a disc).

    TinyRenderer drops a whole triangle that reaches past the far plane or behind the camera,
    so the far rows and the sky are meshes of small cells within :data:`BACKDROP_RADIUS_M` of
    the robot (inside the head camera's 6 m far plane) rather than big planes.
    """
    cx, cy = centre_xy
    half = 10.0
    ground = _quad(client, np.array([[cx - half, cy - half, 0.002], [cx + half, cy - half, 0.002],
                                     [cx + half, cy + half, 0.002], [cx - half, cy + half, 0.002]]),
                   (2 * half / GROUND_TILE_M, 2 * half / GROUND_TILE_M), _ground_image(rng),
                   (0.0, 0.0, 1.0), cells=(40, 40))
    r, height = BACKDROP_RADIUS_M, SKY_HEIGHT_M
    # the far rows: a cylinder wall in front of the robot (+y is towards and past the row)
    cols, rows = 48, 4
    az = np.linspace(math.radians(-20.0), math.radians(200.0), cols + 1)
    zs = np.linspace(0.0, height, rows + 1)
    aa, zz = np.meshgrid(az, zs)
    wall_v = np.column_stack([cx + r * np.cos(aa.ravel()), cy + r * np.sin(aa.ravel()),
                              zz.ravel()])
    wall_uv = np.column_stack([(aa.ravel() - az[0]) / (az[-1] - az[0]) * 4.0,
                               zz.ravel() / height])
    wall_n = np.column_stack([-np.cos(aa.ravel()), -np.sin(aa.ravel()), np.zeros(aa.size)])
    wall = _mesh_body(client, wall_v, _grid_faces(rows, cols)[:, ::-1], wall_uv, wall_n,
                      _far_rows_image(rng))
    # the sky: a disc overhead, rings of cells
    rings, sectors = 6, 36
    rho = np.linspace(0.0, r, rings + 1)
    th = np.linspace(0.0, 2 * math.pi, sectors + 1)
    rr, tt = np.meshgrid(rho, th, indexing="ij")
    sky_v = np.column_stack([cx + (rr * np.cos(tt)).ravel(), cy + (rr * np.sin(tt)).ravel(),
                             np.full(rr.size, height)])
    sky_uv = np.column_stack([0.5 + 0.5 * (rr * np.cos(tt)).ravel() / r,
                              0.5 + 0.5 * (rr * np.sin(tt)).ravel() / r])
    sky = _mesh_body(client, sky_v, _grid_faces(rings, sectors), sky_uv,
                     np.tile([0.0, 0.0, -1.0], (len(sky_v), 1)), _sky_image(rng))
    return Backdrop(bodies=[ground, wall, sky], no_depth=[sky])
