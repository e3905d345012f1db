"""Grasping physics of the world: finger pads on physical stems, the grip, the blade, contacts.

World side: this module knows bodies and links; what it gives the robot is only the sensed
:class:`harvest_sim.sensing.GripperState` (finger gap, touch, touch force, wrist load).

API (``world.grasping`` is built by :meth:`harvest_sim.world.World.build` with the robot; the
episode calls it by hand side, "left" or "right", never by a bunch id):

- ``close(side)`` / ``open(side)``: grip with :meth:`SimRobot.grip` (the fingers close at their
  speed limit under the finger force limit and squeeze what stops them with that force) / open
  with :meth:`SimRobot.set_fingers`. From then on the simulated robot leaves those joints out of
  the closed loop's velocity commands (:meth:`SimRobot.command_velocities`), so
  :class:`harvest_sim.sim.runner.Runner` cannot undo a grip. Measured: driven instead as the
  runner's application joints (q̇ = q̇_d + K (q_d − q), K = 5 /s, q_d at 0), the fingers stop on
  a 7 mm stem 1.5 mm short of their target and press it with 3.5-6 N in all, too little for the
  grip below; gripping, the stalled pads press with 35-40 N in all (2 × 20 N).
  ``open(side)`` releases.
- ``update()``: once per control tick, after physics: makes, keeps and removes holds.
- ``cut(side) -> bool``: the blade cuts the stems its edge crosses (True when one was cut).
- ``gripper_state(side) -> GripperState``: what the hand senses.
- ``version``: a counter bumped by ``update()`` and by every change of a grip or finger command
  (:class:`harvest_sim.sim.robot_io.RobotIO` keeps a hand's reading until it or the tick changes).
- ``held_bunch(side) -> int | None``: the bunch a hand holds (for the evaluator and tests only).
- :class:`ContactMonitor`: contacts of the robot with the vine and with bunches it does not hold,
  with peak normal forces (``update()`` per tick, ``summary()``), and ``bunch_displacements()``.

The grip (project's choices, :class:`GraspSettings`): a stem's contacts carry normal force only
(its friction is zero); the tangential grip is a point-to-point constraint from the palm (the
fingers' parent link) to the stem at the pads' contact point. It is made when both pads of a hand
press on the same stem (found from the contacts, whichever bunch it belongs to) with at least
``min_pad_force_fraction`` of the finger force and the closing has stopped. Its force cap models
friction: ``grip_friction × 2 × finger force`` per constraint axis (two pads; 0.5 × 2 × 20 N =
20 N, twice the weight of the heaviest 1 kg bunch). While it holds, the fingers are held where
they stopped by position motors with a small preload (``hold_squeeze_m``), so the pads stay on
the stem without pushing it against the constraint, and ``touch_force_n`` reads that preload
(a few N), not the grip. A bunch the cap cannot hold pulls the stem away from the fingers; each
:meth:`Grasping.update` removes a hold whose stem has moved more than ``slip_distance_m`` from
its anchor on the hand (the bunch slipped out), and the fingers grip again, closing on what is
left. A hold also ends when the fingers are commanded elsewhere (``open``, or any other finger
drive of the simulated robot) or are forced open by ``release_opening_m`` (the hand pushed into
something: measured when a torso turn swept the hand into a trunk).

The cut: the blade's edge is the mid-line of its plate along its longest side (in the farming
robot's tool, the approach axis across the jaws' mouth): a stem whose axis passes within its
radius plus ``cut_tolerance_m`` of that segment is cut (its hanging constraint removed),
whichever bunch it belongs to.

Collision table (:func:`apply_collision_table`, set once when the world is built, by kind of
link, the same for every bunch):

=================  =====================================================================
link kind          collides with
=================  =====================================================================
stem (peduncle)    the finger pads only (not the palm, blade, arms, vine, box, ground or
                   other bunches); frictionless (the grip is the hold constraint)
berries            everything with a collision shape (both arms, the supporting hand, which
                   carries the bunch from below, the vine, other bunches, the box, the
                   ground) except the cutting hand's palm, fingers and blade
                   (``GraspSettings.cutting_sides``): its pads clamp the stem just above the
                   top berries, and the berries of a bunch swinging from the pads pressed
                   on its fingers and turned the wrist roll joint past its speed and
                   position limits (measured: up to 1.06 of the speed limit, 0.0024 rad past
                   the limit, on 4 of 10 episodes)
blade              everything but stems: its plate lies across the jaws' mouth (0.0145 m
                   above the finger plane, up to 0.005 m past the TCP; its cut reaches
                   ``blade_reach_m`` further, to the finger tips), so a colliding blade
                   would push every stem out of the jaws; it cuts geometrically (above)
vine               posts, trunks, wires and canes: static (harvest_sim/world/vineyard.py)
leaves, shoots     nothing (soft foliage and green shoots: no collision shape)
=================  =====================================================================
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from harvest_sim.exceptions import HarvestSimError
from harvest_sim.sensing import GripperState
from harvest_sim.world.contacts import ContactMonitor
from harvest_sim.world.grapes import PEDUNCLE_LINK
from harvest_sim.world.hands import SIDES, Hand, box_of, com_frame, com_rotation, find_hand, link_frame

logger = logging.getLogger(__name__)

__all__ = ["ContactMonitor", "GraspSettings", "Grasping", "Hand", "apply_collision_table"]

#: PyBullet's default angular damping of a body [-], restored when a hold ends.
FREE_ANGULAR_DAMPING = 0.04
#: Collision filter bits (Bullet's DefaultFilter is 1, StaticFilter 2; bits 6 and 7 are free):
#: pads get PAD_GROUP added to their group; a stem's mask is PAD_GROUP only.
PAD_GROUP = 1 << 6
STEM_GROUP = 1 << 7
_ALL = -1


@dataclass(frozen=True)
class GraspSettings:
    """Numbers of the grasp model (every one a project's choice).

    Attributes:
        grip_friction: friction coefficient of a pad on a stem [-] (rubber on a green stem);
            the hold's force cap is ``grip_friction × 2 × finger force`` [N].
        min_pad_force_fraction: each pad must press with at least this fraction of the finger
            force before a hold is made [-] (the squeeze has built up).
        settle_speed_mps: the fingers count as stopped when the gap changes slower than this
            [m/s].
        slip_distance_m: a hold whose stem moved this far from its anchor on the hand is
            removed: the bunch slipped out [m].
        release_opening_m: a hold ends when the finger gap grows this much beyond its value
            when the hold was made (the fingers forced open) [m].
        hold_squeeze_m: while a hold exists the fingers are held by position motors this much
            closer than where they stopped [m]: a preload that keeps the pads on the stem
            (0.002 m: 3.5 N on a stem, the gap reads its diameter; 0: the pads lift off and on)
        cut_tolerance_m: the blade cuts a stem whose axis passes within its radius plus this
            of the blade's edge [m].
        touch_min_force_n: least normal force of a pad contact that the touch sensor feels [N].
        pad_normal_cos: a contact is on a pad's inner face when its normal is within
            acos(this) of the finger's closing direction [-] (45 deg).
    """

    grip_friction: float = 0.5
    min_pad_force_fraction: float = 0.25
    settle_speed_mps: float = 0.005
    slip_distance_m: float = 0.01
    release_opening_m: float = 0.002
    hold_squeeze_m: float = 0.002
    cut_tolerance_m: float = 0.002
    touch_min_force_n: float = 0.01
    pad_normal_cos: float = math.cos(math.radians(45.0))
    #: angular damping of a held bunch [-] (PyBullet's per-body damping; its default is 0.04):
    #: the friction of a stem pinched between two pads resists its swing, which the hold's
    #: point-to-point constraint, a frictionless ball joint, does not (project's choice: a bunch
    #: carried at the tool's speeds swung ±15 cm and was flung over the crate's wall at the
    #: release, measured)
    held_angular_damping: float = 0.9
    #: the blade's cutting stroke reaches this far past the end of its plate, to the finger tips
    #: [m] (project's choice: a stem held between the pads of a pitched tool, approach tilt up
    #: to 40 deg, crosses the blade's plane up to 1.3 cm past the TCP, beyond the plate's end at
    #: 5 mm; a plate that long itself blocked canes between the fingers)
    blade_reach_m: float = 0.015
    #: the hands that cut (their palm, fingers and blade pass through berries, see the table)
    cutting_sides: tuple[str, ...] = ("right",)

    def __post_init__(self) -> None:
        bad = [side for side in self.cutting_sides if side not in SIDES]
        if bad:
            raise HarvestSimError(f"GraspSettings.cutting_sides {bad}; allowed: {list(SIDES)}")
        for name in ("grip_friction", "min_pad_force_fraction", "settle_speed_mps",
                     "held_angular_damping", "blade_reach_m",
                     "slip_distance_m", "release_opening_m", "hold_squeeze_m", "cut_tolerance_m",
                     "touch_min_force_n", "pad_normal_cos"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise HarvestSimError(f"GraspSettings.{name} = {value}; allowed: a number >= 0")


@dataclass
class Stem:
    """A bunch's peduncle as the grasp model sees it (world side)."""

    index: int
    body: int
    length: float
    radius: float


def apply_collision_table(client: int, robot, hands: Sequence[Hand],
                          bunch_bodies: Sequence[int],
                          cutting_sides: Sequence[str] = ("right",)) -> None:
    """Set the collision exemptions of the module docstring's table (once, at world build;
    ``robot`` None and no ``hands`` for a world without a robot).

    Stems collide with the pads only (Bullet's group/mask test: a pair collides when each
    one's group meets the other's mask); a stem's contacts are frictionless. The client's
    filter mode is set to that AND test (``collisionFilterMode=0``): PyBullet's default is the
    OR test (bullet3 issue #4148), under which a stem's narrow mask would exclude nothing. With
    the default groups and masks (dynamic 1 / all, static 2 / all but static) both modes give
    the same pairs, so nothing else changes.
    """
    p.setPhysicsEngineParameter(collisionFilterMode=0, physicsClientId=client)
    for hand in hands:
        if robot is None:
            raise HarvestSimError("apply_collision_table: hands given without their robot")
        for pad in hand.pads:
            p.setCollisionFilterGroupMask(robot.body_id, pad.link, 1 | PAD_GROUP, _ALL,
                                          physicsClientId=client)
    for body in bunch_bodies:
        p.setCollisionFilterGroupMask(body, PEDUNCLE_LINK, STEM_GROUP, PAD_GROUP,
                                      physicsClientId=client)
        for hand in hands:
            if hand.side in cutting_sides:
                for link in hand.links:  # the same rule for every bunch: berries, cutting hand
                    p.setCollisionFilterPair(robot.body_id, body, link, -1, 0,
                                             physicsClientId=client)
        p.changeDynamics(body, PEDUNCLE_LINK, lateralFriction=0.0, spinningFriction=0.0,
                         rollingFriction=0.0, physicsClientId=client)


@dataclass
class Hold:
    """A grip: the constraint from the palm to a stem point."""

    bunch: int
    constraint: int
    on_palm: np.ndarray    # anchor in the palm's COM frame [m]
    on_stem: np.ndarray    # anchor in the stem's link frame (its COM frame) [m]
    gap_m: float           # finger gap when the hold was made [m]
    cap_n: float


@dataclass
class _PadContacts:
    """Inner-face contacts of one pad: per (body, link) the force sum and the force-weighted
    contact point on the other body."""

    force: dict[tuple[int, int], float] = field(default_factory=dict)
    point: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)
    total_n: float = 0.0
    touched: bool = False


def _gap(hand: Hand, finger_q) -> float:
    """Pad gap [m] of ``hand`` with its finger joints at ``finger_q`` [m] (a finger past its
    closed stop counts as closed: see :meth:`Grasping.gap`)."""
    opening = 0   # summed as sum() does (from int 0), without its generator
    for v in finger_q:
        opening += max(float(v), 0.0)
    return float(hand.closed_gap_m + opening)


def _segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
    """Smallest distance between segments p0-p1 and q0-q1 [m] (clamped closest points)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    if a <= 1e-18 and e <= 1e-18:
        return float(np.linalg.norm(r))
    if a <= 1e-18:
        s, t = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = d1 @ r
        if e <= 1e-18:
            s, t = min(max(-c / a, 0.0), 1.0), 0.0
        else:
            b = d1 @ d2
            denom = a * e - b * b
            s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > 1e-18 else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                s, t = min(max(-c / a, 0.0), 1.0), 0.0
            elif t > 1.0:
                s, t = min(max((b - c) / a, 0.0), 1.0), 1.0
    return float(np.linalg.norm(p0 + d1 * s - (q0 + d2 * t)))


class Grasping:
    """The grasp model of one world (see the module docstring).

    Args:
        client: PyBullet client id.
        robot: the :class:`harvest_sim.sim.robot.SimRobot`.
        bunches: the world's bunches (objects with ``index``, ``body``, ``geometry`` and a
            mutable ``hang_constraint``; :class:`harvest_sim.world.scene.Bunch`).
        settings: the grasp model's numbers.
        sides: the hands to model (default both).
    """

    def __init__(self, client: int, robot, bunches: Sequence, settings: GraspSettings | None = None,
                 sides: Sequence[str] = SIDES) -> None:
        self.client = int(client)
        self.robot = robot
        self.bunches = list(bunches)
        self.settings = settings or GraspSettings()
        self.hands = {side: find_hand(robot, side) for side in sides}
        self.stems = {b.body: Stem(b.index, b.body, float(b.geometry.peduncle_length),
                                   float(b.geometry.peduncle_radius)) for b in self.bunches}
        self._holds: dict[str, Hold] = {}
        #: side -> (bunch index, gap at the slip): no new hold on that stem until the fingers
        #: open or the pads lose it (a slipping stem is still squeezed for a few ticks)
        self._slipped: dict[str, tuple[int, float]] = {}
        self.events: list[dict] = []
        self.ticks = 0
        #: bumped by every change of what a hand senses other than a physics step (a hold made
        #: or ended, the fingers commanded) and by every :meth:`update`: a reader that keeps
        #: :meth:`gripper_state` between physics steps re-reads when it changed
        self.version = 0
        apply_collision_table(self.client, robot, list(self.hands.values()), list(self.stems),
                              self.settings.cutting_sides)

    def pad_links(self) -> set[int]:
        """Link indices of every finger pad of the robot."""
        return {pad.link for hand in self.hands.values() for pad in hand.pads}

    # ---- commands -------------------------------------------------------------------------
    def _hand(self, side: str) -> Hand:
        hand = self.hands.get(side)
        if hand is None:
            raise HarvestSimError(f"no hand {side!r}; allowed: {', '.join(sorted(self.hands))}")
        return hand

    def close(self, side: str, speed_mps: float | None = None) -> None:
        """Close the fingers of ``side`` (force-limited: they stop on what is between them)."""
        hand = self._hand(side)
        self.version += 1
        self.robot.grip(side=side, speed=speed_mps)
        self._slipped.pop(hand.side, None)

    def open(self, side: str, opening_m: float | None = None) -> None:
        """Open the fingers of ``side`` (default: fully) and let go of what they hold."""
        hand = self._hand(side)
        self.version += 1
        self.release(side)
        self._slipped.pop(side, None)
        if opening_m is None:
            opening_m = min(self.robot.joint_upper[j] for j in hand.finger_joints)
        self.robot.set_fingers(float(opening_m), side=side)

    def release(self, side: str, reason: str = "release", **extra) -> int | None:
        """Remove the hold of ``side`` (no finger motion); returns the bunch it held."""
        hold = self._holds.pop(side, None)
        if hold is None:
            return None
        self.version += 1
        p.removeConstraint(hold.constraint, physicsClientId=self.client)
        body = self._stem_of(hold.bunch).body
        # a let-go bunch may sleep once at rest (Bullet's deactivation: 2 s below its speed
        # thresholds; a body that touches it wakes it): a section's bunches at rest in the crate
        # doubled the physics step by the sixth (0.33 -> 0.7 ms, harvest_single_arm seed 1)
        p.changeDynamics(body, -1, angularDamping=FREE_ANGULAR_DAMPING,
                         activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING,
                         physicsClientId=self.client)
        self._event(reason, side, hold.bunch, **extra)
        return hold.bunch

    # ---- sensing --------------------------------------------------------------------------
    def gap(self, side: str) -> float:
        """Finger pad gap [m] from the finger joint positions (encoders). A finger below its
        closed stop reads as closed: a gripping finger's velocity motor pushes it up to ~1 mm
        past the joint limit, which the solver holds softly (measured with the closed loop's
        60 solver iterations), and a real finger rests on its stop."""
        hand = self._hand(side)
        return _gap(hand, self.robot.read_q(hand.finger_joints))

    def _robot_contacts(self) -> list:
        """The robot's contact points with other bodies from the last physics step (one query;
        the callers filter them by link)."""
        body = self.robot.body_id
        return [c for c in p.getContactPoints(bodyA=body, physicsClientId=self.client) or ()
                if c[2] != body]

    def _pad_contacts(self, hand: Hand, points: list) -> tuple[_PadContacts, _PadContacts]:
        s = self.settings
        # the points on each pad, in their order (the force-weighted means below depend on it):
        # a pad without any is not looked up (a link-state query with forward kinematics each)
        on_pad: dict[int, list] = {pad.link: [] for pad in hand.pads}
        for c in points:
            mine = on_pad.get(c[3])
            if mine is not None:
                mine.append(c)
        out = []
        for pad in hand.pads:
            pc = _PadContacts()
            mine = on_pad[pad.link]
            if mine:
                _, rot = com_frame(self.client, self.robot.body_id, pad.link)
                open_world = rot @ pad.open_axis
            for c in mine:
                # normal on B points from the object to the pad: along the opening direction
                # for a contact on the inner face
                if np.dot(c[7], open_world) < s.pad_normal_cos:
                    continue
                force = float(c[9])
                key = (int(c[2]), int(c[4]))
                old = pc.force.get(key, 0.0)
                point = np.asarray(c[6], dtype=float)
                if old + force > 0.0:
                    prev = pc.point.get(key, point)
                    pc.point[key] = (prev * old + point * force) / (old + force)
                else:
                    pc.point.setdefault(key, point)
                pc.force[key] = old + force
                pc.total_n += force
                pc.touched = pc.touched or force >= s.touch_min_force_n
            out.append(pc)
        return out[0], out[1]

    def _pad_touch(self, hand: Hand, points: list) -> tuple[bool, float]:
        """(touched, sum of the normal forces [N]) of both pads' inner-face contacts among
        ``points``, as :meth:`_pad_contacts` finds them (without its per-stem detail): what the
        touch sensor reads. In floats; a normal within 1e-9 of the inner-face cone's edge is
        tested as :meth:`_pad_contacts` tests it (numpy's dot), so the verdicts are its own."""
        s = self.settings
        cone, least = s.pad_normal_cos, s.touch_min_force_n
        touched, totals = False, []
        for pad in hand.pads:
            total = 0.0
            mine = [c for c in points if c[3] == pad.link]
            if mine:
                m = com_rotation(self.client, self.robot.body_id, pad.link)
                a0, a1, a2 = pad.open_axis.tolist()
                o0 = m[0] * a0 + m[1] * a1 + m[2] * a2
                o1 = m[3] * a0 + m[4] * a1 + m[5] * a2
                o2 = m[6] * a0 + m[7] * a1 + m[8] * a2
                for c in mine:
                    n = c[7]
                    along = n[0] * o0 + n[1] * o1 + n[2] * o2
                    if abs(along - cone) <= 1e-9:
                        along = np.dot(n, np.asarray(m, dtype=float).reshape(3, 3) @ pad.open_axis)
                    if along < cone:
                        continue
                    force = float(c[9])
                    total += force
                    touched = touched or force >= least
            totals.append(total)
        return touched, totals[0] + totals[1]

    def _hold_force(self, side: str) -> np.ndarray:
        """Force of the hold constraint on the palm, world frame [N] (zero without a hold)."""
        hold = self._holds.get(side)
        if hold is None:
            return np.zeros(3)
        # the constraint's applied force acts on its child (the stem); the palm feels the
        # opposite (sign checked in tests/harvest_sim/test_grasping.py: a held bunch pulls down)
        return -np.asarray(p.getConstraintState(hold.constraint, physicsClientId=self.client)[:3],
                           dtype=float)

    def _contact_force_on_hand(self, hand: Hand, points: list | None = None) -> np.ndarray:
        """Sum of the contact forces of other bodies on the hand's links, world frame [N]."""
        links = hand.links
        fx = fy = fz = 0.0
        for c in self._robot_contacts() if points is None else points:
            if c[3] not in links:
                continue
            # force on A: normal force along the normal on B (from B to A) plus friction; per
            # axis in floats, summed in the order of the vector sum (the same roundings)
            fn, n, f1, d1, f2, d2 = c[9], c[7], c[10], c[11], c[12], c[13]
            fx += fn * n[0] + f1 * d1[0] + f2 * d2[0]
            fy += fn * n[1] + f1 * d1[1] + f2 * d2[1]
            fz += fn * n[2] + f1 * d1[2] + f2 * d2[2]
        return np.array((fx, fy, fz))

    def gripper_state(self, side: str) -> GripperState:
        """What the hand of ``side`` senses now (contacts of the last physics step)."""
        hand = self._hand(side)
        links, body = hand.links, self.robot.body_id
        # this hand's contacts only (one query; pads and wrist load filter them further)
        points = [c for c in p.getContactPoints(bodyA=body, physicsClientId=self.client) or ()
                  if c[3] in links and c[2] != body]
        touch, touch_force = self._pad_touch(hand, points)
        load = self._hold_force(side) + self._contact_force_on_hand(hand, points)
        fingers = self.robot.read_q(hand.finger_joints)   # one encoder read: gap and positions
        return GripperState(gap_m=_gap(hand, fingers), touch=touch, touch_force_n=touch_force,
                            # |load| as numpy.linalg.norm computes it: sqrt(load . load)
                            wrist_load_n=math.sqrt(load.dot(load)),
                            finger_positions_m=tuple(map(float, fingers)))

    def held_bunch(self, side: str) -> int | None:
        """Index of the bunch the hand of ``side`` holds (evaluator and tests only)."""
        self._hand(side)
        hold = self._holds.get(side)
        return None if hold is None else hold.bunch

    def holding(self) -> dict[str, int]:
        """side -> index of the bunch it holds (evaluator and tests only)."""
        return {side: hold.bunch for side, hold in self._holds.items()}

    def slip(self, side: str) -> float:
        """Distance between the hold's anchors on the hand and on the stem [m] (0 if none)."""
        hold = self._holds.get(side)
        if hold is None:
            return 0.0
        return float(np.linalg.norm(self._anchor_world(side, hold)[0]
                                    - self._anchor_world(side, hold)[1]))

    def _anchor_world(self, side: str, hold: Hold) -> tuple[np.ndarray, np.ndarray]:
        hand = self.hands[side]
        pos, rot = com_frame(self.client, self.robot.body_id, hand.palm)
        stem = self._stem_of(hold.bunch)
        spos, srot = com_frame(self.client, stem.body, PEDUNCLE_LINK)
        return pos + rot @ hold.on_palm, spos + srot @ hold.on_stem

    def _stem_of(self, index: int) -> Stem:
        for stem in self.stems.values():
            if stem.index == index:
                return stem
        raise HarvestSimError(f"no bunch {index}")

    # ---- the per-tick update ----------------------------------------------------------------
    def update(self) -> None:
        """Make, keep or remove the holds from this step's contacts (call after physics)."""
        self.ticks += 1
        self.version += 1
        points = None
        for side, hand in self.hands.items():
            hold = self._holds.get(side)
            if hold is not None:
                self._keep_or_drop(side, hand, hold)
                continue
            if points is None:
                points = self._robot_contacts()
            self._maybe_hold(side, hand, points)

    def _keep_or_drop(self, side: str, hand: Hand, hold: Hold) -> None:
        on_palm, on_stem = self._anchor_world(side, hold)
        slip = float(np.linalg.norm(on_palm - on_stem))
        if slip > self.settings.slip_distance_m:
            self.release(side, "slip", slip_m=slip)
            self._slipped[side] = (hold.bunch, self.gap(side))
            # the gripper keeps closing: on what is left between the pads, or on nothing
            self.robot.grip(side)
            logger.info("%s hand: bunch %d slipped out of the grip (%.3f m)", side, hold.bunch,
                        slip)
            return
        if any(self.robot.finger_drive(j) != "hold" for j in hand.finger_joints):
            self.release(side)   # the fingers were commanded elsewhere (opened, say)
        elif self.gap(side) > hold.gap_m + self.settings.release_opening_m:
            # forced open (the hand pushed into something): no squeeze, no grip
            self.release(side, "forced_open", gap_m=self.gap(side))

    def _maybe_hold(self, side: str, hand: Hand, points: list) -> None:
        s = self.settings
        pads = {pad.link for pad in hand.pads}
        slipped = self._slipped.get(side)
        if slipped is not None:
            # a slipped stem may still be between the pads for a few ticks: no new grip on it
            # until it has left them or the fingers open
            opened = self.gap(side) > slipped[1] + s.release_opening_m
            still = any(c[3] in pads and c[2] in self.stems and
                        self.stems[c[2]].index == slipped[0] for c in points)
            if opened or not still:
                self._slipped.pop(side)
                slipped = None
        # cheapest first: both pads in contact with something, then the fingers stopped
        if not any(c[3] == hand.pads[0].link for c in points) or \
                not any(c[3] == hand.pads[1].link for c in points):
            return
        # closing has stopped: the gap's rate, not each finger's (two stalled fingers squeezing a
        # stem follow the bunch's sideways swing together, at centimetres a second, measured)
        speeds = self.robot.read_qdot(hand.finger_joints)
        if abs(float(speeds[0]) + float(speeds[1])) > s.settle_speed_mps:
            return
        a, b = self._pad_contacts(hand, points)
        need = s.min_pad_force_fraction * self._finger_force(hand)
        best, best_force = None, 0.0
        for key, fa in a.force.items():
            body, link = key
            stem = self.stems.get(body)
            if stem is None or link != PEDUNCLE_LINK:
                continue
            fb = b.force.get(key, 0.0)
            if min(fa, fb) >= need and min(fa, fb) > best_force:
                best, best_force = key, min(fa, fb)
        if best is None or (slipped is not None and self.stems[best[0]].index == slipped[0]):
            return
        point = 0.5 * (a.point[best] + b.point[best])
        self._make_hold(side, hand, self.stems[best[0]], point,
                        a.force[best] + b.force[best])

    def _finger_force(self, hand: Hand) -> float:
        return float(min(self.robot.motor_force(j) for j in hand.finger_joints))

    def _make_hold(self, side: str, hand: Hand, stem: Stem, point: np.ndarray,
                   squeeze_n: float) -> None:
        pos, rot = com_frame(self.client, self.robot.body_id, hand.palm)
        spos, srot = com_frame(self.client, stem.body, PEDUNCLE_LINK)
        on_palm = rot.T @ (point - pos)
        on_stem = srot.T @ (point - spos)
        cap = self.settings.grip_friction * 2.0 * self._finger_force(hand)
        self.version += 1
        constraint = int(p.createConstraint(
            self.robot.body_id, hand.palm, stem.body, PEDUNCLE_LINK, p.JOINT_POINT2POINT,
            [0.0, 0.0, 0.0], parentFramePosition=on_palm.tolist(),
            childFramePosition=on_stem.tolist(), physicsClientId=self.client))
        p.changeConstraint(constraint, maxForce=cap, physicsClientId=self.client)
        p.changeDynamics(stem.body, -1, angularDamping=self.settings.held_angular_damping,
                         activationState=p.ACTIVATION_STATE_WAKE_UP
                         | p.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=self.client)
        self._holds[side] = Hold(bunch=stem.index, constraint=constraint, on_palm=on_palm,
                                 on_stem=on_stem, gap_m=self.gap(side), cap_n=cap)
        # the constraint carries the grip now: hold the fingers where they stopped, with a
        # preload (two stalled velocity motors pushing the pinned stem against the constraint
        # set the bunch swinging at ±0.2 m/s, measured)
        self.robot.hold_fingers(side, self.settings.hold_squeeze_m)
        self._event("hold", side, stem.index, gap_m=self._holds[side].gap_m, squeeze_n=squeeze_n)
        logger.debug("%s hand holds bunch %d (cap %.1f N)", side, stem.index, cap)

    # ---- the blade --------------------------------------------------------------------------
    def blade_edge(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        """The blade's edge segment in the world (two end points) [m]."""
        hand = self._hand(side)
        if hand.blade is None:
            raise HarvestSimError(f"the {side} hand has no blade")
        centre, half = box_of(self.client, self.robot.body_id, hand.blade, f"{side} blade")
        axis = np.zeros(3)
        axis[int(np.argmax(half))] = float(np.max(half))
        pos, rot = com_frame(self.client, self.robot.body_id, hand.blade)
        reach = np.zeros(3)
        reach[int(np.argmax(half))] = self.settings.blade_reach_m
        return pos + rot @ (centre - axis), pos + rot @ (centre + axis + reach)

    def stem_segment(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """A stem's axis in the world: its top (hanging point) and its bottom [m]."""
        stem = self._stem_of(index)
        pos, rot = link_frame(self.client, stem.body, PEDUNCLE_LINK)
        return pos, pos - rot[:, 2] * stem.length

    def cut(self, side: str) -> bool:
        """Cut every stem still on the vine that the blade's edge crosses; True if one was."""
        a, b = self.blade_edge(side)
        self.version += 1
        cut_any = False
        for bunch in self.bunches:
            if bunch.hang_constraint is None:
                continue
            stem = self.stems[bunch.body]
            top, bottom = self.stem_segment(bunch.index)
            if _segment_distance(a, b, top, bottom) <= stem.radius + self.settings.cut_tolerance_m:
                p.removeConstraint(bunch.hang_constraint, physicsClientId=self.client)
                bunch.hang_constraint = None
                cut_any = True
                self._event("cut", side, bunch.index)
                logger.info("%s blade cut the stem of bunch %d", side, bunch.index)
        return cut_any

    def _event(self, kind: str, side: str, bunch: int, **extra) -> None:
        self.events.append({"tick": self.ticks, "event": kind, "side": side, "bunch": bunch,
                            **extra})
