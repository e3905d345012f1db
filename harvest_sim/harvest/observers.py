"""Observers of the harvest's tick: the task-target time series, the video, and the plots.

Each observer is called as ``observer(skills, ctx)`` after every tick; none of them changes what
the robot does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from control.spatial import matrices_to_quats, quat_errors
from harvest_sim.harvest.controller import SIDES

_XYZ, _XYZW, _ON = ("x", "y", "z"), ("x", "y", "z", "w"), ("on",)   # column names


class TargetSeries:
    """Records each active tool's desired and measured pose and their errors.

    The errors are NaN while no Cartesian target is active (joint-space moves), so the plots show
    tracking errors only where a tool pose is commanded. A tick stores the two 4x4 poses as they
    are; the quaternions and errors are computed for the whole run when the recorder writes
    (:meth:`convert`, the same numbers as per tick, bit for bit)."""

    #: the raw columns of one 4x4 pose (row-major)
    _POSE_COLUMNS = tuple(f"m{i}{j}" for i in range(4) for j in range(4))

    def __init__(self, recorder, sides) -> None:
        self.rec, self.sides = recorder, tuple(sides)
        self._raw = {side: (f"_tcp_{side}_target_pose", f"_tcp_{side}_pose") for side in self.sides}
        self._cartesian_key = "_tcp_cartesian"
        recorder.derive(self.convert)

    def __call__(self, skills, ctx) -> None:
        rec, u = self.rec, skills.u
        series, columns = rec.series, self._POSE_COLUMNS
        for side in self.sides:
            k_target, k_pose = self._raw[side]
            series(k_target, columns, u.poses[side])
            series(k_pose, columns, skills.tool_pose(side))
        cartesian = u.joint_target is None
        series(self._cartesian_key, _ON, (1.0 if cartesian else 0.0,))
        series("coordinated", _ON, (1.0 if u.coordinated and cartesian else 0.0,))

    def convert(self, arrays: dict[str, np.ndarray]) -> None:
        """Replace the raw poses in ``arrays`` by the series of each side: ``tcp_<side>_``
        ``desired_position``, ``desired_quaternion``, ``position`` [m, world frame],
        ``position_error`` [m] and ``orientation_error`` [-] (quaternion error, math.md §B.3)."""
        if self._cartesian_key not in arrays:
            return
        cartesian = arrays.pop(self._cartesian_key)[:, 0] == 1.0
        arrays.pop(f"{self._cartesian_key}_names")
        for side in self.sides:
            k_target, k_pose = self._raw[side]
            target = arrays.pop(k_target).reshape(-1, 4, 4)
            pose = arrays.pop(k_pose).reshape(-1, 4, 4)
            arrays.pop(f"{k_target}_names")
            arrays.pop(f"{k_pose}_names")
            p_d, p_a = target[:, :3, 3].copy(), pose[:, :3, 3].copy()
            q_d = matrices_to_quats(target)
            error_p = np.full_like(p_d, np.nan)
            error_o = np.full_like(p_d, np.nan)
            error_p[cartesian] = p_d[cartesian] - p_a[cartesian]
            error_o[cartesian] = quat_errors(q_d[cartesian], matrices_to_quats(pose[cartesian]))
            for name, values, columns in (("desired_position", p_d, _XYZ),
                                          ("desired_quaternion", q_d, _XYZW),
                                          ("position", p_a, _XYZ),
                                          ("position_error", error_p, _XYZ),
                                          ("orientation_error", error_o, _XYZ)):
                arrays[f"tcp_{side}_{name}"] = values
                arrays[f"tcp_{side}_{name}_names"] = np.asarray(columns, dtype=str)


class SetActivity:
    """Records which set-based tasks of the CLIK controller were active at each tick (seed
    Fig. 11); ``write_plots`` draws them."""

    def __init__(self, recorder, controller) -> None:
        self.rec, self.ctl = recorder, controller

    def __call__(self, skills, ctx) -> None:
        self.rec.series("set_active", self.ctl.set_names, self.ctl.active_vector())


class VideoObserver:
    """Feeds the video of the run: harvest_sim.video.EpisodeVideo (frames rendered inline) or
    harvest_sim.replay.SceneRecorder (the world's state recorded at the video rate, rendered
    afterwards), both through ``tick(t, focus, base_yaw, caption, status)`` (caption and status
    as functions, called when a frame is due)."""

    def __init__(self, video, model, dual: bool, released) -> None:
        from harvest_sim.video import caption_lines, status_lines

        self.video, self.model, self.dual, self.released = video, model, dual, released
        self._yaw = model.q_index("base_yaw")
        self._caption_lines, self._status_lines = caption_lines, status_lines

    def __call__(self, skills, ctx) -> None:
        caption_lines, status_lines = self._caption_lines, self._status_lines
        coordinated = bool(skills.u.coordinated)
        phase, label, t = skills.phase, skills.label, ctx.t
        # the text is made only for the ticks that take a frame (one in three at 30 fps)
        self.video.tick(t, skills.tool_pose("right")[:3, 3], float(ctx.q[self._yaw]),
                        lambda: caption_lines(phase, label, self.released(), self.dual,
                                              coordinated),
                        lambda: status_lines(t, self.video.speedup), phase=phase)


def write_plots(run_dir: Path, arrays: dict, model, sides=SIDES) -> list[Path]:
    """The seed's Figs. 29–31 redrawn from the time series into ``run_dir/plots``."""
    from harvest_sim import plots

    t = arrays["t"]
    if t.size < 2:
        return []
    pdir = Path(run_dir) / "plots"
    out = [plots.component_panels(
        pdir / "desired_pose.png", t,
        [("right TCP desired position (Fig. 29a)", ["x", "y", "z"],
          arrays["tcp_right_desired_position"], "m"),
         ("right TCP desired quaternion (Fig. 29b)", ["x", "y", "z", "w"],
          arrays["tcp_right_desired_quaternion"], "-")],
        title="Harvest: desired right-tool pose", cols=2)]
    out.append(plots.component_panels(
        pdir / "pose_errors.png", t,
        [("position error (Fig. 29c)", ["x", "y", "z"], arrays["tcp_right_position_error"], "m"),
         ("orientation error (Fig. 29c)", ["x", "y", "z"],
          arrays["tcp_right_orientation_error"], "-")],
        title="Harvest: right-tool errors (gaps: joint-space moves, no Cartesian target)", cols=2))
    arm = model.groups["arm_right"]
    idx = [model.q_index(n) for n in arm]
    out.append(plots.joint_panels(
        pdir / "joints_right.png", t, arrays["q"][:, idx], arm, model.q_lower[idx],
        model.q_upper[idx], title="Right-arm joints (measured) and limits (Fig. 30)", unit="rad",
        reference=arrays["q_d"][:, idx]))
    out.append(plots.component_panels(
        pdir / "intermediate_error.png", t,
        [("q_d − q, joints 1–3 (Fig. 31a)", [n.split("_")[2] for n in arm[:3]],
          (arrays["q_d"] - arrays["q"])[:, idx[:3]], "rad"),
         ("q_d − q, joints 4–7 (Fig. 31b)", [n.split("_")[2] for n in arm[3:]],
          (arrays["q_d"] - arrays["q"])[:, idx[3:]], "rad")],
        title="Intermediate controller error (right arm)", cols=2))
    if "set_active" in arrays:
        out.append(plots.active_tasks(
            pdir / "set_based_active.png", t, arrays["set_active"] > 0.5,
            list(arrays["set_active_names"]),
            title="Set-Based CLIK: set-based tasks active over time (seed Fig. 11)"))
    return out
