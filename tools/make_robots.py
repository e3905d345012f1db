"""Generate the three robot URDFs and their ``robot.yaml`` files under ``assets/robots/``.

Run from the repository root::

    /work/venv/bin/python tools/make_robots.py            # write every robot
    /work/venv/bin/python tools/make_robots.py --check    # fail if a committed file differs

The kinematic numbers come from the public robot descriptions summarised in
``shared/reference/robots.md`` (sections A.2-A.4 for TIAGo++, A.6 for Kinova MOVO / Jaco2).
Every number that is the project's own choice is a named constant in the
``# ---- project's choices`` blocks below and is listed again in the robot's README.md.
Geometry is built from primitives only: visual shapes and collision shapes are separate lists,
and each link's inertial is the composite of its solid visual primitives (mass shared by
volume, parallel-axis theorem), so it is a physical tensor.

URDF joint convention (robots.md A.2): child = parent * T(xyz) * R(rpy) * Rz(q) with
R(rpy) = Rz(yaw) Ry(pitch) Rx(roll); SI units throughout.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
ROBOTS_DIR = ROOT / "assets" / "robots"

PI = math.pi
DEG = PI / 180.0

# ---------------------------------------------------------------------------------------------
# Materials (project's choice: white/grey body, dark joints, black camera bar)
MATERIALS = {
    "white": (0.93, 0.93, 0.92, 1.0),
    "light_grey": (0.78, 0.79, 0.80, 1.0),
    "grey": (0.55, 0.56, 0.58, 1.0),
    "dark": (0.16, 0.17, 0.19, 1.0),
    "black": (0.04, 0.04, 0.05, 1.0),
    "lens": (0.10, 0.22, 0.45, 1.0),
    "steel": (0.70, 0.74, 0.78, 1.0),
    "accent": (0.95, 0.55, 0.10, 1.0),
    "tyre": (0.08, 0.08, 0.08, 1.0),
}

# ---- project's choices: common to every robot -----------------------------------------------
BASE_TRAVEL_M = 1.0e3  # base_x / base_y prismatic range +-1 km: "unbounded" for a field
BASE_EFFORT = 1.0e5  # N or N m: generous planar base motors, the base is moved kinematically
BASE_JOINT_VELOCITY = 10.0  # m/s, rad/s: URDF ceiling only; robot.yaml holds the real limits
MARKER_MASS = 1.0e-3  # kg, tiny inertial of marker / intermediate links
MARKER_INERTIA = 1.0e-7  # kg m^2
FINGER_OPEN_M = 0.04  # each finger travel 0 (closed) .. 0.04 m (open)
FINGER_EFFORT_N = 40.0
FINGER_VELOCITY = 0.10  # m/s
TCP_OFFSET_M = 0.16  # TCP along the approach axis (flange x for TIAGo tool links) from the flange
# tool geometry in the flange frame: x = approach, y = finger motion, z = x cross y
PALM_START, PALM_END = 0.010, 0.080  # m along x
PALM_SIZE_YZ = (0.10, 0.06)
FINGER_LENGTH, FINGER_THICK, FINGER_HEIGHT = 0.10, 0.012, 0.022
FINGER_CLOSED_GAP = 0.001  # m between each finger's inner face and the TCP plane when closed
BLADE_SIZE = (0.085, 0.030, 0.003)  # m, thin cutting plate above the fingers (farming_robot)
BLADE_Z = 0.0145  # m above the finger plane: clears the fingers (half height 0.011)
HOME_FINGERS_M = 0.04  # fingers open in the home configuration
PALM_MASS, FINGER_MASS, BLADE_MASS = 0.45, 0.05, 0.03  # kg (palm includes the flange disc)


# ---------------------------------------------------------------------------------------------
# Small rigid-body helpers
def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=float)


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=float)


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=float)


def rpy_matrix(rpy) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return rot_z(rpy[2]) @ rot_y(rpy[1]) @ rot_x(rpy[0])


def matrix_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rpy_matrix` (pitch in [-pi/2, pi/2])."""
    pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    if abs(R[2, 0]) < 1.0 - 1e-12:
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: put everything into yaw
        roll = 0.0
        yaw = math.atan2(-R[0, 1], R[1, 1])
    return (roll, pitch, yaw)


def transform(xyz, rpy) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(rpy)
    T[:3, 3] = xyz
    return T


def z_to(direction) -> np.ndarray:
    """Rotation taking +z onto ``direction`` (shortest arc)."""
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ d)
    if c > 1.0 - 1e-12:
        return np.eye(3)
    if c < -1.0 + 1e-12:
        return rot_x(PI)
    v = np.cross(z, d)
    s = np.linalg.norm(v)
    k = v / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    ang = math.atan2(s, c)
    return np.eye(3) + math.sin(ang) * K + (1 - math.cos(ang)) * K @ K


# ---------------------------------------------------------------------------------------------
# Robot description data model
@dataclass(frozen=True)
class Shape:
    """One primitive: box dims (x, y, z); cylinder (radius, length) along its z; sphere (r,)."""

    kind: str
    dims: tuple
    xyz: tuple = (0.0, 0.0, 0.0)
    rpy: tuple = (0.0, 0.0, 0.0)
    material: str = "white"

    def __post_init__(self) -> None:
        if self.kind not in ("box", "cylinder", "sphere") or len(self.rpy) != 3:
            raise ValueError(f"bad shape {self}")
        if self.material not in MATERIALS or any(d <= 0 for d in self.dims):
            raise ValueError(f"bad shape {self}")

    def volume(self) -> float:
        if self.kind == "box":
            return float(np.prod(self.dims))
        if self.kind == "cylinder":
            r, h = self.dims
            return PI * r * r * h
        return 4.0 / 3.0 * PI * self.dims[0] ** 3

    def inertia_unit_mass(self) -> np.ndarray:
        """Inertia tensor about the shape's own centre, in its own frame, for 1 kg."""
        if self.kind == "box":
            x, y, z = self.dims
            return np.diag([y * y + z * z, x * x + z * z, x * x + y * y]) / 12.0
        if self.kind == "cylinder":
            r, h = self.dims
            i_side = (3 * r * r + h * h) / 12.0
            return np.diag([i_side, i_side, r * r / 2.0])
        r = self.dims[0]
        return np.eye(3) * 0.4 * r * r


def segment(p0, p1, radius, material="white", trim0=0.0, trim1=0.0) -> Shape | None:
    """Cylinder from ``p0`` to ``p1`` (shortened by ``trim0``/``trim1``); None when degenerate."""
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    d = p1 - p0
    length = float(np.linalg.norm(d))
    if length - trim0 - trim1 < 1e-3:
        return None
    u = d / length
    a = p0 + trim0 * u
    b = p1 - trim1 * u
    return Shape(
        "cylinder",
        (radius, float(np.linalg.norm(b - a))),
        tuple((a + b) / 2.0),
        matrix_rpy(z_to(u)),
        material,
    )


def cyl_along(axis: str, radius, length, xyz=(0, 0, 0), material="dark") -> Shape:
    rpy = {"x": (0.0, PI / 2, 0.0), "y": (-PI / 2, 0.0, 0.0), "z": (0.0, 0.0, 0.0)}[axis]
    return Shape("cylinder", (radius, length), tuple(xyz), rpy, material)


@dataclass
class Link:
    name: str
    mass: float = MARKER_MASS
    visuals: list[Shape] = field(default_factory=list)
    collisions: list[Shape] = field(default_factory=list)
    mass_shapes: list[Shape] | None = None  # default: the visuals

    def inertial(self) -> tuple[np.ndarray, np.ndarray]:
        """(centre of mass (3,), inertia about it (3, 3)) in the link frame [m, kg m^2]."""
        shapes = self.visuals if self.mass_shapes is None else self.mass_shapes
        if not shapes or self.mass <= MARKER_MASS:
            return np.zeros(3), np.eye(3) * MARKER_INERTIA
        vols = np.array([s.volume() for s in shapes])
        masses = self.mass * vols / vols.sum()
        com = sum(m * np.asarray(s.xyz) for m, s in zip(masses, shapes)) / self.mass
        inertia = np.zeros((3, 3))
        for m, s in zip(masses, shapes):
            R = rpy_matrix(s.rpy)
            d = np.asarray(s.xyz) - com
            inertia += m * (R @ s.inertia_unit_mass() @ R.T)
            inertia += m * (float(d @ d) * np.eye(3) - np.outer(d, d))
        return com, inertia


@dataclass
class Joint:
    name: str
    type: str  # fixed | revolute | continuous | prismatic
    parent: str
    child: str
    xyz: tuple = (0.0, 0.0, 0.0)
    rpy: tuple = (0.0, 0.0, 0.0)
    axis: tuple = (0.0, 0.0, 1.0)
    lower: float | None = None
    upper: float | None = None
    effort: float | None = None
    velocity: float | None = None


@dataclass
class Robot:
    name: str
    links: dict[str, Link] = field(default_factory=dict)
    joints: list[Joint] = field(default_factory=list)

    def link(self, name: str, **kw) -> Link:
        if name in self.links:
            raise ValueError(f"duplicate link {name}")
        self.links[name] = Link(name, **kw)
        return self.links[name]

    def joint(self, name: str, type_: str, parent: str, child: str, **kw) -> Joint:
        if any(j.name == name for j in self.joints):
            raise ValueError(f"duplicate joint {name}")
        j = Joint(name, type_, parent, child, **kw)
        self.joints.append(j)
        return j

    def marker(self, name: str, parent: str, xyz=(0, 0, 0), rpy=(0, 0, 0)) -> None:
        """A geometry-free frame on ``parent`` (fixed joint ``<name minus _link>_joint``)."""
        self.link(name)
        self.joint(name.removesuffix("_link") + "_joint", "fixed", parent, name, xyz=xyz, rpy=rpy)

    # ---- forward kinematics (used for self-checks and robot.yaml numbers) -------------------
    def fk(self, q: dict[str, float]) -> dict[str, np.ndarray]:
        """Pose of every link in ``world`` for joint values ``q`` (absent joints 0)."""
        poses = {"world": np.eye(4)}
        pending = list(self.joints)
        while pending:
            rest = []
            for j in pending:
                if j.parent not in poses:
                    rest.append(j)
                    continue
                T = poses[j.parent] @ transform(j.xyz, j.rpy)
                v = q.get(j.name, 0.0)
                axis = np.asarray(j.axis, dtype=float)
                M = np.eye(4)
                if j.type in ("revolute", "continuous"):
                    k = axis / np.linalg.norm(axis)
                    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
                    M[:3, :3] = np.eye(3) + math.sin(v) * K + (1 - math.cos(v)) * K @ K
                elif j.type == "prismatic":
                    M[:3, 3] = axis * v
                poses[j.child] = T @ M
            if len(rest) == len(pending):
                raise ValueError(f"disconnected joints: {[j.name for j in rest]}")
            pending = rest
        return poses

    # ---- URDF output -------------------------------------------------------------------------
    def to_urdf(self) -> str:
        def f(v: float) -> str:
            v = float(v)
            if abs(v) < 1e-15:
                v = 0.0
            return f"{v:.15g}"

        def vec(vs) -> str:
            return " ".join(f(v) for v in vs)

        def geom(s: Shape) -> str:
            if s.kind == "box":
                return f'<box size="{vec(s.dims)}"/>'
            if s.kind == "cylinder":
                return f'<cylinder radius="{f(s.dims[0])}" length="{f(s.dims[1])}"/>'
            return f'<sphere radius="{f(s.dims[0])}"/>'

        out = [
            '<?xml version="1.0"?>',
            f"<!-- {self.name}: generated by tools/make_robots.py; do not edit by hand. -->",
            "<!-- Sources and project's choices: README.md beside this file. SI units. -->",
            f'<robot name="{self.name}">',
        ]
        for mname, rgba in MATERIALS.items():
            out.append(f'  <material name="{mname}"><color rgba="{vec(rgba)}"/></material>')
        for link in self.links.values():
            out.append(f'  <link name="{link.name}">')
            if link.name != "world":
                com, inertia = link.inertial()
                mass = link.mass if (link.visuals or link.mass_shapes) else MARKER_MASS
                out.append("    <inertial>")
                out.append(f'      <origin xyz="{vec(com)}" rpy="0 0 0"/>')
                out.append(f'      <mass value="{f(mass)}"/>')
                i = inertia
                out.append(
                    f'      <inertia ixx="{f(i[0, 0])}" ixy="{f(i[0, 1])}" ixz="{f(i[0, 2])}" '
                    f'iyy="{f(i[1, 1])}" iyz="{f(i[1, 2])}" izz="{f(i[2, 2])}"/>'
                )
                out.append("    </inertial>")
            for s in link.visuals:
                out.append("    <visual>")
                out.append(f'      <origin xyz="{vec(s.xyz)}" rpy="{vec(s.rpy)}"/>')
                out.append(f"      <geometry>{geom(s)}</geometry>")
                out.append(f'      <material name="{s.material}"/>')
                out.append("    </visual>")
            for s in link.collisions:
                out.append("    <collision>")
                out.append(f'      <origin xyz="{vec(s.xyz)}" rpy="{vec(s.rpy)}"/>')
                out.append(f"      <geometry>{geom(s)}</geometry>")
                out.append("    </collision>")
            out.append("  </link>")
        for j in self.joints:
            out.append(f'  <joint name="{j.name}" type="{j.type}">')
            out.append(f'    <parent link="{j.parent}"/>')
            out.append(f'    <child link="{j.child}"/>')
            out.append(f'    <origin xyz="{vec(j.xyz)}" rpy="{vec(j.rpy)}"/>')
            if j.type != "fixed":
                out.append(f'    <axis xyz="{vec(j.axis)}"/>')
                lim = f'effort="{f(j.effort)}" velocity="{f(j.velocity)}"'
                if j.type != "continuous":
                    lim = f'lower="{f(j.lower)}" upper="{f(j.upper)}" ' + lim
                out.append(f"    <limit {lim}/>")
            out.append("  </joint>")
        out.append("</robot>")
        return "\n".join(out) + "\n"


# ---------------------------------------------------------------------------------------------
# Shared building blocks
def add_planar_base(robot: Robot) -> None:
    """world -> base_x -> base_y -> base_yaw -> base_footprint (docs/CONTRACTS.md section 1)."""
    robot.link("world")
    robot.link("base_x_link")
    robot.link("base_y_link")
    robot.link("base_footprint")
    lim = dict(effort=BASE_EFFORT, velocity=BASE_JOINT_VELOCITY)
    robot.joint(
        "base_x",
        "prismatic",
        "world",
        "base_x_link",
        axis=(1, 0, 0),
        lower=-BASE_TRAVEL_M,
        upper=BASE_TRAVEL_M,
        **lim,
    )
    robot.joint(
        "base_y",
        "prismatic",
        "base_x_link",
        "base_y_link",
        axis=(0, 1, 0),
        lower=-BASE_TRAVEL_M,
        upper=BASE_TRAVEL_M,
        **lim,
    )
    robot.joint("base_yaw", "continuous", "base_y_link", "base_footprint", axis=(0, 0, 1), **lim)


def add_head(robot: Robot, parent: str, mount_xyz, head: dict) -> None:
    """Pan/tilt head with the camera bar, TIAGo names and frames (robots.md A.4)."""
    robot.link(
        "head_1_link",
        mass=head["pan_mass"],
        visuals=[
            cyl_along("z", 0.035, head["neck_length"], (0, 0, head["neck_length"] / 2), "dark")
        ],
        collisions=[],
    )
    robot.joint(
        "head_1_joint",
        "revolute",
        parent,
        "head_1_link",
        xyz=mount_xyz,
        axis=(0, 0, 1),
        lower=head["pan"][0],
        upper=head["pan"][1],
        effort=head["pan"][2],
        velocity=head["pan"][3],
    )
    # head_2_link: rpy (90 deg, 0, 0) => its y is "up" and its z is the torso's -y
    hx0, hx1 = head["box_x"]
    hup0, hup1 = head["box_up"]
    hw = head["box_width"]
    shell = Shape("box", (hx1 - hx0, hup1 - hup0, hw), ((hx0 + hx1) / 2, (hup0 + hup1) / 2, 0.0))
    ears = [
        cyl_along("z", 0.032, hw + 0.012, ((hx0 + hx1) / 2 - 0.01, 0.0, 0.0), "dark"),
    ]
    visor = Shape(
        "box",
        (0.012, hup1 - hup0 - 0.03, hw - 0.03),
        (hx1 - 0.004, (hup0 + hup1) / 2 + 0.005, 0.0),
        material="light_grey",
    )
    robot.link(
        "head_2_link",
        mass=head["tilt_mass"],
        visuals=[shell, visor, *ears],
        collisions=[Shape("box", shell.dims, shell.xyz)],
        mass_shapes=[shell],
    )
    robot.joint(
        "head_2_joint",
        "revolute",
        "head_1_link",
        "head_2_link",
        xyz=head["tilt_xyz"],
        rpy=(PI / 2, 0, 0),
        axis=(0, 0, 1),
        lower=head["tilt"][0],
        upper=head["tilt"][1],
        effort=head["tilt"][2],
        velocity=head["tilt"][3],
    )
    # camera bar in xtion_link (x forward, y left, z up at zero pan/tilt)
    bar = Shape("box", head["bar_size"], (0.0, 0.0, 0.0), material="black")
    lens_x = head["bar_size"][0] / 2 + 0.001
    lenses = [cyl_along("x", 0.0085, 0.004, (lens_x, y, 0.0), "lens") for y in head["lens_y"]]
    robot.link("xtion_link", mass=head["camera_mass"], visuals=[bar, *lenses], mass_shapes=[bar])
    robot.joint(
        "xtion_joint",
        "fixed",
        "head_2_link",
        "xtion_link",
        xyz=head["camera_xyz"],
        rpy=head["camera_rpy"],
    )
    robot.marker("xtion_rgb_frame", "xtion_link", xyz=(0.0, head["rgb_offset_y"], 0.0))
    robot.marker("xtion_optical_frame", "xtion_rgb_frame", rpy=(-PI / 2, 0.0, -PI / 2))


def add_tool(robot: Robot, side: str, flange: str, blade: bool) -> None:
    """Palm, two prismatic fingers, optional blade and the TCP marker on the flange link.

    Flange frame: x = approach (out of the wrist), y = finger motion, z = x cross y.
    TCP frame (CONTRACTS.md): z along the approach, x along the finger closing axis.
    """
    palm = Shape(
        "box",
        (PALM_END - PALM_START, *PALM_SIZE_YZ),
        ((PALM_START + PALM_END) / 2, 0.0, 0.0),
        material="grey",
    )
    flange_disc = cyl_along("x", 0.034, PALM_START, (PALM_START / 2, 0, 0), "dark")
    link = robot.links[flange]
    link.visuals += [flange_disc, palm]
    link.collisions += [palm]
    link.mass = PALM_MASS
    for finger, sign in (("left", 1.0), ("right", -1.0)):
        name = f"gripper_{side}_{finger}_finger"
        box = Shape(
            "box",
            (FINGER_LENGTH, FINGER_THICK, FINGER_HEIGHT),
            (FINGER_LENGTH / 2, 0.0, 0.0),
            material="dark",
        )
        pad = Shape(
            "box",
            (FINGER_LENGTH * 0.45, 0.002, FINGER_HEIGHT * 0.8),
            (FINGER_LENGTH * 0.72, -sign * (FINGER_THICK / 2 + 0.0005), 0.0),
            material="accent",
        )
        # collision box shrunk by 1 mm so closed fingers never touch each other
        coll = Shape(
            "box", (FINGER_LENGTH, FINGER_THICK - 0.002, FINGER_HEIGHT), (FINGER_LENGTH / 2, 0, 0)
        )
        robot.link(
            f"{name}_link",
            mass=FINGER_MASS,
            visuals=[box, pad],
            collisions=[coll],
            mass_shapes=[box],
        )
        robot.joint(
            f"{name}_joint",
            "prismatic",
            flange,
            f"{name}_link",
            xyz=(PALM_END, sign * (FINGER_CLOSED_GAP + FINGER_THICK / 2), 0.0),
            axis=(0.0, sign, 0.0),
            lower=0.0,
            upper=FINGER_OPEN_M,
            effort=FINGER_EFFORT_N,
            velocity=FINGER_VELOCITY,
        )
    if blade:
        plate = Shape("box", BLADE_SIZE, (BLADE_SIZE[0] / 2, 0.0, 0.0), material="steel")
        robot.link(
            f"gripper_{side}_blade_link", mass=BLADE_MASS, visuals=[plate], collisions=[plate]
        )
        robot.joint(
            f"gripper_{side}_blade_joint",
            "fixed",
            flange,
            f"gripper_{side}_blade_link",
            xyz=(PALM_END, 0.0, BLADE_Z),
        )
    # tcp: z_tcp = x_flange, x_tcp = y_flange, y_tcp = z_flange
    R = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    robot.marker(f"arm_{side}_tcp_link", flange, xyz=(TCP_OFFSET_M, 0.0, 0.0), rpy=matrix_rpy(R))


@dataclass
class ArmStyle:
    """Visual sizes of one 7-DoF arm (project's choice)."""

    housing_radius: tuple
    housing_length: tuple
    segment_radius: tuple
    link_mass: tuple  # kg per arm_k_link


def add_arm(
    robot: Robot,
    side: str,
    parent: str,
    joints: list[Joint],
    tool_origin,
    style: ArmStyle,
    blade: bool,
    shoulder_xyz,
) -> None:
    """Seven revolute joints (given), the flange link, marker links and the tool.

    ``joints[k]`` is arm_{side}_{k+1}_joint; the child origins give the link segments.
    """
    origins = [j.xyz for j in joints[1:]] + [tool_origin[0]]
    for k, j in enumerate(joints):
        name = f"arm_{side}_{k + 1}_link"
        nxt = np.asarray(origins[k], dtype=float)
        housing = cyl_along(
            "z", style.housing_radius[k], style.housing_length[k], (0, 0, 0), "dark"
        )
        visuals = [housing]
        seg = segment(
            (0, 0, 0), nxt, style.segment_radius[k], "white" if k % 2 == 0 else "light_grey"
        )
        if seg is not None:
            visuals.append(seg)
        length = float(np.linalg.norm(nxt))
        trim = min(0.03, 0.25 * length)
        coll = segment((0, 0, 0), nxt, style.segment_radius[k] * 0.95, trim0=trim, trim1=trim)
        if coll is None or length < 0.04:
            coll = Shape("sphere", (style.housing_radius[k] * 0.8,))
        robot.link(name, mass=style.link_mass[k], visuals=visuals, collisions=[coll])
        j.parent = parent if k == 0 else f"arm_{side}_{k}_link"
        j.child = name
        robot.joints.append(j)
    flange = f"arm_{side}_tool_link"
    robot.link(flange, mass=PALM_MASS)
    robot.joint(
        f"arm_{side}_tool_joint",
        "fixed",
        f"arm_{side}_7_link",
        flange,
        xyz=tool_origin[0],
        rpy=tool_origin[1],
    )
    robot.marker(f"arm_{side}_mount_link", parent, xyz=joints[0].xyz, rpy=joints[0].rpy)
    robot.marker(f"arm_{side}_shoulder_link", f"arm_{side}_2_link", xyz=shoulder_xyz)
    robot.marker(f"arm_{side}_elbow_link", f"arm_{side}_4_link")
    robot.marker(f"arm_{side}_wrist_link", f"arm_{side}_6_link")
    add_tool(robot, side, flange, blade)


def axes_meeting_point(j2: Joint, j3: Joint) -> tuple:
    """Point (in the frame of joint 2's child) closest to both the joint-2 and joint-3 axes."""
    p1, d1 = np.zeros(3), np.array([0.0, 0.0, 1.0])
    p2 = np.asarray(j3.xyz, dtype=float)
    d2 = rpy_matrix(j3.rpy) @ np.asarray(j3.axis, dtype=float)
    # closest points of two lines
    w = p1 - p2
    a, b, c = d1 @ d1, d1 @ d2, d2 @ d2
    d, e = d1 @ w, d2 @ w
    den = a * c - b * b
    if abs(den) < 1e-12:
        raise ValueError("joint 2 and 3 axes are parallel")
    s = (b * e - c * d) / den
    t = (a * e - b * d) / den
    q1, q2 = p1 + s * d1, p2 + t * d2
    if np.linalg.norm(q1 - q2) > 1e-9:
        raise ValueError(f"joint 2 and 3 axes do not meet (gap {np.linalg.norm(q1 - q2)} m)")
    return tuple(float(v) for v in (q1 + q2) / 2)


# ---------------------------------------------------------------------------------------------
# TIAGo++ upper body (robots.md A.2-A.4)  [SRC unless tagged]
TIAGO_TORSO_LIFT_Z = 0.597  # torso_fixed_link -> torso_lift_link [SRC A.2]
TIAGO_TORSO_LIFT = (0.0, 0.35, 2000.0, 0.07)  # lower m, upper m, effort N, velocity m/s [SRC A.3]
TIAGO_MOUNTS = {  # on torso_lift_link: xyz, rpy, reflect [SRC A.2 tiago_dual table]
    "left": ((0.02556, 0.19, -0.171), (PI, 0.0, PI / 2), -1.0),
    "right": ((0.02556, -0.19, -0.171), (0.0, 0.0, -PI / 2), 1.0),
}
TIAGO_ARM_LIMITS = [  # lower rad, upper rad, effort N m, velocity rad/s [SRC A.3]
    (-1.1781, 1.5708, 43.0, 1.95),
    (-1.1781, 1.5708, 43.0, 1.95),
    (-0.7854, 3.9270, 26.0, 2.35),
    (-0.3927, 2.3562, 26.0, 2.35),
    (-2.0944, 2.0944, 3.0, 1.95),
    (-1.4137, 1.4137, 6.6, 1.76),
    (-2.0944, 2.0944, 6.6, 1.76),
]
TIAGO_HOME_ARM = [-1.1, 1.4679, 2.714, 1.7095, -1.5708, 1.37, 0.0]  # PAL home [SRC A.2]
TIAGO_HOME_TORSO = 0.15  # m [SRC A.2]
TIAGO_HEAD = {
    "pan": (-1.3090, 1.3090, 5.197, 3.0),  # [SRC A.3]
    "tilt": (-1.0472, 0.7854, 2.77, 3.0),  # [SRC A.3]
    "mount_xyz": (0.182, 0.0, 0.0),  # head_1_joint on torso_lift_link [SRC A.4]
    "tilt_xyz": (0.005, 0.0, 0.098),  # head_2_joint on head_1_link [SRC A.4]
    "camera_xyz": (0.0908, 0.08, 0.0),  # xtion_link on head_2_link [SRC A.4]
    "camera_rpy": (-PI / 2, 0.0, 0.0),  # [SRC A.4]
    "rgb_offset_y": 0.022,  # Orbbec Astra RGB frame [SRC A.4]
    # ---- project's choices (visual shape and masses) ----
    "neck_length": 0.07,
    "box_x": (-0.075, 0.085),  # head shell in head_2_link x [m]
    "box_up": (-0.005, 0.145),  # head shell in head_2_link y (= up) [m]
    "box_width": 0.20,
    "bar_size": (0.035, 0.185, 0.032),
    "lens_y": (0.022, -0.025, 0.06),
    "pan_mass": 0.6,
    "tilt_mass": 1.6,
    "camera_mass": 0.3,
}
TIAGO_ARM_STYLE = ArmStyle(  # project's choice: look and masses of the TIAGo-like arm
    housing_radius=(0.056, 0.054, 0.052, 0.05, 0.045, 0.042, 0.04),
    housing_length=(0.11, 0.105, 0.10, 0.10, 0.085, 0.08, 0.075),
    segment_radius=(0.04, 0.04, 0.04, 0.037, 0.034, 0.03, 0.03),
    link_mass=(1.7, 1.6, 1.7, 1.2, 1.1, 0.6, 0.4),
)


def tiago_arm_joints(side: str) -> tuple[list[Joint], tuple]:
    """arm_1..7 joints of one TIAGo++ arm and the flange origin (robots.md A.2, A.3)."""
    xyz, rpy, r = TIAGO_MOUNTS[side]
    spec = [
        (xyz, rpy),
        ((0.125, -0.0195, -0.031 * r), (-90 * r * DEG, 0.0, 0.0)),
        ((0.0895, 0.0, -0.0015), (-90 * DEG, (90 - 90 * r) * DEG, 90 * r * DEG)),
        ((-0.02, -0.027, -0.222 * r), (-90 * r * DEG, -90 * DEG, 0.0)),
        ((-0.162 * r, 0.02 * r, 0.027 * r), (90 * DEG, -90 * DEG, -90 * DEG)),
        ((0.0, 0.0, 0.15 * r), (0.0, -90 * DEG, -90 * DEG)),
        ((0.0, 0.0, 0.0), (90 * DEG, 0.0, 90 * DEG)),
    ]
    joints = []
    for k, ((jx, jr), (lo, hi, eff, vel)) in enumerate(zip(spec, TIAGO_ARM_LIMITS)):
        joints.append(
            Joint(
                f"arm_{side}_{k + 1}_joint",
                "revolute",
                "",
                "",
                xyz=tuple(float(v) for v in jx),
                rpy=tuple(float(v) for v in jr),
                axis=(0.0, 0.0, 1.0),
                lower=lo,
                upper=hi,
                effort=eff,
                velocity=vel,
            )
        )
    tool = ((0.0, 0.0, 0.046 * r), (90 * DEG, -90 * r * DEG, 180 * DEG))
    return joints, tool


# ---- project's choices: the farming base (both TIAGo-based robots) ---------------------------
FARM_BASE = {
    "length": 1.00,  # m
    "width": 0.56,  # m body between the wheels (0.70 m over the wheels)
    "deck_z": 0.45,  # m above ground, top of the deck
    "bottom_z": 0.12,  # m above ground, underside of the body (ground clearance)
    "wheel_radius": 0.15,  # m, base_link sits on the wheel axles (as TIAGo's PMB2 does)
    "wheel_width": 0.07,
    "wheel_x": 0.33,  # m, front/rear axle from the base centre
    "mass": 150.0,  # kg
    "torso_x": 0.15,  # m, torso column ahead of the base centre (room for the box at the back)
    "box_area_x": (-0.48, -0.06),  # m, free deck at the back for the harvest box
    # front tray for the harvest crate: it sits in front of the right arm, where the arm lowers a
    # held bunch with the torso turned little from the vine (IK-checked, see scenarios/)
    "tray_length": 0.36,  # m, beyond the front of the body
    "tray_width": 0.70,  # m, as wide as the wheels
    "tray_thickness": 0.02,  # m
}
FARM_TORSO = {
    "column_size": (0.22, 0.26, 0.34),  # torso_fixed_link column (x, y, height) [m]
    "inner_size": (0.16, 0.20),  # sliding inner column of torso_lift_link [m]
    "inner_z": (-0.60, -0.26),  # in the lift link frame [m]
    "chest_x": (-0.13, 0.11),
    "chest_z": (-0.27, -0.03),
    "chest_half_width": 0.14,
    "plate_x": (-0.13, 0.235),  # shoulder plate that carries the head
    "plate_half_width": 0.12,
    "plate_z": (-0.03, 0.0),
    "fixed_mass": 18.0,
    "lift_mass": 14.0,  # lift link incl. upper torso (tiago_farming)
    "carriage_mass": 4.0,  # farming_robot: lift carriage; the rest is the yawing upper torso
    "yaw_range": 90 * DEG,  # torso_yaw_joint +-90 deg (project's choice, robots.md A.3 GAP)
    "yaw_velocity": 0.5,  # rad/s (project's choice)
    "yaw_effort": 150.0,  # N m (project's choice)
    "turntable_radius": 0.10,
    "turntable_height": 0.02,
}


def farming_base(robot: Robot) -> None:
    b = FARM_BASE
    base_link_z = b["wheel_radius"]
    robot.link("base_link")
    robot.joint(
        "base_footprint_joint", "fixed", "base_footprint", "base_link", xyz=(0.0, 0.0, base_link_z)
    )
    z0, z1 = b["bottom_z"] - base_link_z, b["deck_z"] - base_link_z
    body = Shape(
        "box", (b["length"], b["width"], z1 - z0), (0.0, 0.0, (z0 + z1) / 2), material="light_grey"
    )
    deck = Shape(
        "box", (b["length"] - 0.02, b["width"] - 0.02, 0.01), (0, 0, z1 + 0.005), material="white"
    )
    bumper = Shape(
        "box", (0.03, b["width"] + 0.02, 0.08), (b["length"] / 2 + 0.012, 0, 0.05), material="dark"
    )
    bumper_r = Shape(
        "box", (0.03, b["width"] + 0.02, 0.08), (-b["length"] / 2 - 0.012, 0, 0.05), material="dark"
    )
    wheels = []
    wy = b["width"] / 2 + b["wheel_width"] / 2 + 0.005
    for x in (b["wheel_x"], -b["wheel_x"]):
        for y in (wy, -wy):
            wheels.append(cyl_along("y", b["wheel_radius"], b["wheel_width"], (x, y, 0.0), "tyre"))
            wheels.append(cyl_along("y", 0.07, b["wheel_width"] + 0.006, (x, y, 0.0), "grey"))
    tl, tt = b["tray_length"], b["tray_thickness"]
    tray = Shape("box", (tl, b["tray_width"], tt), (b["length"] / 2 + tl / 2, 0.0, z1 - tt / 2),
                 material="dark")
    brackets = [Shape("box", (tl, 0.03, 0.10), (b["length"] / 2 + tl / 2, y, z1 - tt - 0.05),
                      material="grey") for y in (0.4 * b["width"], -0.4 * b["width"])]
    link = robot.links["base_link"]
    link.mass = b["mass"]
    link.visuals = [body, deck, bumper, bumper_r, tray, *brackets, *wheels]
    link.collisions = [Shape("box", body.dims, body.xyz), Shape("box", tray.dims, tray.xyz)]
    link.mass_shapes = [body]
    # free deck area for the harvest box (marker at the top of the deck, centre of the area)
    bx0, bx1 = b["box_area_x"]
    robot.marker("box_mount_link", "base_link", xyz=((bx0 + bx1) / 2, 0.0, z1 + 0.01))


def farming_torso(robot: Robot, with_yaw: bool) -> str:
    """Torso column, lift and (optional) yaw; returns the link carrying arms and head."""
    b, t = FARM_BASE, FARM_TORSO
    deck_above_base_link = b["deck_z"] + 0.01 - b["wheel_radius"]
    cx, cy, ch = t["column_size"]
    column = Shape("box", (cx, cy, ch), (0.0, 0.0, ch / 2), material="white")
    collar = Shape("box", (cx + 0.02, cy + 0.02, 0.035), (0.0, 0.0, ch - 0.0125), material="dark")
    robot.link(
        "torso_fixed_link",
        mass=t["fixed_mass"],
        visuals=[column, collar],
        collisions=[Shape("box", column.dims, column.xyz)],
        mass_shapes=[column],
    )
    robot.joint(
        "torso_fixed_joint",
        "fixed",
        "base_link",
        "torso_fixed_link",
        xyz=(b["torso_x"], 0.0, deck_above_base_link),
    )
    ix, iy = t["inner_size"]
    iz0, iz1 = t["inner_z"]
    inner = Shape("box", (ix, iy, iz1 - iz0), (0.0, 0.0, (iz0 + iz1) / 2), material="grey")
    chest = _chest_shapes()
    lift_visuals = [inner] if with_yaw else [inner, *chest]
    lift_coll = [Shape("box", inner.dims, inner.xyz)]
    if not with_yaw:
        lift_coll += [Shape("box", chest[0].dims, chest[0].xyz)]
    lo, hi, eff, vel = TIAGO_TORSO_LIFT
    robot.link(
        "torso_lift_link",
        mass=t["lift_mass"] if not with_yaw else t["carriage_mass"],
        visuals=lift_visuals,
        collisions=lift_coll,
    )
    robot.joint(
        "torso_lift_joint",
        "prismatic",
        "torso_fixed_link",
        "torso_lift_link",
        xyz=(0.0, 0.0, TIAGO_TORSO_LIFT_Z),
        axis=(0, 0, 1),
        lower=lo,
        upper=hi,
        effort=eff,
        velocity=vel,
    )
    if not with_yaw:
        return "torso_lift_link"
    # turntable sits on the lift carriage; the upper body turns about the column axis
    table = cyl_along(
        "z",
        t["turntable_radius"],
        t["turntable_height"],
        (0.0, 0.0, t["chest_z"][0] - t["turntable_height"] / 2),
        "dark",
    )
    robot.links["torso_lift_link"].visuals.append(table)
    robot.link(
        "torso_yaw_link",
        mass=t["lift_mass"] - t["carriage_mass"],
        visuals=chest,
        collisions=[Shape("box", chest[0].dims, chest[0].xyz)],
    )
    robot.joint(
        "torso_yaw_joint",
        "revolute",
        "torso_lift_link",
        "torso_yaw_link",
        axis=(0, 0, 1),
        lower=-t["yaw_range"],
        upper=t["yaw_range"],
        effort=t["yaw_effort"],
        velocity=t["yaw_velocity"],
    )
    return "torso_yaw_link"


def _chest_shapes() -> list[Shape]:
    t = FARM_TORSO
    x0, x1 = t["chest_x"]
    z0, z1 = t["chest_z"]
    hw = t["chest_half_width"]
    chest = Shape(
        "box", (x1 - x0, 2 * hw, z1 - z0), ((x0 + x1) / 2, 0.0, (z0 + z1) / 2), material="white"
    )
    px0, px1 = t["plate_x"]
    pz0, pz1 = t["plate_z"]
    plate = Shape(
        "box",
        (px1 - px0, 2 * t["plate_half_width"], pz1 - pz0),
        ((px0 + px1) / 2, 0.0, (pz0 + pz1) / 2),
        material="light_grey",
    )
    logo = Shape(
        "box", (0.004, 0.16, 0.05), (x1 + 0.002, 0.0, (z0 + z1) / 2 + 0.03), material="dark"
    )
    shoulders = []
    for side in ("left", "right"):
        xyz, _, _ = TIAGO_MOUNTS[side]
        # hanger from the shoulder plate down to the top of the arm_1 motor housing
        top = t["plate_z"][0]
        bottom = xyz[2] + TIAGO_ARM_STYLE.housing_length[0] / 2
        shoulders.append(
            cyl_along("z", 0.05, top - bottom, (xyz[0], xyz[1], (top + bottom) / 2), "grey")
        )
    return [chest, plate, logo, *shoulders]


def tiago_upper_body(robot: Robot, torso_link: str, blade: bool) -> None:
    for side in ("left", "right"):
        joints, tool = tiago_arm_joints(side)
        shoulder = axes_meeting_point(joints[1], joints[2])
        add_arm(robot, side, torso_link, joints, tool, TIAGO_ARM_STYLE, blade, shoulder)
    add_head(robot, torso_link, TIAGO_HEAD["mount_xyz"], TIAGO_HEAD)


def tiago_home(with_yaw: bool) -> dict[str, float]:
    home = {"torso_lift_joint": TIAGO_HOME_TORSO}
    if with_yaw:
        home["torso_yaw_joint"] = 0.0
    for side in ("left", "right"):
        for k, v in enumerate(TIAGO_HOME_ARM):
            home[f"arm_{side}_{k + 1}_joint"] = v
    home["head_1_joint"] = 0.0
    home["head_2_joint"] = 0.0
    for side in ("left", "right"):
        for finger in ("left", "right"):
            home[f"gripper_{side}_{finger}_finger_joint"] = HOME_FINGERS_M
    return home


def build_farming_robot() -> tuple[Robot, dict]:
    robot = Robot("farming_robot")
    add_planar_base(robot)
    farming_base(robot)
    torso = farming_torso(robot, with_yaw=True)
    tiago_upper_body(robot, torso, blade=True)
    return robot, _tiago_yaml(torso, with_yaw=True)


def build_tiago_farming() -> tuple[Robot, dict]:
    robot = Robot("tiago_farming")
    add_planar_base(robot)
    farming_base(robot)
    torso = farming_torso(robot, with_yaw=False)
    # project's choice: the seed's harvesting tool with scissors (§3.2.2) so the simulated harvest
    # cuts the peduncle (its lab tool had fingers only)
    tiago_upper_body(robot, torso, blade=True)
    return robot, _tiago_yaml(torso, with_yaw=False)


# project's choice: planar base limits of the farming base and self-collision capsules
FARM_BASE_LIMITS = {"linear": 0.5, "angular": 0.6}  # m/s, rad/s


def _tiago_yaml(torso_link: str, with_yaw: bool) -> dict:
    t = FARM_TORSO
    cx = (t["chest_x"][0] + t["chest_x"][1]) / 2
    return {
        "base": "unicycle",
        "base_velocity_limits": dict(FARM_BASE_LIMITS),
        "camera_frame": "xtion_optical_frame",
        "home": tiago_home(with_yaw),
        "self_collision_primitives": {
            # vertical capsule through the chest, covering the chest box half-width
            "torso": {
                "link": torso_link,
                "a": [cx, 0.0, -0.40],
                "b": [cx, 0.0, -0.03],
                "radius": 0.15,
            },
            # across the head shell, in head_2_link (its y is up, its z is the torso's -y)
            "head": {
                "link": "head_2_link",
                "a": [0.005, 0.07, -0.06],
                "b": [0.005, 0.07, 0.06],
                "radius": 0.10,
            },
        },
    }


# ---------------------------------------------------------------------------------------------
# Kinova MOVO (robots.md A.6): Kinovarobotics/kinova-movo movo_description, files
# urdf/manipulation/jaco/jaco_7dof.urdf.xacro, urdf/movo.urdf.xacro,
# urdf/movo_components/movo_base.urdf.xacro, urdf/movo_components/movo_pan_tilt.urdf.xacro  [SRC]
MOVO_WHEEL_RADIUS = 0.0762  # base_link -> base_chassis_link height [SRC movo_base]
MOVO_LIFT_ORIGIN = (0.0771402, 0.0, 0.3938763)  # linear_joint origin [SRC movo_base]
MOVO_LIFT = (0.0, 0.472, 1000.0, 0.20)  # lower m, upper m, effort N, velocity m/s [SRC]
MOVO_ARM_MOUNTS = {  # Jaco base on linear_actuator_link [SRC movo.urdf.xacro]
    "left": ((0.0261046, 0.13335, 0.2799937), (-PI / 2, 0.0, -PI / 2)),
    "right": ((0.0261046, -0.13335, 0.2799937), (-PI / 2, 0.0, -PI / 2)),
}
MOVO_ARM_SPEC = [  # origin xyz, rpy, limits (None = continuous), velocity [SRC jaco_7dof]
    ((0.0, 0.0, 0.0625), (0.0, PI, 0.0), None, 0.691150384),  # shoulder_pan_joint
    ((0.0, 0.0, -0.11875), (PI / 2, 0.0, 0.0), 2.238, 0.691150384),  # shoulder_lift_joint
    ((0.0, -0.205, 0.0), (-PI / 2, 0.0, 0.0), None, 0.691150384),  # arm_half_joint
    ((0.0, 0.0, -0.205), (-PI / 2, 0.0, 0.0), 2.809, 0.691150384),  # elbow_joint
    ((0.0, 0.2073, -0.0114), (PI / 2, PI, 0.0), None, 0.921533845),  # wrist_spherical_1_joint
    ((0.0, 0.0, -0.10375), (-PI / 2, 0.0, 0.0), 2.78, 0.921533845),  # wrist_spherical_2_joint
    ((0.0, 0.10375, 0.0), (PI / 2, PI, 0.0), None, 0.921533845),  # wrist_3_joint
]
MOVO_EE_OFFSET = 0.16  # wrist_3_link -> ee_link along -z [SRC jaco_7dof ee_fixed_joint]
# Jaco link masses [SRC jaco_7dof]: base, shoulder, arm_half_1, arm_half_2, forearm,
# wrist_spherical_1, wrist_spherical_2, wrist_3
MOVO_JACO_MASSES = (0.649618, 0.824524, 0.8447, 0.8447, 0.674254, 0.463, 0.463, 0.190782)
MOVO_HEAD = {
    "mount_xyz": (0.19735, 0.0, 0.3449888),  # pan_base_link on linear_actuator_link [SRC movo]
    "pan_xyz": (0.0, 0.0, 0.05525),
    "pan_rpy": (PI, 0.0, 0.0),  # pan_joint [SRC pan_tilt]
    "tilt_xyz": (0.0, 0.026, -0.09075),
    "tilt_rpy": (-PI / 2, PI / 2, 0.0),  # [SRC pan_tilt]
    "limit": (-PI / 2, PI / 2, 7.0, 0.907571211),  # both joints [SRC pan_tilt]
    "kinect_xyz": (0.05825, -0.0105875, -0.026),  # kinect_one_sensor origin [SRC pan_tilt]
    "kinect_rpy": (-PI / 2, 0.0, -PI / 2),  # [SRC pan_tilt]
}
# ---- project's choices (MOVO geometry that the public description only has as meshes) -------
MOVO_BASE = {
    "length": 0.72,
    "width": 0.52,
    "top_z": 0.36,
    "bottom_z": 0.05,  # m (ground frame)
    "mass": 44.2877,  # kg, base_chassis_link mass [SRC movo_base]
    "wheel_x": 0.24,
    "wheel_y": 0.29,
    "wheel_width": 0.07,
}
MOVO_BODY = {
    "mast_size": (0.15, 0.17),
    "mast_x": -0.172,
    "mast_top": 1.02,  # mast behind the chest [m]
    "mast_mass": 15.877331,  # linear_actuator_fixed_link [SRC movo_base]
    "chest_x": (-0.17, 0.02),
    "chest_z": (0.05, 0.33),
    "chest_half_width": 0.19,
    "lift_mass": 12.926242,  # linear_actuator_link [SRC movo_base]
    "neck_x": (0.0, 0.215),
    "neck_half_width": 0.05,
    "neck_z": (0.325, 0.345),
}
MOVO_ARM_STYLE = ArmStyle(
    housing_radius=(0.048, 0.048, 0.046, 0.046, 0.04, 0.04, 0.037),
    housing_length=(0.10, 0.10, 0.095, 0.095, 0.08, 0.08, 0.07),
    segment_radius=(0.04, 0.04, 0.038, 0.038, 0.032, 0.032, 0.03),
    link_mass=MOVO_JACO_MASSES[1:],
)
MOVO_JACO_EFFORT = (40.0, 40.0, 40.0, 40.0, 10.0, 10.0, 10.0)  # N m (the URDF has 18000-60000)
MOVO_BASE_LIMITS = {"linear": 0.5, "angular": 0.6}  # m/s, rad/s
# Home: elbows down and out, hands forward below the shoulders, approach axis forward. Found once
# by a least-squares IK on this model (targets in torso_lift_link: tcp (0.50, +-0.20, 0.12) m,
# tcp z along +x, elbows 0.30 m out at z = 0); result tcp (0.566, +-0.23, 0.085) m.
MOVO_HOME_ARM = {
    "right": (-1.017, -2.014, 0.135, -2.528, 0.245, -0.522, -0.701),
    "left": (-2.099, -2.014, -0.043, -2.528, -0.078, -0.513, 0.572),
}
MOVO_HOME_TORSO = 0.20  # m
MOVO_HOME_HEAD_TILT = 0.0  # rad


def movo_arm_joints(side: str) -> tuple[list[Joint], tuple]:
    joints = []
    for k, (xyz, rpy, lim, vel) in enumerate(MOVO_ARM_SPEC):
        kind = "continuous" if lim is None else "revolute"
        joints.append(
            Joint(
                f"arm_{side}_{k + 1}_joint",
                kind,
                "",
                "",
                xyz=xyz,
                rpy=rpy,
                axis=(0.0, 0.0, 1.0),
                lower=None if lim is None else -lim,
                upper=lim,
                effort=MOVO_JACO_EFFORT[k],
                velocity=vel,
            )
        )
    # flange at the wrist_3 origin with x = approach (-z of wrist_3), y = +x of wrist_3, so the
    # TCP (TCP_OFFSET_M = 0.16 along x) coincides with Kinova's ee_link
    R = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
    return joints, ((0.0, 0.0, 0.0), matrix_rpy(R))


def build_movo() -> tuple[Robot, dict]:
    robot = Robot("movo")
    add_planar_base(robot)
    b, body = MOVO_BASE, MOVO_BODY
    robot.link("base_link")
    robot.joint(
        "base_footprint_joint",
        "fixed",
        "base_footprint",
        "base_link",
        xyz=(0.0, 0.0, MOVO_WHEEL_RADIUS),
    )
    z0, z1 = b["bottom_z"] - MOVO_WHEEL_RADIUS, b["top_z"] - MOVO_WHEEL_RADIUS
    chassis = Shape(
        "box", (b["length"], b["width"], z1 - z0), (0, 0, (z0 + z1) / 2), material="light_grey"
    )
    top = Shape(
        "box", (b["length"] - 0.04, b["width"] - 0.04, 0.012), (0, 0, z1 + 0.006), material="white"
    )
    skirt = Shape(
        "box", (b["length"] + 0.01, b["width"] + 0.01, 0.05), (0, 0, z0 + 0.025), material="dark"
    )
    wheels = []
    for x in (b["wheel_x"], -b["wheel_x"]):
        for y in (b["wheel_y"], -b["wheel_y"]):
            wheels.append(cyl_along("y", MOVO_WHEEL_RADIUS, b["wheel_width"], (x, y, 0.0), "tyre"))
            wheels.append(cyl_along("y", 0.035, b["wheel_width"] + 0.006, (x, y, 0.0), "grey"))
    link = robot.links["base_link"]
    link.mass, link.visuals = b["mass"], [chassis, top, skirt, *wheels]
    link.collisions, link.mass_shapes = [Shape("box", chassis.dims, chassis.xyz)], [chassis]
    # fixed mast (linear_actuator_fixed_link): the lift slides along its front
    mx, my = body["mast_size"]
    mz0, mz1 = z1, body["mast_top"]
    mxc = body["mast_x"]
    mast = Shape("box", (mx, my, mz1 - mz0), (mxc, 0.0, (mz0 + mz1) / 2), material="white")
    rail = Shape(
        "box",
        (0.012, 0.08, mz1 - mz0 - 0.04),
        (mxc + mx / 2 - 0.004, 0, (mz0 + mz1) / 2),
        material="dark",
    )
    cap = Shape("box", (mx + 0.01, my + 0.01, 0.02), (mxc, 0.0, mz1 - 0.009), material="dark")
    robot.link(
        "torso_fixed_link",
        mass=body["mast_mass"],
        visuals=[mast, rail, cap],
        collisions=[Shape("box", mast.dims, mast.xyz)],
        mass_shapes=[mast],
    )
    robot.joint("torso_fixed_joint", "fixed", "base_link", "torso_fixed_link")
    lo, hi, eff, vel = MOVO_LIFT
    cx0, cx1 = body["chest_x"]
    cz0, cz1 = body["chest_z"]
    hw = body["chest_half_width"]
    chest = Shape(
        "box",
        (cx1 - cx0, 2 * hw, cz1 - cz0),
        ((cx0 + cx1) / 2, 0, (cz0 + cz1) / 2),
        material="white",
    )
    band = Shape(
        "box",
        (cx1 - cx0 + 0.01, 2 * hw + 0.01, 0.03),
        ((cx0 + cx1) / 2, 0, cz0 + 0.03),
        material="dark",
    )
    nx0, nx1 = body["neck_x"]
    nz0, nz1 = body["neck_z"]
    neck = Shape(
        "box",
        (nx1 - nx0, 2 * body["neck_half_width"], nz1 - nz0),
        ((nx0 + nx1) / 2, 0, (nz0 + nz1) / 2),
        material="light_grey",
    )
    robot.link(
        "torso_lift_link",
        mass=body["lift_mass"],
        visuals=[chest, band, neck],
        collisions=[Shape("box", chest.dims, chest.xyz)],
        mass_shapes=[chest],
    )
    robot.joint(
        "torso_lift_joint",
        "prismatic",
        "torso_fixed_link",
        "torso_lift_link",
        xyz=MOVO_LIFT_ORIGIN,
        axis=(0, 0, 1),
        lower=lo,
        upper=hi,
        effort=eff,
        velocity=vel,
    )
    for side in ("left", "right"):
        base_name = f"arm_{side}_base_link"
        xyz, rpy = MOVO_ARM_MOUNTS[side]
        jbase = cyl_along("z", 0.045, 0.0625, (0, 0, 0.03125), "grey")
        robot.link(
            base_name, mass=MOVO_JACO_MASSES[0], visuals=[jbase], collisions=[], mass_shapes=[jbase]
        )
        robot.joint(
            f"arm_{side}_base_joint", "fixed", "torso_lift_link", base_name, xyz=xyz, rpy=rpy
        )
        joints, tool = movo_arm_joints(side)
        shoulder = axes_meeting_point(joints[1], joints[2])
        # project's choice: the farming tool with its blade, so the MOVO harvests (seed §3.2.1)
        add_arm(robot, side, base_name, joints, tool, MOVO_ARM_STYLE, True, shoulder)
    _movo_head(robot)
    home = {"torso_lift_joint": MOVO_HOME_TORSO}
    for side in ("left", "right"):
        for k, v in enumerate(MOVO_HOME_ARM[side]):
            home[f"arm_{side}_{k + 1}_joint"] = v
    home["head_1_joint"] = 0.0
    home["head_2_joint"] = MOVO_HOME_HEAD_TILT
    for side in ("left", "right"):
        for finger in ("left", "right"):
            home[f"gripper_{side}_{finger}_finger_joint"] = HOME_FINGERS_M
    meta = {
        "base": "omnidirectional",
        "base_velocity_limits": dict(MOVO_BASE_LIMITS),
        "camera_frame": "xtion_optical_frame",
        "home": home,
        "self_collision_primitives": {
            "torso": {
                "link": "torso_lift_link",
                "a": [(cx0 + cx1) / 2, 0.0, cz0 - 0.05],
                "b": [(cx0 + cx1) / 2, 0.0, cz1],
                "radius": 0.14,
            },
            "head": {
                "link": "head_2_link",
                "a": [0.03, 0.0, -0.09],
                "b": [0.03, 0.0, 0.09],
                "radius": 0.08,
            },
        },
    }
    return robot, meta


def _movo_head(robot: Robot) -> None:
    """Pan/tilt with the Kinect v2 bar; TIAGo names (head_1 = pan_joint, head_2 = tilt_joint)."""
    h = MOVO_HEAD
    pan_base = cyl_along("z", 0.035, 0.05525, (0, 0, 0.05525 / 2), "dark")
    robot.link("head_base_link", mass=0.271282, visuals=[pan_base])
    robot.joint("head_base_joint", "fixed", "torso_lift_link", "head_base_link", xyz=h["mount_xyz"])
    lo, hi, eff, vel = h["limit"]
    # pan_link is flipped (rpy pi about x): its -z points up. U-bracket up to the tilt axis.
    bracket = Shape("box", (0.05, 0.07, 0.09), (0.0, 0.01, -0.045), material="dark")
    robot.link("head_1_link", mass=0.470548, visuals=[bracket])
    robot.joint(
        "head_1_joint",
        "revolute",
        "head_base_link",
        "head_1_link",
        xyz=h["pan_xyz"],
        rpy=h["pan_rpy"],
        axis=(0, 0, 1),
        lower=lo,
        upper=hi,
        effort=eff,
        velocity=vel,
    )
    robot.link("head_2_link", mass=0.434513)
    robot.joint(
        "head_2_joint",
        "revolute",
        "head_1_link",
        "head_2_link",
        xyz=h["tilt_xyz"],
        rpy=h["tilt_rpy"],
        axis=(0, 0, 1),
        lower=lo,
        upper=hi,
        effort=eff,
        velocity=vel,
    )
    # the source's kinect_one_sensor origin frame is body-style (x forward, z up at zero pan and
    # tilt, checked with Robot.fk); it becomes xtion_link, the optical frame sits on it
    robot.links["head_2_link"].visuals = []
    bar = Shape("box", (0.07, 0.25, 0.066), (-0.02, 0.0, 0.0), material="black")
    front = Shape("box", (0.004, 0.23, 0.04), (0.0155, 0.0, 0.0), material="dark")
    lenses = [cyl_along("x", 0.011, 0.004, (0.0185, y, 0.0), "lens") for y in (0.0, -0.05)]
    robot.link(
        "xtion_link",
        mass=0.9,
        visuals=[bar, front, *lenses],
        collisions=[Shape("box", bar.dims, bar.xyz)],
        mass_shapes=[bar],
    )
    robot.joint(
        "xtion_joint",
        "fixed",
        "head_2_link",
        "xtion_link",
        xyz=h["kinect_xyz"],
        rpy=h["kinect_rpy"],
    )
    robot.marker("xtion_optical_frame", "xtion_link", rpy=(-PI / 2, 0.0, -PI / 2))


# ---------------------------------------------------------------------------------------------
BUILDERS = {
    "farming_robot": build_farming_robot,
    "tiago_farming": build_tiago_farming,
    "movo": build_movo,
}


def application_profile(robot: Robot) -> dict:
    """The ``profile:`` section of robot.yaml (harvest_sim.robot_profile): which joints and links
    the application commands and senses, so no joint name is hard-coded there."""
    links = set(robot.links)
    joints = {joint.name for joint in robot.joints}
    hands = {}
    for side in ("left", "right"):
        blade = f"gripper_{side}_blade_link"
        hands[side] = {
            "fingers": [f"gripper_{side}_{f}_finger_joint" for f in ("left", "right")],
            "pads": [f"gripper_{side}_{f}_finger_link" for f in ("left", "right")],
            "blade": blade if blade in links else None,
            # links that carry a held object (the hand): the collision exemptions of a held
            # bunch and the wrist-load reading refer to them
            "hand_link_prefixes": [f"gripper_{side}", f"arm_{side}_7", f"arm_{side}_tool",
                                   f"arm_{side}_tcp", f"arm_{side}_wrist"],
            # the palm's collision box centre in the flange frame (add_tool): the dual-arm
            # harvest keeps the two palms apart by it
            "palm_centre_in_flange_m": [round((PALM_START + PALM_END) / 2, 6), 0.0, 0.0],
        }
    return {
        "base_frame": "base_link",
        "head_pan": "head_1_joint",
        "head_tilt": "head_2_joint",
        "lift": "torso_lift_joint",
        "torso_yaw": "torso_yaw_joint" if "torso_yaw_joint" in joints else None,
        "hands": hands,
    }


def write_robot(name: str, check: bool) -> list[str]:
    """Write (or compare) one robot's URDF and robot.yaml; return the paths that differ."""
    robot, meta = BUILDERS[name]()
    meta = {**meta, "profile": application_profile(robot)}
    folder = ROBOTS_DIR / name
    files = {
        folder / f"{name}.urdf": robot.to_urdf(),
        folder / "robot.yaml": (
            f"# {name}: generated by tools/make_robots.py (project's choices: README.md)\n"
            + yaml.safe_dump(_plain(meta), sort_keys=False, default_flow_style=None, width=100)
        ),
    }
    differ = []
    for path, text in files.items():
        old = path.read_text() if path.is_file() else None
        if old != text:
            differ.append(str(path.relative_to(ROOT)))
            if not check:
                folder.mkdir(parents=True, exist_ok=True)
                path.write_text(text)
    return differ


def _plain(obj):
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return round(float(obj), 10)
    return obj


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("robots", nargs="*", default=list(BUILDERS), help="robot names")
    parser.add_argument("--check", action="store_true", help="only report files that differ")
    args = parser.parse_args(argv)
    differ = []
    for name in args.robots:
        if name not in BUILDERS:
            print(f"unknown robot {name!r}; known: {', '.join(BUILDERS)}", file=sys.stderr)
            return 2
        differ += write_robot(name, args.check)
    for path in differ:
        print(("differs: " if args.check else "wrote: ") + path)
    return 1 if (args.check and differ) else 0


if __name__ == "__main__":
    sys.exit(main())
