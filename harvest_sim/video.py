"""Offscreen video of a harvesting run: streaming H.264, an overview camera, a head-camera inset.

Frames are encoded while the simulation runs (``imageio_ffmpeg.write_frames``), so memory stays flat
however long the run is. The clock is simulated time: with ``frames_every = 0`` one frame is taken
each ``1/fps`` of simulated time, so the video plays in real time; with ``frames_every = K`` one
frame is taken every K control ticks and the video plays ``K·T·fps`` times faster than real time.

The overview camera is a PyBullet TinyRenderer view (works headless, no GPU; see
shared/reference/simulation-and-perception.md §4) that follows the active tool with a first-order
filter. The head camera's latest RGB image is drawn as an inset with the detections on it, and a
caption gives the phase, the bunch and the time (OpenCV drawing).

The mp4 is written to a temporary name beside the target and renamed when it is closed. ffmpeg runs
in its own process group (imageio-ffmpeg's ``prevent_sigint``), so Ctrl-C reaches only Python; the
caller's ``finally: video.close()`` then finishes the file, playable up to the last frame.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from harvest_sim.config.harvest import VideoConfig
from harvest_sim.exceptions import HarvestSimError

log = logging.getLogger(__name__)

#: yuv420p needs even frame sizes; sizes round down to this (16 would turn 540 into 528).
_MACRO_BLOCK = 2
_FONT = cv2.FONT_HERSHEY_SIMPLEX
#: Colours (RGB) of the drawings (project's choice).
_DETECTION_RGB = (255, 220, 40)
_PEDUNCLE_RGB = (255, 60, 60)
_TEXT_RGB = (255, 255, 255)
_BANNER_RGB = (20, 24, 28)
#: Direction towards the overview camera's light (project's choice).
OVERVIEW_LIGHT = [0.4, -0.6, 1.0]
#: libx264 preset of every video (project's choice, measured on 120 frames of the default
#: scenario at 960×540 and quality 7 (CRF 15): ffmpeg's CPU per frame 27 ms with x264's
#: default "medium", 20 "faster", 13 "veryfast"; the file sizes within 0.5 %; the decoded
#: frames' PSNR against the raw ones 35.8, 35.6 and 35.3 dB, mean |Δ| 1.98, 2.07 and 2.13
#: levels of 255). The encoder shares the cores with the render workers.
ENCODER_PRESET = "veryfast"
#: libx264's presets, fastest first.
X264_PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow",
                "slower", "veryslow", "placebo")


#: caption or status lines, or a function that makes them (called when a frame is due)
Text = Sequence[str] | Callable[[], Sequence[str]]

class VideoError(HarvestSimError):
    """The video could not be written (bad size, ffmpeg failure)."""


def _even_size(width: int, height: int) -> tuple[int, int]:
    """Round a frame size down to the H.264 macro block (avoids ffmpeg's silent rescaling)."""
    w = max(_MACRO_BLOCK, (int(width) // _MACRO_BLOCK) * _MACRO_BLOCK)
    h = max(_MACRO_BLOCK, (int(height) // _MACRO_BLOCK) * _MACRO_BLOCK)
    return w, h


class VideoWriter:
    """Streaming H.264 mp4 writer: ``write(frame)`` many times, ``close()`` once.

    Args:
        path: target ``.mp4`` file; written as ``.<name>.partial.mp4`` and renamed on close.
        width, height: frame size [px]; rounded down to even numbers (yuv420p).
        fps: frames per second of the file [1/s].
        quality: imageio-ffmpeg quality 1–10 (10 best).
        preset: libx264 preset (speed against compression at the same quality).

    Frames must be ``(height, width, 3)`` uint8 RGB; other sizes are resized, which costs time.
    """

    def __init__(self, path: str | Path, width: int, height: int, fps: float = 30.0,
                 quality: int = 7, preset: str = ENCODER_PRESET) -> None:
        import imageio_ffmpeg  # imported here: only runs that ask for a video need ffmpeg

        if fps <= 0:
            raise VideoError(f"video fps {fps!r} must be positive; allowed: fps > 0")
        if preset not in X264_PRESETS:
            raise VideoError(f"video preset {preset!r}; allowed: {', '.join(X264_PRESETS)}")
        self.path = Path(path)
        self.width, self.height = _even_size(width, height)
        self.fps = float(fps)
        self.frames_written = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.stem}.partial.mp4")
        self._gen: Any = imageio_ffmpeg.write_frames(
            str(self._tmp), (self.width, self.height), fps=self.fps, quality=quality,
            codec="libx264", macro_block_size=_MACRO_BLOCK, ffmpeg_log_level="error",
            output_params=["-movflags", "+faststart", "-preset", str(preset)],
        )
        try:
            self._gen.send(None)  # start ffmpeg
        except Exception as exc:  # ffmpeg missing or refused the arguments
            raise VideoError(f"cannot start ffmpeg for {self.path}: {exc}") from exc
        self._closed = False

    def write(self, frame: np.ndarray) -> None:
        """Encode one RGB frame (H, W, 3) uint8."""
        if self._closed:
            raise VideoError(f"{self.path}: write after close")
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3:
            raise VideoError(f"video frame has shape {frame.shape}; allowed: (H, W, 3) RGB uint8")
        if frame.shape[:2] != (self.height, self.width):
            frame = cv2.resize(frame, (self.width, self.height), interpolation=cv2.INTER_AREA)
        try:
            self._gen.send(np.ascontiguousarray(frame, dtype=np.uint8))
        except Exception as exc:
            raise VideoError(f"ffmpeg failed while writing {self.path}: {exc}") from exc
        self.frames_written += 1

    def close(self) -> Path | None:
        """Finish the file (safe to call twice); returns the mp4 path, or None with no frames."""
        if self._closed:
            return self.path if self.path.exists() else None
        self._closed = True
        try:
            self._gen.close()
        except Exception as exc:  # keep closing quiet: this runs in finally blocks
            log.warning("ffmpeg did not finish %s cleanly: %s", self.path, exc)
        if self.frames_written == 0:
            if self._tmp.exists():
                self._tmp.unlink()
            return None
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Stop ffmpeg and delete the partial file (an interrupted render leaves no file)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._gen.close()
        except Exception as exc:  # keep aborting quiet: this runs in except blocks
            log.debug("ffmpeg did not stop cleanly for %s: %s", self.path, exc)
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


# --------------------------------------------------------------------------------------------
# Drawing (plain numpy/OpenCV, no PyBullet)


def draw_text(img: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.55,
              color: tuple[int, int, int] = _TEXT_RGB, thickness: int = 1,
              outline: bool = False) -> None:
    """Anti-aliased text (in place); ``outline`` adds a dark rim for text on bright pixels."""
    if outline:
        cv2.putText(img, text, org, _FONT, scale, (0, 0, 0), thickness + 2, cv2.LINE_AA)
    cv2.putText(img, text, org, _FONT, scale, color, thickness, cv2.LINE_AA)


def _banner(img: np.ndarray, x0: int, y0: int, x1: int, y1: int, alpha: float = 0.6) -> None:
    x0, y0 = max(0, x0), max(0, y0)
    x1, y1 = min(img.shape[1], x1), min(img.shape[0], y1)
    if x1 <= x0 or y1 <= y0:
        return
    roi = img[y0:y1, x0:x1].astype(np.float32)
    roi = (1.0 - alpha) * roi + alpha * np.asarray(_BANNER_RGB, np.float32)
    img[y0:y1, x0:x1] = roi.astype(np.uint8)


def detection_outlines(detections: Iterable[Any]) -> list[dict]:
    """What :func:`draw_outlines` draws of each detection, as compact plain data.

    Detections are ``perception.BunchDetection``-like objects (``mask`` H×W bool, ``peduncle_px``
    (u, v) pixels, ``confidence``); missing attributes are skipped. Each outline is a dict with
    ``contours`` (list of (k, 1, 2) int32 pixel arrays: the mask's outer contours), ``label_xy``
    (the label's pixel, or None), ``label`` (text) and ``peduncle_px`` ((u, v) ints, or None).
    The recording (harvest_sim/replay.py) stores these instead of the masks.
    """
    out = []
    for det in detections:
        item: dict = {"contours": [], "label_xy": None, "label": "", "peduncle_px": None}
        mask = getattr(det, "mask", None)
        if mask is not None and np.ndim(mask) == 2:
            m = np.asarray(mask, dtype=np.uint8)
            contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            item["contours"] = [np.asarray(c, np.int32) for c in contours]
            item["mask_shape"] = m.shape
            ys, xs = np.nonzero(m)
            if xs.size:
                conf = getattr(det, "confidence", None)
                item["label"] = "bunch" if conf is None else f"bunch {float(conf):.2f}"
                item["label_xy"] = (int(xs.min()), max(12, int(ys.min()) - 4))
        px = getattr(det, "peduncle_px", None)
        if px is not None and np.all(np.isfinite(px)):
            item["peduncle_px"] = (int(round(float(px[0]))), int(round(float(px[1]))))
        out.append(item)
    return out


def draw_outlines(rgb: np.ndarray, outlines: Iterable[dict]) -> np.ndarray:
    """Copy of a camera image with :func:`detection_outlines` drawn on it (mask outlines,
    confidence labels, peduncle markers)."""
    out = np.ascontiguousarray(rgb[..., :3], dtype=np.uint8).copy()
    for item in outlines:
        shape = item.get("mask_shape")
        if item["contours"] and (shape is None or tuple(shape) == out.shape[:2]):
            cv2.drawContours(out, list(item["contours"]), -1, _DETECTION_RGB, 2, cv2.LINE_AA)
            if item["label_xy"] is not None:
                draw_text(out, item["label"], tuple(item["label_xy"]), 0.45, _DETECTION_RGB,
                          outline=True)
        if item["peduncle_px"] is not None:
            u, v = item["peduncle_px"]
            cv2.drawMarker(out, (u, v), _PEDUNCLE_RGB, cv2.MARKER_CROSS, 14, 2, cv2.LINE_AA)
            cv2.circle(out, (u, v), 6, _PEDUNCLE_RGB, 1, cv2.LINE_AA)
    return out


def draw_detections(rgb: np.ndarray, detections: Iterable[Any]) -> np.ndarray:
    """Copy of a camera image with each detection's mask outline, peduncle pixel and confidence
    (:func:`detection_outlines` drawn by :func:`draw_outlines`)."""
    return draw_outlines(rgb, detection_outlines(detections))


def caption_lines(phase: str, label: str, released: int, dual: bool,
                  coordinated: bool) -> list[str]:
    """The caption of a harvest video frame (top left)."""
    mode = (f"mode: dual arm, {'coordinated' if coordinated else 'uncoordinated'}"
            if dual else "mode: single arm (right tool, left still)")
    return [f"phase: {phase.replace('_', ' ')}", f"candidate: {label}   released: {released}",
            mode]


def status_lines(t: float, speedup: float) -> list[str]:
    """The status of a harvest video frame (top right): simulated time [s], playback speed."""
    return [f"t = {t:6.2f} s", f"x{speedup:.1f} speed"]


def compose_frame(overview: np.ndarray, inset: np.ndarray | None = None,
                  caption: Sequence[str] = (), status: Sequence[str] = (),
                  inset_width: int = 320, inset_title: str = "head camera") -> np.ndarray:
    """One video frame: the overview image, a head-camera inset (bottom right), a caption banner
    (top left, one line each) and a status banner (top right).
    """
    frame = np.ascontiguousarray(overview[..., :3], dtype=np.uint8).copy()
    h, w = frame.shape[:2]
    if inset is not None and inset_width > 0:
        ih = max(1, int(round(inset.shape[0] * inset_width / inset.shape[1])))
        small = cv2.resize(np.ascontiguousarray(inset[..., :3], dtype=np.uint8),
                           (inset_width, ih), interpolation=cv2.INTER_AREA)
        margin = 12
        x0, y0 = w - inset_width - margin, h - ih - margin
        if x0 >= 0 and y0 >= 24:
            _banner(frame, x0 - 3, y0 - 22, x0 + inset_width + 3, y0 + ih + 3, 0.75)
            frame[y0:y0 + ih, x0:x0 + inset_width] = small
            draw_text(frame, inset_title, (x0 + 4, y0 - 6), 0.45)
    line_h = 22
    if caption:
        width_px = max(cv2.getTextSize(s, _FONT, 0.6, 1)[0][0] for s in caption) + 20
        _banner(frame, 0, 0, width_px, 10 + line_h * len(caption))
        for i, line in enumerate(caption):
            draw_text(frame, line, (10, 24 + i * line_h), 0.6, thickness=1)
    if status:
        width_px = max(cv2.getTextSize(s, _FONT, 0.55, 1)[0][0] for s in status) + 20
        _banner(frame, w - width_px, 0, w, 10 + line_h * len(status))
        for i, line in enumerate(status):
            draw_text(frame, line, (w - width_px + 10, 24 + i * line_h), 0.55)
    return frame


# --------------------------------------------------------------------------------------------
# Overview camera (PyBullet)


@dataclass
class OverviewCamera:
    """A TinyRenderer camera that looks at a point which follows a target with a first-order lag.

    The camera orbits the target at ``config.distance_m`` with the yaw taken relative to the robot's
    heading, so the view stays on the working side of the robot when the base turns.
    """

    client: int
    config: VideoConfig
    vertical_fov_deg: float = 50.0  # project's choice
    _focus: np.ndarray | None = None
    #: a harvest_sim.fast_render.OverviewAccelerator (render workers), or None
    accelerator: Any = None

    def follow(self, target_world: Sequence[float], dt: float) -> np.ndarray:
        """Move the focus point toward ``target_world`` [m] over ``dt`` [s]; returns the focus."""
        self._focus = follow_focus(self._focus, target_world, dt, self.config.follow_gain)
        return self._focus

    def render(self, base_yaw: float = 0.0, width: int | None = None,
               height: int | None = None) -> np.ndarray:
        """Render the overview image (H, W, 3) uint8 RGB from the current focus point."""
        focus = [0.0, 0.0, 1.0] if self._focus is None else self._focus.tolist()
        return self.render_at(focus, base_yaw, width, height)

    def render_at(self, focus: Sequence[float], base_yaw: float = 0.0, width: int | None = None,
                  height: int | None = None, yaw_offset_deg: float = 0.0,
                  distance_m: float | None = None,
                  pitch_deg: float | None = None) -> np.ndarray:
        """Render (H, W, 3) uint8 RGB looking at ``focus`` (world) [m] from ``distance_m``
        (default ``config.distance_m``), the yaw ``config.yaw_deg + yaw_offset_deg`` [deg]
        relative to the robot heading ``base_yaw`` [rad], ``pitch_deg`` (default the config's)."""
        import pybullet as p

        w, h = _even_size(width or self.config.width, height or self.config.height)
        yaw_deg = math.degrees(base_yaw) - 90.0 + self.config.yaw_deg + yaw_offset_deg
        view = p.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=[float(v) for v in focus],
            distance=self.config.distance_m if distance_m is None else float(distance_m),
            yaw=yaw_deg, pitch=self.config.pitch_deg if pitch_deg is None else float(pitch_deg),
            roll=0.0, upAxisIndex=2,
            physicsClientId=self.client,
        )
        proj = p.computeProjectionMatrixFOV(
            fov=self.vertical_fov_deg, aspect=w / h, nearVal=0.05, farVal=30.0,
            physicsClientId=self.client,
        )
        light = {"shadow": 0, "lightDirection": OVERVIEW_LIGHT, "lightAmbientCoeff": 0.55,
                 "lightDiffuseCoeff": 0.55, "lightSpecularCoeff": 0.05}
        if self.accelerator is not None:  # harvest_sim.fast_render (render workers)
            return self.accelerator.render(view, proj, w, h, self.vertical_fov_deg, light)
        _, _, rgba, _, _ = p.getCameraImage(
            w, h, viewMatrix=view, projectionMatrix=proj, renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=self.client, **light,
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[..., :3]


class FrameClock:
    """When a video frame is due, by simulated time or by control ticks (see the module).

    Args:
        fps: frames per second of the video [1/s].
        control_dt: control period T [s].
        frames_every: 0 = one frame per ``1/fps`` of simulated time; K > 0 = every K ticks.
    """

    def __init__(self, fps: float, control_dt: float, frames_every: int = 0) -> None:
        if frames_every < 0:
            raise VideoError(f"frames_every {frames_every} is negative; allowed: 0 or K ≥ 1")
        self.fps, self.control_dt, self.frames_every = float(fps), float(control_dt), \
            int(frames_every)
        self._next_t = 0.0
        self._tick = 0

    @property
    def speedup(self) -> float:
        """Playback speed relative to simulated time [-]."""
        if self.frames_every == 0:
            return 1.0
        return self.frames_every * self.control_dt * self.fps

    def due(self, t: float) -> bool:
        """True when a frame is due at simulated time ``t`` [s] (call once per tick)."""
        if self.frames_every > 0:
            due = self._tick % self.frames_every == 0
            self._tick += 1
            return due
        # small tolerance so 1/fps steps that fall on a tick are not pushed to the next one
        if t + 1e-9 >= self._next_t:
            self._next_t += 1.0 / self.fps
            if self._next_t <= t:  # the loop jumped (e.g. a long look); do not burst frames
                self._next_t = t + 1.0 / self.fps
            return True
        return False


def follow_focus(focus: np.ndarray | None, target_world: Sequence[float], dt: float,
                 gain: float) -> np.ndarray:
    """The overview focus point moved toward ``target_world`` [m] over ``dt`` [s] by a
    first-order lag of rate ``gain`` [1/s] (the target itself when there is no focus yet)."""
    target = np.asarray(target_world, dtype=float)
    if focus is None or dt <= 0.0:
        return target.copy()
    return focus + (1.0 - math.exp(-gain * dt)) * (target - focus)


class EpisodeVideo:
    """Glue between the control loop and the writer: decides when a frame is due, renders it.

    Call :meth:`tick` every control tick with the simulated time; it renders and encodes a frame
    only when one is due, so the cost is ``fps`` renders per simulated second (or one per K ticks).
    Call :meth:`set_head_view` whenever perception produced a new image, and :meth:`close` in a
    ``finally`` block.

    Args:
        path: the mp4 file.
        client: PyBullet client id of the world.
        config: the scenario's ``harvest.video`` section.
        control_dt: control period T [s].
        frames_every: 0 = one frame per ``1/fps`` of simulated time (real-time playback); K > 0 =
            one frame every K control ticks (playback ``K·T·fps`` × real time).
    """

    def __init__(self, path: str | Path, client: int, config: VideoConfig, control_dt: float,
                 frames_every: int = 0) -> None:
        self.clock = FrameClock(config.fps, control_dt, frames_every)
        self.config = config
        self.control_dt = float(control_dt)
        self.frames_every = int(frames_every)
        self.camera = OverviewCamera(client, config)
        self.writer = VideoWriter(path, config.width, config.height, config.fps, config.quality)
        self._last_t: float | None = None
        self._head: np.ndarray | None = None

    @property
    def speedup(self) -> float:
        """Playback speed relative to simulated time [-]."""
        return self.clock.speedup

    @property
    def frames_written(self) -> int:
        """Frames encoded so far."""
        return self.writer.frames_written

    def set_head_view(self, rgb: np.ndarray, detections: Iterable[Any] = ()) -> None:
        """Remember the head camera's newest image and draw its detections on it."""
        self._head = draw_detections(rgb, detections)

    def due(self, t: float) -> bool:
        """True when a frame is due at simulated time ``t`` [s] (call once per tick)."""
        return self.clock.due(t)

    def tick(self, t: float, focus_world: Sequence[float], base_yaw: float = 0.0,
             caption: Text = (), status: Text = (), phase: str = "") -> bool:
        """Advance the camera filter and, when a frame is due, render and encode it.

        Returns True when a frame was written (``phase`` is for recorders; unused here).
        """
        dt = 0.0 if self._last_t is None else max(0.0, t - self._last_t)
        self._last_t = t
        self.camera.follow(focus_world, dt)
        if not self.due(t):
            return False
        caption, status = text_lines(caption), text_lines(status)
        overview = self.camera.render(base_yaw, self.writer.width, self.writer.height)
        frame = compose_frame(overview, self._head, caption, status, self.config.inset_width)
        self.writer.write(frame)
        return True

    def close(self) -> Path | None:
        """Finish the mp4; returns its path (None when no frame was written)."""
        return self.writer.close()


def text_lines(lines: Text) -> list[str]:
    """Caption or status lines, given as lines or as a function that makes them."""
    return list(lines() if callable(lines) else lines)
