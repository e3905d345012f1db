"""The head RGB-D camera: PyBullet renders in, metric depth, intrinsics and segmentation out.

Frames: the camera pose is ``cam_to_world`` of the optical frame (REP-103: z forward, x right,
y down), read from the robot's ``xtion_optical_frame`` link or given for a free camera. PyBullet's
view matrix wants the OpenGL camera (y up, looking along -z), which is the optical frame turned by
180° about its x axis.

Intrinsics: ``computeProjectionMatrixFOV`` takes the *vertical* FOV (gluPerspective), so
``fx = fy = (H/2) / tan(fov/2)``, ``cx = W/2``, ``cy = H/2`` with pixel centres at half-integers
(ros-pybullet/ros_pybullet_interface#14; perception.types); TinyRenderer's images sit half a
pixel off that (see :data:`TINY_PRINCIPAL_OFFSET_PX`, measured here), and K says so.
Depth: the z-buffer is linearized to
planar depth along the optical axis (bullet3#1932); the far plane (nothing hit) becomes NaN.
Segmentation: ``ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX`` packs ``uid + ((link + 1) << 24)``
(bullet3#1631); :func:`decode_segmentation` splits it into body and link images.
"""

from __future__ import annotations

import logging
import math
import pkgutil
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import pybullet as p

from harvest_sim.config.camera import CameraConfig
from harvest_sim.config.world import DepthNoiseConfig, LightingConfig
from harvest_sim.exceptions import HarvestSimError, SimulationError
from perception.depth import linearize_depth
from perception.types import CameraIntrinsics, RgbdFrame

logger = logging.getLogger(__name__)

#: OpenGL camera (x right, y up, looking along -z) to the optical frame: 180° about x.
GL_TO_OPTICAL = np.diag([1.0, -1.0, -1.0, 1.0])
#: z-buffer values at or above this are the far plane (nothing rendered there).
FAR_PLANE_ZBUFFER = 1.0 - 1e-7
#: Principal-point offset of TinyRenderer from the ideal (W/2, H/2) of the half-integer
#: pixel-centre convention [px]: TinyRenderer rasterizes with pixel centres at integers and the
#: image is flipped vertically, so the optical axis lands at (W/2 + 0.5, H/2 - 0.5). Measured
#: here (tests/harvest_sim/test_camera.py) at 160x120 and 640x480; OpenGL/EGL follows the ideal.
TINY_PRINCIPAL_OFFSET_PX = (0.5, -0.5)
#: Head joints of every robot (docs/CONTRACTS.md §1).
HEAD_PAN_JOINT, HEAD_TILT_JOINT = "head_1_joint", "head_2_joint"
#: Distance of TinyRenderer's shadow-casting light from the scene [m] (project's choice, measured
#: here on a box and a panel: 3 m darkens most of the image, 30 m casts no shadow, 8 m casts the
#: box's shadow with some acne).
SHADOW_LIGHT_DISTANCE_M = 8.0
#: Rendered frames the camera keeps for the oracle detector, newest last (project's choice: a
#: scan's views; an older frame is rendered again from its pose, harvest_sim/oracle.py).
RECENT_FRAMES = 6
_EGL_PLUGINS: dict[int, int] = {}


@dataclass(frozen=True)
class Lighting:
    """One light setting passed to ``getCameraImage`` (direction points towards the light)."""

    direction: tuple[float, float, float] = (0.3, -0.4, 0.85)
    ambient: float = 0.6
    diffuse: float = 0.45
    specular: float = 0.05
    shadows: bool = False

    @classmethod
    def sample(cls, cfg: LightingConfig, rng: np.random.Generator) -> Lighting:
        """Draw a light setting from the scenario's ranges."""
        az = math.radians(rng.uniform(*cfg.azimuth_deg))
        el = math.radians(rng.uniform(*cfg.elevation_deg))
        direction = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))
        return cls(direction=direction, ambient=float(rng.uniform(*cfg.ambient)),
                   diffuse=float(rng.uniform(*cfg.diffuse)),
                   specular=float(rng.uniform(*cfg.specular)), shadows=cfg.shadows)


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One rendered RGB-D view with its ground-truth segmentation.

    Attributes:
        rgb: (H, W, 3) uint8. depth: (H, W) float32 planar depth [m], NaN missing (noise applied
            when the scenario switches it on). depth_clean: the same before noise.
        seg_body: (H, W) int32 body uid per pixel (-1 background). seg_link: (H, W) int32 link
            index (-1 for a base link or background).
        intrinsics: the pinhole model. cam_to_world: (4, 4) optical frame to world.
        render_time_s: wall time of ``getCameraImage`` plus decoding [s].
        renderer: ``tiny`` or ``egl`` (what actually rendered).
        head: (pan, tilt) [rad] when rendered from a robot head, else None.
    """

    rgb: np.ndarray
    depth: np.ndarray
    depth_clean: np.ndarray
    seg_body: np.ndarray
    seg_link: np.ndarray
    intrinsics: CameraIntrinsics
    cam_to_world: np.ndarray
    render_time_s: float
    renderer: str
    head: tuple[float, float] | None = None
    meta: dict = field(default_factory=dict)

    @property
    def K(self) -> np.ndarray:  # noqa: N802 (the usual name of the camera matrix)
        """3x3 camera matrix."""
        return self.intrinsics.matrix

    def to_rgbd(self, stamp: float = 0.0) -> RgbdFrame:
        """The frame as ``perception.RgbdFrame`` (no ground truth crosses into perception)."""
        return RgbdFrame(rgb=self.rgb, depth=self.depth, intrinsics=self.intrinsics,
                         cam_to_world=self.cam_to_world, stamp=stamp)


def decode_segmentation(seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split a ``OBJECT_AND_LINKINDEX`` mask into (body uid, link index) int32 images.

    ``value = uid + ((link + 1) << 24)`` for rendered pixels, -1 for background (bullet3#1631).
    Background gives body -1 and link -1; a base link gives link -1.
    """
    s = np.asarray(seg)
    if s.dtype != np.int32:
        s = s.astype(np.int64)
    background = s < 0
    body = (s & ((1 << 24) - 1)).astype(np.int32, copy=False)
    body[background] = -1
    link = ((s >> 24) - 1).astype(np.int32, copy=False)
    link[background] = -1
    return body, link


def look_at_pose(eye: Sequence[float], target: Sequence[float],
                 up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """``cam_to_world`` of an optical frame at ``eye`` looking at ``target`` (world) [m]."""
    eye_a = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye_a
    norm = np.linalg.norm(z)
    if norm < 1e-9:
        raise HarvestSimError(f"look_at_pose: eye and target coincide at {eye_a.tolist()}")
    z /= norm
    x = np.cross(z, np.asarray(up, dtype=float))
    if np.linalg.norm(x) < 1e-6:  # looking straight up or down: pick any right vector
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, y, z, eye_a
    return pose


def view_matrix(cam_to_world: np.ndarray) -> list[float]:
    """PyBullet (OpenGL, column-major) view matrix of an optical-frame pose."""
    gl_to_world = np.asarray(cam_to_world, dtype=float) @ GL_TO_OPTICAL
    world_to_gl = np.linalg.inv(gl_to_world)
    return world_to_gl.T.ravel().tolist()


def apply_depth_noise(depth: np.ndarray, cfg: DepthNoiseConfig,
                      rng: np.random.Generator) -> np.ndarray:
    """D435-like noise on planar depth [m] (NaN = missing); returns a new float32 array.

    Model (project's choices, shaped like stereo sensors): Gaussian noise with σ = c·z² (the
    stereo error grows with the square of the range), quantization to ``quantization_m``,
    missing pixels at depth discontinuities (each edge pixel drops with ``edge_dropout``), random
    dropout, and nothing beyond ``max_range_m``.
    """
    # in place where the arithmetic allows: the same operations on the same values as
    # z + N·c·z², round(z/q)·q (the draws in the same order), without the temporaries
    z = np.array(depth, dtype=np.float64, copy=True)
    valid = np.isfinite(z)
    sigma = np.where(valid, z, 0.0)
    np.square(sigma, out=sigma)
    sigma *= cfg.sigma_z2_per_m
    noise = rng.standard_normal(z.shape)
    noise *= sigma
    z += noise
    if cfg.quantization_m > 0.0:
        z /= cfg.quantization_m
        np.round(z, out=z)
        z *= cfg.quantization_m
    ref = np.where(valid, depth, np.inf)
    edge = np.zeros(z.shape, dtype=bool)
    for axis in (0, 1):
        with np.errstate(invalid="ignore"):  # inf - inf between two missing pixels: NaN, no edge
            jump = np.abs(np.diff(ref, axis=axis)) > cfg.edge_threshold_m
        if axis == 0:
            edge[1:, :] |= jump
            edge[:-1, :] |= jump
        else:
            edge[:, 1:] |= jump
            edge[:, :-1] |= jump
    drop = edge & (rng.random(z.shape) < cfg.edge_dropout)
    drop |= rng.random(z.shape) < cfg.random_dropout
    drop |= ~valid
    with np.errstate(invalid="ignore"):
        drop |= z > cfg.max_range_m
        drop |= z <= 0.0
    z[drop] = np.nan
    return z.astype(np.float32)


def resolve_renderer(client: int, name: str) -> tuple[int, str]:
    """The PyBullet renderer constant and the name that will actually render.

    ``egl`` loads the eglRenderer plugin once per client; if it cannot load, a warning is logged
    and TinyRenderer is used (DIRECT + OpenGL without the plugin renders blank images,
    bullet3#1157, so silently asking for OpenGL is never done).
    """
    if name == "tiny":
        return p.ER_TINY_RENDERER, "tiny"
    if name != "egl":
        raise HarvestSimError(f"unknown renderer {name!r}; allowed: tiny, egl")
    if client not in _EGL_PLUGINS:
        plugin = -1
        try:
            loader = pkgutil.get_loader("eglRenderer")
            if loader is not None:
                plugin = p.loadPlugin(loader.get_filename(), "_eglRendererPlugin",
                                      physicsClientId=client)
        except Exception as exc:  # noqa: BLE001 (any plugin failure means: fall back)
            logger.warning("eglRenderer plugin failed to load (%s)", exc)
            plugin = -1
        _EGL_PLUGINS[client] = int(plugin)
        if plugin < 0:
            logger.warning("camera.renderer 'egl' unavailable (eglRenderer plugin did not load); "
                           "falling back to 'tiny'")
    if _EGL_PLUGINS[client] < 0:
        return p.ER_TINY_RENDERER, "tiny"
    return p.ER_BULLET_HARDWARE_OPENGL, "egl"


def camera_intrinsics(cfg: CameraConfig, renderer: str) -> CameraIntrinsics:
    """Pinhole intrinsics of the rendered images for ``renderer`` (``tiny`` or ``egl``).

    ``fx = fy = (H/2) / tan(fov/2)`` (vertical FOV, gluPerspective); the principal point is
    (W/2, H/2) for OpenGL and shifted by :data:`TINY_PRINCIPAL_OFFSET_PX` for TinyRenderer.
    """
    ideal = CameraIntrinsics.from_vertical_fov(math.radians(cfg.vertical_fov_deg), cfg.width,
                                               cfg.height)
    if renderer != "tiny":
        return ideal
    du, dv = TINY_PRINCIPAL_OFFSET_PX
    return CameraIntrinsics(fx=ideal.fx, fy=ideal.fy, cx=ideal.cx + du, cy=ideal.cy + dv,
                            width=cfg.width, height=cfg.height)


def forget_client(client: int) -> None:
    """Drop the cached EGL plugin state of a disconnected client."""
    _EGL_PLUGINS.pop(client, None)


class HeadCamera:
    """Renders the head camera of a robot (or a free camera when no robot is given).

    Args:
        client: PyBullet client id.
        cfg: the scenario's ``camera`` section.
        robot: a :class:`~harvest_sim.sim.robot.SimRobot`, or None for a free camera.
        lighting: light setting for every render.
        noise: depth noise model (applied when ``noise.enabled``).
        rng: Generator for the noise (the episode's generator).
    """

    def __init__(self, client: int, cfg: CameraConfig, robot=None, *,
                 lighting: Lighting | None = None, noise: DepthNoiseConfig | None = None,
                 rng: np.random.Generator | None = None) -> None:
        self.client = int(client)
        self.cfg = cfg
        self.robot = robot
        self.lighting = lighting or Lighting()
        self.noise = noise
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._projection = p.computeProjectionMatrixFOV(
            cfg.vertical_fov_deg, cfg.width / cfg.height, cfg.near_m, cfg.far_m,
            physicsClientId=self.client)
        self._renderer, self.renderer_name = resolve_renderer(self.client, cfg.renderer)
        self.intrinsics = camera_intrinsics(cfg, self.renderer_name)
        self.free_pose: np.ndarray | None = None
        #: bodies a depth camera measures nothing on (the field preset's sky): depth NaN there
        self.no_depth_bodies: tuple[int, ...] = ()
        #: (ground body, harvest_sim.fast_render.GroundFill) or None: the plain ground's pixels
        #: are computed, not rasterized (its triangles' screen boxes cover the whole image:
        #: ~40 ms of a 640x480 head view of ~140 ms); set by the world when nothing else lies on
        #: the ground (no field backdrop), used only without shadows
        self.ground_fill: tuple[int, Any] | None = None
        #: the last rendered frames (with their segmentation), for the oracle detector only
        self.recent_frames: deque[CameraFrame] = deque(maxlen=RECENT_FRAMES)
        # (link, shape index, rgba) of the visuals that move rigidly with the camera: its housing
        # and the head around it, hidden while the head camera renders (see render)
        self._own_visuals: list[tuple[int, int, list[float]]] = []
        if robot is not None:
            self._frame_link = robot.link_index(cfg.frame)
            own = set(robot.rigid_links(cfg.frame))
            shape_index: dict[int, int] = {}
            for row in p.getVisualShapeData(robot.body_id, physicsClientId=self.client):
                link = int(row[1])
                k = shape_index.get(link, 0)
                shape_index[link] = k + 1
                if link in own:
                    self._own_visuals.append((link, k, list(row[7])))

    # ---- pose and pointing ------------------------------------------------------------------
    def pose(self) -> np.ndarray:
        """``cam_to_world`` of the optical frame now [m]."""
        if self.robot is None:
            if self.free_pose is None:
                raise HarvestSimError("free camera has no pose; call set_free_pose or look_at")
            return self.free_pose.copy()
        return self.robot.link_pose(self.cfg.frame)

    def set_free_pose(self, cam_to_world: np.ndarray) -> None:
        """Place the free camera (no robot) [m]."""
        self.free_pose = np.array(cam_to_world, dtype=float)

    def head_angles(self) -> tuple[float, float] | None:
        """(pan, tilt) [rad] of the robot head, or None for a free camera."""
        if self.robot is None:
            return None
        pan, tilt = self.robot.read_q([HEAD_PAN_JOINT, HEAD_TILT_JOINT])
        return float(pan), float(tilt)

    def solve_look_at(self, target_world: Sequence[float], iterations: int = 12,
                      tol: float = 1e-4) -> tuple[float, float, float]:
        """Pan and tilt [rad] that put ``target_world`` on the optical axis, within joint limits.

        Gauss-Newton on the head's real kinematics (PyBullet forward kinematics with the
        robot's current base and torso): the residual is the target's normalized image
        position (x/z, y/z) in the optical frame; the Jacobian is by finite differences.
        The head joints are restored afterwards. Returns (pan, tilt, residual) where the
        residual is the angle [rad] between the optical axis and the target at the solution
        (non-zero when a limit stops the head).
        """
        if self.robot is None:
            raise HarvestSimError("solve_look_at needs a robot head; use look_at for a free camera")
        names = [HEAD_PAN_JOINT, HEAD_TILT_JOINT]
        lower = np.array([self.robot.joint_lower[n] for n in names])
        upper = np.array([self.robot.joint_upper[n] for n in names])
        saved = self.robot.read_q(names)
        target = np.asarray(target_world, dtype=float)

        def residual(q: np.ndarray) -> np.ndarray:
            self.robot.reset(dict(zip(names, q)))
            cam = self.robot.link_pose(self.cfg.frame)
            pc = cam[:3, :3].T @ (target - cam[:3, 3])
            z = max(pc[2], 1e-3)
            return np.array([pc[0] / z, pc[1] / z]) if pc[2] > 0 else np.array([pc[0], 1e3])

        q = np.clip(saved.copy(), lower, upper)
        try:
            for _ in range(iterations):
                r = residual(q)
                if np.linalg.norm(r) < tol:
                    break
                jac = np.zeros((2, 2))
                h = 1e-4
                for k in range(2):
                    dq = q.copy()
                    dq[k] += h
                    jac[:, k] = (residual(dq) - r) / h
                step = np.linalg.lstsq(jac, -r, rcond=None)[0]
                q = np.clip(q + np.clip(step, -0.6, 0.6), lower, upper)
            r = residual(q)
        finally:
            self.robot.reset(dict(zip(names, saved)))
        return float(q[0]), float(q[1]), float(math.atan(np.linalg.norm(r)))

    def point_head(self, pan: float, tilt: float) -> None:
        """Set the head to (pan, tilt) [rad] now and hold it there with position motors."""
        if self.robot is None:
            raise HarvestSimError("point_head needs a robot head")
        self.robot.reset({HEAD_PAN_JOINT: pan, HEAD_TILT_JOINT: tilt})
        for name, value in ((HEAD_PAN_JOINT, pan), (HEAD_TILT_JOINT, tilt)):
            p.setJointMotorControl2(self.robot.body_id, self.robot.joint_index(name),
                                    p.POSITION_CONTROL, targetPosition=float(value),
                                    force=self.robot.joint_effort.get(name, 10.0) or 10.0,
                                    physicsClientId=self.client)

    def look_at(self, target_world: Sequence[float]) -> float:
        """Point the camera at a world point; returns the residual angle [rad].

        With a robot the head pan/tilt are solved and set (:meth:`solve_look_at`); a free camera
        keeps its position and turns to the target.
        """
        if self.robot is None:
            self.set_free_pose(look_at_pose(self.pose()[:3, 3], target_world))
            return 0.0
        pan, tilt, res = self.solve_look_at(target_world)
        self.point_head(pan, tilt)
        return res

    # ---- rendering --------------------------------------------------------------------------
    def _set_alpha(self, visuals: list[tuple[int, int, list[float]]], visible: bool) -> None:
        for link, shape, rgba in visuals:
            colour = rgba if visible else [*rgba[:3], 0.0]
            p.changeVisualShape(self.robot.body_id, link, shapeIndex=shape, rgbaColor=colour,
                                physicsClientId=self.client)

    @staticmethod
    def _light_args(light: Lighting) -> dict[str, Any]:
        """getCameraImage's light arguments. TinyRenderer's shadow map is taken from the light at
        lightDistance; without shadows that argument is left out."""
        extra = {"lightDistance": SHADOW_LIGHT_DISTANCE_M} if light.shadows else {}
        return {"lightDirection": list(light.direction), "lightAmbientCoeff": light.ambient,
                "lightDiffuseCoeff": light.diffuse, "lightSpecularCoeff": light.specular,
                "shadow": int(light.shadows), **extra}

    def _show_ground(self, fill: tuple[int, Any], visible: bool) -> None:
        ground, ground_fill = fill
        p.changeVisualShape(ground, -1, rgbaColor=[*ground_fill.rgba[:3], float(visible)],
                            physicsClientId=self.client)

    def render(self, cam_to_world: np.ndarray | None = None, *, noise: bool = True) -> CameraFrame:
        """Render RGB, metric depth and segmentation from the current (or given) pose.

        Args:
            cam_to_world: optical-frame pose to render from; default :meth:`pose`.
            noise: apply the depth noise model when the scenario enables it.
        """
        pose = self.pose() if cam_to_world is None else np.asarray(cam_to_world, dtype=float)
        light = self.lighting
        w, h = self.cfg.width, self.cfg.height
        # From the head, the camera's own housing lies behind the lens, so it never shows in the
        # image; TinyRenderer does not clip at the near plane, though, and rasterizing those
        # triangles round the eye took 20-40 ms of a 640x480 view (of ~140 ms). A transparent
        # visual is skipped: the images are the same, pixel for pixel (tests/harvest_sim).
        hide = self._own_visuals if cam_to_world is None else []
        fill = self.ground_fill if self.ground_fill is not None and not light.shadows \
            and self.renderer_name == "tiny" else None
        view = view_matrix(pose)
        light_args = self._light_args(light)
        t0 = time.perf_counter()
        self._set_alpha(hide, visible=False)
        if fill is not None:
            self._show_ground(fill, visible=False)
        try:
            out = p.getCameraImage(
                w, h, viewMatrix=view, projectionMatrix=self._projection,
                renderer=self._renderer, flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
                physicsClientId=self.client, **light_args,
            )
        finally:
            self._set_alpha(hide, visible=True)
            if fill is not None:
                self._show_ground(fill, visible=True)
        rgba = np.asarray(out[2], dtype=np.uint8).reshape(h, w, 4)
        zbuf = np.asarray(out[3], dtype=np.float64).reshape(h, w)
        seg = np.asarray(out[4]).reshape(h, w)   # int32 (decode_segmentation takes any int)
        if fill is not None:
            ground, ground_fill = fill
            mask, z_ground = ground_fill.mask(view, zbuf, w, h, self.cfg.vertical_fov_deg)
            rgba[mask, :3] = ground_fill.colour(view, self._projection, light_args)
            zbuf[mask] = z_ground[mask]
            seg[mask] = ground
        if not np.any(zbuf < FAR_PLANE_ZBUFFER) and np.all(seg < 0):
            logger.debug("render saw nothing (all pixels at the far plane)")
        depth = linearize_depth(np.clip(zbuf, 0.0, 1.0), self.cfg.near_m, self.cfg.far_m)
        depth[zbuf >= FAR_PLANE_ZBUFFER] = np.nan
        body, link = decode_segmentation(seg)
        if self.no_depth_bodies:
            depth[np.isin(body, self.no_depth_bodies)] = np.nan
        elapsed = time.perf_counter() - t0
        noisy = depth
        if noise and self.noise is not None and self.noise.enabled:
            noisy = apply_depth_noise(depth, self.noise, self.rng)
        if not np.any(np.isfinite(noisy)):
            raise SimulationError("rendered depth has no valid pixel; is the camera inside a body "
                                  "or looking at empty space?")
        frame = CameraFrame(
            rgb=cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB), depth=noisy, depth_clean=depth,
            seg_body=body, seg_link=link, intrinsics=self.intrinsics, cam_to_world=pose,
            render_time_s=elapsed, renderer=self.renderer_name, head=self.head_angles(),
        )
        self.recent_frames.append(frame)
        return frame
