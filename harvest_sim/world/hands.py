"""The robot's grippers as the world sees them: finger pads, palm, blade, gap (world side).

Found from the robot's URDF by name and by the joint tree (:func:`find_hand`): the finger joints
``gripper_<side>_*finger*`` (prismatic, 0 = closed), their common parent link (the palm) and an
optional ``gripper_<side>_blade_link``. Frames: PyBullet's link centre-of-mass frames, where its
collision shapes and constraint pivots are given.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from harvest_sim.exceptions import HarvestSimError

SIDES = ("left", "right")


@dataclass(frozen=True)
class Pad:
    """One finger's pad: the inner face of the finger link's collision box.

    Attributes:
        link: PyBullet link index of the finger (its joint has the same index).
        joint: the finger joint's name.
        centre: box centre in the link's centre-of-mass frame [m].
        open_axis: unit direction the finger opens in, in that frame (the inner face looks
            the other way) [-].
        half_width: the box's half extent along ``open_axis`` [m].
    """

    link: int
    joint: str
    centre: np.ndarray
    open_axis: np.ndarray
    half_width: float


@dataclass(frozen=True)
class Hand:
    """The links of one gripper, found from the robot's URDF by name and by the joint tree.

    Attributes:
        side: "left" or "right".
        pads: the two fingers.
        palm: link index of the fingers' parent (the hold constraint's parent link).
        blade: link index of the blade, or None.
        links: every link of the hand (palm group, fingers, blade): the wrist load's links.
        closed_gap_m: pad gap with both finger joints at 0 [m].
    """

    side: str
    pads: tuple[Pad, Pad]
    palm: int
    blade: int | None
    links: frozenset[int]
    closed_gap_m: float

    @property
    def finger_joints(self) -> list[str]:
        return [pad.joint for pad in self.pads]


def _frame(client: int, body: int, link: int, pos_i: int, orn_i: int):
    """(position, 3x3 rotation) of a link frame from ``getLinkState`` entries ``pos_i``/``orn_i``;
    for link -1 the base pose as PyBullet reports it."""
    if link == -1:
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=client)
    else:
        st = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=client)
        pos, orn = st[pos_i], st[orn_i]
    rot = np.asarray(p.getMatrixFromQuaternion(orn), dtype=float).reshape(3, 3)
    return np.asarray(pos, dtype=float), rot


def com_frame(client: int, body: int, link: int) -> tuple[np.ndarray, np.ndarray]:
    """Position and rotation (3x3) of a link's centre-of-mass frame in the world."""
    return _frame(client, body, link, 0, 1)


def com_rotation(client: int, body: int, link: int) -> tuple[float, ...]:
    """Rotation of a link's centre-of-mass frame in the world (link >= 0): the 3x3 matrix's nine
    entries row by row, as PyBullet gives them (:func:`com_frame`'s rotation, in floats)."""
    orn = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=client)[1]
    return p.getMatrixFromQuaternion(orn)


def link_frame(client: int, body: int, link: int) -> tuple[np.ndarray, np.ndarray]:
    """Position and rotation (3x3) of a link's URDF (or createMultiBody) link frame."""
    return _frame(client, body, link, 4, 5)


def box_of(client: int, body: int, link: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    """(centre in the COM frame, half extents) of a link's single box collision shape."""
    shapes = p.getCollisionShapeData(body, link, physicsClientId=client)
    boxes = [s for s in shapes if s[2] == p.GEOM_BOX]
    if len(boxes) != 1:
        raise HarvestSimError(f"{what}: expected one box collision shape, found {len(shapes)} "
                              f"shapes ({len(boxes)} boxes)")
    shape = boxes[0]
    rot = np.asarray(p.getMatrixFromQuaternion(shape[6]), dtype=float).reshape(3, 3)
    if not np.allclose(np.abs(rot), np.eye(3), atol=1e-6):
        raise HarvestSimError(f"{what}: the box collision shape must be axis-aligned")
    return np.asarray(shape[5], dtype=float), 0.5 * np.asarray(shape[3], dtype=float)


def find_hand(robot, side: str) -> Hand:
    """The gripper of ``side`` on a robot built like farming_robot: finger joints
    ``gripper_<side>_*finger*`` (prismatic, 0 = closed), their parent link the palm, and an
    optional ``gripper_<side>_blade_link``."""
    if side not in SIDES:
        raise HarvestSimError(f"hand side {side!r}; allowed: 'left', 'right'")
    client, body = robot.client, robot.body_id
    joints = [j for j in robot.finger_joints if j.startswith(f"gripper_{side}_")]
    if len(joints) != 2:
        raise HarvestSimError(f"robot {robot.urdf_path.stem}: side {side!r} has {len(joints)} "
                              "finger joints; a gripper needs 2")
    pads, parents = [], set()
    for name in joints:
        index = robot.joint_index(name)
        info = p.getJointInfo(body, index, physicsClientId=client)
        parents.add(int(info[16]))
        centre, half = box_of(client, body, index, f"finger link of {name}")
        inertial = p.getDynamicsInfo(body, index, physicsClientId=client)
        rot_in = np.asarray(p.getMatrixFromQuaternion(inertial[4]), dtype=float).reshape(3, 3)
        axis = rot_in.T @ np.asarray(info[13], dtype=float)  # joint axis: link -> COM frame
        axis /= np.linalg.norm(axis)
        pads.append(Pad(link=index, joint=name, centre=centre, open_axis=axis,
                        half_width=float(np.abs(axis) @ half)))
    if len(parents) != 1:
        raise HarvestSimError(f"the {side} fingers hang from different links {sorted(parents)}")
    palm = parents.pop()
    blade_name = f"gripper_{side}_blade_link"
    blade = robot.link_index(blade_name) if blade_name in robot.link_names else None
    links = set(robot.rigid_links(robot.link_name(palm))) | {pad.link for pad in pads}
    if blade is not None:
        links.add(blade)
    hand = Hand(side=side, pads=(pads[0], pads[1]), palm=palm, blade=blade,
                links=frozenset(links), closed_gap_m=0.0)
    opening = float(np.sum(robot.read_q(hand.finger_joints)))
    closed = geometric_gap(client, body, hand) - opening
    return Hand(side=side, pads=hand.pads, palm=palm, blade=blade, links=hand.links,
                closed_gap_m=float(closed))


def pad_frame(client: int, body: int, pad: Pad) -> tuple[np.ndarray, np.ndarray]:
    """World centre of the pad's box and its world opening direction."""
    pos, rot = com_frame(client, body, pad.link)
    return pos + rot @ pad.centre, rot @ pad.open_axis


def geometric_gap(client: int, body: int, hand: Hand) -> float:
    (ca, ua), (cb, _) = (pad_frame(client, body, pad) for pad in hand.pads)
    return float((ca - cb) @ ua - hand.pads[0].half_width - hand.pads[1].half_width)
