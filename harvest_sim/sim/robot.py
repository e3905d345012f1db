"""The simulated robot: one URDF body in a PyBullet client, driven by joint-velocity motors.

PyBullet is the plant only (ARCHITECTURE.md): this adapter sets the initial state, sends joint
velocity commands through ``VELOCITY_CONTROL`` motors and reads back encoders, link poses and
contacts. Every PyBullet call passes ``physicsClientId``; nothing uses the global default client.

Conventions:
- Joint values in SI (rad, m), velocities in rad/s, m/s. Names are the URDF joint names.
- ``link_pose(name)`` returns ``link_to_world`` (4x4): the pose of the URDF link frame (not the
  PyBullet inertial frame) in the PyBullet world frame.
- The robot is loaded with ``useFixedBase=True`` at the world origin: the planar base moves through
  the ``base_x``, ``base_y``, ``base_yaw`` joints (docs/CONTRACTS.md section 1).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p

from harvest_sim.exceptions import AssetNotFound, HarvestSimError, SimulationError

logger = logging.getLogger(__name__)

# project's choice: how strong the kinematic planar base motors are, since the base joints carry
# the whole robot and their URDF effort is only a ceiling
BASE_JOINTS = ("base_x", "base_y", "base_yaw")
BASE_MOTOR_FORCE = 1.0e5  # N or N m
# project's choice: links this many movable joints apart along one chain never collide with each
# other (their primitives overlap by construction around shared joints, e.g. the spherical wrist)
COLLISION_EXCLUDE_JOINTS = 2
# project's choice: force limit of each finger motor [N] (a small electric gripper's grip; the
# URDF effort, 40 N, is the actuator's ceiling): the fingers stop on what is between them and
# squeeze it with this force (harvest_sim/world/grasping.py models the grip from it)
FINGER_FORCE_N = 20.0


@dataclass(frozen=True)
class SolverSettings:
    """PyBullet constraint-solver settings (client-wide, ``setPhysicsEngineParameter``).

    Attributes:
        iterations: ``numSolverIterations`` [-].
        residual_threshold: ``solverResidualThreshold`` [-]; 0 = never stop early.
    """

    iterations: int
    residual_threshold: float


# project's choice: settings under which zero-velocity motors hold WITHOUT feedback (open loop)
HOLD_SOLVER = SolverSettings(iterations=150, residual_threshold=0.0)
# project's choice: settings of the closed loop (harvest_sim.sim.runner), at its 200 Hz physics
# (2 substeps of the 100 Hz tick). The intermediate controller q̇_ref = q̇_d + K (q_d − q) removes
# the position creep the iterative solver leaves, but the MEASURED joint velocity overshoots a
# saturated command when the solver stops early. Largest |q̇|/q̇_max of the stretched-arm test
# (tests/harvest_sim/test_validation.py): at 2 substeps 1.0019 at 80 iterations, 1.0048 at 60,
# 1.0073 at 50, 1.0126 at 40; at 4 substeps 1.00006 at 80, 1.0026 at 60, 1.0062 at 40. The
# check allows 1.01 (harvest_sim/config/validation.py). Wall time of one physics step of the
# harvest world, one-off measurement: ~0.17 ms + ~4 µs per iteration. The residual threshold
# 1e-6 lets a step stop once the solver has converged: in the harvesting episodes, physics steps
# alternately with 0 and 1e-6 in one run took 0.49 / 0.41 ms (dual arm, seed 9) and 0.47 /
# 0.42 ms (single arm, seed 0); the validation cases' largest |q̇|/q̇_max stayed within 0.001 of
# the threshold-0 values (harvest-sim validate: 0.990, 1.001, 1.000, 0.222, 1.000). At 1e-5
# (1.24-1.29x) the median tracking error of tests/harvest_sim/test_runner.py rose above 1e-4.
LOOP_SOLVER = SolverSettings(iterations=60, residual_threshold=1e-6)
# kept for callers of the old names
SOLVER_ITERATIONS = HOLD_SOLVER.iterations
SOLVER_RESIDUAL_THRESHOLD = HOLD_SOLVER.residual_threshold


def configure_solver(client: int, settings: SolverSettings = HOLD_SOLVER) -> None:
    """Set the constraint solver of ``client`` (client-wide); default: motors hold open loop.

    With PyBullet's defaults (50 iterations, ``solverResidualThreshold`` 1e-7) the iterative
    solver stops before the motor rows converge and a zero-velocity joint under gravity creeps:
    measured over 10 s at 240 Hz in the home pose, up to 3e-3 rad (farming_robot) and 1.5e-2 rad
    (movo, Jaco wrist). With :data:`HOLD_SOLVER` the creep is below 1e-5 rad on every robot
    (tests/assets/test_loads_and_holds.py), for about twice the wall time per step. A closed loop
    corrects the creep itself and uses :data:`LOOP_SOLVER` (see :class:`harvest_sim.sim.runner.Runner`).
    """
    if settings.iterations < 1 or settings.residual_threshold < 0.0:
        raise HarvestSimError(
            f"solver settings {settings}: allowed: iterations >= 1, residual_threshold >= 0"
        )
    p.setPhysicsEngineParameter(
        numSolverIterations=int(settings.iterations),
        solverResidualThreshold=float(settings.residual_threshold),
        physicsClientId=client,
    )


def _quat_to_rot_map() -> tuple[np.ndarray, np.ndarray]:
    # R (row-major, 9) = I + s · (q qᵀ flattened, 16) @ M: btMatrix3x3::setRotation's formula
    # (the one getMatrixFromQuaternion uses), as one matrix product
    x, y, z, w = range(4)
    m = np.zeros((16, 9))
    terms = {0: [(-1, y, y), (-1, z, z)], 1: [(1, x, y), (-1, w, z)], 2: [(1, x, z), (1, w, y)],
             3: [(1, x, y), (1, w, z)], 4: [(-1, x, x), (-1, z, z)], 5: [(1, y, z), (-1, w, x)],
             6: [(1, x, z), (-1, w, y)], 7: [(1, y, z), (1, w, x)], 8: [(-1, x, x), (-1, y, y)]}
    for entry, products in terms.items():
        for sign, i, j in products:
            m[4 * i + j, entry] += sign
    return m, np.eye(3).reshape(9)


_QUAT_TO_ROT, _EYE9 = _quat_to_rot_map()


def quaternions_to_matrices(quats_xyzw: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation matrices of (n, 4) unit quaternions [x, y, z, w] (PyBullet's formula,
    s = 2 / |q|², to rounding)."""
    q = np.asarray(quats_xyzw, dtype=float).reshape(-1, 4)
    n = q.shape[0]
    outer = (q[:, :, None] * q[:, None, :]).reshape(n, 16)
    scale = 2.0 / np.add.reduce(outer[:, ::5], axis=1)   # the diagonal of q qᵀ: |q|²
    outer *= scale[:, None]
    rot = outer @ _QUAT_TO_ROT
    rot += _EYE9
    return rot.reshape(n, 3, 3)


_JOINT_TYPES = {
    p.JOINT_REVOLUTE: "revolute",
    p.JOINT_PRISMATIC: "prismatic",
    p.JOINT_FIXED: "fixed",
    p.JOINT_SPHERICAL: "spherical",
    p.JOINT_PLANAR: "planar",
}


def _pose_matrix(position: Sequence[float], quat_xyzw: Sequence[float], client: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(p.getMatrixFromQuaternion(quat_xyzw, physicsClientId=client)).reshape(
        3, 3
    )
    T[:3, 3] = position
    return T


class SimRobot:
    """One robot body in one PyBullet client.

    Args:
        urdf_path: the robot's URDF (``assets/robots/<name>/<name>.urdf``).
        client: PyBullet physics client id (``p.connect(p.DIRECT)`` or ``BulletClient._client``).
        self_collision: if True (default) the robot's links collide with each other, except links
            at most ``COLLISION_EXCLUDE_JOINTS`` movable joints apart along one chain (PyBullet's
            parent exclusion plus explicit filter pairs). If False, no self-collision at all.
        exact_solver: call :func:`configure_solver` on ``client`` (a client-wide setting) so the
            velocity motors hold their joints without creep.
        finger_force_n: force limit of every finger motor [N] (default :data:`FINGER_FORCE_N`),
            used by :meth:`set_fingers` and returned by :meth:`motor_force` for finger joints
            (so the closed loop's velocity motors squeeze with it too).
    """

    def __init__(
        self,
        urdf_path: str | Path,
        client: int,
        self_collision: bool = True,
        exact_solver: bool = True,
        finger_force_n: float = FINGER_FORCE_N,
    ) -> None:
        path = Path(urdf_path)
        if not path.is_file():
            raise AssetNotFound(f"robot URDF {str(path)!r} does not exist")
        if not (np.isfinite(finger_force_n) and finger_force_n > 0.0):
            raise HarvestSimError(
                f"finger_force_n = {finger_force_n}; allowed: a finite force > 0 N")
        self.finger_force_n = float(finger_force_n)
        self.client = int(client)
        self.urdf_path = path
        if exact_solver:
            configure_solver(self.client)
        flags = p.URDF_USE_INERTIA_FROM_FILE
        if self_collision:
            flags |= p.URDF_USE_SELF_COLLISION | p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
        try:
            self.body_id = p.loadURDF(
                str(path),
                basePosition=[0, 0, 0],
                useFixedBase=True,
                flags=flags,
                physicsClientId=self.client,
            )
        except p.error as e:
            raise AssetNotFound(f"PyBullet could not load {str(path)!r}: {e}") from e

        self._joint_index: dict[str, int] = {}
        self._link_index: dict[str, int] = {"world": -1}
        self.joint_types: dict[str, str] = {}
        self.joint_lower: dict[str, float] = {}
        self.joint_upper: dict[str, float] = {}
        self.joint_effort: dict[str, float] = {}
        self.joint_velocity_limit: dict[str, float] = {}
        self._parent_link: dict[int, int] = {}
        self._joint_of_link: dict[int, str] = {}
        n = p.getNumJoints(self.body_id, physicsClientId=self.client)
        for i in range(n):
            info = p.getJointInfo(self.body_id, i, physicsClientId=self.client)
            jname, lname = info[1].decode(), info[12].decode()
            self._joint_index[jname] = i
            self._link_index[lname] = i
            self._parent_link[i] = info[16]
            self._joint_of_link[i] = jname
            jtype = _JOINT_TYPES.get(info[2], "unknown")
            # PyBullet reports URDF "continuous" as revolute with lower > upper
            if jtype == "revolute" and info[8] > info[9]:
                jtype = "continuous"
            self.joint_types[jname] = jtype
            self.joint_lower[jname] = float(info[8]) if jtype != "continuous" else -np.inf
            self.joint_upper[jname] = float(info[9]) if jtype != "continuous" else np.inf
            self.joint_effort[jname] = float(info[10])
            self.joint_velocity_limit[jname] = float(info[11])
        self.movable_joints = [j for j, t in self.joint_types.items() if t != "fixed"]
        self._finger_set = frozenset(self.finger_joints)
        #: finger joint -> its drive: "grip", "hold" or "position" (grip(), hold_fingers(),
        #: set_fingers()); command_velocities leaves these joints alone
        self._gripper_driven: dict[str, str] = {}
        # checked PyBullet indices per tuple of joint names: the loop asks for the same names
        # every tick
        self._index_cache: dict[tuple[str, ...], list[int]] = {}
        self._link_lists: dict[tuple[int, ...], list[int]] = {}   # link indices without -1
        self._commanded_cache: dict[tuple[str, ...], tuple[frozenset, list[int]]] = {}
        self.link_names = list(self._link_index)
        # PyBullet's default motors hold zero velocity with a small force; give every joint its
        # own motor force so an uncommanded joint holds still
        self.hold()
        if self_collision:
            self._exclude_near_pairs()
        logger.debug("loaded %s as body %d: %d joints", path.name, self.body_id, n)

    # ---- names and indices ---------------------------------------------------------------------
    @property
    def joint_names(self) -> list[str]:
        """Every URDF joint name (fixed ones included) in PyBullet index order."""
        return list(self._joint_index)

    def joint_index(self, name: str) -> int:
        try:
            return self._joint_index[name]
        except KeyError:
            raise HarvestSimError(
                f"robot {self.urdf_path.stem} has no joint {name!r}; movable joints: "
                f"{', '.join(self.movable_joints)}"
            ) from None

    def link_index(self, name: str) -> int:
        """PyBullet link index of a URDF link (-1 for the root link ``world``)."""
        try:
            return self._link_index[name]
        except KeyError:
            raise HarvestSimError(
                f"robot {self.urdf_path.stem} has no link {name!r}; links: "
                f"{', '.join(self.link_names)}"
            ) from None

    def link_name(self, index: int) -> str:
        for name, i in self._link_index.items():
            if i == index:
                return name
        raise HarvestSimError(f"robot {self.urdf_path.stem} has no link index {index}")

    def _indices(self, names: Sequence[str]) -> list[int]:
        key = tuple(names)
        idx = self._index_cache.get(key)
        if idx is None:
            idx = [self.joint_index(n) for n in key]
            for n in key:
                if self.joint_types[n] == "fixed":
                    raise HarvestSimError(
                        f"joint {n!r} is fixed; movable joints: {', '.join(self.movable_joints)}"
                    )
            self._index_cache[key] = idx
        return idx

    # ---- state ---------------------------------------------------------------------------------
    def reset(
        self,
        q: Mapping[str, float] | Sequence[float] | np.ndarray,
        names: Sequence[str] | None = None,
    ) -> None:
        """Teleport joints to ``q`` with zero velocity (initial state only, never during control).

        Args:
            q: ``{joint name: value}``, or an array of values for ``names`` (for example
                ``RobotModel.q_names`` order). Joints not given keep their value.
            names: joint names for an array ``q``; required when ``q`` is not a mapping.
        """
        if isinstance(q, Mapping):
            items = list(q.items())
        else:
            values = np.asarray(q, dtype=float).ravel()
            if names is None or len(names) != values.size:
                raise HarvestSimError(
                    f"reset with an array needs names of the same length; got {values.size} "
                    f"values and {None if names is None else len(names)} names"
                )
            items = list(zip(names, values))
        for name, value in items:
            if not np.isfinite(value):
                raise HarvestSimError(f"reset: joint {name!r} value {value} is not finite")
            p.resetJointState(
                self.body_id,
                self._indices([name])[0],
                float(value),
                0.0,
                physicsClientId=self.client,
            )

    def read_q(self, names: Sequence[str]) -> np.ndarray:
        """Joint positions [rad or m] of ``names``."""
        return self.read_state(names)[0]

    def read_qdot(self, names: Sequence[str]) -> np.ndarray:
        """Joint velocities [rad/s or m/s] of ``names``."""
        return self.read_state(names)[1]

    def read_state(self, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions [rad or m] and velocities [rad/s or m/s] of ``names``, one query."""
        states = p.getJointStates(self.body_id, self._indices(names), physicsClientId=self.client)
        q = np.array([s[0] for s in states], dtype=float)
        qdot = np.array([s[1] for s in states], dtype=float)
        return q, qdot

    def motor_force(self, name: str) -> float:
        """Force/torque bound of the velocity motor of ``name`` [N or N m]."""
        if name in BASE_JOINTS:
            return BASE_MOTOR_FORCE
        if name in self._finger_set:
            return min(self.finger_force_n, self.joint_effort[name])
        return self.joint_effort[name]

    def command_velocities(
        self,
        names: Sequence[str],
        qdot: Sequence[float] | np.ndarray,
        max_forces: Sequence[float] | None = None,
    ) -> None:
        """Set velocity-motor targets [rad/s or m/s]; they act at the next ``stepSimulation``.

        ``max_forces`` defaults to :meth:`motor_force`. Finger joints that :meth:`grip` or
        :meth:`set_fingers` drive are left out: those drives hold until the next grip or
        opening (a closed loop commanding every joint cannot undo a grip).
        """
        qdot = np.asarray(qdot, dtype=float).ravel()
        if qdot.size != len(names):
            raise HarvestSimError(
                f"command_velocities: {qdot.size} velocities for {len(names)} joints"
            )
        if not np.isfinite(qdot).all():
            bad = [n for n, v in zip(names, qdot) if not np.isfinite(v)]
            raise SimulationError(f"command_velocities: non-finite velocity for {bad}")
        if max_forces is None:
            forces = [self.motor_force(n) for n in names]
        elif type(max_forces) is list:   # the closed loop's own list, every tick (read only)
            forces = max_forces
        else:
            forces = max_forces.tolist() if isinstance(max_forces, np.ndarray) else [
                float(f) for f in max_forces]
        if len(forces) != len(names):
            raise HarvestSimError(
                f"command_velocities: {len(forces)} forces for {len(names)} joints"
            )
        indices = self._indices(names)
        targets = qdot.tolist()
        if self._gripper_driven:
            keep = self._commanded(names)
            if len(keep) != len(names):
                indices = [indices[k] for k in keep]
                targets = [targets[k] for k in keep]
                forces = [forces[k] for k in keep]
        p.setJointMotorControlArray(
            self.body_id,
            indices,
            p.VELOCITY_CONTROL,
            targetVelocities=targets,
            forces=forces,
            physicsClientId=self.client,
        )

    def _commanded(self, names: Sequence[str]) -> list[int]:
        """Positions in ``names`` of the joints :meth:`command_velocities` drives (not the
        gripper-driven fingers); kept per names while the set of gripper-driven joints stays
        the same."""
        key = tuple(names)
        driven = self._gripper_driven.keys()
        cached = self._commanded_cache.get(key)
        if cached is None or cached[0] != driven:
            cached = self._commanded_cache[key] = (
                frozenset(driven), [k for k, n in enumerate(key) if n not in driven])
        return cached[1]

    def hold(self) -> None:
        """Command zero velocity to every movable joint (with the default motor forces)."""
        self.command_velocities(self.movable_joints, np.zeros(len(self.movable_joints)))

    @property
    def finger_joints(self) -> list[str]:
        return [j for j in self.movable_joints if j.startswith("gripper_") and "finger" in j]

    def finger_drive(self, joint: str) -> str | None:
        """How a finger joint is driven: "grip", "hold", "position" (:meth:`grip`,
        :meth:`hold_fingers`, :meth:`set_fingers`) or None (by :meth:`command_velocities`)."""
        return self._gripper_driven.get(joint)

    def _fingers_of(self, side: str | None) -> list[str]:
        joints = [j for j in self.finger_joints if side is None or j.startswith(f"gripper_{side}_")]
        if not joints:
            raise HarvestSimError(
                f"no finger joints for side {side!r}; allowed: 'left', 'right', None"
            )
        return joints

    def grip(self, side: str | None = None, speed: float | None = None) -> None:
        """Close the fingers at ``speed`` [m/s] (default: their URDF velocity limit) under
        the finger force limit: they stop on what is between them and squeeze it with that
        force (a velocity motor stalled at its force bound), or close fully on nothing (pushed
        against the joint limit, which the solver holds softly: up to ~1 mm past it with the
        closed loop's 60 iterations, measured).

        The fingers keep this drive until :meth:`set_fingers` (:meth:`command_velocities` leaves
        them out). ``side`` in {"left", "right"} or None for both hands.
        """
        joints = self._fingers_of(side)
        for j in joints:
            rate = self.joint_velocity_limit[j] if speed is None else float(speed)
            if not (np.isfinite(rate) and rate > 0.0):
                raise HarvestSimError(f"grip speed {speed}; allowed: a finite speed > 0 m/s")
            p.setJointMotorControl2(
                self.body_id,
                self.joint_index(j),
                p.VELOCITY_CONTROL,
                targetVelocity=-rate,
                force=self.motor_force(j),
                physicsClientId=self.client,
            )
        self._gripper_driven.update(dict.fromkeys(joints, "grip"))

    def hold_fingers(self, side: str | None = None, squeeze_m: float = 0.0) -> None:
        """Hold the fingers where they are, ``squeeze_m`` [m] further closed (a position motor
        under the finger force limit); the grip model does this once it holds a stem
        (harvest_sim/world/grasping.py)."""
        joints = self._fingers_of(side)
        for j, q in zip(joints, self.read_q(joints)):
            p.setJointMotorControl2(
                self.body_id,
                self.joint_index(j),
                p.POSITION_CONTROL,
                targetPosition=max(float(q) - squeeze_m, self.joint_lower[j]),
                force=self.motor_force(j),
                maxVelocity=self.joint_velocity_limit[j],
                physicsClientId=self.client,
            )
        self._gripper_driven.update(dict.fromkeys(joints, "hold"))

    def set_fingers(
        self, opening_m: float, side: str | None = None, speed: float | None = None
    ) -> None:
        """Drive the fingers towards ``opening_m`` per finger (0 closed ... URDF upper, open).

        A position-controlled motor holds the fingers there, bounded by the URDF velocity and by
        the finger force limit (:meth:`motor_force`): closing on something, the fingers stop on
        it (the squeeze of a position motor near its target is small: grip with :meth:`grip`).
        The fingers keep this drive until :meth:`grip` (:meth:`command_velocities` leaves them
        out). ``side`` in {"left", "right"} or None for both hands.
        """
        joints = self._fingers_of(side)
        for j in joints:
            lo, hi = self.joint_lower[j], self.joint_upper[j]
            if not lo - 1e-9 <= opening_m <= hi + 1e-9:
                raise HarvestSimError(f"finger opening {opening_m} m outside [{lo}, {hi}] m")
            p.setJointMotorControl2(
                self.body_id,
                self.joint_index(j),
                p.POSITION_CONTROL,
                targetPosition=opening_m,
                force=self.motor_force(j),
                maxVelocity=speed if speed is not None else self.joint_velocity_limit[j],
                physicsClientId=self.client,
            )
        self._gripper_driven.update(dict.fromkeys(joints, "position"))

    def rigid_links(self, link_name: str) -> list[int]:
        """PyBullet indices of the links rigidly attached to ``link_name`` (itself included):
        the links reached from it through fixed joints only, up and down the tree."""
        start = self.link_index(link_name)

        def fixed(child: int) -> bool:  # the joint between ``child`` and its parent is fixed
            return self.joint_types[self._joint_of_link[child]] == "fixed"

        group, stack = {start}, [start]
        while stack:
            i = stack.pop()
            near = [c for c, parent in self._parent_link.items() if parent == i and fixed(c)]
            if i != -1 and fixed(i):
                near.append(self._parent_link[i])
            for j in near:
                if j not in group:
                    group.add(j)
                    stack.append(j)
        return sorted(group)

    # ---- frames --------------------------------------------------------------------------------
    def link_pose(self, link_name: str) -> np.ndarray:
        """``link_to_world`` (4x4) of the URDF link frame, from the current joint state."""
        i = self.link_index(link_name)
        if i == -1:
            pos, quat = p.getBasePositionAndOrientation(self.body_id, physicsClientId=self.client)
        else:
            st = p.getLinkState(
                self.body_id, i, computeForwardKinematics=True, physicsClientId=self.client
            )
            pos, quat = st[4], st[5]  # URDF link frame (worldLinkFramePosition/Orientation)
        return _pose_matrix(pos, quat, self.client)

    def link_poses(self, link_names: Sequence[str]) -> np.ndarray:
        """(n, 4, 4) ``link_to_world`` of several URDF link frames, from ONE PyBullet query.

        Equal to :meth:`link_pose` per link (same forward kinematics, same quaternion formula).
        """
        idx = [self.link_index(n) for n in link_names]
        return self.link_poses_by_index(idx)

    def link_poses_by_index(self, indices: Sequence[int]) -> np.ndarray:
        """:meth:`link_poses` for PyBullet link indices (-1 = root link)."""
        pos, rot = self.link_frames_by_index(indices)
        out = np.zeros((len(pos), 4, 4))
        out[:, :3, :3] = rot
        out[:, :3, 3] = pos
        out[:, 3, 3] = 1.0
        return out

    def link_frames_by_index(self, indices: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Positions (n, 3) [m] and rotations (n, 3, 3) of URDF link frames in the world.

        One ``getLinkStates`` query with ``computeForwardKinematics`` (the link transforms cached
        by ``stepSimulation`` are those from before the step's integration, up to 6e-4 m off).
        """
        key = tuple(indices)
        links = self._link_lists.get(key)
        if links is None:
            links = self._link_lists[key] = [i for i in indices if i != -1]
        flat: list[float] = []
        if links:
            states = p.getLinkStates(
                self.body_id, links, computeForwardKinematics=True, physicsClientId=self.client
            )
            if len(links) != len(indices):   # the root link's pose in its place
                base = p.getBasePositionAndOrientation(self.body_id, physicsClientId=self.client)
                it = iter(states)
                states = [(None,) * 4 + base if i == -1 else next(it) for i in indices]
            # URDF link frame: worldLinkFramePosition (4), worldLinkFrameOrientation (5), as one
            # flat list of floats (numpy converts it faster than a list of tuples)
            for st in states:
                flat += st[4]
                flat += st[5]
        elif indices:
            base = p.getBasePositionAndOrientation(self.body_id, physicsClientId=self.client)
            flat = list(base[0] + base[1]) * len(indices)
        frames = np.array(flat, dtype=float).reshape(-1, 7)
        return frames[:, :3], quaternions_to_matrices(frames[:, 3:])

    # ---- contacts ------------------------------------------------------------------------------
    def _contacts(self, points) -> list[dict]:
        out = []
        for c in points or ():
            out.append(
                {
                    "link_a": self.link_name(c[3]) if c[1] == self.body_id else c[3],
                    "body_b": c[2],
                    "link_b": self.link_name(c[4]) if c[2] == self.body_id else c[4],
                    "position_on_a": np.asarray(c[5]),
                    "position_on_b": np.asarray(c[6]),
                    "normal_on_b": np.asarray(c[7]),
                    "distance": float(c[8]),
                    "normal_force": float(c[9]),
                }
            )
        return out

    def self_contacts(self) -> list[dict]:
        """Contacts of the robot with itself found by the last ``stepSimulation``.

        Each item: ``link_a``, ``link_b`` (names), positions (world, m), ``distance``
        (negative = penetration, m), ``normal_force`` (N).
        """
        pts = p.getContactPoints(
            bodyA=self.body_id, bodyB=self.body_id, physicsClientId=self.client
        )
        return self._contacts(pts)

    def self_contact_count(self) -> int:
        """Number of robot-robot contact points found by the last ``stepSimulation``."""
        pts = p.getContactPoints(
            bodyA=self.body_id, bodyB=self.body_id, physicsClientId=self.client
        )
        return len(pts) if pts else 0

    def contacts_with(self, other_body: int, link_name: str | None = None) -> list[dict]:
        """Contacts between the robot (optionally one link) and body ``other_body``."""
        kw = {} if link_name is None else {"linkIndexA": self.link_index(link_name)}
        pts = p.getContactPoints(
            bodyA=self.body_id, bodyB=other_body, physicsClientId=self.client, **kw
        )
        return self._contacts(pts)

    def closest_distance(self, link_a: str, link_b: str, max_distance: float = 0.5) -> float:
        """Distance [m] between the collision shapes of two of the robot's links (any filter).

        Returns ``inf`` when they are farther than ``max_distance``; negative = penetration.
        """
        pts = p.getClosestPoints(
            self.body_id,
            self.body_id,
            max_distance,
            linkIndexA=self.link_index(link_a),
            linkIndexB=self.link_index(link_b),
            physicsClientId=self.client,
        )
        return min((c[8] for c in pts), default=np.inf)

    def _exclude_near_pairs(self) -> None:
        """Switch off collisions between links a few movable joints apart on one chain."""

        def chain(i: int) -> list[tuple[int, int]]:
            # ancestors of link i with the number of movable joints between them and i
            out, moves, j = [], 0, i
            while j != -1:
                if self.joint_types[self._joint_of_link[j]] != "fixed":
                    moves += 1
                j = self._parent_link[j]
                out.append((j, moves))
            return out

        count = 0
        for i in self._parent_link:
            for anc, moves in chain(i):
                if moves <= COLLISION_EXCLUDE_JOINTS:
                    p.setCollisionFilterPair(
                        self.body_id, self.body_id, i, anc, 0, physicsClientId=self.client
                    )
                    count += 1
        # sibling links each one movable joint from their common parent: a gripper's fingers,
        # which a force-limited close presses together when nothing is between them
        moving = [i for i in self._parent_link
                  if self.joint_types[self._joint_of_link[i]] != "fixed"]
        for i in moving:
            for k in moving:
                if i < k and self._parent_link[i] == self._parent_link[k]:
                    p.setCollisionFilterPair(self.body_id, self.body_id, i, k, 0,
                                             physicsClientId=self.client)
                    count += 1
        logger.debug("disabled %d near link pairs", count)

    # ---- checks --------------------------------------------------------------------------------
    def check_finite(self) -> None:
        """Raise :class:`SimulationError` if any joint position or velocity is NaN/inf."""
        q = self.read_q(self.movable_joints)
        qd = self.read_qdot(self.movable_joints)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            bad = [
                n
                for n, a, b in zip(self.movable_joints, q, qd)
                if not (np.isfinite(a) and np.isfinite(b))
            ]
            raise SimulationError(f"non-finite joint state for {bad}")
