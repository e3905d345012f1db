"""Procedural meshes for PyBullet: a colour palette texture and helpers to build mesh shapes.

PyBullet gives a visual shape one ``rgbaColor``; it has no vertex colours. To colour every berry
and leaf on its own while keeping one visual shape per body, the world writes one small palette
texture (one texel per colour) and gives each vertex the UV of its colour's texel centre. Both
TinyRenderer and the EGL renderer sample the texture, so a berry gets exactly its texel's colour
and the lighting still shades it.

Mesh limits (bullet3 PR#2042): ``createVisualShape(vertices=...)`` is capped at 131,072 vertices
and 524,288 indices on Linux; :func:`mesh_visual` refuses larger meshes with a clear error.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pybullet as p
import trimesh

from harvest_sim.exceptions import SimulationError

#: Largest mesh passed through shared memory on Linux (bullet3 PR#2042).
MAX_MESH_VERTICES = 131_072
MAX_MESH_INDICES = 524_288
#: Palette side in texels (project's choice: 128 × 128 = 16,384 colours per world).
PALETTE_SIDE = 128


class Palette:
    """Allocate colours as texels of one texture and load it into a PyBullet client.

    Use :meth:`uv` while building meshes, then :meth:`load` once before creating the bodies.
    """

    def __init__(self, side: int = PALETTE_SIDE) -> None:
        self.side = int(side)
        self._colours: list[tuple[int, int, int]] = []
        self.texture_id: int | None = None

    def uv(self, rgb: np.ndarray | tuple[float, float, float]) -> tuple[float, float]:
        """Reserve a texel for colour ``rgb`` (floats in [0, 1]) and return its UV centre."""
        index = len(self._colours)
        if index >= self.side * self.side:
            raise SimulationError(
                f"palette full: more than {self.side * self.side} colours in one world"
            )
        rgb8 = np.clip(np.round(np.asarray(rgb, dtype=float) * 255.0), 0, 255).astype(int)
        self._colours.append((int(rgb8[0]), int(rgb8[1]), int(rgb8[2])))
        row, col = divmod(index, self.side)
        # PyBullet's texture v runs from the bottom row (v = 0) to the top row (v = 1).
        return ((col + 0.5) / self.side, 1.0 - (row + 0.5) / self.side)

    def surface_uvs(self, rgb: np.ndarray | tuple[float, float, float], surface: str | None,
                    vertices: np.ndarray) -> np.ndarray:
        """UVs (N, 2) of a part's vertices: every vertex on the texel of ``rgb`` (flat colour).

        ``surface`` (leaf, bark, post, berry, ...) is ignored here; a textured palette
        (harvest_sim/world/appearance.py) maps the part onto a texture tile of that surface.
        """
        return np.tile(np.asarray(self.uv(rgb), dtype=np.float64), (len(vertices), 1))

    def image(self) -> np.ndarray:
        """The palette as an (side, side, 3) uint8 RGB image."""
        img = np.full((self.side * self.side, 3), 128, dtype=np.uint8)
        if self._colours:
            img[: len(self._colours)] = np.asarray(self._colours, dtype=np.uint8)
        return img.reshape(self.side, self.side, 3)

    def load(self, client: int) -> int:
        """Write the palette to a temporary PNG, load it as a texture, and return its id."""
        tmp = Path(tempfile.mkdtemp(prefix="harvest_sim_palette_"))
        try:
            path = tmp / "palette.png"
            cv2.imwrite(str(path), cv2.cvtColor(self.image(), cv2.COLOR_RGB2BGR))
            tex = p.loadTexture(str(path), physicsClientId=client)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        if tex < 0:
            raise SimulationError(f"PyBullet could not load the palette texture (id {tex})")
        self.texture_id = int(tex)
        return self.texture_id


class MeshBuilder:
    """Collects triangles with per-vertex UVs (palette colours) into one mesh."""

    def __init__(self, palette: Palette) -> None:
        self.palette = palette
        self._vertices: list[np.ndarray] = []
        self._faces: list[np.ndarray] = []
        self._uvs: list[np.ndarray] = []
        self._count = 0

    @property
    def vertex_count(self) -> int:
        """Vertices added so far."""
        return self._count

    def add(self, vertices: np.ndarray, faces: np.ndarray, rgb: np.ndarray | tuple,
            surface: str | None = None) -> None:
        """Add a triangle mesh (vertices (N, 3) [m], faces (M, 3) indices) in one colour;
        ``surface`` names what it is (leaf, bark, berry, ...) for a textured palette."""
        v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        self._vertices.append(v)
        self._faces.append(f + self._count)
        self._uvs.append(self.palette.surface_uvs(rgb, surface, v))
        self._count += len(v)

    def add_trimesh(self, mesh: trimesh.Trimesh, rgb: np.ndarray | tuple,
                    surface: str | None = None) -> None:
        """Add a trimesh mesh in one colour."""
        self.add(mesh.vertices, mesh.faces, rgb, surface)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(vertices (N, 3), faces (M, 3), uvs (N, 2)) of everything added."""
        if not self._vertices:
            return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros((0, 2))
        return (np.concatenate(self._vertices), np.concatenate(self._faces),
                np.concatenate(self._uvs))


def mesh_visual(client: int, builder: MeshBuilder, frame_position: tuple = (0.0, 0.0, 0.0)) -> int:
    """Create one PyBullet visual shape from a :class:`MeshBuilder` (textured by its palette)."""
    vertices, faces, uvs = builder.arrays()
    if len(vertices) == 0:
        raise SimulationError("cannot create a visual shape from an empty mesh")
    if len(vertices) > MAX_MESH_VERTICES or faces.size > MAX_MESH_INDICES:
        raise SimulationError(
            f"mesh too large for createVisualShape: {len(vertices)} vertices, "
            f"{faces.size} indices; "
            f"allowed: <= {MAX_MESH_VERTICES} vertices and <= {MAX_MESH_INDICES} indices "
            "(bullet3 PR#2042); split it into several bodies"
        )
    shape = p.createVisualShape(
        p.GEOM_MESH,
        vertices=vertices.tolist(),
        indices=faces.ravel().astype(int).tolist(),
        uvs=uvs.tolist(),
        visualFramePosition=list(frame_position),
        physicsClientId=client,
    )
    if shape < 0:
        raise SimulationError("PyBullet refused a procedural mesh visual shape")
    return int(shape)


def apply_palette(client: int, body: int, link: int, palette: Palette) -> None:
    """Texture a body's link with the palette (white base colour so texels show unchanged)."""
    if palette.texture_id is None:
        raise SimulationError("palette texture not loaded; call Palette.load first")
    p.changeVisualShape(body, link, textureUniqueId=palette.texture_id,
                        rgbaColor=[1.0, 1.0, 1.0, 1.0], physicsClientId=client)


def segment_cylinder(a: np.ndarray, b: np.ndarray, radius: float,
                     sections: int = 8) -> trimesh.Trimesh:
    """A capped cylinder mesh from point ``a`` to point ``b`` [m] with ``radius`` [m]."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return trimesh.creation.cylinder(radius=radius, segment=np.stack([a, b]), sections=sections)


def polyline_tube(points: np.ndarray, radius: float, sections: int = 6) -> list[trimesh.Trimesh]:
    """Cylinders joining consecutive points of a polyline (a bent cane or trunk)."""
    pts = np.asarray(points, dtype=float)
    return [segment_cylinder(pts[i], pts[i + 1], radius, sections) for i in range(len(pts) - 1)
            if np.linalg.norm(pts[i + 1] - pts[i]) > 1e-6]


def leaf_polygon(size: float, lobes: int = 5, samples: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """A flat, lobed leaf outline in its local xy plane, double-sided.

    Returns (vertices (samples + 1, 3), faces (2 · samples, 3)) with the centre first; radius
    r(θ) = R (0.72 + 0.28 |cos(lobes θ / 2)|), R = size / 2 (a vine-like lobed disc).
    """
    theta = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    r = 0.5 * size * (0.72 + 0.28 * np.abs(np.cos(0.5 * lobes * theta)))
    ring = np.stack([r * np.cos(theta), r * np.sin(theta), np.zeros_like(theta)], axis=1)
    vertices = np.vstack([[0.0, 0.0, 0.0], ring])
    i = np.arange(samples)
    front = np.stack([np.zeros(samples, dtype=int), 1 + i, 1 + (i + 1) % samples], axis=1)
    back = front[:, [0, 2, 1]]
    return vertices, np.vstack([front, back])
