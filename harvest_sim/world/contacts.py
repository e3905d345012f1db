"""Contacts of the robot with the vine and with bunches it does not hold (world side).

For the report's safety section and for the evaluator (bunches knocked); see
:class:`ContactMonitor`. Nothing here feeds back into the robot's decisions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from harvest_sim.world.grapes import PEDUNCLE_LINK


@dataclass
class _ContactTally:
    """Ticks with contact and the peak per-tick normal force, overall and per key."""

    ticks: int = 0
    peak_force_n: float = 0.0
    by_key: dict[str, list] = field(default_factory=dict)   # key -> [ticks, peak]

    def add(self, forces: dict[str, float]) -> None:
        if not forces:
            return
        self.ticks += 1
        self.peak_force_n = max(self.peak_force_n, float(sum(forces.values())))
        for key, force in forces.items():
            row = self.by_key.setdefault(key, [0, 0.0])
            row[0] += 1
            row[1] = max(row[1], float(force))

    def as_dict(self, key_name: str) -> dict:
        return {"ticks": self.ticks, "peak_force_n": self.peak_force_n,
                key_name: {k: {"ticks": v[0], "peak_force_n": v[1]}
                           for k, v in sorted(self.by_key.items())}}


class ContactMonitor:
    """Contacts of the robot with the vine and with bunches it does not hold, and of the bunches
    it holds with everything else (world side).

    Call :meth:`update` once per control tick after physics; :meth:`summary` gives, for the
    report's safety section::

        {"vine": {"ticks": n, "peak_force_n": f, "links": {robot link: {...}},
                  "parts": {"cane" | "wire" | "trunk" | "post": {...}}},
         "bunches_not_held": {"ticks": n, "peak_force_n": f, "links": {...},
                              "bunches": {index: {...}}},
         "held_bunches": {"ticks": n, "peak_force_n": f,
                          "against": {"crate" | "ground" | vine part | "bunch" | "other": {...}}}}

    ``ticks`` counts ticks with at least one contact; ``peak_force_n`` is the largest per-tick sum
    of normal forces [N]. A bunch counts as held while a hand's grip (``grasping.holding()``) holds it;
    pads on a stem are a grasp, not a knock, and are not counted.

    Args:
        client: PyBullet client id.
        robot: the SimRobot.
        vine_bodies: body id -> part kind of the vine's collision bodies.
        bunches: the world's bunches (``index``, ``body``, ``hang_constraint``).
        grasping: the world's grasp model (:class:`harvest_sim.world.grasping.Grasping`: which
            bunches are held), or None.
        surfaces: body id -> name of the other solid bodies a held bunch may strike (the
            ``ground``, the ``crate``).
    """

    def __init__(self, client: int, robot, vine_bodies: dict[int, str], bunches: Sequence,
                 grasping=None, surfaces: dict[int, str] | None = None) -> None:
        self.client = int(client)
        self.surfaces = dict(surfaces or {})
        self.robot = robot
        self.vine_bodies = dict(vine_bodies)
        self.bunches = list(bunches)
        self.grasping = grasping
        self._bunch_of = {b.body: b for b in self.bunches}
        self.vine_links = _ContactTally()
        self.vine_parts = _ContactTally()
        self.bunch_links = _ContactTally()
        self.bunch_ids = _ContactTally()
        self.held_against = _ContactTally()
        # (x, y, z) tuples: the per-tick loop measures against them without an array each
        self._rest = {b.index: tuple(float(v) for v in self._position(b.body))
                      for b in self.bunches}
        self._peak_free = {b.index: 0.0 for b in self.bunches}
        self._link_names: dict[int, str] = {}   # robot link index -> name, filled as met
        self.ticks = 0

    def _position(self, body: int) -> np.ndarray:
        pos, _ = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        return np.asarray(pos, dtype=float)

    def update(self) -> None:
        """Tally this physics step's contacts and the bunches' displacements."""
        self.ticks += 1
        held = set(self.grasping.holding().values()) if self.grasping is not None else set()
        body = self.robot.body_id
        vine_links: dict[str, float] = {}
        vine_parts: dict[str, float] = {}
        bunch_links: dict[str, float] = {}
        bunch_ids: dict[str, float] = {}
        names = self._link_names
        for c in p.getContactPoints(bodyA=body, physicsClientId=self.client) or ():
            other, force = int(c[2]), float(c[9])
            if other == body:
                continue
            link = int(c[3])
            name = names.get(link)
            if name is None:
                name = names[link] = self.robot.link_name(link)
            kind = self.vine_bodies.get(other)
            if kind is not None:
                vine_links[name] = vine_links.get(name, 0.0) + force
                vine_parts[kind] = vine_parts.get(kind, 0.0) + force
                continue
            bunch = self._bunch_of.get(other)
            if bunch is None or bunch.index in held or int(c[4]) == PEDUNCLE_LINK:
                continue
            bunch_links[name] = bunch_links.get(name, 0.0) + force
            key = str(bunch.index)
            bunch_ids[key] = bunch_ids.get(key, 0.0) + force
        self.vine_links.add(vine_links)
        self.vine_parts.add(vine_parts)
        self.bunch_links.add(bunch_links)
        self.bunch_ids.add(bunch_ids)
        if held:
            self.held_against.add(self._held_contacts(held))
        # every hanging bunch, every tick (a row has 30+): one PyBullet call and no array each
        base_pose, client = p.getBasePositionAndOrientation, self.client
        rest, peak = self._rest, self._peak_free
        for bunch in self.bunches:
            i = bunch.index
            if bunch.hang_constraint is None or i in held:
                continue
            d = math.dist(base_pose(bunch.body, physicsClientId=client)[0], rest[i])
            if d > peak[i]:
                peak[i] = d

    def _held_contacts(self, held: set[int]) -> dict[str, float]:
        """Normal forces [N] on the held bunches from anything but the robot, by what they
        touch: a surface (``crate``, ``ground``), a vine part, ``bunch`` or ``other``. A held
        bunch that strikes something pushes on the hand that holds it."""
        robot = self.robot.body_id
        forces: dict[str, float] = {}
        for bunch in self.bunches:
            if bunch.index not in held:
                continue
            for c in p.getContactPoints(bodyA=bunch.body, physicsClientId=self.client) or ():
                other = int(c[2])
                if other == robot:
                    continue
                kind = self.surfaces.get(other) or self.vine_bodies.get(other) or \
                    ("bunch" if other in self._bunch_of else "other")
                forces[kind] = forces.get(kind, 0.0) + float(c[9])
        return forces

    def summary(self) -> dict:
        """The tallies so far (see the class docstring)."""
        vine = self.vine_links.as_dict("links")
        vine["parts"] = self.vine_parts.as_dict("parts")["parts"]
        bunches = self.bunch_links.as_dict("links")
        bunches["bunches"] = self.bunch_ids.as_dict("bunches")["bunches"]
        return {"vine": vine, "bunches_not_held": bunches,
                "held_bunches": self.held_against.as_dict("against")}

    def bunch_displacements(self) -> dict[int, dict]:
        """Per bunch index: ``now_m``, its centre of mass's distance from where it hung when the
        monitor started [m]; ``peak_free_m``, the largest such distance seen by :meth:`update`
        while it hung on the vine and no hand held it (a knocked bunch swings back: this is
        the evaluator's measure); ``on_vine``."""
        return {b.index: {"now_m": float(np.linalg.norm(self._position(b.body)
                                                        - np.asarray(self._rest[b.index]))),
                          "peak_free_m": self._peak_free[b.index],
                          "on_vine": b.hang_constraint is not None}
                for b in self.bunches}
