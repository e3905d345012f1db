"""A worker walking in the inter-row (world side): a person-sized capsule on a scenario path.

The capsule moves kinematically (its pose set every tick from the scenario's path, speed, start
time and pauses); it has no collision response (a person steps aside, a simulated one would
only kick the robot), but its shape is measured against the robot's links every tick:

- :meth:`Worker.range_m`: the distance from the capsule to the nearest robot link [m]; the
  robot's person sensor in the simulation is this value, a STAND-IN for a person detector (it is
  the world's distance, handed to the robot through RobotIO.person_range);
- :meth:`Worker.summary`: the closest approach to every robot link, and the ticks on which an
  arm link was inside the stop distance (with and without the arm moving).
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

#: Worker colours (project's choice: a grey-blue work jacket, far from the grape colours).
WORKER_RGBA = (0.25, 0.32, 0.45, 1.0)
#: Beyond this from the base the per-link distances are not queried [m].
QUERY_RANGE_M = 4.0


class Worker:
    """The worker of ``cfg`` (harvest_sim.config.row.WorkerConfig) in ``client``."""

    def __init__(self, client: int, cfg, robot, stop_distance_m: float) -> None:
        self.client, self.cfg, self.robot = int(client), cfg, robot
        self.stop_distance_m = float(stop_distance_m)
        self.path = np.asarray(cfg.path, float)
        seg = np.diff(self.path, axis=0)
        self.seg_len = np.linalg.norm(seg, axis=1)
        self.cum = np.r_[0.0, np.cumsum(self.seg_len)]
        self.length = float(self.cum[-1])
        self.pauses = sorted((float(q.at_m), float(q.duration_s)) for q in cfg.pauses)
        r, h = cfg.radius_m, cfg.height_m
        col = p.createCollisionShape(p.GEOM_CAPSULE, radius=r, height=h - 2 * r,
                                     physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_CAPSULE, radius=r, length=h - 2 * r,
                                  rgbaColor=list(WORKER_RGBA), physicsClientId=client)
        self.body = int(p.createMultiBody(0.0, col, vis, self._pose_at(0.0).tolist(),
                                          physicsClientId=client))
        # no collision response with anything (distances are still measured)
        p.setCollisionFilterGroupMask(self.body, -1, 0, 0, physicsClientId=client)
        self.link_names = {i: n for n, i in ((n, robot.link_index(n)) for n in robot.link_names)}
        self.arm_links = {i for i, n in self.link_names.items()
                          if n.startswith(("arm_", "gripper_"))}
        self.closest = {n: math.inf for n in self.link_names.values()}
        self._range = math.inf
        self.arm_inside_stop_ticks = 0
        self.arm_moving_inside_stop_ticks = 0
        self.ticks = 0
        self.position = self._pose_at(0.0)

    # ---- motion -----------------------------------------------------------------------------
    def arc_at(self, t: float) -> float:
        """Distance walked along the path at time ``t`` [m]."""
        c = self.cfg
        tau = t - c.start_s
        if tau <= 0:
            return 0.0
        s = 0.0
        for at, dur in self.pauses:
            reach = (at - s) / c.speed_mps
            if tau < reach:
                return s + tau * c.speed_mps
            tau -= reach
            s = at
            if tau < dur:
                return s
            tau -= dur
        return min(self.length, s + tau * c.speed_mps)

    def _pose_at(self, t: float) -> np.ndarray:
        s = self.arc_at(t)
        k = int(np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, len(self.seg_len) - 1))
        f = 0.0 if self.seg_len[k] == 0 else (s - self.cum[k]) / self.seg_len[k]
        xy = self.path[k] + f * (self.path[k + 1] - self.path[k])
        return np.array([xy[0], xy[1], 0.5 * self.cfg.height_m])

    def active(self, t: float) -> bool:
        """In the row: started and not at the end of its path."""
        return self.cfg.start_s <= t and self.arc_at(t) < self.length - 1e-9

    # ---- per tick ---------------------------------------------------------------------------
    def update(self, t: float, arms_moving: bool) -> None:
        """Move to the pose at ``t``, measure the distances to the robot's links."""
        if not self.active(t):
            # before the start and after the end of its path the worker is not in the row
            self.position = np.array([self.path[0][0], self.path[0][1], -10.0]) \
                if t < self.cfg.start_s else np.array([*self.path[-1], -10.0])
            p.resetBasePositionAndOrientation(self.body, self.position.tolist(), [0, 0, 0, 1],
                                              physicsClientId=self.client)
            self._range = math.inf
            return
        self.position = self._pose_at(t)
        p.resetBasePositionAndOrientation(self.body, self.position.tolist(), [0, 0, 0, 1],
                                          physicsClientId=self.client)
        self.ticks += 1
        base = self.robot.link_pose("base_link")[:3, 3]
        if np.hypot(*(base[:2] - self.position[:2])) > QUERY_RANGE_M:
            self._range = math.inf
            return
        pts = p.getClosestPoints(self.body, self.robot.body_id, QUERY_RANGE_M,
                                 physicsClientId=self.client)
        best = math.inf
        arm_best = math.inf
        for pt in pts:
            link, d = int(pt[4]), float(pt[8])
            name = self.link_names.get(link)
            if name is None:
                continue
            if d < self.closest[name]:
                self.closest[name] = d
            best = min(best, d)
            if link in self.arm_links:
                arm_best = min(arm_best, d)
        self._range = best
        if arm_best < self.stop_distance_m:
            self.arm_inside_stop_ticks += 1
            if arms_moving:
                self.arm_moving_inside_stop_ticks += 1

    def range_m(self) -> float:
        """Distance from the worker to the nearest robot link [m] (inf when out of range)."""
        return self._range

    def summary(self, dt: float) -> dict:
        finite = {n: d for n, d in self.closest.items() if math.isfinite(d)}
        arm = {n: d for n, d in finite.items() if n.startswith(("arm_", "gripper_"))}
        return {
            "person_range_source": "stand-in for a person detector: the world's distance from "
                                   "the worker's capsule to the nearest robot link",
            "side": self.cfg.side,
            "closest_approach_m": min(finite.values()) if finite else None,
            "closest_arm_approach_m": min(arm.values()) if arm else None,
            "closest_approach_by_link_m": dict(sorted(finite.items())),
            "arm_inside_stop_distance_s": self.arm_inside_stop_ticks * dt,
            "arm_moving_inside_stop_distance_s": self.arm_moving_inside_stop_ticks * dt,
            "stop_distance_m": self.stop_distance_m,
        }
