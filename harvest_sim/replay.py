"""The recording of a run's scene: the world's state at the video rate, to redraw any instant.

World side (it reads the truth: bunch poses). During an episode, :class:`SceneRecorder` is fed
every control tick (``tick``, like harvest_sim.video.EpisodeVideo) and at every head-camera view
(``on_view``); when a frame is due (the same clock as the inline video,
:class:`harvest_sim.video.FrameClock`) it stores the state, not pixels:

- the robot: every movable joint [m or rad] in ``joint_names`` order (base_x, base_y, base_yaw,
  torso, arms, head, fingers);
- every bunch: base pose in the world (position [m], quaternion [x, y, z, w]) and its state
  (0 hanging, 1 cut and free, 2 cut and held by a hand);
- the crate's pose (it moves only when it follows the base);
- the overview camera's focus point [m, world] (the follow filter's state), the caption and
  status lines, the phase, and which head view the inset shows;
- each head view: the state at its render and the detections' outlines
  (harvest_sim.video.detection_outlines: contours, label, peduncle pixel).

:meth:`SceneRecorder.write` saves ``replay.npz`` (schema ``harvest-sim/replay/1``, with the
resolved scenario and the seed, so the world can be rebuilt without the scenario file);
:class:`Replay` loads it and :func:`apply_state` sets a rebuilt world to one recorded instant.
Values are float64 so a rebuilt world renders the same pixels as the live one.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from harvest_sim.exceptions import HarvestSimError, ScenarioError
from harvest_sim.report import write_npz
from harvest_sim.video import FrameClock, Text, detection_outlines, follow_focus, text_lines

#: File name of the scene recording inside a run directory.
REPLAY_FILE = "replay.npz"
REPLAY_SCHEMA = "harvest-sim/replay/1"
#: Bunch states in ``bunch_state``.
HANGING, FREE, HELD = 0, 1, 2


def capture_state(world: Any, joint_names: Sequence[str]) -> dict[str, np.ndarray]:
    """The world's visible state now: ``q`` (n,), ``bunch_pose`` (B, 7: xyz + quaternion xyzw),
    ``bunch_state`` (B,) and ``box_pose`` (7,)."""
    import pybullet as p

    client = world.client
    q = np.asarray(world.robot.read_q(joint_names), dtype=float)
    poses = np.empty((len(world.bunches), 7))
    state = np.zeros(len(world.bunches), dtype=np.int8)
    held = set() if world.grasping is None else {int(i) for i in world.grasping.holding().values()}
    for i, bunch in enumerate(world.bunches):
        pos, quat = p.getBasePositionAndOrientation(bunch.body, physicsClientId=client)
        poses[i, :3], poses[i, 3:] = pos, quat
        state[i] = HANGING if bunch.on_vine else (HELD if i in held else FREE)
    pos, quat = p.getBasePositionAndOrientation(world.box.body, physicsClientId=client)
    return {"q": q, "bunch_pose": poses, "bunch_state": state,
            "box_pose": np.array([*pos, *quat], dtype=float)}


def apply_state(world: Any, joint_names: Sequence[str], q: np.ndarray, bunch_pose: np.ndarray,
                box_pose: np.ndarray | None = None) -> None:
    """Set a (rebuilt) world to a recorded instant: joints, bunch poses, the crate's pose."""
    import pybullet as p

    client = world.client
    world.robot.reset(dict(zip(joint_names, (float(v) for v in q))))
    for bunch, pose in zip(world.bunches, bunch_pose):
        p.resetBasePositionAndOrientation(bunch.body, pose[:3].tolist(), pose[3:].tolist(),
                                          physicsClientId=client)
    if box_pose is not None:
        p.resetBasePositionAndOrientation(world.box.body, box_pose[:3].tolist(),
                                          box_pose[3:].tolist(), physicsClientId=client)


class SceneRecorder:
    """Records the scene of an episode at the video rate (see the module docstring).

    Args:
        world: the episode's World.
        scenario: the resolved Scenario (stored, to rebuild the world).
        seed: the episode seed.
        control_dt: control period T [s].
        frames_every: 0 = one frame per ``1/fps`` of simulated time; K > 0 = every K ticks.
    """

    def __init__(self, world: Any, scenario: Any, seed: int, control_dt: float,
                 frames_every: int = 0) -> None:
        self.world, self.seed = world, int(seed)
        self.config = scenario.harvest.video
        self.scenario_json = json.dumps(scenario.model_dump(mode="json", by_alias=True))
        self.scenario_name = scenario.name
        self.clock = FrameClock(self.config.fps, control_dt, frames_every)
        self.joint_names = list(world.robot.movable_joints)
        self._focus: np.ndarray | None = None
        self._last_t: float | None = None
        self._frames: list[dict[str, Any]] = []
        self._views: list[dict[str, Any]] = []

    @property
    def speedup(self) -> float:
        """Playback speed relative to simulated time [-]."""
        return self.clock.speedup

    @property
    def frames(self) -> int:
        """Frames recorded so far."""
        return len(self._frames)

    def tick(self, t: float, focus_world: Sequence[float], base_yaw: float = 0.0,
             caption: Text = (), status: Text = (), phase: str = "") -> bool:
        """Advance the overview focus filter; when a frame is due, record the state.

        ``focus_world``: the point the overview camera follows (the active tool) [m];
        ``base_yaw`` [rad] is recorded through the joints. Returns True when a frame was taken.
        """
        dt = 0.0 if self._last_t is None else max(0.0, t - self._last_t)
        self._last_t = t
        self._focus = follow_focus(self._focus, focus_world, dt, self.config.follow_gain)
        if not self.clock.due(t):
            return False
        caption, status = text_lines(caption), text_lines(status)
        state = capture_state(self.world, self.joint_names)
        state.update(t=float(t), focus=self._focus.copy(), caption=list(caption),
                     status=list(status), phase=str(phase), view=len(self._views) - 1)
        self._frames.append(state)
        return True

    def on_view(self, rgb: np.ndarray, detections: Iterable[Any] = ()) -> None:
        """A head-camera view was rendered now: record the state it was rendered in and the
        outlines of its detections (the video's inset)."""
        state = capture_state(self.world, self.joint_names)
        state["outlines"] = detection_outlines(detections)
        state["t"] = float(self._last_t or 0.0)
        self._views.append(state)

    # ---- output -------------------------------------------------------------------------------
    def arrays(self) -> dict[str, np.ndarray]:
        """Everything recorded as named arrays (the keys of ``replay.npz``, docs/CONTRACTS.md)."""
        n, nb = len(self._frames), len(self.world.bunches)
        nq = len(self.joint_names)

        def stack(rows: list[dict], key: str, shape: tuple, dtype: Any = float) -> np.ndarray:
            return np.asarray([r[key] for r in rows], dtype=dtype).reshape((len(rows), *shape))

        frames, views = self._frames, self._views
        lines = max([len(r["caption"]) for r in frames] + [0])
        status = max([len(r["status"]) for r in frames] + [0])
        out: dict[str, np.ndarray] = {
            "schema": np.asarray(REPLAY_SCHEMA), "scenario_json": np.asarray(self.scenario_json),
            "scenario_name": np.asarray(self.scenario_name), "seed": np.asarray(self.seed),
            "fps": np.asarray(self.config.fps), "speedup": np.asarray(self.speedup),
            "joint_names": np.asarray(self.joint_names, dtype=str),
            "t": stack(frames, "t", ()), "q": stack(frames, "q", (nq,)),
            "bunch_pose": stack(frames, "bunch_pose", (nb, 7)),
            "bunch_state": stack(frames, "bunch_state", (nb,), np.int8),
            "box_pose": stack(frames, "box_pose", (7,)), "focus": stack(frames, "focus", (3,)),
            "view": stack(frames, "view", (), np.int32),
            "phase": np.asarray([r["phase"] for r in frames], dtype=str),
            "caption": np.asarray([r["caption"] + [""] * (lines - len(r["caption"]))
                                   for r in frames], dtype=str).reshape(n, lines),
            "status": np.asarray([r["status"] + [""] * (status - len(r["status"]))
                                  for r in frames], dtype=str).reshape(n, status),
            "view_t": stack(views, "t", ()), "view_q": stack(views, "q", (nq,)),
            "view_bunch_pose": stack(views, "bunch_pose", (nb, 7)),
            "view_box_pose": stack(views, "box_pose", (7,)),
        }
        out.update(_pack_outlines([v["outlines"] for v in views]))
        return out

    def write(self, run_dir: Path) -> Path:
        """Write ``run_dir/replay.npz`` atomically; returns its path."""
        path = Path(run_dir) / REPLAY_FILE
        write_npz(path, self.arrays())
        return path


def _pack_outlines(per_view: list[list[dict]]) -> dict[str, np.ndarray]:
    """Detections' outlines of every view as flat arrays: one row per detection
    (``det_view``, ``det_label``, ``det_label_xy``, ``det_peduncle_px`` (-1 = none),
    ``det_mask_shape``), one row per contour (``contour_det``) and its points
    (``contour_points`` (P, 2) int32, ``contour_start`` (C + 1,) offsets)."""
    det_view, labels, label_xy, ped, shapes = [], [], [], [], []
    contour_det, points, starts = [], [], [0]
    for v, outlines in enumerate(per_view):
        for item in outlines:
            d = len(det_view)
            det_view.append(v)
            labels.append(item["label"])
            label_xy.append(item["label_xy"] if item["label_xy"] is not None else (-1, -1))
            ped.append(item["peduncle_px"] if item["peduncle_px"] is not None else (-1, -1))
            shapes.append(item.get("mask_shape") or (-1, -1))
            for c in item["contours"]:
                pts = np.asarray(c, np.int32).reshape(-1, 2)
                contour_det.append(d)
                points.append(pts)
                starts.append(starts[-1] + len(pts))
    return {"det_view": np.asarray(det_view, np.int32),
            "det_label": np.asarray(labels, dtype=str),
            "det_label_xy": np.asarray(label_xy, np.int32).reshape(-1, 2),
            "det_peduncle_px": np.asarray(ped, np.int32).reshape(-1, 2),
            "det_mask_shape": np.asarray(shapes, np.int32).reshape(-1, 2),
            "contour_det": np.asarray(contour_det, np.int32),
            "contour_points": (np.concatenate(points) if points
                               else np.zeros((0, 2), np.int32)).astype(np.int32),
            "contour_start": np.asarray(starts, np.int64)}


class Replay:
    """A loaded ``replay.npz`` (see :class:`SceneRecorder`); ``len()`` is its frame count."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise ScenarioError(f"{self.path}: no scene recording; allowed: a run directory "
                                f"written by `harvest-sim run` (it holds {REPLAY_FILE})")
        try:
            with np.load(self.path, allow_pickle=False) as data:
                self.data = {k: data[k] for k in data.files}
        except (OSError, ValueError) as exc:
            raise ScenarioError(f"{self.path}: not a readable scene recording ({exc})") from exc
        schema = str(self.data.get("schema", ""))
        if schema != REPLAY_SCHEMA:
            raise ScenarioError(f"{self.path}: schema {schema!r}; allowed: {REPLAY_SCHEMA}")
        self.joint_names = [str(n) for n in self.data["joint_names"]]
        self.seed = int(self.data["seed"])
        self.fps = float(self.data["fps"])
        self.speedup = float(self.data["speedup"])

    def __len__(self) -> int:
        return int(self.data["t"].shape[0])

    def scenario(self) -> Any:
        """The run's resolved Scenario, validated again."""
        from pydantic import ValidationError

        from harvest_sim.scenario import Scenario, format_validation_error

        try:
            return Scenario.model_validate(json.loads(str(self.data["scenario_json"])))
        except ValidationError as exc:
            raise ScenarioError(format_validation_error(self.path, exc)) from exc

    def frame(self, i: int) -> dict[str, Any]:
        """Recorded frame ``i``: ``t`` [s], ``q``, ``bunch_pose``, ``box_pose``, ``focus`` [m],
        ``caption``, ``status`` (lists of str), ``phase``, ``view`` (-1: no view yet)."""
        d = self.data
        return {"t": float(d["t"][i]), "q": d["q"][i], "bunch_pose": d["bunch_pose"][i],
                "box_pose": d["box_pose"][i], "focus": d["focus"][i],
                "caption": [s for s in map(str, d["caption"][i]) if s],
                "status": [s for s in map(str, d["status"][i]) if s],
                "phase": str(d["phase"][i]), "view": int(d["view"][i])}

    def view(self, v: int) -> dict[str, Any]:
        """Head view ``v``: the state it was rendered in and its detections' outlines."""
        d = self.data
        outlines = []
        for k in np.flatnonzero(d["det_view"] == v):
            contours = [d["contour_points"][d["contour_start"][c]:d["contour_start"][c + 1]]
                        .reshape(-1, 1, 2) for c in np.flatnonzero(d["contour_det"] == k)]
            xy, px, shape = d["det_label_xy"][k], d["det_peduncle_px"][k], d["det_mask_shape"][k]
            outlines.append({"contours": contours, "label": str(d["det_label"][k]),
                             "label_xy": None if xy[0] < 0 else (int(xy[0]), int(xy[1])),
                             "peduncle_px": None if px[0] < 0 else (int(px[0]), int(px[1])),
                             "mask_shape": None if shape[0] < 0 else tuple(int(s) for s in shape)})
        return {"t": float(d["view_t"][v]), "q": d["view_q"][v],
                "bunch_pose": d["view_bunch_pose"][v], "box_pose": d["view_box_pose"][v],
                "outlines": outlines}

    def frame_indices(self, fps: float | None = None) -> list[int]:
        """Recorded frames of a video at ``fps`` [1/s] that plays at the recording's speed:
        output frame k shows recorded frame floor(k · recorded fps / fps) (held or skipped)."""
        n = len(self)
        if fps is None or math.isclose(fps, self.fps):
            return list(range(n))
        if not fps > 0:
            raise HarvestSimError(f"fps {fps!r}; allowed: > 0")
        count = int(math.floor((n - 1) * fps / self.fps)) + 1 if n else 0
        return [min(n - 1, int(math.floor(k * self.fps / fps + 1e-9))) for k in range(count)]
