"""Minimal URDF parser (``xml.etree`` only): links, joints, origins, axes, limits, tree checks.

Only what kinematics needs is read: link names, and for each joint its type, parent, child,
``<origin xyz rpy>``, ``<axis xyz>`` and ``<limit>``. Geometry, inertia, materials, transmissions
and ``<gazebo>`` tags are ignored. The format follows the ROS URDF specification
(wiki.ros.org/urdf/XML/joint): ``rpy`` is fixed-axis roll-pitch-yaw, ``R = Rz(y) Ry(p) Rx(r)``;
the joint frame is the child link frame; the axis is expressed in the joint frame and defaults to
``1 0 0``; ``<limit>`` is required for revolute and prismatic joints (``effort`` and ``velocity``
required, ``lower``/``upper`` default 0).

Every problem raises :class:`control.exceptions.UrdfError` with a one-line message naming the
file and the element.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from control.exceptions import UrdfError
from control.spatial import rpy_to_matrix

__all__ = ["SUPPORTED_JOINT_TYPES", "UrdfJoint", "UrdfModel", "parse_urdf", "parse_urdf_string"]

log = logging.getLogger(__name__)

SUPPORTED_JOINT_TYPES = ("fixed", "revolute", "continuous", "prismatic")
MOVABLE_JOINT_TYPES = ("revolute", "continuous", "prismatic")


@dataclass(frozen=True)
class UrdfJoint:
    """One URDF joint. Lengths in m, angles in rad, velocity in rad/s or m/s, effort in N·m or N.

    ``origin_xyz``/``origin_rpy``: child (joint) frame in the parent link frame.
    ``axis``: unit vector in the joint frame (zeros for fixed joints).
    ``lower``/``upper``: position limits (±inf for continuous and fixed joints).
    ``velocity``/``effort``: from ``<limit>`` (inf when absent, e.g. a continuous joint without it).
    """

    name: str
    type: str
    parent: str
    child: str
    origin_xyz: np.ndarray
    origin_rpy: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float
    velocity: float
    effort: float

    @property
    def movable(self) -> bool:
        return self.type in MOVABLE_JOINT_TYPES

    @property
    def origin(self) -> np.ndarray:
        """4x4 transform child(joint, at q = 0) → parent link frame."""
        out = np.eye(4)
        out[:3, :3] = rpy_to_matrix(self.origin_rpy)
        out[:3, 3] = self.origin_xyz
        return out


@dataclass(frozen=True)
class UrdfModel:
    """A parsed URDF: ``links`` in file order, ``joints`` in file order, one ``root`` link."""

    name: str
    path: Path | None
    links: tuple[str, ...]
    joints: tuple[UrdfJoint, ...]
    root: str
    _by_child: dict[str, UrdfJoint] = field(repr=False, default_factory=dict)

    def joint(self, name: str) -> UrdfJoint:
        for j in self.joints:
            if j.name == name:
                return j
        raise UrdfError(f"{self.path}: no joint named {name!r}")

    def parent_joint(self, link: str) -> UrdfJoint | None:
        """The joint whose child is ``link`` (None for the root)."""
        return self._by_child.get(link)

    def topological_joints(self) -> list[UrdfJoint]:
        """Joints ordered so that every joint comes after the joint of its parent link.

        Ties keep the file order (a stable breadth-first walk from the root).
        """
        children: dict[str, list[UrdfJoint]] = {}
        for j in self.joints:
            children.setdefault(j.parent, []).append(j)
        order: list[UrdfJoint] = []
        frontier = [self.root]
        while frontier:
            nxt: list[str] = []
            for link in frontier:
                for j in children.get(link, []):
                    order.append(j)
                    nxt.append(j.child)
            frontier = nxt
        return order

    def chain(self, link: str) -> list[UrdfJoint]:
        """Joints from the root down to ``link`` (root first)."""
        out: list[UrdfJoint] = []
        j = self._by_child.get(link)
        while j is not None:
            out.append(j)
            j = self._by_child.get(j.parent)
        return out[::-1]


def _describe(el: ET.Element) -> str:
    name = el.get("name")
    return f"<{el.tag} name={name!r}>" if name is not None else f"<{el.tag}>"


def _floats(text: str | None, n: int, where: str, attr: str, default: tuple[float, ...]):
    if text is None:
        return np.array(default, dtype=float)
    parts = text.split()
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise UrdfError(f"{where}: {attr}={text!r} is not {n} numbers") from None
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise UrdfError(f"{where}: {attr}={text!r} must be {n} finite numbers")
    return np.array(values, dtype=float)


def _float_attr(el: ET.Element, attr: str, where: str, default: float | None) -> float:
    text = el.get(attr)
    if text is None:
        if default is None:
            raise UrdfError(f"{where}: {_describe(el)} is missing the required attribute {attr!r}")
        return default
    try:
        return float(text)
    except ValueError:
        raise UrdfError(f"{where}: {_describe(el)} {attr}={text!r} is not a number") from None


def _required(el: ET.Element, attr: str, where: str) -> str:
    value = el.get(attr)
    if value is None or not value.strip():
        raise UrdfError(f"{where}: {_describe(el)} is missing the required attribute {attr!r}")
    return value.strip()


def _parse_joint(el: ET.Element, src: str) -> UrdfJoint:
    name = _required(el, "name", f"{src}: <joint>")
    where = f"{src}: joint {name!r}"
    jtype = _required(el, "type", where)
    if jtype not in SUPPORTED_JOINT_TYPES:
        raise UrdfError(
            f"{where}: unsupported joint type {jtype!r}; "
            f"allowed: {', '.join(SUPPORTED_JOINT_TYPES)}"
        )
    parent_el = el.find("parent")
    child_el = el.find("child")
    if parent_el is None:
        raise UrdfError(f"{where}: missing <parent link=...> element")
    if child_el is None:
        raise UrdfError(f"{where}: missing <child link=...> element")
    parent = _required(parent_el, "link", where)
    child = _required(child_el, "link", where)

    origin_el = el.find("origin")
    if origin_el is None:
        xyz, rpy = np.zeros(3), np.zeros(3)
    else:
        xyz = _floats(origin_el.get("xyz"), 3, where + " <origin>", "xyz", (0.0, 0.0, 0.0))
        rpy = _floats(origin_el.get("rpy"), 3, where + " <origin>", "rpy", (0.0, 0.0, 0.0))

    if jtype == "fixed":
        axis = np.zeros(3)
    else:
        axis_el = el.find("axis")
        axis = _floats(
            None if axis_el is None else axis_el.get("xyz"), 3, where + " <axis>", "xyz",
            (1.0, 0.0, 0.0),
        )
        norm = float(np.linalg.norm(axis))
        if norm < 1e-12:
            raise UrdfError(f"{where}: <axis xyz> must be a non-zero vector, got {axis.tolist()}")
        if jtype == "prismatic" and abs(norm - 1.0) > 1e-9:
            # PyBullet (3.2.x) moves a prismatic joint by q·axis without normalising (measured),
            # while the URDF specification and this parser use the unit axis.
            log.warning("%s: prismatic axis %s is not unit length; PyBullet will disagree",
                        where, axis.tolist())
        axis = axis / norm

    lower, upper = -math.inf, math.inf
    velocity, effort = math.inf, math.inf
    limit_el = el.find("limit")
    if jtype in ("revolute", "prismatic") and limit_el is None:
        raise UrdfError(f"{where}: a {jtype} joint needs a <limit> element (URDF specification)")
    if limit_el is not None and jtype != "fixed":
        lw = where + " <limit>"
        effort = _float_attr(limit_el, "effort", lw, None)
        velocity = _float_attr(limit_el, "velocity", lw, None)
        if effort < 0 or velocity < 0:
            raise UrdfError(f"{lw}: effort and velocity must be >= 0")
        if jtype != "continuous":
            lower = _float_attr(limit_el, "lower", lw, 0.0)
            upper = _float_attr(limit_el, "upper", lw, 0.0)
            if lower > upper:
                raise UrdfError(f"{lw}: lower={lower} is above upper={upper}")
    return UrdfJoint(
        name=name, type=jtype, parent=parent, child=child, origin_xyz=xyz, origin_rpy=rpy,
        axis=axis, lower=lower, upper=upper, velocity=velocity, effort=effort,
    )


def _build(root_el: ET.Element, src: str, path: Path | None) -> UrdfModel:
    if root_el.tag != "robot":
        raise UrdfError(f"{src}: root element is <{root_el.tag}>, expected <robot>")
    robot_name = root_el.get("name", "")
    links: list[str] = []
    for el in root_el.findall("link"):
        name = _required(el, "name", f"{src}: <link>")
        if name in links:
            raise UrdfError(f"{src}: link {name!r} is defined twice")
        links.append(name)
    if not links:
        raise UrdfError(f"{src}: the robot has no <link>")
    joints: list[UrdfJoint] = []
    seen: set[str] = set()
    by_child: dict[str, UrdfJoint] = {}
    link_set = set(links)
    for el in root_el.findall("joint"):
        joint = _parse_joint(el, src)
        if joint.name in seen:
            raise UrdfError(f"{src}: joint {joint.name!r} is defined twice")
        seen.add(joint.name)
        for role, link in (("parent", joint.parent), ("child", joint.child)):
            if link not in link_set:
                raise UrdfError(
                    f"{src}: joint {joint.name!r}: {role} link {link!r} "
                    "is not a <link> of the robot"
                )
        if joint.parent == joint.child:
            raise UrdfError(
                f"{src}: joint {joint.name!r}: parent and child are both {joint.parent!r}"
            )
        if joint.child in by_child:
            raise UrdfError(
                f"{src}: link {joint.child!r} is the child of two joints "
                f"({by_child[joint.child].name!r} and {joint.name!r}); a URDF must be a tree"
            )
        by_child[joint.child] = joint
        joints.append(joint)
    roots = [name for name in links if name not in by_child]
    if len(roots) != 1:
        if not roots:
            raise UrdfError(f"{src}: every link is a child of some joint (the joints form a cycle)")
        raise UrdfError(f"{src}: the tree must have one root link, found {len(roots)}: {roots}")
    model = UrdfModel(
        name=robot_name, path=path, links=tuple(links), joints=tuple(joints), root=roots[0],
        _by_child=by_child,
    )
    reached = {model.root} | {j.child for j in model.topological_joints()}
    unreached = [name for name in links if name not in reached]
    if unreached:
        raise UrdfError(
            f"{src}: links not connected to the root {model.root!r} (a cycle): {unreached}"
        )
    return model


def parse_urdf_string(text: str, source: str = "<string>") -> UrdfModel:
    """Parse URDF text; ``source`` names it in error messages."""
    try:
        root_el = ET.fromstring(text)
    except ET.ParseError as exc:
        line, col = exc.position
        raise UrdfError(f"{source}: malformed XML at line {line}, column {col}: {exc}") from None
    return _build(root_el, source, None)


def parse_urdf(path: str | Path) -> UrdfModel:
    """Parse the URDF file at ``path``."""
    path = Path(path)
    if not path.is_file():
        raise UrdfError(f"{path}: URDF file not found")
    try:
        tree = ET.parse(path)
    except ET.ParseError as exc:
        line, col = exc.position
        # ParseError's text already says "line L, column C"; keep one line.
        raise UrdfError(f"{path}: malformed XML at line {line}, column {col}: {exc}") from None
    model = _build(tree.getroot(), str(path), path)
    return model
