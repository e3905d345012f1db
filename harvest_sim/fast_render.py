"""Faster overview frames for the render workers (TinyRenderer), without touching head images.

Where a TinyRenderer frame goes (measured on the default scenario, 960×540 overview; numbers in
README "Rendering"): TinyRenderer visits every pixel of each triangle's screen bounding box
(~25 ns each, measured on the trellis), shaded or not, so the cost is the sum of the triangles'
bounding boxes, not the triangle count (at 160×90 the whole scene costs 24 ms of 260). Two
kinds of triangle have huge boxes:

- the ground, a 40 m slab whose triangles reach behind the camera: their boxes are the whole
  image (~45 % of a frame). It is one flat colour, so it is hidden here and filled in after
  the render: every pixel whose ray meets the ground's top (z = 0, inside the slab) before any
  rendered surface (the depth buffer) gets the ground's colour, read from a 4×4 render of the
  ground alone from the same camera (a helper PyBullet client).
- long thin triangles: the trellis wires run along the row in 4 m pieces, each side triangle's
  box most of the image (the trellis was ~55 % of a frame once the ground was filled in: its
  boxes summed to 4.9 million pixels on a frame of seed 0, 89 % of it from the 76 triangles
  with an edge over 0.5 m). A copy of the trellis mesh with every edge longer than
  :data:`MAX_EDGE_M` split (conforming: an edge is split for both its triangles; 2.0 million
  pixels) is shown in overview frames instead of the original. PyBullet shades a mesh given
  without normals with its vertices' positions, normalized, as normals
  (:func:`pybullet_default_normals`); the copy is given those of the original vertices and,
  at each new vertex, the mean of its edge's two: the direction the original triangle's
  interpolation has there.

The ground fill gives the same pixels as rendering the ground (measured: 0 of 518,400 differ
on three views of the default scenario); the split trellis moves pixels of the vine by round-off
(tests/harvest_sim/test_render.py checks and bounds both on every frame of a run).

Only the render world uses this (harvest_sim.render, ``fast=True``); head views are rendered
with the original bodies (:meth:`OverviewAccelerator.head_mode`), so insets and the perception
images are unchanged.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Iterator, Sequence

import cv2
import numpy as np
import pybullet as p

from harvest_sim.world.meshes import MAX_MESH_INDICES, MAX_MESH_VERTICES, apply_palette

log = logging.getLogger(__name__)

#: Longest triangle edge kept in the overview's trellis copy [m], or None: no copy (project's
#: choice, measured on 40 frames of the default scenario, seed 0, 960×540, CPU time: a worker's
#: frame 236 → 139 ms with the other changes of this module; 0.1 m was no faster and its tiny
#: pieces fail TinyRenderer's degenerate-triangle test more often (isolated pixels off by
#: ~120 levels); at 0.25 m ~500 pixels of a frame differ by 1 level, 1 pixel by more on 5 of 40
#: frames; 0.5–1 m: slower by 10–20 ms and 1,100–4,000 pixels by 1 level).
MAX_EDGE_M: float | None = 0.25
#: Half extents of the ground slab [m] (harvest_sim.world.vineyard.create_ground).
GROUND_HALF_M = 20.0
#: Overview camera clipping planes [m] (harvest_sim.video.OverviewCamera).
NEAR_M, FAR_M = 0.05, 30.0
#: |z component| of a camera's x axis under which its rows count as level (the view matrix
#: comes from PyBullet in single precision: a camera without roll has ~1e-8 there).
ROLL_TOLERANCE = 1e-6


def split_long_edges(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray,
                     max_edge: float, normals: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Subdivide a mesh until no edge is longer than ``max_edge`` [m].

    Each round splits every long edge at its midpoint (UV and normal interpolated), once for all
    the triangles that share it, and re-triangulates each triangle by how many of its edges were
    split (1: two triangles, 2: three, 3: four), so the surface stays the same and no
    T-junction (a crack) appears. ``normals`` (N, 3): the vertices' normals (default
    :func:`pybullet_default_normals`, what PyBullet shades a mesh given without normals with).
    A new vertex gets the unnormalized mean of its edge's two (interpolated) normals: the
    direction the original triangle's interpolation has there. Returns (vertices, faces, uvs,
    normals (unnormalized; TinyRenderer normalizes each vertex normal)).
    """
    v = [np.asarray(vertices, float)]
    uv = [np.asarray(uvs, float)]
    nrm = [pybullet_default_normals(v[0]) if normals is None else np.asarray(normals, float)]
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    count = len(v[0])
    for _ in range(32):
        verts = np.concatenate(v)
        a, b = f, np.roll(f, -1, axis=1)        # edges (f0 f1), (f1 f2), (f2 f0)
        length = np.linalg.norm(verts[a] - verts[b], axis=2)
        long = length > max_edge
        if not long.any():
            break
        key = np.sort(np.stack([a[long], b[long]], axis=1), axis=1)
        edges, inverse = np.unique(key, axis=0, return_inverse=True)
        mid = np.full(f.shape, -1, np.int64)
        mid[long] = count + inverse.reshape(-1)
        uvs_all, nrm_all = np.concatenate(uv), np.concatenate(nrm)
        v.append(0.5 * (verts[edges[:, 0]] + verts[edges[:, 1]]))
        uv.append(0.5 * (uvs_all[edges[:, 0]] + uvs_all[edges[:, 1]]))
        nrm.append(0.5 * (nrm_all[edges[:, 0]] + nrm_all[edges[:, 1]]))
        count += len(edges)
        f = _retriangulate(f, mid)
    return np.concatenate(v), f, np.concatenate(uv), np.concatenate(nrm)


def pybullet_default_normals(vertices: np.ndarray) -> np.ndarray:
    """(N, 3) unit normals PyBullet gives the vertices of a mesh created from vertices without
    normals: each vertex's position in the shape's frame, normalized (bullet3,
    TinyRendererVisualShapeConverter.cpp, ``MEMORY_VERTICES``: ``normal.safeNormalize()``;
    a zero position gives (1, 0, 0))."""
    v = np.asarray(vertices, float)
    length = np.linalg.norm(v, axis=1, keepdims=True)
    out = np.tile([1.0, 0.0, 0.0], (len(v), 1))
    np.divide(v, length, out=out, where=length > 1e-12)
    return out


def _retriangulate(f: np.ndarray, mid: np.ndarray) -> np.ndarray:
    """Triangles of each face given the midpoint vertex of its edges (-1: not split)."""
    out = [f[(mid < 0).all(axis=1)]]
    n_split = (mid >= 0).sum(axis=1)
    for rows in (np.flatnonzero(n_split == 1), np.flatnonzero(n_split == 2)):
        for r in rows:
            out.append(_split_face(f[r], mid[r]))
    full = np.flatnonzero(n_split == 3)
    if full.size:
        x, m = f[full], mid[full]
        out += [np.stack([x[:, 0], m[:, 0], m[:, 2]], 1), np.stack([m[:, 0], x[:, 1], m[:, 1]], 1),
                np.stack([m[:, 2], m[:, 1], x[:, 2]], 1), np.stack([m[:, 0], m[:, 1], m[:, 2]], 1)]
    return np.concatenate([o.reshape(-1, 3) for o in out]).astype(np.int64)


def _split_face(face: np.ndarray, mid: np.ndarray) -> np.ndarray:
    """One face with one or two split edges, as 2 or 3 triangles of the same winding."""
    k = [i for i in range(3) if mid[i] >= 0]
    if len(k) == 1:  # edge i runs from vertex i to vertex i+1
        i = k[0]
        v0, v1, v2, m = face[i], face[(i + 1) % 3], face[(i + 2) % 3], mid[i]
        return np.array([[v0, m, v2], [m, v1, v2]])
    i = ({0, 1, 2} - set(k)).pop()           # the edge left whole
    v0, v1, v2 = face[i], face[(i + 1) % 3], face[(i + 2) % 3]
    m1, m2 = mid[(i + 1) % 3], mid[(i + 2) % 3]  # on v1-v2 and on v2-v0
    return np.array([[v0, v1, m1], [v0, m1, m2], [m2, m1, v2]])


class OverviewAccelerator:
    """Switches a render world between the overview's cheap bodies and the original ones, and
    renders overview frames with the ground filled in (see the module docstring)."""

    def __init__(self, world, max_edge_m: float | None = MAX_EDGE_M) -> None:
        self.world = world
        self.max_edge_m = max_edge_m
        self.client = world.client
        self._ground_rgba = ground_rgba(world.client, world.ground)
        self._trellis_fast = self._split_trellis()
        self.ground_fill = GroundFill(self._ground_rgba, NEAR_M, FAR_M)
        self._solid: np.ndarray | None = None   # an image of the ground's colour (render)
        self.overview = False
        self.overview_mode()

    def _split_trellis(self) -> int | None:
        mesh = getattr(self.world, "trellis_mesh", None)
        if mesh is None or self.max_edge_m is None:
            return None
        vertices, faces, uvs, normals = split_long_edges(*mesh.arrays(), self.max_edge_m)
        unit = normals / np.linalg.norm(normals, axis=1, keepdims=True)
        if len(vertices) > MAX_MESH_VERTICES or faces.size > MAX_MESH_INDICES:
            log.info("trellis split too large (%d vertices); overview keeps the original",
                     len(vertices))
            return None
        shape = p.createVisualShape(p.GEOM_MESH, vertices=vertices.tolist(),
                                    indices=faces.ravel().tolist(), uvs=uvs.tolist(),
                                    normals=unit.tolist(), physicsClientId=self.client)
        body = int(p.createMultiBody(0.0, -1, shape, [0.0, 0.0, 0.0],
                                     physicsClientId=self.client))
        apply_palette(self.client, body, -1, mesh.palette)
        return body

    def _show(self, body: int, visible: bool, rgba: list[float] | None = None) -> None:
        colour = list(rgba or [1.0, 1.0, 1.0, 1.0])
        colour[3] = 1.0 if visible else 0.0   # a transparent visual is skipped by TinyRenderer
        p.changeVisualShape(body, -1, rgbaColor=colour, physicsClientId=self.client)

    def overview_mode(self) -> None:
        """Overview bodies: no ground (filled in after), the split trellis."""
        if self.overview:
            return
        self._show(self.world.ground, False, self._ground_rgba)
        if self._trellis_fast is not None:
            self._show(self.world.trellis, False)
            self._show(self._trellis_fast, True)
        self.overview = True

    def original_mode(self) -> None:
        """The world's own bodies (for head views: the images perception saw)."""
        if not self.overview:
            return
        self._show(self.world.ground, True, self._ground_rgba)
        if self._trellis_fast is not None:
            self._show(self._trellis_fast, False)
            self._show(self.world.trellis, True)
        self.overview = False

    @contextlib.contextmanager
    def head_mode(self) -> Iterator[None]:
        """Inside, the world shows its original bodies."""
        was = self.overview
        self.original_mode()
        try:
            yield
        finally:
            if was:
                self.overview_mode()

    def render(self, view: list[float], proj: list[float], w: int, h: int, fov_deg: float,
               light: dict) -> np.ndarray:
        """(H, W, 3) uint8: the overview image with the ground filled in."""
        self.overview_mode()
        _, _, rgba, zbuf, _ = p.getCameraImage(
            w, h, viewMatrix=view, projectionMatrix=proj, renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=self.client, **light)
        rgb = cv2.cvtColor(np.asarray(rgba, np.uint8).reshape(h, w, 4), cv2.COLOR_RGBA2RGB)
        fill = self.ground_fill
        mask = fill.overview_mask(view, np.reshape(zbuf, (h, w)), w, h, fov_deg)
        colour = fill.colour(view, proj, light)
        if self._solid is None or self._solid.shape != rgb.shape \
                or not np.array_equal(self._solid[0, 0], colour):
            self._solid = np.empty_like(rgb)
            self._solid[:] = colour
        # a masked copy from a solid image of the colour: ~50x faster than np.copyto's where=
        cv2.copyTo(self._solid, mask.view(np.uint8), rgb)
        return rgb

    def close(self) -> None:
        """Nothing to free (the ground helper client is shared by the process)."""


#: (client, body) of the process's helper client with the ground alone (:class:`GroundFill`)
_GROUND_HELPER: list[tuple[int, int]] = []


def _ground_helper(rgba: list[float]) -> tuple[int, int]:
    if not _GROUND_HELPER or not p.isConnected(_GROUND_HELPER[0][0]):
        _GROUND_HELPER.clear()
        client = p.connect(p.DIRECT)
        box = p.createVisualShape(p.GEOM_BOX, halfExtents=[GROUND_HALF_M, GROUND_HALF_M, 0.05],
                                  physicsClientId=client)
        body = p.createMultiBody(0.0, -1, box, [0.0, 0.0, -0.05], physicsClientId=client)
        _GROUND_HELPER.append((client, body))
    client, body = _GROUND_HELPER[0]
    p.changeVisualShape(body, -1, rgbaColor=list(rgba), physicsClientId=client)
    return client, body


def ground_rgba(client: int, ground: int) -> list[float]:
    """The ground body's visual colour (RGBA)."""
    return list(p.getVisualShapeData(ground, physicsClientId=client)[0][7])


class GroundFill:
    """The ground's pixels of a TinyRenderer view computed instead of rasterized.

    The ground (harvest_sim.world.vineyard.create_ground: a flat slab, top at z = 0, one colour)
    is hidden while rendering; :meth:`mask` finds the pixels whose ray meets its top before any
    rendered surface, with the ground's z-buffer value there, and :meth:`colour` its shaded
    colour, from a 4×4 render of the ground alone under the same light (a helper client, one
    per process). Valid without shadows (a shadow on the ground is not in the helper's render).

    Args:
        rgba: the ground's colour.
        near_m, far_m: the camera's clipping planes [m] (the z-buffer's mapping).
    """

    def __init__(self, rgba: Sequence[float], near_m: float, far_m: float) -> None:
        self.near_m, self.far_m = float(near_m), float(far_m)
        self.rgba = [float(v) for v in rgba]
        self._colours: dict[tuple, np.ndarray] = {}

    def colour(self, view: Sequence[float], proj: Sequence[float], light: dict) -> np.ndarray:
        """(3,) uint8: the ground's shaded colour seen with ``view`` under ``light`` (the
        getCameraImage light arguments)."""
        key = (tuple(np.round(view, 9)), tuple(proj), tuple(sorted(
            (k, tuple(v) if isinstance(v, (list, tuple)) else v) for k, v in light.items())))
        cached = self._colours.get(key)
        if cached is None:
            n = 4
            helper, _ = _ground_helper(self.rgba)
            _, _, rgba, _, _ = p.getCameraImage(
                n, n, viewMatrix=list(view), projectionMatrix=list(proj),
                renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK,
                physicsClientId=helper, **light)
            cached = np.asarray(rgba, np.uint8).reshape(n, n, 4)[n - 1, n // 2, :3]
            if len(self._colours) > 64:
                self._colours.clear()
            self._colours[key] = cached
        return cached

    def overview_mask(self, view: Sequence[float], zbuf: np.ndarray, w: int, h: int,
                      fov_deg: float) -> np.ndarray:
        """:meth:`mask`'s pixels with a third of its whole-image operations (overview frames).

        The ray depths and the ground's z-buffer values are computed as in :meth:`mask` (the
        same float32 operations, so the same comparison), and two of its tests are made only
        where they can fail: the near plane, when the eye is lower above the ground than
        ``near_m`` times the longest pixel ray; the slab's edges, on the rows whose two end
        pixels' ground points are not both inside it (for a camera without roll, the
        overview's, a row is level and its ground point is affine in the column). A rolled
        camera gets :meth:`mask`.
        """
        from harvest_sim.sim.camera import GL_TO_OPTICAL

        near, far = self.near_m, self.far_m
        optical = np.linalg.inv(np.asarray(view, float).reshape(4, 4).T) @ GL_TO_OPTICAL
        eye, rot = optical[:3, 3], optical[:3, :3]
        if abs(rot[2, 0]) > ROLL_TOLERANCE:   # rolled: a row is not level
            return self.mask(view, zbuf, w, h, fov_deg)[0]
        f = 0.5 * h / math.tan(math.radians(fov_deg) / 2.0)
        x = ((np.arange(w) - 0.5 * w) / f)[None, :]
        y = ((np.arange(h) + 1.0 - 0.5 * h) / f)[:, None]
        d_z = (x * rot[2, 0]).astype(np.float32) + (y * rot[2, 1] + rot[2, 2]).astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(d_z < -1e-9, np.float32(-eye[2]) / d_z, np.float32(np.inf))
            z_ground = (far - far * near / t) / (far - near)   # > 1 where t = inf: no ground
        out = zbuf > z_ground
        longest_ray = math.sqrt(1.0 + float(x[0, 0] ** 2 + max(y[0, 0] ** 2, y[-1, 0] ** 2)))
        if eye[2] <= near * longest_ray * (1.0 + 1e-6):   # the ground can be nearer than near
            out &= t > near
        # each row's end pixels' ground points, in float64, with a margin for mask's float32
        # round-off (~1e-5 of 30 m); rows that are not inside get mask's per-pixel test
        t_ends = t[:, [0, -1]].astype(float)
        x_ends = x[:, [0, -1]]
        inside = np.isfinite(t_ends).all(axis=1)
        for k in (0, 1):
            with np.errstate(invalid="ignore"):
                hit = eye[k] + t_ends * (x_ends * rot[k, 0] + y * rot[k, 1] + rot[k, 2])
                inside &= (np.abs(hit) <= GROUND_HALF_M - 1e-3).all(axis=1)
        edge = np.flatnonzero(~inside & out.any(axis=1))
        if edge.size:
            out[edge] = self.mask(view, zbuf, w, h, fov_deg, rows=edge)[0]
        return out

    def mask(self, view: Sequence[float], zbuf: np.ndarray, w: int, h: int,
             fov_deg: float, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(pixels whose ray meets the ground top before a rendered surface or nothing, the
        ground's z-buffer values (float32, where the mask is set)); ``rows``: of those image
        rows only (``zbuf`` is still the whole image)."""
        from harvest_sim.sim.camera import GL_TO_OPTICAL

        near, far = self.near_m, self.far_m
        world_to_gl = np.asarray(view, float).reshape(4, 4).T
        optical = np.linalg.inv(world_to_gl) @ GL_TO_OPTICAL
        eye, rot = optical[:3, 3], optical[:3, :3]
        # TinyRenderer's pixel (i, j) looks along x = (i - W/2)/f, y = (j + 1 - H/2)/f
        # (harvest_sim.sim.camera.TINY_PRINCIPAL_OFFSET_PX) at planar depth 1: its world
        # direction d = x R[:, 0] + y R[:, 1] + R[:, 2] is a sum of a row and a column term
        f = 0.5 * h / math.tan(math.radians(fov_deg) / 2.0)
        x = ((np.arange(w) - 0.5 * w) / f)[None, :]
        y = ((np.arange(h) + 1.0 - 0.5 * h) / f)[:, None]
        if rows is not None:
            y, zbuf = y[rows], zbuf[rows]
        d = [(x * rot[k, 0]).astype(np.float32) + (y * rot[k, 1] + rot[k, 2]).astype(np.float32)
             for k in range(3)]
        down = d[2] < -1e-9
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(down, np.float32(-eye[2]) / d[2], np.float32(np.inf))  # planar depth [m]
            inside = down & (t > near) \
                & (np.abs(np.float32(eye[0]) + t * d[0]) <= GROUND_HALF_M) \
                & (np.abs(np.float32(eye[1]) + t * d[1]) <= GROUND_HALF_M)
            # the ground's z-buffer value: the inverse of perception.depth.linearize_depth
            z_ground = (far - far * near / t) / (far - near)
        return inside & (zbuf > z_ground), z_ground

