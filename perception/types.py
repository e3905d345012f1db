"""Value types of ``perception``: camera intrinsics, RGB-D frames and bunch detections.

Conventions (used by every function of the package):

- Camera optical frame (REP-103): z forward along the optical axis, x right, y down. Metres.
- Pixel coordinates ``(u, v)`` are continuous: ``u`` grows to the right (columns), ``v`` grows
  down (rows), and the *top-left corner* of the image is ``(0, 0)``. The centre of the pixel in
  column ``i`` and row ``j`` (``image[j, i]``) is therefore ``(i + 0.5, j + 0.5)``. With this
  convention the principal point of a symmetric OpenGL frustum (gluPerspective, PyBullet's
  ``computeProjectionMatrixFOV``) is exactly ``(W / 2, H / 2)``.
- Depth images hold planar depth (z along the optical axis, not the ray length) in metres, as
  float32, with NaN marking a missing measurement.

The dataclasses are frozen and validate their fields in ``__post_init__`` (pytransform3d style),
raising :class:`~perception.exceptions.InvalidFrameError` with the shape or value that was wrong
and what is allowed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from perception.exceptions import InvalidFrameError

__all__ = [
    "BunchDetection",
    "CameraIntrinsics",
    "CutPointDetection",
    "RgbdFrame",
    "check_covariance",
    "check_rigid_transform",
]

# Tolerance for the orthonormality of a rotation block (project's choice: float32 round-off of a
# pose converted from a quaternion stays well below it).
_RIGID_TOL = 1e-5


def check_rigid_transform(matrix: object, name: str = "cam_to_world") -> np.ndarray:
    """Return ``matrix`` as a float64 (4, 4) rigid transform, or raise InvalidFrameError.

    Args:
        matrix: homogeneous transform ``[[R, t], [0, 0, 0, 1]]`` with R a rotation (det +1).
        name: name used in the error message.

    Returns:
        A new read-only float64 array of shape (4, 4).
    """
    t = np.array(matrix, dtype=np.float64, copy=True)
    if t.shape != (4, 4):
        raise InvalidFrameError(f"{name} must have shape (4, 4); got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise InvalidFrameError(f"{name} must be finite; got {t.tolist()}")
    if not np.allclose(t[3], [0.0, 0.0, 0.0, 1.0], atol=_RIGID_TOL):
        raise InvalidFrameError(f"{name} last row must be [0, 0, 0, 1]; got {t[3].tolist()}")
    rot = t[:3, :3]
    ortho_err = float(np.max(np.abs(rot @ rot.T - np.eye(3))))
    det = float(np.linalg.det(rot))
    if ortho_err > _RIGID_TOL or abs(det - 1.0) > _RIGID_TOL:
        raise InvalidFrameError(
            f"{name} rotation block must be orthonormal with determinant +1 (tolerance "
            f"{_RIGID_TOL}); got max |R R^T - I| = {ortho_err:.2e}, det = {det:.6f}"
        )
    t.setflags(write=False)
    return t


def _check_size(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise InvalidFrameError(
            f"CameraIntrinsics.{name} must be a positive integer [px]; got {value!r}"
        )
    return int(value)


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of an undistorted camera, in pixels.

    Pixel convention: see the module docstring (pixel centres at half-integers).

    Attributes:
        fx, fy: focal lengths [px], > 0.
        cx, cy: principal point [px], inside the image (0 <= cx <= width, 0 <= cy <= height).
        width, height: image size [px], positive integers.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            object.__setattr__(self, name, _check_size(name, getattr(self, name)))
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError) as e:
                raise InvalidFrameError(
                    f"CameraIntrinsics.{name} must be a real number [px]; got {value!r}"
                ) from e
            if not math.isfinite(value):
                raise InvalidFrameError(f"CameraIntrinsics.{name} must be finite; got {value}")
            object.__setattr__(self, name, value)
        if self.fx <= 0.0 or self.fy <= 0.0:
            raise InvalidFrameError(
                f"CameraIntrinsics focal lengths must be > 0 px; got fx={self.fx}, fy={self.fy}"
            )
        if not (0.0 <= self.cx <= self.width and 0.0 <= self.cy <= self.height):
            raise InvalidFrameError(
                f"CameraIntrinsics principal point ({self.cx}, {self.cy}) must lie inside the "
                f"{self.width}x{self.height} image (0 <= cx <= width, 0 <= cy <= height)"
            )

    @classmethod
    def from_vertical_fov(cls, fov_rad: float, width: int, height: int) -> CameraIntrinsics:
        """Intrinsics of a gluPerspective / PyBullet ``computeProjectionMatrixFOV`` camera.

        PyBullet's ``fov`` is the *vertical* field of view and the frustum is symmetric, so
        ``fx = fy = (H / 2) / tan(fov / 2)``, ``cx = W / 2``, ``cy = H / 2``
        (ros-pybullet/ros_pybullet_interface#14; bullet3 PR#2466). The aspect ratio passed to
        PyBullet must be ``W / H`` for square pixels.

        Args:
            fov_rad: vertical field of view [rad], in (0, pi).
            width, height: image size [px].
        """
        fov = float(fov_rad)
        if not (0.0 < fov < math.pi):
            raise InvalidFrameError(
                f"vertical field of view must be in (0, pi) rad; got {fov_rad!r} "
                "(did you pass degrees? PyBullet takes degrees, this function radians)"
            )
        w = _check_size("width", width)
        h = _check_size("height", height)
        f = (h / 2.0) / math.tan(fov / 2.0)
        return cls(fx=f, fy=f, cx=w / 2.0, cy=h / 2.0, width=w, height=h)

    @classmethod
    def from_matrix(cls, k: object, width: int, height: int) -> CameraIntrinsics:
        """Build from a 3x3 matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (no skew)."""
        m = np.asarray(k, dtype=np.float64)
        if m.shape != (3, 3):
            raise InvalidFrameError(f"K must have shape (3, 3); got {m.shape}")
        if abs(m[0, 1]) > 1e-9 or not np.allclose(m[2], [0.0, 0.0, 1.0]) or abs(m[1, 0]) > 1e-9:
            raise InvalidFrameError(
                f"K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew); got {m.tolist()}"
            )
        return cls(fx=m[0, 0], fy=m[1, 1], cx=m[0, 2], cy=m[1, 2], width=width, height=height)

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K (float64) for the half-integer pixel-centre convention."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(height, width)`` as numpy orders it."""
        return (self.height, self.width)


@dataclass(frozen=True, eq=False)
class RgbdFrame:
    """One registered RGB-D image with its camera model and pose.

    Attributes:
        rgb: (H, W, 3) uint8 colour image, rows top to bottom.
        depth: (H, W) planar depth along the optical axis [m]; NaN = missing. Any floating dtype
            is accepted and stored as float32. Values must be NaN or finite and > 0. A frame whose
            depth is all missing is valid (a view of empty space: the simulated camera maps the
            far plane to NaN); the detector returns no detection for it and logs a warning.
        intrinsics: camera model; its (height, width) must equal the image shape.
        cam_to_world: (4, 4) rigid transform from the camera optical frame to the world frame.
        stamp: optional time stamp [s] (simulated time), for logging only.
    """

    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: CameraIntrinsics
    cam_to_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    stamp: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.intrinsics, CameraIntrinsics):
            raise InvalidFrameError(
                f"intrinsics must be a CameraIntrinsics; got {type(self.intrinsics).__name__}"
            )
        rgb = self.rgb
        if not isinstance(rgb, np.ndarray):
            raise InvalidFrameError(f"rgb must be a numpy array; got {type(rgb).__name__}")
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] == 0 or rgb.shape[1] == 0:
            raise InvalidFrameError(
                f"rgb must have shape (H, W, 3) with H, W > 0; got {rgb.shape} "
                "(drop the alpha channel of an RGBA render: rgba[..., :3])"
            )
        if rgb.dtype != np.uint8:
            raise InvalidFrameError(f"rgb must have dtype uint8; got {rgb.dtype}")
        depth = self.depth
        if not isinstance(depth, np.ndarray):
            raise InvalidFrameError(f"depth must be a numpy array; got {type(depth).__name__}")
        if depth.shape != rgb.shape[:2]:
            raise InvalidFrameError(
                f"depth must have shape (H, W) = {rgb.shape[:2]} like rgb; got {depth.shape}"
            )
        if not np.issubdtype(depth.dtype, np.floating):
            raise InvalidFrameError(
                f"depth must be a floating array in metres (NaN = missing); got dtype "
                f"{depth.dtype} (convert integer millimetres with depth_mm / 1000.0)"
            )
        if self.intrinsics.shape != rgb.shape[:2]:
            raise InvalidFrameError(
                f"intrinsics describe a {self.intrinsics.width}x{self.intrinsics.height} "
                f"(W x H) image but rgb is {rgb.shape[1]}x{rgb.shape[0]}"
            )
        depth32 = np.array(depth, dtype=np.float32, copy=True)
        valid = ~np.isnan(depth32)
        bad = valid & ~(np.isfinite(depth32) & (depth32 > 0.0))
        if np.any(bad):
            vals = depth32[bad]
            raise InvalidFrameError(
                f"depth values must be NaN (missing) or finite and > 0 m; got {vals.size} bad "
                f"pixels, e.g. {vals[:3].tolist()}"
            )
        rgb_c = np.array(rgb, copy=True)
        rgb_c.setflags(write=False)
        depth32.setflags(write=False)
        object.__setattr__(self, "rgb", rgb_c)
        object.__setattr__(self, "depth", depth32)
        object.__setattr__(self, "cam_to_world", check_rigid_transform(self.cam_to_world))
        object.__setattr__(self, "stamp", float(self.stamp))

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape ``(height, width)``."""
        return self.intrinsics.shape

    @property
    def valid_depth(self) -> np.ndarray:
        """(H, W) bool mask of pixels with a depth measurement."""
        return ~np.isnan(self.depth)


@dataclass(frozen=True, eq=False)
class BunchDetection:
    """One grape bunch found in one RGB-D frame.

    Attributes:
        mask: (H, W) bool pixels of the bunch (occluded parts bridged by leaves included).
        peduncle_px: (u, v) pixel of the cut point on the peduncle, continuous coordinates.
        peduncle_cam: (3,) cut point in the camera optical frame [m].
        peduncle_world: (3,) cut point in the world frame [m].
        centroid_world: (3,) estimated bunch centre (inside the bunch, not on its surface) [m].
        size_m: (width, height) of the visible bunch [m], measured across and along the image
            axes at the bunch's depth.
        confidence: score in [0, 1] (see GrapeDetector for how it is formed).
        variety: name of the colour model that found it (a key of perception.config.VARIETIES).
        stem_found: True when the peduncle was seen; False when it was placed by the fallback
            (top centre of the bunch).
        bbox_px: (u_min, v_min, u_max, v_max) pixel bounds of the mask, ints, max exclusive.
        covariance: optional (3, 3) covariance of ``peduncle_world`` in the world frame [m^2]
            (symmetric, positive semi-definite); when every observation of a bunch has one,
            :func:`perception.fuse_detections` fuses by inverse covariance instead of by
            confidence. None: unknown.
    """

    mask: np.ndarray
    peduncle_px: tuple[float, float]
    peduncle_cam: np.ndarray
    peduncle_world: np.ndarray
    centroid_world: np.ndarray
    size_m: tuple[float, float]
    confidence: float
    variety: str
    stem_found: bool = False
    bbox_px: tuple[int, int, int, int] = (0, 0, 0, 0)
    covariance: np.ndarray | None = None

    def __post_init__(self) -> None:
        mask = np.asarray(self.mask)
        if mask.ndim != 2 or mask.dtype != np.bool_:
            raise InvalidFrameError(
                f"BunchDetection.mask must be a 2-D bool array; got shape {mask.shape}, "
                f"dtype {mask.dtype}"
            )
        mask.setflags(write=False)
        object.__setattr__(self, "mask", mask)
        for name in ("peduncle_cam", "peduncle_world", "centroid_world"):
            v = np.array(getattr(self, name), dtype=np.float64, copy=True)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise InvalidFrameError(
                    f"BunchDetection.{name} must be a finite (3,) vector [m]; got {v!r}"
                )
            v.setflags(write=False)
            object.__setattr__(self, name, v)
        px = tuple(float(x) for x in self.peduncle_px)
        if len(px) != 2 or not all(math.isfinite(x) for x in px):
            raise InvalidFrameError(
                f"BunchDetection.peduncle_px must be a finite (u, v); got {self.peduncle_px!r}"
            )
        object.__setattr__(self, "peduncle_px", px)
        size = tuple(float(x) for x in self.size_m)
        if len(size) != 2 or not all(math.isfinite(x) and x >= 0.0 for x in size):
            raise InvalidFrameError(
                f"BunchDetection.size_m must be (width, height) >= 0 m; got {self.size_m!r}"
            )
        object.__setattr__(self, "size_m", size)
        conf = float(self.confidence)
        if not (0.0 <= conf <= 1.0):
            raise InvalidFrameError(f"BunchDetection.confidence must be in [0, 1]; got {conf}")
        object.__setattr__(self, "confidence", conf)
        object.__setattr__(self, "stem_found", bool(self.stem_found))
        object.__setattr__(self, "bbox_px", tuple(int(x) for x in self.bbox_px))
        if self.covariance is not None:
            object.__setattr__(self, "covariance",
                               check_covariance(self.covariance, "BunchDetection.covariance"))


def check_covariance(matrix: object, name: str = "covariance") -> np.ndarray:
    """Return ``matrix`` as a read-only float64 (3, 3) covariance [m^2], or raise.

    Allowed: finite, symmetric (to 1e-9 m^2 or 1e-6 relative), eigenvalues >= -1e-12 m^2.
    """
    c = np.array(matrix, dtype=np.float64, copy=True)
    if c.shape != (3, 3) or not np.all(np.isfinite(c)):
        raise InvalidFrameError(f"{name} must be a finite (3, 3) matrix [m^2]; got {c!r}")
    scale = max(float(np.max(np.abs(c))), 1e-12)
    if float(np.max(np.abs(c - c.T))) > max(1e-9, 1e-6 * scale):
        raise InvalidFrameError(f"{name} must be symmetric; got {c.tolist()}")
    c = 0.5 * (c + c.T)
    low = float(np.min(np.linalg.eigvalsh(c)))
    if low < -1e-12:
        raise InvalidFrameError(
            f"{name} must be positive semi-definite; smallest eigenvalue {low:.3e} m^2")
    c.setflags(write=False)
    return c


@dataclass(frozen=True, eq=False)
class CutPointDetection:
    """The simpler detection a user's detector may return instead of :class:`BunchDetection`.

    Only the cut point in the camera frame is required; :func:`perception.guard.check_detections`
    fills in the rest from the frame (pixel by projection, world point by ``cam_to_world``, the
    mask from ``bbox_px`` when no mask is given, centroid and size from ``size_m`` hanging below
    the cut point). Values are not validated here (a user's detector may hand in anything); the
    guard refuses bad ones with a reason.

    Attributes:
        peduncle_cam: (3,) cut point in the camera optical frame [m] (z forward).
        confidence: score in [0, 1].
        bbox_px: optional (u_min, v_min, u_max, v_max) box of the bunch [px], max exclusive.
        mask: optional (H, W) bool mask of the bunch.
        size_m: (width, height) of the bunch [m]; the default is a mid-size table-grape bunch
            (project's choice, 0.11 x 0.18 m).
        covariance_cam: optional (3, 3) covariance of ``peduncle_cam`` in the camera frame [m^2].
        variety: free label.
    """

    peduncle_cam: object
    confidence: float = 1.0
    bbox_px: tuple[int, int, int, int] | None = None
    mask: object = None
    size_m: tuple[float, float] = (0.11, 0.18)
    covariance_cam: object = None
    variety: str = "unknown"
