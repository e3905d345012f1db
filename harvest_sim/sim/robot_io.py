"""The robot as its own software sees it: senses in, commands out, over the simulated world.

:class:`RobotIO` is the one object the harvest policy and its skills get. It reads the simulated
robot's encoders (joint states, finger gap), its touch sensors (contacts on the finger pads), its
wrist load and its head camera (RGB-D frames with K and the camera pose), and it commands the
head, the fingers and the blade; the whole-body controller reaches the joints through the runner.
It holds the world privately and gives none of it out: no body ids, no true poses.
"""

from __future__ import annotations

import logging

import numpy as np

from harvest_sim.exceptions import SimulationError
from harvest_sim.sensing import GripperState
from harvest_sim.sim.runner import Runner, TickContext

log = logging.getLogger(__name__)


class RobotIO:
    """Senses and commands of the simulated robot (see the module docstring).

    Args:
        world: the built harvest_sim.world.World (kept private).
        runner: the closed loop (harvest_sim.sim.runner.Runner) that steps the robot.
        profile: harvest_sim.robot_profile.RobotProfile.
    """

    def __init__(self, world, runner: Runner, profile) -> None:
        self._world = world
        self._runner = runner
        self.profile = profile
        self.model = runner.model
        self._i_pan = self.model.q_index(profile.head_pan)
        self._i_tilt = self.model.q_index(profile.head_tilt)
        #: called after each tick's physics, world side (grasp physics, contact monitors)
        self._after_physics = []
        #: ``f() -> range [m]`` of the nearest person (None: no person sensor)
        self._person_sensor = None
        #: the hands' states read since the last physics step (side -> GripperState), valid for
        #: ``_grippers_key``: (tick counter, the grasp model's version); see :meth:`gripper`
        self._grippers: dict[str, GripperState] = {}
        self._grippers_key: tuple[int, int] | None = None
        self._in_tick = False

    def after_physics(self, fn) -> None:
        """Register a world-side update run after every tick's physics (sim only)."""
        self._after_physics.append(fn)

    # ---- the loop ---------------------------------------------------------------------------
    @property
    def dt(self) -> float:
        """Control period [s]."""
        return self._runner.dt

    @property
    def t(self) -> float:
        """Simulated time [s]."""
        return self._runner.t

    @property
    def k(self) -> int:
        """Tick counter."""
        return self._runner.k

    @property
    def q_d(self) -> np.ndarray:
        """The controller's own state q_d (what it commands; not a measurement)."""
        return self._runner.q_d

    def tick(self, phase: str) -> TickContext:
        """One control tick labelled ``phase``."""
        self._runner.phase = phase
        self._grippers.clear()
        self._in_tick = True
        try:
            ctx = self._runner.tick()
        finally:
            self._in_tick = False
        for fn in self._after_physics:
            fn()
        self._grippers.clear()   # the world-side updates may have made or ended a grip
        return ctx

    # ---- senses -----------------------------------------------------------------------------
    def joint_state(self) -> np.ndarray:
        """Measured configuration (model order) [m, rad] from the encoders."""
        return self._runner.plant.read_q(self.model.q_names)

    def gripper(self, side: str) -> GripperState:
        """Finger gap, touch and wrist load of one hand (simulated sensors).

        Read once per hand between two physics steps: the policy's watches and regulators read
        the same hand several times a tick (the dual arm's transport: 3-5 reads of 2 hands), and
        nothing they sense changes until the next step. A read is fresh after a tick (the tick
        counter), after any change of a grip (the grasp model's version: a hold made, kept or
        ended, fingers commanded) and inside a :meth:`tick` (physics steps there).
        """
        grasping = self._world.grasping
        if self._in_tick:
            return grasping.gripper_state(side)
        key = (self._runner.k, grasping.version)
        if key != self._grippers_key:
            self._grippers.clear()
            self._grippers_key = key
        state = self._grippers.get(side)
        if state is None:
            state = self._grippers[side] = grasping.gripper_state(side)
        return state

    def head_frame(self):
        """An RGB-D frame of the head camera (perception.RgbdFrame), or None when the view is
        unusable (e.g. the arm right in front of the lens)."""
        try:
            frame = self._world.camera.render()
        except SimulationError as exc:
            log.warning("t = %.2f s: head camera view unusable (%s); no detections", self.t, exc)
            return None
        return frame.to_rgbd(self.t)

    def set_person_sensor(self, sensor) -> None:
        """Install the person sensor ``f() -> range [m]`` (sim only). In simulation it is a
        STAND-IN for a person detector: the distance between the worker's capsule and the
        nearest robot link, measured in the world (harvest_sim/world/worker.py); the reports
        label it so."""
        self._person_sensor = sensor

    def set_crate_exchange(self, exchange) -> None:
        """Install ``f()``: a worker takes the full crate and puts an empty one (sim only)."""
        self._crate_exchange = exchange

    def exchange_crate(self) -> None:
        """Ask for the full crate to be exchanged for an empty one (a worker does it)."""
        fn = getattr(self, "_crate_exchange", None)
        if fn is None:
            raise SimulationError("no crate exchange on this robot")
        self._grippers.clear()   # crates removed and put: contacts may change
        fn()

    def person_range(self) -> float:
        """Range of the nearest person [m] (inf when none is sensed or no sensor is fitted)."""
        if self._person_sensor is None:
            return float("inf")
        return float(self._person_sensor())

    def head_error(self, q: np.ndarray, pan: float, tilt: float) -> float:
        """Largest head joint error of the measured ``q`` from (pan, tilt) [rad]."""
        return max(abs(q[self._i_pan] - pan), abs(q[self._i_tilt] - tilt))

    # ---- commands ---------------------------------------------------------------------------
    def point_head(self, pan: float, tilt: float) -> None:
        """Move the head to (pan, tilt) [rad] at its speed limit."""
        self._runner.set_app_joint_target(self.profile.head_pan, pan)
        self._runner.set_app_joint_target(self.profile.head_tilt, tilt)

    def close_fingers(self, side: str) -> None:
        """Close one hand's fingers under their force limit: they stop on what is between them
        and squeeze it with that force (the gripper's own drive, outside the whole-body loop)."""
        self._world.grasping.close(side)

    def open_fingers(self, side: str, opening_m: float) -> None:
        """Open one hand's fingers to ``opening_m`` [m] per finger (0 = closed)."""
        self._world.grasping.open(side, opening_m)

    def actuate_blade(self, side: str) -> None:
        """Close the blade of one hand (it cuts whatever stem it crosses)."""
        self._world.grasping.cut(side)
