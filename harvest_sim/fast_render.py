"""Faster overview frames for the render workers (TinyRenderer), without touching head images.

Where a TinyRenderer frame goes (measured on the default scenario, 960×540 overview; numbers in
README "Rendering"): TinyRenderer visits every pixel of each triangle's screen bounding box
(~0.1 µs each), shaded or not, so the cost is the sum of the triangles' bounding boxes, not the
triangle count (at 160×90 the whole scene costs 24 ms of 260). Two kinds of triangle have
huge boxes:

- the ground, a 40 m slab whose triangles reach behind the camera: their boxes are the whole
  image (~45 % of a frame). It is one flat colour, so it is hidden here and filled in after
  the render: every pixel whose ray meets the ground's top (z = 0, inside the slab) before any
  rendered surface (the depth buffer) gets the ground's colour, read from a 4×4 render of the
  ground alone from the same camera (a helper PyBullet client).
- long thin triangles: the trellis wires run the whole row in one piece, each side triangle
  spanning the image. With :data:`MAX_EDGE_M` set, a copy of the trellis mesh with every edge
  longer than that split (conforming: an edge is split for both its triangles) is shown in
  overview frames instead of the original (off by default: see MAX_EDGE_M).

The ground fill gives the same pixels as rendering the ground (measured: 0 of 518,400 differ
on three views of the default scenario; tests/harvest_sim/test_render.py checks a run).

Only the render world uses this (harvest_sim.render, ``fast=True``); head views are rendered
with the original bodies (:meth:`OverviewAccelerator.head_mode`), so insets and the perception
images are unchanged.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Iterator, Sequence

import numpy as np
import pybullet as p

from harvest_sim.world.meshes import MAX_MESH_INDICES, MAX_MESH_VERTICES, apply_palette

log = logging.getLogger(__name__)

#: Longest triangle edge kept in the overview's trellis copy [m], or None: no copy (the
#: default). Measured (README "Rendering"): 0.25–1 m saved 0–15 % of a frame, within the
#: machine's noise, and changed the shading of the posts (mean |Δ| 0.03–0.24 of 255: PyBullet
#: averages vertex normals over the new faces), so the exact ground fill alone is kept.
MAX_EDGE_M: float | None = None
#: Half extents of the ground slab [m] (harvest_sim.world.vineyard.create_ground).
GROUND_HALF_M = 20.0
#: Overview camera clipping planes [m] (harvest_sim.video.OverviewCamera).
NEAR_M, FAR_M = 0.05, 30.0


def split_long_edges(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray,
                     max_edge: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Subdivide a mesh until no edge is longer than ``max_edge`` [m].

    Each round splits every long edge at its midpoint (UV interpolated), once for all the
    triangles that share it, and re-triangulates each triangle by how many of its edges were
    split (1: two triangles, 2: three, 3: four), so the surface and its shading stay the same
    and no T-junction (a crack) appears. Returns (vertices, faces, uvs).
    """
    v = [np.asarray(vertices, float)]
    uv = [np.asarray(uvs, float)]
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
        uvs_all = np.concatenate(uv)
        v.append(0.5 * (verts[edges[:, 0]] + verts[edges[:, 1]]))
        uv.append(0.5 * (uvs_all[edges[:, 0]] + uvs_all[edges[:, 1]]))
        count += len(edges)
        f = _retriangulate(f, mid)
    return np.concatenate(v), f, np.concatenate(uv)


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
        self.overview = False
        self.overview_mode()

    def _split_trellis(self) -> int | None:
        mesh = getattr(self.world, "trellis_mesh", None)
        if mesh is None or self.max_edge_m is None:
            return None
        vertices, faces, uvs = split_long_edges(*mesh.arrays(), self.max_edge_m)
        if len(vertices) > MAX_MESH_VERTICES or faces.size > MAX_MESH_INDICES:
            log.info("trellis split too large (%d vertices); overview keeps the original",
                     len(vertices))
            return None
        shape = p.createVisualShape(p.GEOM_MESH, vertices=vertices.tolist(),
                                    indices=faces.ravel().tolist(), uvs=uvs.tolist(),
                                    physicsClientId=self.client)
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
        rgb = np.array(np.reshape(rgba, (h, w, 4))[..., :3], dtype=np.uint8)
        fill = self.ground_fill
        mask, _ = fill.mask(view, np.reshape(zbuf, (h, w)), w, h, fov_deg)
        np.copyto(rgb, fill.colour(view, proj, light), where=mask[..., None])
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

    def mask(self, view: Sequence[float], zbuf: np.ndarray, w: int, h: int,
             fov_deg: float) -> tuple[np.ndarray, np.ndarray]:
        """(pixels whose ray meets the ground top before a rendered surface or nothing, the
        ground's z-buffer values (float32, where the mask is set))."""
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
