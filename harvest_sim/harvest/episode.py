"""One harvesting episode, assembled: world, robot, controller, skills, policy, evaluator.

The robot side (controller, planning, skills, policy) gets a :class:`~harvest_sim.sim.robot_io.
RobotIO` and the robot's own calibration (its kinematic model and profile, where its crate sits);
the world side (the world, the grasp physics, the evaluator) holds the truth. :meth:`run` lets
the policy harvest, waits for released bunches to settle, then scores.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from control.kinematics import RobotModel
from harvest_sim.detectors import build_detector
from harvest_sim.exceptions import HarvestSimError, ScenarioError
from harvest_sim.harvest.clik_controller import build_harvest_controller
from harvest_sim.harvest.evaluation import Evaluator, safety_summary
from harvest_sim.harvest.observers import SetActivity, TargetSeries, VideoObserver, write_plots
from harvest_sim.harvest.planning import HarvestPlanning
from harvest_sim.harvest.policy import HarvestPolicy, crate_target
from harvest_sim.harvest.skills import Skills
from harvest_sim.planner import ArmReach, HarvestPlanner
from harvest_sim.robot_profile import RobotProfile
from harvest_sim.scenario import Scenario
from harvest_sim.sim.robot_io import RobotIO
from harvest_sim.sim.runner import ControlStep, Runner, SafetySpec, WallSpec
from harvest_sim.sim.runner import PairSpec as _PairSpec

log = logging.getLogger(__name__)


#: Views whose camera pose differs from a render's by less than this are that render [-].
_POSE_TOL = 1e-9


def light_level(lighting) -> float:
    """One number for a light setting: ``ambient + diffuse * max(0, sin(sun elevation))``, the
    shade of a horizontal, upward-facing surface in PyBullet's light model [-] (project's
    choice of a scalar; 0 is black)."""
    return float(lighting.ambient + lighting.diffuse * max(0.0, float(lighting.direction[2])))


class ViewVisibility:
    """World side: per bunch, how visible it was in the head views the robot took.

    Attached as a view observer of the detector; per view it finds the camera's render of that
    pose (its segmentation) and applies ``perceive``'s visibility rule
    (:func:`harvest_sim.world.ground_truth.view_truth`) to every bunch. Rows for the report:
    ``occluded_fraction`` (the smallest over the views whose image holds part of the bunch's
    silhouette; None when none did), ``views_visible`` (views in which the rule calls it
    visible), ``views_in_image``. Scored afterwards; nothing flows back into a decision.
    """

    def __init__(self, world) -> None:
        self.world = world
        self.views = 0
        self.unmatched_views = 0
        self.luminance: list[float] = []
        self.best: dict[int, float] = {}
        self.visible: dict[int, int] = {}
        self.in_image: dict[int, int] = {}

    def __call__(self, frame, detections) -> None:
        from harvest_sim.world.ground_truth import view_truth

        self.views += 1
        rendered = next((r for r in reversed(self.world.camera.recent_frames)
                         if r.rgb.shape == frame.rgb.shape and np.allclose(
                             r.cam_to_world, frame.cam_to_world, atol=_POSE_TOL, rtol=0.0)),
                        None)
        if rendered is None:
            self.unmatched_views += 1
            return
        rgb = np.asarray(rendered.rgb, float)
        self.luminance.append(float(np.mean(rgb @ np.array([0.299, 0.587, 0.114]))))
        k = frame.intrinsics.matrix
        pose = np.asarray(frame.cam_to_world, float)
        for truth in self.world.ground_truth():
            view = view_truth(truth, rendered.seg_body, rendered.depth_clean, k, pose,
                              rendered.seg_link)
            i = int(truth.index)
            if view.silhouette_pixels > 0:
                self.in_image[i] = self.in_image.get(i, 0) + 1
                self.best[i] = min(self.best.get(i, 1.0), view.occluded_fraction)
            if view.visible:
                self.visible[i] = self.visible.get(i, 0) + 1

    def of_bunch(self, index: int) -> dict:
        """The bunch's visibility columns of the report."""
        return {"occluded_fraction": self.best.get(int(index)),
                "views_visible": self.visible.get(int(index), 0),
                "views_in_image": self.in_image.get(int(index), 0)}

    def scene(self) -> dict:
        """The episode's light (drawn from the seed) and what the views saw of it."""
        light = self.world.lighting
        lum = self.luminance
        return {"lighting": {"direction": [float(v) for v in light.direction],
                             "ambient": float(light.ambient), "diffuse": float(light.diffuse),
                             "specular": float(light.specular), "shadows": bool(light.shadows),
                             "sun_elevation_deg": float(np.degrees(np.arcsin(
                                 np.clip(light.direction[2], -1.0, 1.0))))},
                "light_level": light_level(light),
                "light_level_note": "ambient + diffuse * max(0, sin(sun elevation)) [-]",
                "views": self.views, "views_without_render": self.unmatched_views,
                "mean_view_luminance": float(np.mean(lum)) if lum else None}


class HarvestEpisode:
    """Build one episode of a harvesting scenario; :meth:`run` it.

    Args:
        scenario: a validated scenario with a ``harvest:`` section.
        seed: the episode seed (world sampling, depth noise, IK starts, detector noise).
        client: PyBullet client id (DIRECT or GUI), owned by the caller.
        video: an ``f(client, dt) -> EpisodeVideo`` factory or None.
        on_progress: called with (event, info dict) at phase changes (progress bars).
        detector: a harvest_sim.detectors.GuardedDetector; default: the scenario's
            (``perception.detector``, built with the world for the oracle).
        record: keep the scene recording (harvest_sim.replay.SceneRecorder, ``self.scene``)
            that ``harvest-sim render`` redraws the video from.
        frames_every: the recording's clock: 0 = ``harvest.video.fps`` frames per simulated
            second; K > 0 = one frame every K control ticks.
    """

    def __init__(self, scenario: Scenario, seed: int, client: int,
                 video: Callable[[int, float], Any] | None = None,
                 on_progress: Callable[[str, dict], None] | None = None,
                 detector: Any = None, record: bool = True, frames_every: int = 0) -> None:
        from harvest_sim.replay import SceneRecorder
        from harvest_sim.world import World

        if scenario.harvest is None:
            raise ScenarioError(f"scenario {scenario.name!r} has no harvest: section; allowed: a "
                                "harvesting scenario (e.g. harvest_single_arm)")
        self.scenario, self.seed, self.client = scenario, int(seed), int(client)
        self.cfg = cfg = scenario.harvest
        self.on_progress = on_progress or (lambda event, info: None)
        self.world = world = self.world_class(World).build(
            client, scenario.world, scenario.camera, seed=self.seed, robot=scenario.robot,
            finger_force_n=cfg.gripper.force_n)
        self.model = model = RobotModel.load(scenario.robot)
        self.profile = RobotProfile.load(model)
        crate = self._crate_calibration()
        make_controller = build_harvest_controller if self.controller_class is None \
            else self.controller_class
        self.controller = ctl = make_controller(model, self.profile, cfg, scenario.control,
                                                crate["deck_height_in_base_m"],
                                                scenario.world.box.size_m[2])
        q0 = world.robot.read_q(model.q_names)
        self.ready_q = self._ready_q(q0)
        self._skills: Skills | None = None
        self.runner = Runner(world.robot, model, scenario.control, self._control,
                             safety=self._safety_spec(), solver=self._solver())
        self.runner.reset(self.ready_q)
        self.robot = RobotIO(world, self.runner, self.profile)
        # world side, after each tick's physics: the grip follows the contacts, the contact
        # monitor tallies the robot's touches of the vine and of bunches it does not hold
        self.robot.after_physics(world.grasping.update)
        self.robot.after_physics(world.contacts.update)
        self.detector = detector if detector is not None else \
            build_detector(scenario, world, self.seed)
        # world side: how hidden each bunch was in the views the robot took (scored afterwards)
        self.visibility = ViewVisibility(world)
        self.detector.add_observer(self.visibility)
        base = model.frame_pose(self.profile.base_frame, self.ready_q)
        self.planner = HarvestPlanner(cfg, ArmReach.from_model(model, "right", self.ready_q), base)
        self.planning = HarvestPlanning(self.planner, ctl, self.ready_q, self.seed)
        # builds (and compiles, once per machine) the IK's safety distances now, not mid-episode
        ctl.safety_margins(0.0)(self.ready_q)
        self.skills = Skills(self.skills_robot(), ctl, self.planning, cfg, self.detector, self.ready_q)
        self._skills = self.skills
        self.crate = crate_target(crate["opening_centre"], crate["floor_z"], crate["inner_half"])
        self.policy = HarvestPolicy(self.skills, self.planning, self.planner, cfg,
                                    scenario.perception.fusion_radius_m, world.scan_targets(),
                                    self.crate, self.on_progress)
        self.evaluator = Evaluator(world, HarvestPlanning(self.planner, ctl, self.ready_q,
                                                          self.seed), self.ready_q, self.crate,
                                   cfg.settle_speed_mps)
        self.skills.observers.append(TargetSeries(self.runner.recorder, ctl.active_sides))
        if hasattr(ctl, "active_vector"):  # the CLIK's set-based tasks, as in seed Fig. 11
            self.skills.observers.append(SetActivity(self.runner.recorder, ctl))
        self.video = video(client, self.runner.dt) if video is not None else None
        if self.video is not None:  # frames rendered while simulating
            self.skills.observers.append(VideoObserver(self.video, model, ctl.dual,
                                                       lambda: self.policy.releases))
            self.skills.view_observers.append(self.video.set_head_view)
        self.scene = SceneRecorder(world, scenario, self.seed, self.runner.dt, frames_every) \
            if record else None
        if self.scene is not None:  # the state of each frame, rendered afterwards
            self.skills.observers.append(VideoObserver(self.scene, model, ctl.dual,
                                                       lambda: self.policy.releases))
            self.skills.view_observers.append(self.scene.on_view)
        self.wall_time_s: float | None = None
        #: CPU time of this process over run() [s] (all its threads)
        self.cpu_time_s: float | None = None
        self.scored: tuple | None = None

    # ---- construction -----------------------------------------------------------------------
    #: the whole-body controller's class (a row episode adds the base command)
    #: the controller class (hook: a row episode's); None: the scenario's (control.controller)
    controller_class = None

    def world_class(self, world_cls):
        """The World class to build (hook: a row episode's box follows the base)."""
        return world_cls

    def skills_robot(self):
        """The robot interface the skills get (hook: a row episode's person guard)."""
        return self.robot

    def _crate_calibration(self) -> dict[str, Any]:
        """Where the crate sits on the robot (its calibration, measured once at the start): the
        deck top in the base frame, the opening centre and floor height in the world [m]."""
        import pybullet as p

        box = self.world.box
        pos, _ = p.getBasePositionAndOrientation(box.body, physicsClientId=self.client)
        base = self.world.robot.link_pose(self.profile.base_frame)
        deck = float((np.linalg.inv(base) @ np.append(np.asarray(pos), 1.0))[2])
        return {"deck_height_in_base_m": deck,
                "opening_centre": box.opening_centre_world(self.client),
                "floor_z": float(pos[2] + box.wall),
                "inner_half": (0.5 * box.size[0] - box.wall, 0.5 * box.size[1] - box.wall)}

    def _ready_q(self, q0: np.ndarray) -> np.ndarray:
        """The ready configuration: ``harvest.ready_pose`` joints, the rest as in ``q0``."""
        q = np.array(q0, float)
        unknown = [n for n in self.cfg.ready_pose if n not in self.model.q_names]
        if unknown:
            raise ScenarioError(f"{self.scenario.source_path}: harvest.ready_pose: unknown joints "
                                f"{unknown} for robot {self.model.name!r}; allowed: "
                                f"{', '.join(self.controller.joints)}")
        for name, value in self.cfg.ready_pose.items():
            i = self.model.q_index(name)
            q[i] = float(np.clip(value, self.model.q_lower[i], self.model.q_upper[i]))
        return q

    def _control(self, q_d: np.ndarray, ctx) -> ControlStep:
        if self._skills is None:  # before the skills exist (never ticked then)
            raise HarvestSimError("the episode ticked before it was built")
        return self._skills.control(q_d, ctx)

    def _solver(self):
        """The constraint-solver settings of the run: the runner's default
        (:data:`~harvest_sim.sim.robot.LOOP_SOLVER`), or ``control.solver_iterations`` with its
        residual threshold."""
        from harvest_sim.sim.robot import LOOP_SOLVER, SolverSettings

        iterations = self.scenario.control.solver_iterations
        if iterations is None:
            return None
        return SolverSettings(iterations=int(iterations),
                              residual_threshold=LOOP_SOLVER.residual_threshold)

    def _safety_spec(self) -> SafetySpec:
        g = self.controller.geometry
        walls = (WallSpec("deck_wall", self.profile.base_frame, tuple(g.wall_plane[0]),
                          (0.0, 0.0, 1.0), {p.label: p for p in g.wall_points}, g.wall_d_min),)
        pairs = tuple(_PairSpec(f"{a.label}|{b.label}", a, b, float(d))
                      for (a, b), d in zip(g.pairs, g.pair_d_min))
        return SafetySpec(walls=walls, pairs=pairs)

    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return self.runner.t

    # ---- the episode ------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Run the policy, let released bunches settle, score; returns the results."""
        wall0, cpu0 = time.perf_counter(), time.process_time()
        try:
            self._act()
        finally:
            self.wall_time_s = time.perf_counter() - wall0
            self.cpu_time_s = time.process_time() - cpu0
        return self.results()

    def _act(self) -> None:
        """The timed part of :meth:`run`: the policy, then the settling world."""
        self.policy.run()
        self._settle()

    def _settle(self) -> None:
        """Hold still until every bunch has stayed slower than ``settle_speed_mps`` for
        ``motion.settle_hold_s`` (or ``timeouts.settle_s``): the evaluator waits for the world
        before it scores; the robot only holds its pose."""
        s = self.skills
        s.phase = "settle"
        need = int(round(self.cfg.motion.settle_hold_s / self.runner.dt))
        calm = {"ticks": 0}

        def at_rest(ctx) -> bool:
            still = float(np.max(self.evaluator.bunch_speeds(), initial=0.0)) < \
                self.cfg.settle_speed_mps
            calm["ticks"] = calm["ticks"] + 1 if still else 0
            return calm["ticks"] >= need

        s.hold(self.cfg.timeouts.settle_s, at_rest)
        s.phase = "done"

    def results(self) -> dict[str, Any]:
        """Per-bunch and per-candidate rows, summary, safety and controller stats (also of a
        partial run)."""
        dt = self.runner.dt
        # the grasp model counts its updates, one per tick from t = 0
        events = [{**e, "t": e["tick"] * dt} for e in self.world.grasping.events]
        bunches, candidates, summary = self.evaluator.evaluate(self.policy.candidates, events)
        sim_t = self.t
        wall = self.wall_time_s
        skills = self.skills
        summary.update({
            "refused_detections": len(self.policy.refused),
            "sim_time_s": sim_t,
            "phase_times_s": dict(skills.phase_time),
            "wall_time_s": wall,
            "real_time_factor": sim_t / wall if wall else None,
            # on a shared machine the wall clock counts the other jobs' turns on the cores; the
            # process's CPU time counts only this episode's work
            "cpu_time_s": self.cpu_time_s,
            "real_time_factor_cpu": sim_t / self.cpu_time_s if self.cpu_time_s else None,
            "joint_space_transits": {"predicted": skills.stalls_predicted,
                                     "after_stall": skills.stall_recoveries},
            "releases_from_above": skills.releases_from_above,
            "pre_releases_accepted": skills.pre_releases_accepted,
            "tool_sweep_moves": {"through_ready": skills.sweep_detours,
                                 "cartesian_first": skills.sweep_cartesian},
            "head_views_limited": skills.head_views_limited,
        })
        ctl = self.controller
        controller = {**self.runner.stats.summary(),
                      "hqp_steps": ctl.steps,
                      "hqp_best_effort_steps": ctl.best_effort_steps,
                      "hqp_fallback_steps": ctl.fallback_steps,
                      "hqp_level_failures": dict(ctl.level_failures),
                      "tick_wall_ms": self._tick_wall_ms(),
                      "kind": getattr(ctl, "kind", "hqp")}
        if self.cfg.motion.joint_path_clearance_m is not None:  # planned joint-space moves
            controller["joint_paths"] = list(skills.joint_paths)
        if hasattr(ctl, "activity"):  # CLIK: steps on which each set-based task was active
            controller["set_based_active_steps"] = dict(sorted(ctl.activity.items()))
        safety = safety_summary(self.runner.recorder.arrays(), self.runner.monitor,
                                self.world.contacts.summary())
        detector = self.detector.stats()
        rows = [r.as_dict() for r in bunches]
        for row in rows:
            row.update(self.visibility.of_bunch(row["id"]))
        return {"bunches": rows, "candidates": candidates,
                "refused_detections": list(self.policy.refused), "summary": summary,
                "safety": safety, "controller": controller, "detector": detector,
                "mode": self.cfg.mode, "scene": self.visibility.scene()}

    def _tick_wall_ms(self) -> dict[str, float]:
        """Mean wall time per control tick [ms] of each part of the runner's tick, and of the
        rest of the episode spread over the ticks (``outside_runner``: the policy's skills,
        head renders and detection, planning, rollouts, the world's grasp and contact
        updates): where an episode's time goes, in every report."""
        timing = self.runner.timing
        parts = {k: round(v, 4) for k, v in timing.per_tick_ms().items() if k != "total"}
        if self.wall_time_s and timing.ticks:
            runner_s = sum(timing.totals.values())
            parts["outside_runner"] = round(1e3 * (self.wall_time_s - runner_s) / timing.ticks, 4)
        return parts

    def write_outputs(self, run_dir: Path, plots: bool = True) -> list[Path]:
        """timeseries.npz, replay.npz (the scene recording) and, with ``plots``, the plots of
        seed Figs. 29–31 and the first harvest's snapshot strip (Figs. 24–25, 28; rendered from
        the recording) into ``run_dir``."""
        rec = self.runner.recorder
        out = [rec.write(Path(run_dir))]
        if self.scene is not None:
            out.append(self.scene.write(Path(run_dir)))
        if plots:
            out += write_plots(Path(run_dir), rec.arrays(), self.model)
            if self.scene is not None:
                from harvest_sim.render import write_snapshot_strip

                try:  # a picture: a failure to render it must not lose the run's outputs
                    strip = write_snapshot_strip(run_dir)
                except Exception as exc:
                    log.warning("snapshot strip not written: %s: %s", type(exc).__name__, exc)
                    strip = None
                if strip is not None:
                    out.append(strip)
        return out
