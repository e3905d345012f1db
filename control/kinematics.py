"""``RobotModel``: URDF → symbolic CasADi forward kinematics and geometric Jacobians.

The configuration ``q`` is the whole robot (planar base pose, torso, arms, head, fingers, others);
the velocity ``ζ`` (zeta) is what the whole-body controller commands: base velocities, torso, left
arm, right arm (docs/CONTRACTS.md §2). ``q̇ = S(q) ζ`` maps one to the other; ``S`` is the base
model (unicycle or omnidirectional) and the identity on the joints in ζ.

Kinematics follow shared/reference/math.md §B.1: the forward kinematics of every link is composed
once as CasADi SX expressions of ``q``; Jacobians are built analytically from the joint axes
(revolute j: [z_j × (p − p_j); z_j], prismatic j: [z_j; 0], all world-aligned, Siciliano et al.
2009 §3.1) and multiplied by ``S(q)``. They are compiled lazily into ``casadi.Function`` objects,
one per frame (or per tuple of frames), and cached. Numeric calls write straight into preallocated
numpy buffers (``Function.buffer``), which costs a few µs instead of the ~30–60 µs of a plain call
plus a ``DM → ndarray`` conversion.

Frames: every URDF link is a frame; poses are ``frame_to_world`` 4x4 transforms [m]. Jacobians are
6 × nζ, world-aligned, linear rows first: ``[v; ω]``, where ``v`` is the velocity of the chosen
point (the frame origin by default; ``point`` is given in the frame's own coordinates [m]) and
``ω`` the angular velocity of the link.
"""

from __future__ import annotations

import difflib
import logging
import math
import re
from collections.abc import Sequence
from pathlib import Path

import casadi as ca
import numpy as np

from control.exceptions import ControlError, FrameNotFound, UrdfError
from control.resources import robot_urdf
from control.spatial import rot_x_expr, rot_y_expr, rot_z_expr, rpy_to_matrix
from control.urdf import UrdfJoint, UrdfModel, parse_urdf

__all__ = ["BASE_TYPES", "DEFAULT_ROBOT_CONFIG", "RobotModel"]

log = logging.getLogger(__name__)

BASE_TYPES = ("unicycle", "omnidirectional")
BASE_JOINTS = ("base_x", "base_y", "base_yaw")
SIDES = ("left", "right")
GROUP_NAMES = ("base", "torso", "arm_left", "arm_right", "head", "fingers")

# Defaults used when robot.yaml is absent or leaves a field out. All are the project's own
# choices (docs/CONTRACTS.md §1 gives the same base limits as its example), kept in one place.
DEFAULT_ROBOT_CONFIG = {
    "base": "unicycle",
    "base_velocity_limits": {"linear": 0.5, "angular": 0.6},  # m/s, rad/s
    "camera_frame": "xtion_optical_frame",  # used only if the URDF has this link
    "home": {},
    # read by the application (harvest_sim.robot_profile), not by the kinematics
    "profile": {},
    "self_collision_primitives": {},
}
ROBOT_CONFIG_KEYS = tuple(DEFAULT_ROBOT_CONFIG)

# Origin entries within this distance of 0 or ±1 are snapped to it: rpy of ±π/2 otherwise leaves
# 6e-17 residues that make the symbolic expressions larger and slower without changing anything
# measurable (the snap moves a pose by < 1e-15).
_SNAP = 1e-14
# |ω·dt| below which sinc(x) uses its series 1 − x²/6 + x⁴/120 (error < 1e-20 there).
_SINC_SMALL = 1e-3

_RE_TORSO = re.compile(r"torso_\w+_joint")
_RE_ARM = re.compile(r"arm_(left|right)_(\d+)_joint")
_RE_HEAD = re.compile(r"head_(\d+)_joint")
_RE_FINGER = re.compile(r"gripper_\w*finger\w*_joint")


def _snap(values: np.ndarray) -> np.ndarray:
    out = np.array(values, dtype=float)
    for target in (0.0, 1.0, -1.0):
        out[np.abs(out - target) < _SNAP] = target
    return out


def _sinc_np(x: float) -> float:
    if abs(x) < _SINC_SMALL:
        return 1.0 - x * x / 6.0 + x**4 / 120.0
    return math.sin(x) / x


def _sinc_expr(x):
    return ca.if_else(
        ca.fabs(x) < _SINC_SMALL, 1.0 - x * x / 6.0 + x**4 / 120.0, ca.sin(x) / x
    )


def _axis_rotation_expr(axis: np.ndarray, angle):
    """Rotation by the CasADi scalar ``angle`` about the constant unit ``axis``."""
    for k, rot in enumerate((rot_x_expr, rot_y_expr, rot_z_expr)):
        unit = np.zeros(3)
        unit[k] = 1.0
        if np.array_equal(axis, unit):
            return rot(angle)
        if np.array_equal(axis, -unit):
            return rot(-angle)
    kx = ca.DM(
        [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]]
    )
    return ca.DM.eye(3) + ca.sin(angle) * kx + (1.0 - ca.cos(angle)) * (kx @ kx)


class _FastFunction:
    """A CasADi Function with dense outputs, called through preallocated numpy buffers.

    ``Function.buffer()`` lets CasADi read its inputs from and write its outputs to numpy memory
    directly, skipping the DM conversions (measured: ~2 µs instead of ~60 µs for a 20×20 output).
    Returned arrays are copies, so they stay valid after the next call. Not thread-safe: the
    input/output buffers are shared by every call of one instance.
    """

    def __init__(self, function: ca.Function) -> None:
        self.function = function
        self._in = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self._out_flat = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        self._out = [
            flat.reshape(function.size_out(i), order="F") for i, flat in enumerate(self._out_flat)
        ]
        for i in range(function.n_out()):
            if function.nnz_out(i) != function.numel_out(i):
                raise ControlError(f"internal: output {i} of {function.name()} is not dense")
        self._buffer, self._trigger = function.buffer()
        for i, arr in enumerate(self._in):
            self._buffer.set_arg(i, memoryview(arr))
        for i, arr in enumerate(self._out_flat):
            self._buffer.set_res(i, memoryview(arr))

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        for dst, src in zip(self._in, args):
            dst[:] = src
        self._trigger()
        return [out.copy() for out in self._out]


class RobotModel:
    """Kinematic model of a mobile dual-arm robot read from its URDF (see the module docstring).

    Build with :meth:`load` (a robot under ``assets/robots``) or :meth:`from_urdf`.
    """

    # ------------------------------------------------------------------------- construction

    def __init__(self, urdf: UrdfModel, config: dict | None = None, name: str | None = None):
        self._init_args = (urdf, dict(config or {}), name)  # for pickling (see __reduce__)
        self.urdf = urdf
        self.urdf_path: Path | None = urdf.path
        self.name: str = name or urdf.name or (urdf.path.stem if urdf.path else "robot")
        src = str(urdf.path) if urdf.path else self.name
        cfg = self._merge_config(config or {}, src)

        movable = [j for j in urdf.joints if j.movable]
        self._joints: dict[str, UrdfJoint] = {j.name: j for j in movable}
        self.groups: dict[str, list[str]] = self._group_joints(movable, src)
        self.q_names: list[str] = [n for g in self.groups.values() for n in g]
        self.nq = len(self.q_names)
        self._q_idx = {n: i for i, n in enumerate(self.q_names)}

        has_base = bool(self.groups["base"])
        self.base_type: str = cfg["base"] if has_base else "fixed"
        if has_base and self.base_type not in BASE_TYPES:
            raise ControlError(
                f"{src}: robot.yaml base={self.base_type!r}; allowed: {', '.join(BASE_TYPES)}"
            )
        base_zeta = {
            "unicycle": ["base_v", "base_omega"],
            "omnidirectional": ["base_vx", "base_vy", "base_omega"],
            "fixed": [],
        }[self.base_type]
        self._zeta_joints = (
            self.groups["torso"] + self.groups["arm_left"] + self.groups["arm_right"]
        )
        self.zeta_names: list[str] = base_zeta + self._zeta_joints
        self.nzeta = len(self.zeta_names)
        self._zeta_idx = {n: i for i, n in enumerate(self.zeta_names)}
        self._n_base_zeta = len(base_zeta)
        # q index of each joint column of zeta (after the base columns)
        self._zeta_joint_q = np.array([self._q_idx[n] for n in self._zeta_joints], dtype=int)

        self.frame_names: list[str] = list(urdf.links)
        self._frame_set = set(self.frame_names)

        lim = cfg["base_velocity_limits"]
        try:
            self._base_linear_max = float(lim["linear"])
            self._base_angular_max = float(lim["angular"])
        except (KeyError, TypeError, ValueError):
            raise ControlError(
                f"{src}: robot.yaml base_velocity_limits must be {{linear: m/s, angular: rad/s}}, "
                f"got {lim!r}"
            ) from None
        self._build_limits()
        self._home = self._parse_home(cfg["home"], src)
        self.camera_frame: str | None = self._parse_camera(cfg["camera_frame"], config or {}, src)
        self.self_collision_primitives = self._parse_primitives(
            cfg["self_collision_primitives"], src
        )

        self._build_symbolic()
        self._check_base(src)
        self._pose_fun: dict[str, ca.Function] = {}
        self._jac_fun: dict[str, ca.Function] = {}
        self._jacq_fun: dict[str, ca.Function] = {}
        self._fast: dict[tuple, _FastFunction] = {}
        # the last S(q) of zeta_to_qdot and the base yaw it is for
        self._s_cache: tuple[float, np.ndarray] | None = None
        self._s_fun = ca.Function("zeta_to_qdot", [self._q_sym], [ca.densify(self._s_sym)])

    @classmethod
    def from_urdf(
        cls, path: str | Path, config: dict | str | Path | None = None, name: str | None = None
    ) -> RobotModel:
        """Model of the URDF at ``path``.

        ``config``: a robot.yaml mapping, or a path to one; by default ``robot.yaml`` beside the
        URDF is read if it exists, and :data:`DEFAULT_ROBOT_CONFIG` is used otherwise.
        """
        path = Path(path)
        urdf = parse_urdf(path)
        if config is None:
            cfg_path = path.parent / "robot.yaml"
            config = cfg_path if cfg_path.is_file() else {}
        if isinstance(config, (str, Path)):
            config = cls._read_yaml(Path(config))
        return cls(urdf, config, name=name)

    @classmethod
    def load(cls, name: str) -> RobotModel:
        """Model of ``assets/robots/<name>/<name>.urdf`` (+ its robot.yaml)."""
        return cls.from_urdf(robot_urdf(name), name=name)

    @staticmethod
    def _read_yaml(path: Path) -> dict:
        import yaml  # local: only needed when a robot.yaml is read

        try:
            with path.open() as fh:
                data = yaml.safe_load(fh)
        except FileNotFoundError:
            raise ControlError(f"{path}: robot config file not found") from None
        except yaml.YAMLError as exc:
            raise ControlError(f"{path}: invalid YAML: {' '.join(str(exc).split())}") from None
        if data is None:
            return {}
        if not isinstance(data, dict):
            raise ControlError(f"{path}: robot.yaml must be a mapping, got {type(data).__name__}")
        return data

    @staticmethod
    def _merge_config(config: dict, src: str) -> dict:
        unknown = sorted(set(config) - set(ROBOT_CONFIG_KEYS))
        if unknown:
            # Not an error: asset authors may keep notes in robot.yaml; but say so.
            log.warning(
                "%s: robot.yaml keys %s are not used by RobotModel (known: %s)",
                src, unknown, ", ".join(ROBOT_CONFIG_KEYS),
            )
        cfg = dict(DEFAULT_ROBOT_CONFIG)
        cfg.update({k: v for k, v in config.items() if v is not None})
        return cfg

    @staticmethod
    def _group_joints(movable: list[UrdfJoint], src: str) -> dict[str, list[str]]:
        groups: dict[str, list[str]] = {g: [] for g in GROUP_NAMES}
        names = [j.name for j in movable]
        present_base = [n for n in BASE_JOINTS if n in names]
        if present_base and len(present_base) != 3:
            raise UrdfError(
                f"{src}: a mobile base needs all of {', '.join(BASE_JOINTS)}; found only "
                f"{', '.join(present_base)}"
            )
        groups["base"] = list(present_base)
        torso, arms, head, fingers, other = [], {"left": [], "right": []}, [], [], []
        for j in movable:
            if j.name in BASE_JOINTS:
                continue
            if _RE_TORSO.fullmatch(j.name):
                torso.append(j.name)
            elif m := _RE_ARM.fullmatch(j.name):
                arms[m.group(1)].append((int(m.group(2)), j.name))
            elif m := _RE_HEAD.fullmatch(j.name):
                head.append((int(m.group(1)), j.name))
            elif _RE_FINGER.fullmatch(j.name):
                fingers.append(j.name)
            else:
                other.append(j.name)
        # lift before yaw (and before any other torso joint); stable otherwise
        groups["torso"] = sorted(torso, key=lambda n: 0 if "lift" in n else 1)
        groups["arm_left"] = [n for _, n in sorted(arms["left"])]
        groups["arm_right"] = [n for _, n in sorted(arms["right"])]
        groups["head"] = [n for _, n in sorted(head)]
        groups["fingers"] = fingers
        if other:
            groups["other"] = other
        bad = {
            "base_x": "prismatic", "base_y": "prismatic",
        }
        for j in movable:
            if j.name in bad and j.type != bad[j.name]:
                raise UrdfError(f"{src}: joint {j.name!r} must be prismatic, got {j.type!r}")
            if j.name == "base_yaw" and j.type not in ("revolute", "continuous"):
                raise UrdfError(f"{src}: joint 'base_yaw' must be revolute or continuous")
        return groups

    def _build_limits(self) -> None:
        lower, upper, vmax = [], [], []
        for n in self.q_names:
            if n in BASE_JOINTS:
                lower.append(-math.inf)
                upper.append(math.inf)
                vmax.append(self._base_angular_max if n == "base_yaw" else self._base_linear_max)
                continue
            j = self._joints[n]
            lower.append(j.lower)
            upper.append(j.upper)
            vmax.append(j.velocity if j.velocity > 0 else math.inf)
        self.q_lower = np.array(lower)
        self.q_upper = np.array(upper)
        self.qdot_max = np.array(vmax)
        base = {
            "base_v": self._base_linear_max,
            "base_vx": self._base_linear_max,
            "base_vy": self._base_linear_max,
            "base_omega": self._base_angular_max,
        }
        self.zeta_max = np.array(
            [base[n] if n in base else self.qdot_max[self._q_idx[n]] for n in self.zeta_names]
        )

    def _parse_home(self, home, src: str) -> np.ndarray:
        if not isinstance(home, dict):
            raise ControlError(f"{src}: robot.yaml home must be a mapping joint -> value")
        q = np.zeros(self.nq)
        for name, value in home.items():
            if name not in self._q_idx:
                raise ControlError(
                    f"{src}: robot.yaml home names unknown joint {name!r}; "
                    f"{self._suggest(name, self.q_names)}"
                )
            i = self._q_idx[name]
            v = float(value)
            if not self.q_lower[i] - 1e-9 <= v <= self.q_upper[i] + 1e-9:
                raise ControlError(
                    f"{src}: robot.yaml home {name}={v} is outside its limits "
                    f"[{self.q_lower[i]}, {self.q_upper[i]}]"
                )
            q[i] = v
        return q

    def _parse_camera(self, camera, user_cfg: dict, src: str) -> str | None:
        if camera in self._frame_set:
            return camera
        if "camera_frame" in user_cfg:
            raise FrameNotFound(
                f"{src}: robot.yaml camera_frame {camera!r} is not a link; "
                f"{self._suggest(camera, self.frame_names)}"
            )
        return None

    def _parse_primitives(
        self, prims, src: str
    ) -> dict[str, tuple[str, np.ndarray, np.ndarray, float]]:
        if not isinstance(prims, dict):
            raise ControlError(f"{src}: robot.yaml self_collision_primitives must be a mapping")
        out = {}
        for pname, spec in prims.items():
            where = f"{src}: robot.yaml self_collision_primitives.{pname}"
            if not isinstance(spec, dict) or set(spec) != {"link", "a", "b", "radius"}:
                raise ControlError(f"{where}: needs exactly the keys link, a, b, radius")
            if spec["link"] not in self._frame_set:
                raise FrameNotFound(
                    f"{where}: link {spec['link']!r} is not a link; "
                    f"{self._suggest(spec['link'], self.frame_names)}"
                )
            a = np.asarray(spec["a"], dtype=float)
            b = np.asarray(spec["b"], dtype=float)
            radius = float(spec["radius"])
            if a.shape != (3,) or b.shape != (3,) or not radius > 0:
                raise ControlError(f"{where}: a and b must be 3 numbers [m], radius > 0 [m]")
            out[pname] = (spec["link"], a, b, radius)
        return out

    def _build_symbolic(self) -> None:
        """Compose the FK of every link once (SX), and the joint axes/positions in world."""
        q = ca.SX.sym("q", self.nq)
        self._q_sym = q
        rot: dict[str, ca.SX] = {self.urdf.root: ca.SX.eye(3)}
        pos: dict[str, ca.SX] = {self.urdf.root: ca.SX.zeros(3, 1)}
        # per movable joint: (q index, type, world axis z_j, world position p_j)
        self._joint_world: dict[str, tuple[int, str, ca.SX, ca.SX]] = {}
        for j in self.urdf.topological_joints():
            r_parent, p_parent = rot[j.parent], pos[j.parent]
            r0 = ca.DM(_snap(rpy_to_matrix(j.origin_rpy)))
            p0 = ca.DM(_snap(j.origin_xyz))
            r_joint = r_parent @ r0
            p_joint = p_parent + r_parent @ p0
            if j.movable:
                i = self._q_idx[j.name]
                axis = _snap(j.axis)
                z_world = r_joint @ ca.DM(axis)
                if j.type == "prismatic":
                    rot[j.child] = r_joint
                    pos[j.child] = p_joint + z_world * q[i]
                else:
                    rot[j.child] = r_joint @ _axis_rotation_expr(axis, q[i])
                    pos[j.child] = p_joint
                self._joint_world[j.name] = (i, j.type, z_world, p_joint)
            else:
                rot[j.child], pos[j.child] = r_joint, p_joint
        self._rot_sym, self._pos_sym = rot, pos

        s = ca.SX.zeros(self.nq, self.nzeta)
        nb = self._n_base_zeta
        if self.base_type != "fixed":
            ix, iy, iyaw = (self._q_idx[n] for n in BASE_JOINTS)
            c, sn = ca.cos(q[iyaw]), ca.sin(q[iyaw])
            s[ix, 0], s[iy, 0] = c, sn
            if self.base_type == "omnidirectional":
                s[ix, 1], s[iy, 1] = -sn, c
            s[iyaw, nb - 1] = 1.0
        for k, qi in enumerate(self._zeta_joint_q):
            s[int(qi), nb + k] = 1.0
        self._s_sym = s

    def _check_base(self, src: str) -> None:
        """The S(q) base map assumes world-x/world-y slides and a yaw about world z."""
        if self.base_type == "fixed":
            return
        rng = np.random.default_rng(0)  # fixed seed: a structural check, not a random choice
        qs = rng.uniform(-1.0, 1.0, size=self.nq)
        expected = {"base_x": [1, 0, 0], "base_y": [0, 1, 0], "base_yaw": [0, 0, 1]}
        for n, want in expected.items():
            z = ca.Function("z", [self._q_sym], [self._joint_world[n][2]])(qs).full().ravel()
            if not np.allclose(z, want, atol=1e-9):
                raise UrdfError(
                    f"{src}: joint {n!r} must move along/about world {want} at every q, "
                    f"found axis {np.round(z, 6).tolist()}; chain world→base_x→base_y→base_yaw"
                )

    # --------------------------------------------------------------------------- names / limits

    @staticmethod
    def _suggest(name: str, valid: Sequence[str]) -> str:
        close = difflib.get_close_matches(str(name), list(valid), n=3, cutoff=0.5)
        hint = f"close matches: {', '.join(close)}; " if close else ""
        return f"{hint}valid names: {', '.join(valid)}"

    def _check_frame(self, frame: str) -> str:
        if frame not in self._frame_set:
            raise FrameNotFound(
                f"unknown frame {frame!r} in robot {self.name!r}; "
                f"{self._suggest(frame, self.frame_names)}"
            )
        return frame

    def q_index(self, name: str) -> int:
        """Index of joint ``name`` in ``q``."""
        try:
            return self._q_idx[name]
        except KeyError:
            raise ControlError(
                f"{name!r} is not a q entry of robot {self.name!r}; "
                f"{self._suggest(name, self.q_names)}"
            ) from None

    def zeta_index(self, name: str) -> int:
        """Index of ``name`` in ``ζ``."""
        try:
            return self._zeta_idx[name]
        except KeyError:
            raise ControlError(
                f"{name!r} is not a zeta entry of robot {self.name!r}; "
                f"{self._suggest(name, self.zeta_names)}"
            ) from None

    def home_q(self) -> np.ndarray:
        """Home configuration (nq,) from robot.yaml; joints it does not name are 0."""
        return self._home.copy()

    def _side_frame(self, side: str, pattern: str) -> str:
        if side not in SIDES:
            raise ControlError(f"side must be one of {', '.join(SIDES)}, got {side!r}")
        return self._check_frame(pattern.format(side=side))

    def tcp_frame(self, side: str) -> str:
        """Tool-centre point between the fingertips (z approach, x closing direction)."""
        return self._side_frame(side, "arm_{side}_tcp_link")

    def flange_frame(self, side: str) -> str:
        """Arm flange (TIAGo ``arm_tool_link``)."""
        return self._side_frame(side, "arm_{side}_tool_link")

    def elbow_frame(self, side: str) -> str:
        """Elbow point E: arm_4 joint origin."""
        return self._side_frame(side, "arm_{side}_elbow_link")

    def wrist_frame(self, side: str) -> str:
        """Wrist centre W: arm_6 joint origin."""
        return self._side_frame(side, "arm_{side}_wrist_link")

    def shoulder_frame(self, side: str) -> str:
        """Shoulder S: where the axes of joints 2 and 3 meet."""
        return self._side_frame(side, "arm_{side}_shoulder_link")

    def mount_frame(self, side: str) -> str:
        """Arm base B: arm_1 joint origin."""
        return self._side_frame(side, "arm_{side}_mount_link")

    def chain_joints(self, frame: str) -> list[str]:
        """Movable joints between the root and ``frame`` (root first)."""
        return [j.name for j in self.urdf.chain(self._check_frame(frame)) if j.movable]

    # ------------------------------------------------------------------------ symbolic building

    def _jacobian_q_sym(self, frame: str, point_sym) -> ca.SX:
        """6 × nq Jacobian of the point ``point_sym`` (in frame coordinates), world-aligned."""
        rot, pos = self._rot_sym[frame], self._pos_sym[frame]
        p = pos + rot @ point_sym
        jac = ca.SX.zeros(6, self.nq)
        for name in self.chain_joints(frame):
            i, jtype, z, p_j = self._joint_world[name]
            if jtype == "prismatic":
                jac[0:3, i] = z
            else:
                jac[0:3, i] = ca.cross(z, p - p_j)
                jac[3:6, i] = z
        return jac

    def _get_pose_fun(self, frame: str) -> ca.Function:
        f = self._pose_fun.get(frame)
        if f is None:
            rot, pos = self._rot_sym[self._check_frame(frame)], self._pos_sym[frame]
            pose = ca.vertcat(ca.horzcat(rot, pos), ca.DM([[0, 0, 0, 1]]))
            f = ca.Function(f"pose_{frame}", [self._q_sym], [ca.densify(pose)], ["q"], ["pose"])
            self._pose_fun[frame] = f
        return f

    def _get_jac_fun(self, frame: str, wrt: str = "zeta") -> ca.Function:
        cache = self._jac_fun if wrt == "zeta" else self._jacq_fun
        f = cache.get(frame)
        if f is None:
            self._check_frame(frame)
            point = ca.SX.sym("point", 3)
            jac = self._jacobian_q_sym(frame, point)
            if wrt == "zeta":
                jac = jac @ self._s_sym
            f = ca.Function(
                f"jac_{wrt}_{frame}", [self._q_sym, point], [ca.densify(jac)], ["q", "point"],
                ["jacobian"],
            )
            cache[frame] = f
        return f

    def _get_fast(self, key: tuple) -> _FastFunction:
        fast = self._fast.get(key)
        if fast is not None:
            return fast
        kind, frames = key[0], key[1:]
        if kind == "pose":
            fun = self._get_pose_fun(frames[0])
        elif kind == "jac":
            fun = self._get_jac_fun(frames[0])
        elif kind == "jacq":
            fun = self._get_jac_fun(frames[0], wrt="q")
        elif kind == "multipose":   # several frames' poses, without their Jacobians
            outs = [self._get_pose_fun(f)(self._q_sym) for f in frames]
            fun = ca.Function(f"{kind}_" + "_".join(frames), [self._q_sym], outs)
        elif kind in ("multi", "multijac"):
            # several frames in one Function: (poses, then) Jacobians, each a separate output
            zero = ca.DM.zeros(3, 1)
            outs = [self._get_pose_fun(f)(self._q_sym) for f in frames] if kind == "multi" else []
            outs += [self._get_jac_fun(f)(self._q_sym, zero) for f in frames]
            fun = ca.Function(f"{kind}_" + "_".join(frames), [self._q_sym], outs)
        elif kind == "qdot":
            fun = self._s_fun
        else:  # pragma: no cover - internal keys only
            raise ControlError(f"internal: unknown function kind {kind!r}")
        fast = _FastFunction(fun)
        self._fast[key] = fast
        return fast

    # --------------------------------------------------------------------------------- numeric

    def _q_array(self, q) -> np.ndarray:
        arr = np.asarray(q, dtype=float).reshape(-1)
        if arr.shape != (self.nq,):
            raise ControlError(
                f"q must have {self.nq} entries ({', '.join(self.q_names)}), "
                f"got shape {np.shape(q)}"
            )
        return arr

    @staticmethod
    def _point_array(point) -> np.ndarray:
        if point is None:
            return np.zeros(3)
        arr = np.asarray(point, dtype=float).reshape(-1)
        if arr.shape != (3,):
            raise ControlError(
                f"point must be 3 coordinates [m] in the frame, got shape {np.shape(point)}"
            )
        return arr

    def frame_pose(self, frame: str, q) -> np.ndarray:
        """``frame_to_world`` (4, 4) homogeneous transform [m] at configuration ``q``."""
        return self._get_fast(("pose", self._check_frame(frame)))(self._q_array(q))[0]

    def frame_jacobian(self, frame: str, q, point=None) -> np.ndarray:
        """(6, nζ) world-aligned Jacobian ``[v; ω] = J ζ`` of ``point`` fixed to ``frame``.

        ``point``: coordinates [m] in ``frame`` (default: its origin). ``v`` is the world
        velocity of the point [m/s], ``ω`` the world angular velocity of the link [rad/s].
        """
        key = ("jac", self._check_frame(frame))
        return self._get_fast(key)(self._q_array(q), self._point_array(point))[0]

    def frame_jacobian_q(self, frame: str, q, point=None) -> np.ndarray:
        """(6, nq) Jacobian with respect to ``q̇`` (every movable joint, incl. head and fingers)."""
        key = ("jacq", self._check_frame(frame))
        return self._get_fast(key)(self._q_array(q), self._point_array(point))[0]

    def frame_kinematics(
        self, frames: Sequence[str], q
    ) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Poses (4×4 each) and Jacobians (6×nζ each, at the frame origins) in one compiled call."""
        frames = tuple(self._check_frame(f) for f in frames)
        outs = self._get_fast(("multi", *frames))(self._q_array(q))
        n = len(frames)
        return outs[:n], outs[n:]

    def frame_jacobians(self, frames: Sequence[str], q) -> list[np.ndarray]:
        """Jacobians (6×nζ, at the frame origins) of several frames in one compiled call."""
        frames = tuple(self._check_frame(f) for f in frames)
        return self._get_fast(("multijac", *frames))(self._q_array(q))

    def frame_poses(self, frames: Sequence[str], q) -> list[np.ndarray]:
        """Poses (4×4 ``frame_to_world``) of several frames in one compiled call (the same
        values as :meth:`frame_kinematics`' poses, without computing the Jacobians)."""
        frames = tuple(self._check_frame(f) for f in frames)
        return self._get_fast(("multipose", *frames))(self._q_array(q))

    def zeta_to_qdot(self, q) -> np.ndarray:
        """(nq, nζ) map ``q̇ = S(q) ζ``: base model rows, identity on joints in ζ, 0 elsewhere.

        S depends on q only through the base yaw, so the last one is kept (the runner asks
        every tick, and the base stands still while the arms work)."""
        q = self._q_array(q)
        yaw = float(q[self._q_idx["base_yaw"]]) if self.base_type != "fixed" else 0.0
        cached = self._s_cache
        if cached is None or cached[0] != yaw:
            cached = self._s_cache = (yaw, self._get_fast(("qdot",))(q)[0])
        return cached[1].copy()

    def integrate(self, q, zeta, dt: float) -> np.ndarray:
        """Configuration after applying the constant velocity ``zeta`` for ``dt`` [s].

        Base: exact for constant ζ. The base moves on a circular arc (unicycle) or with a constant
        body-frame velocity while turning (omnidirectional); both give
        Δp = dt · sinc(ω dt / 2) · Rz(ψ + ω dt / 2) · v_body, Δψ = ω dt.
        Joints in ζ: ``q += dt · q̇``. Head, fingers and other joints are unchanged.
        """
        q = self._q_array(q).copy()
        zeta = np.asarray(zeta, dtype=float).reshape(-1)
        if zeta.shape != (self.nzeta,):
            raise ControlError(
                f"zeta must have {self.nzeta} entries ({', '.join(self.zeta_names)}), "
                f"got shape {np.shape(zeta)}"
            )
        dt = float(dt)
        nb = self._n_base_zeta
        if self.base_type != "fixed":
            ix, iy, iyaw = (self._q_idx[n] for n in BASE_JOINTS)
            vx = zeta[0]
            vy = zeta[1] if self.base_type == "omnidirectional" else 0.0
            turn = zeta[nb - 1] * dt
            heading = q[iyaw] + 0.5 * turn
            scale = dt * _sinc_np(0.5 * turn)
            c, s = math.cos(heading), math.sin(heading)
            q[ix] += scale * (c * vx - s * vy)
            q[iy] += scale * (s * vx + c * vy)
            q[iyaw] += turn
        q[self._zeta_joint_q] += dt * zeta[nb:]
        return q

    # -------------------------------------------------------------------------------- symbolic

    def _check_sym_q(self, q):
        if q.shape != (self.nq, 1):
            raise ControlError(f"symbolic q must be {self.nq}x1, got {q.shape}")
        return q

    def pose_expr(self, frame: str, q, point=None):
        """(p 3x1, R 3x3) of ``point`` (frame coordinates, default origin) and of the frame.

        Works for SX, MX or DM ``q`` (calls the cached Function symbolically).
        """
        pose = self._get_pose_fun(self._check_frame(frame))(self._check_sym_q(q))
        rot, pos = pose[0:3, 0:3], pose[0:3, 3]
        if point is not None:
            pos = pos + rot @ self._as_point_expr(point)
        return pos, rot

    def jacobian_expr(self, frame: str, q, point=None):
        """6 × nζ world-aligned Jacobian expression of ``point`` (see :meth:`frame_jacobian`)."""
        fun = self._get_jac_fun(self._check_frame(frame))
        return fun(self._check_sym_q(q), self._as_point_expr(point))

    def jacobian_q_expr(self, frame: str, q, point=None):
        """6 × nq Jacobian expression with respect to ``q̇``."""
        fun = self._get_jac_fun(self._check_frame(frame), wrt="q")
        return fun(self._check_sym_q(q), self._as_point_expr(point))

    def zeta_to_qdot_expr(self, q):
        """nq × nζ expression of ``S(q)``."""
        return self._s_fun(self._check_sym_q(q))

    def integrate_expr(self, q, zeta, dt):
        """CasADi version of :meth:`integrate` (``q``, ``zeta`` columns; ``dt`` scalar)."""
        self._check_sym_q(q)
        if zeta.shape != (self.nzeta, 1):
            raise ControlError(f"symbolic zeta must be {self.nzeta}x1, got {zeta.shape}")
        nb = self._n_base_zeta
        rows = [q[i] for i in range(self.nq)]
        if self.base_type != "fixed":
            ix, iy, iyaw = (self._q_idx[n] for n in BASE_JOINTS)
            vx = zeta[0]
            vy = zeta[1] if self.base_type == "omnidirectional" else 0.0
            turn = zeta[nb - 1] * dt
            heading = q[iyaw] + 0.5 * turn
            scale = dt * _sinc_expr(0.5 * turn)
            c, s = ca.cos(heading), ca.sin(heading)
            rows[ix] = q[ix] + scale * (c * vx - s * vy)
            rows[iy] = q[iy] + scale * (s * vx + c * vy)
            rows[iyaw] = q[iyaw] + turn
        for k, qi in enumerate(self._zeta_joint_q):
            rows[int(qi)] = q[int(qi)] + dt * zeta[nb + k]
        return ca.vertcat(*rows)

    @staticmethod
    def _as_point_expr(point):
        if point is None:
            return ca.DM.zeros(3, 1)
        if isinstance(point, (ca.SX, ca.MX, ca.DM)):
            if point.shape == (1, 3):
                return point.T
            if point.shape != (3, 1):
                raise ControlError(f"point must be 3x1, got {point.shape}")
            return point
        return ca.DM(RobotModel._point_array(point))

    def __reduce__(self):
        # The compiled Functions write into numpy buffers that cannot be pickled; rebuild instead
        # (e.g. when a model is sent to a worker process).
        return (RobotModel, self._init_args)

    def __repr__(self) -> str:
        return (
            f"RobotModel({self.name!r}, base={self.base_type}, nq={self.nq}, nzeta={self.nzeta}, "
            f"frames={len(self.frame_names)})"
        )
