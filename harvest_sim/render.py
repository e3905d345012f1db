"""Render a run's video from its scene recording, in parallel: ``harvest-sim render``.

Each worker process rebuilds the world from the recording's scenario and seed (the same build as
the episode's, so the same bodies and colours), and for each frame of its share sets the recorded
state (harvest_sim.replay.apply_state) and renders it: the overview camera (the one of the inline
video, following the recorded focus), the head camera, an orbit round the focus, or a named view
of the scenario (``harvest.video.views``). The head-camera inset is the head view of that
instant rendered again from its recorded state, with its recorded detections drawn. Frames come
back in chunks of :data:`CHUNK_FRAMES` and the parent encodes them in order into one MP4
(harvest_sim.video.VideoWriter, written as a partial file and renamed at the end; an interrupted
render deletes it).

Workers: a local pool of spawned processes that end with their parent
(harvest_sim.sweep.end_with_parent), or a Dask cluster (``--scheduler``; its workers must see
the run directory). ``workers=0`` renders in this process.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import math
import multiprocessing
import os
import sys
import time
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from harvest_sim.exceptions import ScenarioError
from harvest_sim.replay import REPLAY_FILE, Replay, apply_state

log = logging.getLogger(__name__)

#: Cameras every run has; a scenario adds its named views (``harvest.video.views``).
CAMERAS = ("overview", "head", "orbit")
#: Frames per task sent to a worker (project's choice: half a second of video, so a 2-worker
#: render keeps both busy and the parent holds at most 4 chunks, ~1.5 MB per 960×540 frame).
CHUNK_FRAMES = 15
#: Chunks in flight per worker (the rest wait: memory stays bounded).
CHUNKS_AHEAD = 2
#: Orbit camera: turn rate [deg per second of video] and distance factor over the overview's.
ORBIT_DEG_PER_S = 12.0
ORBIT_DISTANCE_FACTOR = 1.3
#: Frame-size limits of ``--size`` [px] (those of harvest.video.width/height).
SIZE_LIMITS = ((160, 3840), (120, 2160))


@dataclass(frozen=True)
class RenderSpec:
    """What to render: the recording, the camera, the output size [px] (None: the camera's)."""

    replay: str
    camera: str = "overview"
    size: tuple[int, int] | None = None
    fast: bool = True   # harvest_sim.fast_render for overview frames (faster; round-off)


@dataclass
class RenderResult:
    """A finished render: the mp4, its frame count, fps [1/s], wall time [s], workers used and
    the workers' mean render time per frame [s] (world state, render, composition)."""

    path: Path
    frames: int
    fps: float
    wall_time_s: float
    workers: int
    frame_time_s: float


def parse_size(text: str | None) -> tuple[int, int] | None:
    """``WxH`` (e.g. ``960x540``) as (width, height) [px] within :data:`SIZE_LIMITS`."""
    if text is None:
        return None
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise ScenarioError(f"--size {text!r}: allowed: WIDTHxHEIGHT in pixels, e.g. 960x540") \
            from None
    (w0, w1), (h0, h1) = SIZE_LIMITS
    if not (w0 <= w <= w1 and h0 <= h <= h1):
        raise ScenarioError(f"--size {text}: allowed: width {w0}–{w1}, height {h0}–{h1} px")
    return w, h


def camera_names(scenario: Any) -> list[str]:
    """The cameras a run of ``scenario`` can be rendered from."""
    views = getattr(scenario.harvest.video, "views", None) or {}
    return [*CAMERAS, *views]


class FrameRenderer:
    """A rebuilt world that renders recorded frames (one per process; see the module)."""

    def __init__(self, spec: RenderSpec) -> None:
        import pybullet as p

        from harvest_sim.video import OverviewCamera, _even_size
        from harvest_sim.world import World

        self.spec = spec
        self.replay = Replay(spec.replay)
        scenario = self.replay.scenario()
        if spec.camera not in camera_names(scenario):
            raise ScenarioError(f"--camera {spec.camera!r}: allowed: "
                                f"{', '.join(camera_names(scenario))}")
        self.cfg = scenario.harvest.video
        self.client = p.connect(p.DIRECT)
        try:
            self.world = World.build(self.client, scenario.world, scenario.camera,
                                     seed=self.replay.seed, robot=scenario.robot,
                                     finger_force_n=scenario.harvest.gripper.force_n)
        except BaseException:
            p.disconnect(self.client)
            raise
        self.overview = OverviewCamera(self.client, self.cfg)
        self.accelerator = None
        if spec.fast:
            from harvest_sim.fast_render import OverviewAccelerator

            self.accelerator = self.overview.accelerator = OverviewAccelerator(self.world)
        default = ((scenario.camera.width, scenario.camera.height) if spec.camera == "head"
                   else (self.cfg.width, self.cfg.height))
        self.size = _even_size(*(spec.size or default))
        self._yaw = self.replay.joint_names.index("base_yaw")
        self._inset: tuple[int, np.ndarray | None] = (-2, None)

    def inset(self, v: int) -> np.ndarray | None:
        """The head view ``v`` rendered from its recorded state with its detections (cached)."""
        from harvest_sim.video import draw_outlines

        if v < 0:
            return None
        if self._inset[0] != v:
            view = self.replay.view(v)
            apply_state(self.world, self.replay.joint_names, view["q"], view["bunch_pose"],
                        view["box_pose"])
            rgb = self._head_image()
            self._inset = (v, draw_outlines(rgb, view["outlines"]))
        return self._inset[1]

    def render(self, i: int, k: int | None = None) -> np.ndarray:
        """Output frame ``k`` (default ``i``) showing recorded frame ``i``: (H, W, 3) uint8."""
        from harvest_sim.video import compose_frame

        f = self.replay.frame(i)
        camera = self.spec.camera
        inset = self.inset(f["view"]) if camera != "head" else None
        apply_state(self.world, self.replay.joint_names, f["q"], f["bunch_pose"], f["box_pose"])
        w, h = self.size
        yaw = float(f["q"][self._yaw])
        if camera == "overview":
            image = self.overview.render_at(f["focus"], yaw, w, h)
        elif camera == "orbit":
            playback = (i if k is None else k) / self.replay.fps
            image = self.overview.render_at(f["focus"], yaw, w, h, ORBIT_DEG_PER_S * playback,
                                            ORBIT_DISTANCE_FACTOR * self.cfg.distance_m)
        elif camera == "head":
            image = self._head_image()
            if image.shape[:2] != (h, w):
                image = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
        else:
            image = self._named_view(camera, f, yaw, w, h)
        return compose_frame(image, inset, f["caption"], f["status"], self.cfg.inset_width)

    def overview_image(self, i: int) -> np.ndarray:
        """Recorded frame ``i`` from the overview camera alone (no inset, no text)."""
        f = self.replay.frame(i)
        apply_state(self.world, self.replay.joint_names, f["q"], f["bunch_pose"], f["box_pose"])
        return self.overview.render_at(f["focus"], float(f["q"][self._yaw]), *self.size)

    def _head_image(self) -> np.ndarray:
        """The head camera's RGB now, rendered from the world's own bodies."""
        with self.accelerator.head_mode() if self.accelerator else contextlib.nullcontext():
            return self.world.camera.render(noise=False).rgb

    def _named_view(self, name: str, f: dict, yaw: float, w: int, h: int) -> np.ndarray:
        view = self.cfg.views[name]
        focus = f["focus"] if view.target_m is None else np.asarray(view.target_m, float)
        heading = yaw if view.relative_to_robot else math.radians(90.0)
        return self.overview.render_at(focus, heading, w, h, view.yaw_deg - self.cfg.yaw_deg,
                                       view.distance_m, pitch_deg=view.pitch_deg)

    def close(self) -> None:
        import pybullet as p

        if self.accelerator is not None:
            self.accelerator.close()
        with contextlib.suppress(Exception):
            p.disconnect(self.client)


_RENDERERS: dict[RenderSpec, FrameRenderer] = {}

#: The harvest's key instants in a snapshot strip (seed Figs. 24-25, 28): (phase, where in the
#: phase's first stretch after the first grasp begins: 0 its start, 1 its end, 0.5 the middle,
#: caption). The scan comes before the grasp; the rest follow it.
STRIP_INSTANTS: tuple[tuple[str, float, str], ...] = (
    ("look", 0.5, "scan: the head camera looks along the vine"),
    ("pre_grasp", 1.0, "pre-grasp: in front of the estimated cut point"),
    ("grasp", 1.0, "grasp: the fingers round the peduncle"),
    ("cut", 1.0, "cut: the blade across the stem"),
    ("transport", 0.5, "transport: the bunch towards the crate"),
    ("pre_release", 1.0, "pre-release: above the crate"),
    ("release", 1.0, "release: the fingers open"),
)
#: One frame of a snapshot strip [px] (project's choice: seven fit a 2,400 px wide image).
STRIP_FRAME_PX = (320, 240)


def strip_frames(phases: Sequence[str]) -> list[tuple[int, str]]:
    """(recorded frame, caption) of each :data:`STRIP_INSTANTS` entry found in a recording whose
    frame k was taken in phase ``phases[k]``: the first harvest (the first ``grasp`` stretch and
    the stretches of the other phases next after it; the scan before it). Phases not found are
    left out."""
    runs: list[tuple[str, int, int]] = []  # (phase, first frame, last frame)
    for k, phase in enumerate(phases):
        if runs and runs[-1][0] == phase:
            runs[-1] = (phase, runs[-1][1], k)
        else:
            runs.append((phase, k, k))
    first_grasp = next((i for i, r in enumerate(runs) if r[0] == "grasp"), None)
    if first_grasp is None:
        return []
    out = []
    for phase, where, caption in STRIP_INSTANTS:
        if phase in ("look", "pre_grasp"):  # the last stretch before the grasp
            found = [r for r in runs[:first_grasp] if r[0] == phase][-1:]
        else:
            found = [r for r in runs[first_grasp:] if r[0] == phase][:1]
        if found:
            _, a, b = found[0]
            out.append((int(round(a + where * (b - a))), caption))
    return out


def write_snapshot_strip(run_dir: str | Path, out: str | Path | None = None,
                         frame_px: tuple[int, int] = STRIP_FRAME_PX) -> Path | None:
    """``run_dir/plots/snapshots.png``: the first harvest of a run at its key instants
    (:data:`STRIP_INSTANTS`), rendered from its recording with the overview camera (seed Figs.
    24-25, 28). Returns the path, or None when the run has no grasp to show."""
    from harvest_sim.snapshots import compose_strip, write_png

    run_dir = Path(run_dir)
    replay = Replay(run_dir / REPLAY_FILE)
    picks = strip_frames([str(x) for x in replay.data["phase"]])
    if not picks:
        log.info("%s: no grasp in the recording, no snapshot strip", run_dir)
        return None
    renderer = FrameRenderer(RenderSpec(str((run_dir / REPLAY_FILE).resolve()), "overview",
                                        tuple(frame_px)))
    try:
        images = [renderer.overview_image(i) for i, _ in picks]
    finally:
        renderer.close()
    scenario = replay.scenario()
    captions = [f"{caption} (t = {replay.frame(i)['t']:.1f} s)" for i, caption in picks]
    strip = compose_strip(images, captions, f"{scenario.name}, seed {replay.seed}: the first "
                                            "harvest")
    return write_png(Path(out) if out is not None else run_dir / "plots" / "snapshots.png", strip)


def render_chunk(spec: RenderSpec, frames: list[tuple[int, int]]) -> tuple[list[np.ndarray],
                                                                             float]:
    """Render ``frames`` ((output index, recorded index) pairs) in this process with its cached
    :class:`FrameRenderer`; returns (frames, render time [s]). The task of every worker."""
    renderer = _RENDERERS.get(spec)
    if renderer is None:
        for old in _RENDERERS.values():  # one world per process
            old.close()
        _RENDERERS.clear()
        renderer = _RENDERERS[spec] = FrameRenderer(spec)
    t0 = time.perf_counter()
    out = [renderer.render(i, k) for k, i in frames]
    return out, time.perf_counter() - t0


def _init_worker(parent_pid: int) -> None:
    from harvest_sim.sweep import end_with_parent, limit_worker_threads

    end_with_parent(parent_pid)
    limit_worker_threads()


def _chunks(indices: list[int], size: int) -> list[list[tuple[int, int]]]:
    pairs = list(enumerate(indices))
    return [pairs[a:a + size] for a in range(0, len(pairs), size)]


def _run_inline(spec: RenderSpec, chunks: list) -> Iterator[tuple[list, float]]:
    try:
        for chunk in chunks:
            yield render_chunk(spec, chunk)
    finally:
        renderer = _RENDERERS.pop(spec, None)
        if renderer is not None:
            renderer.close()


def _run_pool(spec: RenderSpec, chunks: list, workers: int) -> Iterator[tuple[list, float]]:
    from harvest_sim.sweep import _kill_pool, _thread_env

    with _thread_env():  # the children start on the first submits and read it then
        pool = cf.ProcessPoolExecutor(max_workers=workers,
                                      mp_context=multiprocessing.get_context("spawn"),
                                      initializer=_init_worker, initargs=(os.getpid(),))
        try:
            yield from _ordered(lambda c: pool.submit(render_chunk, spec, c), chunks, workers)
        except BaseException:
            _kill_pool(pool)
            raise
        pool.shutdown(wait=True)


def _run_dask(spec: RenderSpec, chunks: list, address: str) -> Iterator[tuple[list, float]]:
    from harvest_sim.sweep import _dask_client, check_scheduler_address

    client, _ = _dask_client(check_scheduler_address(address))
    try:
        workers = max(1, len(client.scheduler_info().get("workers", {})))
        yield from _ordered(lambda c: client.submit(render_chunk, spec, c, pure=False), chunks,
                            workers)
    finally:
        client.close()


def _ordered(submit: Any, chunks: list, workers: int) -> Iterator[tuple[list, float]]:
    """Submit chunks with at most ``CHUNKS_AHEAD × workers`` in flight; yield them in order."""
    todo, pending = deque(chunks), deque()
    while todo or pending:
        while todo and len(pending) < CHUNKS_AHEAD * workers:
            pending.append(submit(todo.popleft()))
        yield pending.popleft().result()


def render_video(run_dir: str | Path, out: str | Path | None = None, camera: str = "overview",
                 fps: float | None = None, size: tuple[int, int] | None = None,
                 workers: int = 2, scheduler: str | None = None,
                 progress: bool = False, fast: bool = True) -> RenderResult:
    """Render ``run_dir``'s recording into ``out`` (default ``run_dir/video.mp4`` for the
    overview camera, ``run_dir/video_<camera>.mp4`` otherwise).

    ``fps`` [1/s]: frames per second of the file (default: the recording's); the video plays at
    the recording's speed, recorded frames are held or skipped. ``workers``: local processes
    (0: this process); ``scheduler``: a Dask scheduler address instead; ``fast``: overview
    frames through harvest_sim.fast_render (faster; the vine's pixels move by round-off, see
    there). Raises ScenarioError for bad input; an interrupted render (KeyboardInterrupt)
    leaves no partial file. The workers are spawned: a script that calls this with
    ``workers > 0`` needs the ``if __name__ == "__main__":`` guard (multiprocessing's rule for
    the spawn start method).
    """
    from harvest_sim.video import VideoWriter, _even_size

    run_dir = Path(run_dir)
    replay = Replay(run_dir / REPLAY_FILE)
    scenario = replay.scenario()
    names = camera_names(scenario)
    if camera not in names:
        raise ScenarioError(f"--camera {camera!r}: allowed: {', '.join(names)}")
    if fps is not None and not (math.isfinite(fps) and 0 < fps <= 120):
        raise ScenarioError(f"--fps {fps}: allowed: 0 < fps <= 120")
    if workers < 0:
        raise ScenarioError(f"--workers {workers}: allowed: an integer >= 0")
    indices = replay.frame_indices(fps)
    if not indices:
        raise ScenarioError(f"{run_dir}: the recording has no frames; allowed: a run that "
                            "simulated at least one video frame")
    out = Path(out) if out is not None else run_dir / (
        "video.mp4" if camera == "overview" else f"video_{camera}.mp4")
    spec = RenderSpec(str((run_dir / REPLAY_FILE).resolve()), camera, size, fast)
    cfg = scenario.harvest.video
    default = ((scenario.camera.width, scenario.camera.height) if camera == "head"
               else (cfg.width, cfg.height))
    w, h = _even_size(*(size or default))
    fps_out = float(fps or replay.fps)
    chunks = _chunks(indices, CHUNK_FRAMES)
    n_workers = 0 if scheduler else max(0, min(int(workers), len(chunks)))
    t0 = time.perf_counter()
    writer = VideoWriter(out, w, h, fps_out, cfg.quality)
    bar = _bar(len(indices), progress, camera)
    busy = 0.0
    try:
        stream = (_run_dask(spec, chunks, scheduler) if scheduler else
                  _run_pool(spec, chunks, n_workers) if n_workers > 0 else
                  _run_inline(spec, chunks))
        for frames, seconds in stream:
            busy += seconds
            for frame in frames:
                writer.write(frame)
            if bar is not None:
                bar.update(len(frames))
    except BaseException:
        writer.abort()
        raise
    finally:
        if bar is not None:
            bar.close()
    path = writer.close()
    wall = time.perf_counter() - t0
    log.info("rendered %d frames (%s) in %.1f s with %s", len(indices), camera, wall,
             scheduler or f"{n_workers} worker(s)")
    return RenderResult(path=path, frames=len(indices), fps=fps_out, wall_time_s=wall,
                        workers=n_workers, frame_time_s=busy / len(indices))


def _bar(total: int, enabled: bool, camera: str) -> Any:
    if not enabled or sys.stderr is None:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=f"render {camera}", unit="frame", file=sys.stderr,
                dynamic_ncols=True)
