"""Synthetic RGB-D scenes for the perception tests: a small numpy ray caster.

Everything is built in the camera optical frame (z forward, x right, y down) and rendered
analytically, so depth and ground truth are exact: spheres (berries), vertical cylinders
(peduncles), a horizontal cylinder (the cane), flat elliptical discs facing the camera (leaves),
and a background plane at a known depth. Shading: ambient + Lambert + Phong highlight.

Pixel convention as in ``perception.types``: the ray of ``image[j, i]`` passes through the
continuous pixel ``(i + 0.5, j + 0.5)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from perception import depth as pdepth
from perception.types import CameraIntrinsics, RgbdFrame

# Colours (sRGB 0-255). Test-scene choices, roughly matching table grapes and vines.
# Berry colours as in harvest_sim/world/grapes.py (VARIETY_RGB * 255).
BERRY_RGB = {"white": (189, 204, 107), "red": (153, 36, 51), "black": (43, 26, 54)}
LEAF_RGB = (62, 122, 42)
STEM_RGB = (115, 107, 46)
SHOOT_RGB = (102, 115, 41)
CANE_RGB = (104, 74, 44)
BACKGROUND_RGB = (120, 112, 100)

LIGHT_DIR = np.array([-0.35, -0.6, -0.72])  # towards the light, camera frame (up-left-front)
LIGHT_DIR = LIGHT_DIR / np.linalg.norm(LIGHT_DIR)


@dataclass
class Bunch:
    """One bunch: the stem's attach point (top centre) and the cone of berries below it."""

    top_cam: np.ndarray  # (3,) stem attach point on the bunch axis [m], camera frame
    width: float = 0.12  # [m]
    length: float = 0.18  # [m]
    berry_radius: float = 0.010  # [m]
    stem_length: float = 0.045  # peduncle from the bunch top up [m]
    stem_radius: float = 0.0035  # [m]
    shoot_length: float = 0.05  # green shoot from the peduncle's top up to the cane [m]
    variety: str = "white"
    cut_fraction: float = 0.5  # cut point from the peduncle's top (0) to the bunch (1)
    berries: np.ndarray = field(default=None)  # (N, 3) centres, filled by place_berries

    @property
    def cut_point_cam(self) -> np.ndarray:
        return self.top_cam + np.array([0.0, -(1.0 - self.cut_fraction) * self.stem_length, 0.0])

    def place_berries(self, rng: np.random.Generator) -> None:
        """Berries filling a cone (wide at the top) by rejection sampling, non-overlapping-ish."""
        r = self.berry_radius
        pts: list[np.ndarray] = []
        tries = 0
        while tries < 4000 and len(pts) < 400:
            tries += 1
            s = rng.uniform(0.0, 1.0)  # 0 at the top, 1 at the tip
            rad = (0.5 * self.width - r) * (1.0 - 0.75 * s)
            ang = rng.uniform(0, 2 * np.pi)
            rr = rad * np.sqrt(rng.uniform(0, 1))
            p = self.top_cam + np.array(
                [rr * np.cos(ang), r + s * (self.length - 2 * r), rr * np.sin(ang)]
            )
            if all(np.linalg.norm(p - q) > 1.7 * r for q in pts):
                pts.append(p)
        self.berries = np.array(pts)


@dataclass
class Leaf:
    centre_cam: np.ndarray  # (3,) [m]
    half_axes: tuple[float, float] = (0.06, 0.04)  # (x, y) [m]


@dataclass
class Scene:
    bunches: list[Bunch]
    leaves: list[Leaf] = field(default_factory=list)
    background_z: float | None = 2.0  # plane at this depth [m]; None = nothing (far plane)
    cane_y: float | None = None  # cane axis height (camera y) [m]; default: above the stems
    cane_z: float | None = None


def _shade(albedo: np.ndarray, normal: np.ndarray, view: np.ndarray, spec: float) -> np.ndarray:
    ndl = np.clip(normal @ LIGHT_DIR, 0.0, 1.0)[..., None]
    refl = 2.0 * (normal @ LIGHT_DIR)[..., None] * normal - LIGHT_DIR
    rdv = np.clip(np.sum(refl * view, axis=-1), 0.0, 1.0)[..., None]
    # Ambient-heavy, like the simulator's default light (ambient 0.6, diffuse 0.45).
    col = albedo * (0.55 + 0.4 * ndl) + spec * 255.0 * rdv**24
    return col


class Renderer:
    """Ray-cast a :class:`Scene` into an :class:`RgbdFrame`."""

    def __init__(self, k: CameraIntrinsics, cam_to_world: np.ndarray | None = None):
        self.k = k
        self.cam_to_world = np.eye(4) if cam_to_world is None else np.asarray(cam_to_world)
        u, v = pdepth.pixel_grid(k.height, k.width)
        self.rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)

    def _bbox(self, centre: np.ndarray, radius: float) -> tuple[int, int, int, int] | None:
        if centre[2] - radius <= 0.01:
            return None
        uv = pdepth.project(centre, self.k)
        rpx = radius * max(self.k.fx, self.k.fy) / (centre[2] - radius) + 2
        i0, i1 = int(max(0, uv[0] - rpx)), int(min(self.k.width, uv[0] + rpx + 1))
        j0, j1 = int(max(0, uv[1] - rpx)), int(min(self.k.height, uv[1] + rpx + 1))
        if i0 >= i1 or j0 >= j1:
            return None
        return j0, j1, i0, i1

    def render(
        self, scene: Scene, rng: np.random.Generator | None = None, depth_noise: float = 0.0,
        rgb_noise: float = 0.0,
    ) -> RgbdFrame:
        h, w = self.k.height, self.k.width
        zbuf = np.full((h, w), np.inf)
        img = np.zeros((h, w, 3))
        if scene.background_z is not None:
            zbuf[:] = scene.background_z
            img[:] = BACKGROUND_RGB
        self._cane(scene, zbuf, img)
        for b in scene.bunches:
            self._stem(b, zbuf, img)
            for c in b.berries:
                self._sphere(c, b.berry_radius, np.array(BERRY_RGB[b.variety], float), zbuf, img)
        for leaf in scene.leaves:
            self._leaf(leaf, zbuf, img)
        depth = np.where(np.isfinite(zbuf), zbuf, 5.0).astype(np.float64)  # far plane = 5 m
        if rng is not None and depth_noise > 0:
            depth = depth + rng.normal(0.0, depth_noise, depth.shape) * depth**2
        if rng is not None and rgb_noise > 0:
            img = img + rng.normal(0.0, rgb_noise, img.shape)
        rgb = np.clip(np.round(img), 0, 255).astype(np.uint8)
        return RgbdFrame(rgb=rgb, depth=depth.astype(np.float32), intrinsics=self.k,
                         cam_to_world=self.cam_to_world)

    def _sphere(self, c, r, albedo, zbuf, img) -> None:
        bb = self._bbox(c, r)
        if bb is None:
            return
        j0, j1, i0, i1 = bb
        d = self.rays[j0:j1, i0:i1]
        a = np.sum(d * d, axis=-1)
        bq = -2.0 * (d @ c)
        cq = c @ c - r * r
        disc = bq * bq - 4 * a * cq
        hit = disc >= 0
        t = (-bq - np.sqrt(np.where(hit, disc, 0.0))) / (2 * a)
        closer = hit & (t > 0) & (t < zbuf[j0:j1, i0:i1])
        if not np.any(closer):
            return
        p = d * t[..., None]
        n = (p - c) / r
        view = -p / np.linalg.norm(p, axis=-1, keepdims=True)
        col = _shade(albedo, n, view, spec=0.15)
        zbuf[j0:j1, i0:i1][closer] = t[closer]
        img[j0:j1, i0:i1][closer] = col[closer]

    def _cylinder_y(self, cx, cz, r, y0, y1, albedo, zbuf, img) -> None:
        """Vertical cylinder (axis along camera y) between y0 < y1."""
        centre = np.array([cx, 0.5 * (y0 + y1), cz])
        bb = self._bbox(centre, 0.5 * (y1 - y0) + r)
        if bb is None:
            return
        j0, j1, i0, i1 = bb
        d = self.rays[j0:j1, i0:i1]
        a = d[..., 0] ** 2 + d[..., 2] ** 2
        bq = -2.0 * (d[..., 0] * cx + d[..., 2] * cz)
        cq = cx * cx + cz * cz - r * r
        disc = bq * bq - 4 * a * cq
        hit = disc >= 0
        t = (-bq - np.sqrt(np.where(hit, disc, 0.0))) / (2 * a)
        y = t * d[..., 1]
        closer = hit & (t > 0) & (y >= y0) & (y <= y1) & (t < zbuf[j0:j1, i0:i1])
        p = d * t[..., None]
        n = np.stack([(p[..., 0] - cx) / r, np.zeros_like(t), (p[..., 2] - cz) / r], axis=-1)
        view = -p / np.linalg.norm(p, axis=-1, keepdims=True)
        col = _shade(albedo, n, view, spec=0.05)
        zbuf[j0:j1, i0:i1][closer] = t[closer]
        img[j0:j1, i0:i1][closer] = col[closer]

    def _stem(self, b: Bunch, zbuf, img) -> None:
        x, y, z = b.top_cam
        # Like harvest_sim: the peduncle cylinder reaches 1 cm past its top into the shoot.
        self._cylinder_y(x, z, b.stem_radius, y - b.stem_length - 0.01, y + 0.02,
                         np.array(STEM_RGB, float), zbuf, img)
        y_top = y - b.stem_length
        self._cylinder_y(x, z, 0.7 * b.stem_radius, y_top - b.shoot_length, y_top,
                         np.array(SHOOT_RGB, float), zbuf, img)

    def _cane(self, scene: Scene, zbuf, img) -> None:
        if not scene.bunches:
            return
        tops = np.array([b.top_cam - [0, b.stem_length + b.shoot_length, 0]
                         for b in scene.bunches])
        y = scene.cane_y if scene.cane_y is not None else float(np.min(tops[:, 1])) - 0.008
        z = scene.cane_z if scene.cane_z is not None else float(np.median(tops[:, 2]))
        r = 0.012
        d = self.rays
        a = d[..., 1] ** 2 + d[..., 2] ** 2
        bq = -2.0 * (d[..., 1] * y + d[..., 2] * z)
        cq = y * y + z * z - r * r
        disc = bq * bq - 4 * a * cq
        hit = disc >= 0
        t = (-bq - np.sqrt(np.where(hit, disc, 0.0))) / (2 * a)
        closer = hit & (t > 0) & (t < zbuf)
        p = d * t[..., None]
        n = np.stack([np.zeros_like(t), (p[..., 1] - y) / r, (p[..., 2] - z) / r], axis=-1)
        view = -p / np.linalg.norm(p, axis=-1, keepdims=True)
        col = _shade(np.array(CANE_RGB, float), n, view, spec=0.05)
        zbuf[closer] = t[closer]
        img[closer] = col[closer]

    def _leaf(self, leaf: Leaf, zbuf, img) -> None:
        c = leaf.centre_cam
        t = c[2]
        p = self.rays * t
        ax, ay = leaf.half_axes
        inside = ((p[..., 0] - c[0]) / ax) ** 2 + ((p[..., 1] - c[1]) / ay) ** 2 <= 1.0
        closer = inside & (t < zbuf)
        n = np.array([0.15, -0.2, -1.0])
        n = n / np.linalg.norm(n)
        shade = np.array(LEAF_RGB, float) * (0.55 + 0.4 * max(0.0, float(n @ LIGHT_DIR)))
        zbuf[closer] = t
        img[closer] = shade


def default_camera(width: int = 640, height: int = 480) -> CameraIntrinsics:
    """D435-like head camera: 58 deg vertical field of view (pybullet-tree-sim realsense yaml)."""
    return CameraIntrinsics.from_vertical_fov(np.deg2rad(58.0), width, height)


def cam_pose() -> np.ndarray:
    """A camera 1.3 m up, looking along world +x, slightly rotated: optical z = world x."""
    r = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # optical -> world
    yaw = np.deg2rad(10.0)
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    t = np.eye(4)
    t[:3, :3] = rz @ r
    t[:3, 3] = [0.2, -0.1, 1.3]
    return t


def make_scene(
    rng: np.random.Generator, tops: list[tuple[float, float, float]], variety: str = "white",
    leaves: list[Leaf] | None = None, **bunch_kw: float,
) -> Scene:
    """Bunches with their stem attach points at ``tops`` (camera frame) [m]."""
    bunches = []
    for top in tops:
        b = Bunch(top_cam=np.array(top, float), variety=variety, **bunch_kw)
        b.place_berries(rng)
        bunches.append(b)
    return Scene(bunches=bunches, leaves=leaves or [])


def world_truth(frame: RgbdFrame, scene: Scene) -> np.ndarray:
    """(N, 3) world cut points of the scene's bunches."""
    pts = np.array([b.cut_point_cam for b in scene.bunches]).reshape(-1, 3)
    return pdepth.transform_points(frame.cam_to_world, pts)
