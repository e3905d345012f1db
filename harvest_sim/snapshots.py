"""Snapshot strips: the robot at key instants of a run, side by side in one PNG.

The seed shows its simulations as strips of robot pictures (CANOPIES D5.1 Figs. 17, 19, 21, 23
for the validation cases, 24–25 and 28 for the harvests). A :class:`SnapshotTaker` keeps the
robot's joint state at the chosen instants; :meth:`SnapshotTaker.write_strip` then poses the robot
in each kept state, renders it offscreen with PyBullet's TinyRenderer (headless, no GPU) from one
fixed overview camera, draws the markers and captions, and puts the robot back in the state it had
before (positions and velocities), so a run can go on afterwards.

Two ways to keep a state:

- :meth:`SnapshotTaker.take` reads the simulated robot now (call it from a tick callback);
- :meth:`SnapshotTaker.add` takes joint positions recorded earlier (a row of ``timeseries`` q),
  for instants found only after the run (the closest approach to a wall, say).

Rendering after the run poses the ROBOT only: other bodies (a held bunch, the crate) are drawn where
they are when the strip is rendered. Where they move during the run, render each frame at its
instant instead (``take(..., render=True)``), which needs a camera with a fixed ``target`` and
``distance_m`` (the automatic framing needs every state first).

Frames: x right, y down, pixel origin top-left; world points are projected with the same view and
projection matrices the renderer uses. Captions are drawn with OpenCV's Hershey fonts (ASCII: a few
common symbols are spelled out, anything else becomes ``?``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pybullet as p

from harvest_sim.exceptions import HarvestSimError
from harvest_sim.report import atomic_write_bytes

log = logging.getLogger(__name__)

# ---- project's choices: the look of a strip ----------------------------------------------------
SKY_RGB = (226, 233, 240)
GROUND_RGBA = (0.74, 0.72, 0.64, 1.0)
CAPTION_BG_RGB = (255, 255, 255)
TITLE_BG_RGB = (40, 44, 52)
TEXT_RGB = (20, 20, 20)
TITLE_TEXT_RGB = (255, 255, 255)
LIGHT_DIRECTION = (1.0, 0.8, 2.2)   # towards the light, world
GAP_PX = 6                          # between frames
CAPTION_LINE_PX = 20                # height of one caption line
CAPTION_LINES = 3                   # caption lines under each frame
TITLE_PX = 34                       # height of the title bar
FONT = cv2.FONT_HERSHEY_SIMPLEX
FONT_SCALE = 0.5
GROUND_CLEARANCE_M = 1e-3           # the temporary ground sits this far below the robot's lowest point
_ASCII = str.maketrans({"–": "-", "—": "-", "−": "-", "·": "*", "°": " deg", "ψ": "psi",
                        "α": "alpha", "§": "Sec. ", "‖": "|", "≤": "<=", "≥": ">=", "→": "->"})


@dataclass(frozen=True)
class StripCamera:
    """The fixed overview camera of a strip (one view for every frame, so motions compare).

    The eye sits at ``distance_m`` from ``target`` [m, world], at azimuth ``heading_rad + yaw_deg``
    (0: on the robot's +x side, i.e. in front of a robot heading along ``heading_rad``, looking
    back at it; counter-clockwise seen from above) and ``pitch_deg`` (negative: looking down).
    With ``target`` or ``distance_m`` left None, the camera frames the robot's link bounding
    boxes over all the kept states (``fit_margin`` > 1 leaves a border); with ``fit_root_link``
    only that link's subtree is framed (the upper body, say: the rest may leave the picture).
    Defaults: project's choices (a front-left view from a little above, which shows both arms of
    a robot facing +x).
    """

    frame_width: int = 400
    frame_height: int = 480
    yaw_deg: float = 25.0
    pitch_deg: float = -28.0
    fov_deg: float = 40.0           # vertical field of view
    heading_rad: float = 0.0
    target: tuple[float, float, float] | None = None
    distance_m: float | None = None
    fit_margin: float = 1.12
    fit_root_link: str | None = None  # frame only this link and the links below it (None: all)
    ground: bool = True             # a temporary ground under the robot (worlds without one)

    def __post_init__(self) -> None:
        if self.frame_width < 16 or self.frame_height < 16:
            raise HarvestSimError(
                f"snapshot frame {self.frame_width}×{self.frame_height} px too small; allowed: "
                "at least 16×16")
        if not 1.0 <= self.fov_deg <= 150.0:
            raise HarvestSimError(f"snapshot fov_deg {self.fov_deg}: allowed 1..150")
        if not -89.0 <= self.pitch_deg <= 89.0:
            raise HarvestSimError(f"snapshot pitch_deg {self.pitch_deg}: allowed -89..89")
        if self.distance_m is not None and self.distance_m <= 0.0:
            raise HarvestSimError(f"snapshot distance_m {self.distance_m}: allowed > 0")

    @property
    def fixed(self) -> bool:
        """True when the view needs no framing (target and distance given)."""
        return self.target is not None and self.distance_m is not None

    def direction(self) -> np.ndarray:
        """Unit vector from the target to the eye (world)."""
        az = self.heading_rad + math.radians(self.yaw_deg)
        el = -math.radians(self.pitch_deg)
        return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


@dataclass
class JointState:
    """Positions [rad or m] and velocities [rad/s or m/s] of a robot's movable joints, by name."""

    names: tuple[str, ...]
    positions: np.ndarray
    velocities: np.ndarray


@dataclass(frozen=True)
class Marker:
    """A world annotation: one point (a dot) or two (a line with dots), and a label [m, world]."""

    points: tuple[tuple[float, float, float], ...]
    label: str = ""
    rgb: tuple[int, int, int] = (220, 40, 40)


MarkerSource = Sequence[Marker] | Callable[[Any], Sequence[Marker]]
"""Markers, or ``markers(sim)`` called with the robot posed in the snapshot's state (for points
read from the posed robot's links)."""


@dataclass
class Snapshot:
    """One kept instant: time [s], caption, the robot's joint state, markers, and its image."""

    t: float
    label: str
    state: JointState
    markers: MarkerSource = ()
    image: np.ndarray | None = None

    def markers_now(self, sim: Any) -> Sequence[Marker]:
        """The markers, evaluated on ``sim`` as it is posed now when they are a callable."""
        return self.markers(sim) if callable(self.markers) else self.markers


@dataclass
class View:
    """View and projection matrices (4×4, column vectors) of one frame size, and the eye and
    target points [m, world] they were made from."""

    view: np.ndarray
    projection: np.ndarray
    width: int
    height: int
    eye: np.ndarray
    target: np.ndarray

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """Pixel coordinates (n, 2) of world points (n, 3) [m]; NaN behind the camera."""
        pts = np.atleast_2d(np.asarray(points_world, dtype=float))
        hom = np.c_[pts, np.ones(len(pts))]
        clip = (self.projection @ self.view @ hom.T).T
        w = clip[:, 3:4]
        ndc = np.where(w > 1e-9, clip[:, :2] / np.where(w > 1e-9, w, 1.0), np.nan)
        return np.c_[(ndc[:, 0] + 1.0) * 0.5 * self.width, (1.0 - ndc[:, 1]) * 0.5 * self.height]


# ------------------------------------------------------------------------------------------------
# Joint states
# ------------------------------------------------------------------------------------------------
def read_joint_state(sim: Any) -> JointState:
    """The simulated robot's movable joints now (``sim``: a :class:`~harvest_sim.sim.robot.SimRobot`)."""
    names = tuple(sim.movable_joints)
    idx = [sim.joint_index(n) for n in names]
    states = p.getJointStates(sim.body_id, idx, physicsClientId=sim.client)
    return JointState(names, np.array([s[0] for s in states], dtype=float),
                      np.array([s[1] for s in states], dtype=float))


def apply_joint_state(sim: Any, state: JointState) -> None:
    """Teleport the robot's joints to ``state`` (positions and velocities)."""
    for name, q, qd in zip(state.names, state.positions, state.velocities):
        p.resetJointState(sim.body_id, sim.joint_index(name), float(q), float(qd),
                          physicsClientId=sim.client)


# ------------------------------------------------------------------------------------------------
# Camera
# ------------------------------------------------------------------------------------------------
#: Bounding boxes smaller than this [m] in every direction belong to links without geometry
#: (PyBullet gives them a 2 mm box at the link origin) and do not frame the view.
_EMPTY_BOX_M = 5e-3


def subtree_links(sim: Any, root_link: str) -> list[int]:
    """PyBullet indices of ``root_link`` and every link below it in the kinematic tree."""
    client, body = sim.client, sim.body_id
    root = sim.link_index(root_link)
    parent = {i: p.getJointInfo(body, i, physicsClientId=client)[16]
              for i in range(p.getNumJoints(body, physicsClientId=client))}
    keep = [root]
    for i in sorted(parent):
        j = i
        while j != -1 and j != root:
            j = parent[j]
        if j == root and i != root:
            keep.append(i)
    return keep


def robot_boxes(sim: Any, root_link: str | None = None) -> np.ndarray:
    """Corners (8 n, 3) [m, world] of the bounding boxes of the robot's links with geometry
    (of ``root_link``'s subtree only, when given)."""
    if root_link is None:
        links = list(range(-1, p.getNumJoints(sim.body_id, physicsClientId=sim.client)))
    else:
        links = subtree_links(sim, root_link)
    corners = []
    for link in links:
        a, b = (np.asarray(v, dtype=float)
                for v in p.getAABB(sim.body_id, link, physicsClientId=sim.client))
        if np.max(b - a) >= _EMPTY_BOX_M:
            corners += [[x, y, z] for x in (a[0], b[0]) for y in (a[1], b[1]) for z in (a[2], b[2])]
    if not corners:
        raise HarvestSimError("snapshot: the robot has no link with geometry to frame")
    return np.asarray(corners)


def make_view(camera: StripCamera, points: np.ndarray | None = None) -> View:
    """The camera's matrices; a non-fixed camera frames ``points`` (n, 3) [m, world]: it looks
    at their centre on the image and stands back until all of them are inside the view."""
    w, h = camera.frame_width, camera.frame_height
    back = camera.direction()
    right = np.cross(-back, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)  # never zero: the pitch is kept inside ±89°
    up = np.cross(right, -back)
    if not camera.fixed and (points is None or len(points) == 0):
        raise HarvestSimError("snapshot camera: no target or distance, and nothing to frame")
    if camera.target is not None:
        target = np.asarray(camera.target, dtype=float)
    else:
        target = 0.5 * (points.min(axis=0) + points.max(axis=0))
    distance = camera.distance_m
    ty = math.tan(math.radians(camera.fov_deg) / 2.0) / camera.fit_margin
    tx = ty * w / h
    for _ in range(3 if distance is None else 0):
        rel = points - target
        x, y, c = rel @ right, rel @ up, rel @ back
        # a point at (x right, y up, c towards the eye) is inside when |x| <= tx (d - c) and
        # |y| <= ty (d - c)
        distance = float(max(np.max(np.maximum(np.abs(x) / tx, np.abs(y) / ty) + c), 0.1))
        if camera.target is not None:
            break
        # centre the image on the points: shift the target by the middle of their angular extents
        u, v = x / (distance - c), y / (distance - c)
        target = target + distance * (0.5 * (u.min() + u.max()) * right
                                      + 0.5 * (v.min() + v.max()) * up)
    eye = target + distance * back
    view = p.computeViewMatrix(eye.tolist(), target.tolist(), up.tolist())
    proj = p.computeProjectionMatrixFOV(camera.fov_deg, w / h, 0.02, max(30.0, 4.0 * distance))
    return View(np.asarray(view, dtype=float).reshape(4, 4).T,
                np.asarray(proj, dtype=float).reshape(4, 4).T, w, h, eye, target)


def _add_ground(client: int, points: np.ndarray) -> int:
    """A visual-only ground box under ``points`` [m] (no collision shape: physics never sees it)."""
    lower, upper = points.min(axis=0), points.max(axis=0)
    half = max(4.0, float(np.max(upper[:2] - lower[:2])) * 3.0)
    top = min(0.0, float(lower[2])) - GROUND_CLEARANCE_M
    centre = 0.5 * (lower[:2] + upper[:2])
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[half, half, 0.005], rgbaColor=GROUND_RGBA,
                              physicsClientId=client)
    return p.createMultiBody(0, baseVisualShapeIndex=vis,
                             basePosition=[float(centre[0]), float(centre[1]), top - 0.005],
                             physicsClientId=client)


def render_frame(client: int, view: View) -> np.ndarray:
    """One TinyRenderer image (H, W, 3) uint8 RGB; the background painted ``SKY_RGB``."""
    _, _, rgba, _, seg = p.getCameraImage(
        view.width, view.height, view.view.T.reshape(-1).tolist(),
        view.projection.T.reshape(-1).tolist(), renderer=p.ER_TINY_RENDERER, shadow=0,
        lightDirection=list(LIGHT_DIRECTION), lightAmbientCoeff=0.55, lightDiffuseCoeff=0.55,
        lightSpecularCoeff=0.08, physicsClientId=client)
    img = np.ascontiguousarray(np.reshape(rgba, (view.height, view.width, 4))[:, :, :3],
                               dtype=np.uint8)
    img[np.reshape(seg, (view.height, view.width)) < 0] = SKY_RGB
    return img


def draw_markers(img: np.ndarray, view: View, markers: Sequence[Marker]) -> None:
    """Draw each marker (dots, a line, its label) into ``img`` in place."""
    for m in markers:
        px = view.project(np.asarray(m.points, dtype=float))
        if not np.all(np.isfinite(px)):
            continue
        pts = [tuple(int(round(v)) for v in row) for row in px]
        if len(pts) >= 2:
            for a, b in zip(pts[:-1], pts[1:]):
                cv2.line(img, a, b, m.rgb, 2, cv2.LINE_AA)
        for pt in pts:
            cv2.circle(img, pt, 5, m.rgb, 2, cv2.LINE_AA)
        if m.label:
            _text(img, m.label, (pts[0][0] + 8, pts[0][1] - 8), m.rgb, outline=True)


def _ascii(text: str) -> str:
    return text.translate(_ASCII).encode("ascii", "replace").decode("ascii")


def _text(img: np.ndarray, text: str, org: tuple[int, int], rgb: tuple[int, int, int],
          scale: float = FONT_SCALE, outline: bool = False) -> None:
    text = _ascii(text)
    if outline:
        cv2.putText(img, text, org, FONT, scale, (255, 255, 255), 3, cv2.LINE_AA)
    cv2.putText(img, text, org, FONT, scale, rgb, 1, cv2.LINE_AA)


def _wrap(text: str, width_px: int, scale: float = FONT_SCALE) -> list[str]:
    """Greedy word wrap of ``text`` to lines at most ``width_px`` wide."""
    lines: list[str] = []
    for word in _ascii(text).split():
        trial = f"{lines[-1]} {word}" if lines else word
        if lines and cv2.getTextSize(trial, FONT, scale, 1)[0][0] <= width_px:
            lines[-1] = trial
        else:
            lines.append(word)
    return lines


# ------------------------------------------------------------------------------------------------
# Strips
# ------------------------------------------------------------------------------------------------
def compose_strip(images: Sequence[np.ndarray], captions: Sequence[str], title: str = "",
                  ) -> np.ndarray:
    """Frames side by side, a caption under each (wrapped to ``CAPTION_LINES`` lines), a title
    bar on top. All frames must have one size; returns (H, W, 3) uint8 RGB."""
    if not images:
        raise HarvestSimError("snapshot strip: no frames")
    h, w = images[0].shape[:2]
    if any(im.shape[:2] != (h, w) for im in images):
        raise HarvestSimError("snapshot strip: frames of different sizes")
    n = len(images)
    top = TITLE_PX if title else 0
    cap_h = CAPTION_LINES * CAPTION_LINE_PX + 8
    strip = np.full((top + h + cap_h, n * w + (n + 1) * GAP_PX, 3), CAPTION_BG_RGB, np.uint8)
    if title:
        strip[:top] = TITLE_BG_RGB
        _text(strip, title, (GAP_PX + 4, top - 11), TITLE_TEXT_RGB, scale=0.6)
    for i, (img, caption) in enumerate(zip(images, captions)):
        x0 = GAP_PX + i * (w + GAP_PX)
        strip[top:top + h, x0:x0 + w] = img
        lines = _wrap(f"{chr(ord('a') + i)}) {caption}", w - 8)
        if len(lines) > CAPTION_LINES:
            lines = lines[:CAPTION_LINES - 1] + [" ".join(lines[CAPTION_LINES - 1:])]
        for k, line in enumerate(lines):
            _text(strip, line, (x0 + 4, top + h + CAPTION_LINE_PX * (k + 1)), TEXT_RGB)
    return strip


def write_png(path: Path, rgb: np.ndarray) -> Path:
    """Atomically write an RGB image as PNG."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]))
    if not ok:
        raise HarvestSimError(f"{path}: PNG encoding failed")
    atomic_write_bytes(Path(path), buf.tobytes())
    return Path(path)


@dataclass
class SnapshotTaker:
    """Keeps the robot's state at chosen instants and renders them as one strip.

    Args:
        sim: the simulated robot (:class:`~harvest_sim.sim.robot.SimRobot`: ``client``,
            ``body_id``, ``movable_joints``, ``joint_index``).
        camera: the strip's camera.
    """

    sim: Any
    camera: StripCamera = field(default_factory=StripCamera)
    snapshots: list[Snapshot] = field(default_factory=list)

    def take(self, t: float, label: str, markers: MarkerSource = (), *,
             render: bool = False) -> Snapshot:
        """Keep the robot's state now (time ``t`` [s]); ``render`` also renders the frame now
        (for worlds whose other bodies move; needs a fixed camera)."""
        snap = Snapshot(float(t), label, read_joint_state(self.sim), markers)
        if render:
            if not self.camera.fixed:
                raise HarvestSimError(
                    "snapshot taken with render=True needs a camera with target and distance_m")
            snap.image = self._render_current(make_view(self.camera), snap.markers_now(self.sim))
        self.snapshots.append(snap)
        return snap

    def add(self, t: float, label: str, positions: Sequence[float], names: Sequence[str],
            markers: MarkerSource = ()) -> Snapshot:
        """Keep a state recorded earlier: ``positions`` of the joints ``names`` (joints not named
        keep the value they have now), at rest."""
        current = read_joint_state(self.sim)
        value = dict(zip(current.names, current.positions))
        for name, q in zip(names, positions):
            if name not in value:
                raise HarvestSimError(
                    f"snapshot: {name!r} is not a movable joint; allowed: {', '.join(value)}")
            value[name] = float(q)
        state = JointState(current.names, np.array([value[n] for n in current.names]),
                           np.zeros(len(current.names)))
        snap = Snapshot(float(t), label, state, markers)
        self.snapshots.append(snap)
        return snap

    def _render_current(self, view: View, markers: Sequence[Marker]) -> np.ndarray:
        ground = None
        if self.camera.ground:
            ground = _add_ground(self.sim.client, robot_boxes(self.sim))
        try:
            img = render_frame(self.sim.client, view)
        finally:
            if ground is not None:
                p.removeBody(ground, physicsClientId=self.sim.client)
        draw_markers(img, view, markers)
        return img

    def render(self) -> list[np.ndarray]:
        """Render every kept snapshot without an image; the robot's state is restored after."""
        saved = read_joint_state(self.sim)
        client = self.sim.client
        ground = None
        try:
            points = ground_points = None
            if not self.camera.fixed or self.camera.ground:
                boxes, everything = [], []
                for snap in self.snapshots:
                    apply_joint_state(self.sim, snap.state)
                    boxes.append(robot_boxes(self.sim, self.camera.fit_root_link))
                    everything.append(robot_boxes(self.sim))
                points = np.concatenate(boxes) if boxes else None
                ground_points = np.concatenate(everything) if everything else None
            view = make_view(self.camera, points)
            if self.camera.ground and ground_points is not None:
                ground = _add_ground(client, ground_points)
            for snap in self.snapshots:
                if snap.image is None:
                    apply_joint_state(self.sim, snap.state)
                    img = render_frame(client, view)
                    draw_markers(img, view, snap.markers_now(self.sim))
                    snap.image = img
        finally:
            if ground is not None:
                p.removeBody(ground, physicsClientId=client)
            apply_joint_state(self.sim, saved)
        return [s.image for s in self.snapshots]

    def strip_image(self, title: str = "") -> np.ndarray:
        """The strip image (H, W, 3) uint8 RGB, frames in time order."""
        self.render()
        snaps = sorted(self.snapshots, key=lambda s: s.t)
        return compose_strip([s.image for s in snaps],
                             [f"t = {s.t:.2f} s: {s.label}" for s in snaps], title)

    def write_strip(self, path: Path, title: str = "") -> Path:
        """Render and write the strip as a PNG (atomically); returns the path."""
        path = write_png(Path(path), self.strip_image(title))
        log.debug("wrote %s (%d frames)", path, len(self.snapshots))
        return path

    def summary(self) -> list[dict[str, Any]]:
        """JSON-ready list of the kept instants: ``t`` [s] and ``label``, in time order."""
        return [{"t": s.t, "label": s.label} for s in sorted(self.snapshots, key=lambda s: s.t)]
