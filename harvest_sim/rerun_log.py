"""A rerun recording (``.rrd``) of an episode that people can scrub: an observer of the loop.

Needs the optional extra: ``pip install -e ".[rerun]"`` (rerun-sdk). Open the file with
``rerun FILE.rrd`` (the viewer ships with the package).

Everything is on one timeline, ``sim_time`` (simulated seconds). Entities (world frame z up):

- ``world/tools/<side>/actual`` and ``.../target``: tool-centre points (Points3D) and their
  approach axes (Arrows3D, 5 cm along the TCP's z); ``plots/tool_error_m/<side>``: the distance
  between them [m];
- ``robot/q``: every joint position (Scalars, one series per joint); ``robot/phase``: the phase
  (TextLog, logged when it changes);
- ``world/head_camera``: the camera pose (Transform3D) and pinhole (K); under it ``rgb``
  (Image), ``depth`` (DepthImage, metres, 0 = missing), ``rgb/detections`` (Boxes2D of the
  detections' boxes) and ``rgb/cut_points`` (Points2D of their cut-point pixels);
- ``world/cut_points/detected``: the last view's detected cut points (Points3D, world);
  ``world/cut_points/estimated``: fused estimates when the episode reports them;
  ``world/cut_points/true``: the true cut points (read from the world by the recorder, an
  observer like the video; never fed back).

The hook points an episode calls: :meth:`RerunRecorder.on_tick`, :meth:`~RerunRecorder.on_view`,
:meth:`~RerunRecorder.on_estimates`, :meth:`~RerunRecorder.on_truth`, :meth:`~RerunRecorder.close`.
:func:`attach_to_episode` wires them into the current ``HarvestEpisode`` from outside.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from harvest_sim.exceptions import HarvestSimError

log = logging.getLogger(__name__)

INSTALL_HINT = 'pip install -e ".[rerun]"   (or: pip install rerun-sdk)'
TIMELINE = "sim_time"
#: Length of the drawn approach axis of a tool [m] (project's choice).
AXIS_LENGTH_M = 0.05
_ACTUAL_RGB, _TARGET_RGB = (40, 200, 255), (255, 140, 0)
_TRUE_RGB, _DETECTED_RGB, _ESTIMATED_RGB = (0, 220, 0), (255, 40, 40), (255, 0, 255)


class RerunUnavailable(HarvestSimError):
    """rerun-sdk is not installed (the message says how to install it)."""


def import_rerun() -> Any:
    """The ``rerun`` module, or :class:`RerunUnavailable` with the install command."""
    try:
        import rerun
    except ImportError as exc:
        raise RerunUnavailable(f"--rerun needs the optional extra rerun-sdk; install it with: "
                               f"{INSTALL_HINT}") from exc
    return rerun


class RerunRecorder:
    """Writes one ``.rrd`` file; call the ``on_*`` hooks from the loop, then :meth:`close`.

    Args:
        path: output ``.rrd`` file.
        recording_name: shown in the viewer (e.g. ``harvest_single_arm seed 0``).
        tick_every: log every k-th tick (1: every control tick).
    """

    def __init__(self, path: Path, recording_name: str = "harvest-sim",
                 tick_every: int = 1) -> None:
        rr = import_rerun()
        self.rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream("harvest-sim")
        self.rec.save(str(self.path))
        self.rec.send_recording_name(recording_name)
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.tick_every = max(int(tick_every), 1)
        self._ticks = 0
        self._phase: str | None = None
        self.closed = False

    def _time(self, t: float) -> None:
        self.rec.set_time(TIMELINE, duration=float(t))

    def on_tick(self, t: float, q: np.ndarray, q_names: Sequence[str] | None,
                tool_poses: Mapping[str, np.ndarray], targets: Mapping[str, np.ndarray],
                phase: str) -> None:
        """One control tick: joint positions, tool poses and targets (4x4, world), the phase."""
        rr = self.rr
        self._ticks += 1
        changed = phase != self._phase
        if not changed and (self._ticks - 1) % self.tick_every:
            return
        self._time(t)
        if changed:
            self.rec.log("robot/phase", rr.TextLog(str(phase)))
            self._phase = phase
        self.rec.log("robot/q", rr.Scalars(np.asarray(q, dtype=float)))
        for side, pose in tool_poses.items():
            self._tool(f"world/tools/{side}/actual", np.asarray(pose, float), _ACTUAL_RGB)
            target = targets.get(side)
            if target is not None:
                target = np.asarray(target, float)
                self._tool(f"world/tools/{side}/target", target, _TARGET_RGB)
                err = float(np.linalg.norm(target[:3, 3] - np.asarray(pose)[:3, 3]))
                self.rec.log(f"plots/tool_error_m/{side}", rr.Scalars([err]))

    def _tool(self, entity: str, pose: np.ndarray, colour: tuple[int, int, int]) -> None:
        rr = self.rr
        origin = pose[:3, 3]
        self.rec.log(entity, rr.Points3D([origin], colors=[colour], radii=[0.008]))
        self.rec.log(f"{entity}/approach", rr.Arrows3D(origins=[origin],
                                                        vectors=[AXIS_LENGTH_M * pose[:3, 2]],
                                                        colors=[colour]))

    def on_view(self, t: float, rgb: np.ndarray, depth: np.ndarray, detections: Sequence,
                k: np.ndarray | None = None, cam_to_world: np.ndarray | None = None) -> None:
        """One head-camera view: image, depth, the detections (boxes, pixels, 3D cut points)."""
        rr = self.rr
        self._time(t)
        cam = "world/head_camera"
        if cam_to_world is not None:
            pose = np.asarray(cam_to_world, float)
            self.rec.log(cam, rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
        h, w = np.asarray(rgb).shape[:2]
        if k is not None:
            self.rec.log(cam, rr.Pinhole(image_from_camera=np.asarray(k, float),
                                         width=w, height=h,
                                         camera_xyz=rr.ViewCoordinates.RDF))
        self.rec.log(f"{cam}/rgb", rr.Image(np.ascontiguousarray(rgb)))
        d = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0, posinf=0.0)
        self.rec.log(f"{cam}/depth", rr.DepthImage(d, meter=1.0))
        boxes = [list(det.bbox_px) for det in detections]
        pixels = [list(det.peduncle_px) for det in detections]
        labels = [f"{det.confidence:.2f}" for det in detections]
        self.rec.log(f"{cam}/rgb/detections",
                     rr.Boxes2D(array=np.asarray(boxes, float).reshape(-1, 4),
                                array_format=rr.Box2DFormat.XYXY, labels=labels))
        self.rec.log(f"{cam}/rgb/cut_points",
                     rr.Points2D(np.asarray(pixels, float).reshape(-1, 2), colors=_DETECTED_RGB,
                                 radii=3.0))
        world_points = np.asarray([det.peduncle_world for det in detections], float).reshape(-1, 3)
        self.rec.log("world/cut_points/detected",
                     rr.Points3D(world_points, colors=_DETECTED_RGB, radii=0.006, labels=labels))

    def on_estimates(self, t: float, points: np.ndarray,
                     labels: Sequence[str] | None = None) -> None:
        """Fused cut-point estimates (N, 3) [m], world frame."""
        self._time(t)
        self.rec.log("world/cut_points/estimated",
                     self.rr.Points3D(np.asarray(points, float).reshape(-1, 3),
                                      colors=_ESTIMATED_RGB, radii=0.008,
                                      labels=None if labels is None else list(labels)))

    def on_truth(self, t: float, cut_points: np.ndarray,
                 labels: Sequence[str] | None = None) -> None:
        """True cut points (N, 3) [m], world frame (scoring and display only)."""
        self._time(t)
        self.rec.log("world/cut_points/true",
                     self.rr.Points3D(np.asarray(cut_points, float).reshape(-1, 3),
                                      colors=_TRUE_RGB, radii=0.006,
                                      labels=None if labels is None else list(labels)))

    def close(self) -> Path:
        """Flush and close the file; returns its path. Safe to call twice."""
        if not self.closed:
            self.closed = True
            self.rec.flush()
            self.rec.disconnect()
        return self.path


def attach_to_episode(recorder: RerunRecorder, episode: Any) -> None:
    """Wire ``recorder`` into a :class:`harvest_sim.harvest.episode.HarvestEpisode` as an
    observer: every tick the measured tool poses, the controller's tool targets and the phase;
    every head view the frame, its detections and (world side, for the recording only) the true
    cut points at that moment; after the scan, the candidates' estimates."""
    model, world = episode.model, episode.world
    sides = episode.controller.active_sides

    def on_tick(skills: Any, ctx: Any) -> None:
        recorder.on_tick(ctx.t, ctx.q, model.q_names,
                         {s: skills.tool_pose(s) for s in sides},
                         {s: skills.u.poses[s] for s in sides}, skills.phase)

    episode.skills.observers.append(on_tick)

    def on_view(frame: Any, detections: list) -> None:
        recorder.on_view(frame.stamp, frame.rgb, frame.depth, detections,
                         frame.intrinsics.matrix, frame.cam_to_world)
        truths = world.ground_truth()
        recorder.on_truth(frame.stamp, np.array([t.cut_point for t in truths]),
                          [f"#{t.index}" for t in truths])

    episode.detector.add_observer(on_view)

    def on_scanned(candidates: list) -> None:
        if candidates:
            recorder.on_estimates(episode.t, np.array([c.estimate for c in candidates]),
                                  [f"candidate {c.index}" for c in candidates])

    episode.policy.scan_observers.append(on_scanned)


def read_recording(path: Path) -> dict[str, dict[str, Any]]:
    """Summary of an ``.rrd`` file: entity path -> {rows, timelines, columns} (for tests)."""
    import_rerun()
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, Any]] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        entry = out.setdefault(chunk.entity_path, {"rows": 0, "timelines": set(),
                                                   "columns": set(), "batches": []})
        entry["rows"] += chunk.num_rows
        entry["timelines"].update(chunk.timeline_names)
        batch = chunk.to_record_batch()
        entry["columns"].update(batch.schema.names)
        entry["batches"].append(batch)
    return out
