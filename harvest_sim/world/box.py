"""The open-top harvest box: a floor and four thin walls as box primitives, one rigid body.

On a robot the box sits on the base deck in one of two ways (``follow_base``):

- static (default): a mass-0 body placed on the deck when the world is built. It costs the
  physics nothing beyond its contacts, and is right only while the base stands still, as it does
  in every harvesting scenario (the HQP locks the base, harvest_sim/harvest/controller.py);
- following the base: a dynamic body held to ``base_link`` by a fixed constraint, so it moves
  with the base. The constraint's rows cost about a third of a physics step of the harvest world
  (0.92 → 0.60 ms per step, one-off measurement, 400 Hz, 80 solver iterations); use it whenever
  the base drives with the box.

Either way the box's collisions with the base link are off (the deck does not hold it). Without
a robot it is a static body on the ground.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from harvest_sim.config.world import BoxConfig
from harvest_sim.exceptions import SimulationError


@dataclass(frozen=True)
class HarvestBox:
    """A created box: body uid, constraint (None when static), geometry in its own frame [m].

    The box frame is at the centre of its floor's underside, z up; ``inner_half`` is the inner
    half-size (x, y) and ``height`` the outer height.
    """

    body: int
    constraint: int | None
    size: tuple[float, float, float]
    wall: float

    @property
    def follows_base(self) -> bool:
        """True when a fixed constraint carries the box with the base; False: static body."""
        return self.constraint is not None

    @property
    def opening_centre_local(self) -> np.ndarray:
        """Centre of the open top in the box frame [m]."""
        return np.array([0.0, 0.0, self.size[2]])

    def opening_centre_world(self, client: int) -> np.ndarray:
        """Centre of the open top in the world frame [m] (for pre-release / release waypoints)."""
        pos, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=client)
        rot = np.asarray(p.getMatrixFromQuaternion(orn, physicsClientId=client)).reshape(3, 3)
        return np.asarray(pos) + rot @ self.opening_centre_local

    def contains(self, client: int, point_world: np.ndarray, margin: float = 0.0) -> bool:
        """True when a world point lies inside the box's inner volume (grown by ``margin``) [m]."""
        pos, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=client)
        rot = np.asarray(p.getMatrixFromQuaternion(orn, physicsClientId=client)).reshape(3, 3)
        local = rot.T @ (np.asarray(point_world, dtype=float) - np.asarray(pos))
        hx = 0.5 * self.size[0] - self.wall + margin
        hy = 0.5 * self.size[1] - self.wall + margin
        return bool(abs(local[0]) <= hx and abs(local[1]) <= hy
                    and self.wall - margin <= local[2] <= self.size[2] + margin)


def _parts(cfg: BoxConfig) -> tuple[list[list[float]], list[list[float]]]:
    sx, sy, sz = cfg.size_m
    t = cfg.wall_m
    half = [[0.5 * sx, 0.5 * sy, 0.5 * t],
            [0.5 * t, 0.5 * sy, 0.5 * sz], [0.5 * t, 0.5 * sy, 0.5 * sz],
            [0.5 * sx, 0.5 * t, 0.5 * sz], [0.5 * sx, 0.5 * t, 0.5 * sz]]
    centres = [[0.0, 0.0, 0.5 * t],
               [0.5 * (sx - t), 0.0, 0.5 * sz], [-0.5 * (sx - t), 0.0, 0.5 * sz],
               [0.0, 0.5 * (sy - t), 0.5 * sz], [0.0, -0.5 * (sy - t), 0.5 * sz]]
    return half, centres


def create_box(
    client: int,
    cfg: BoxConfig,
    position: np.ndarray,
    orientation: tuple = (0.0, 0.0, 0.0, 1.0),
    *,
    robot: int | None = None,
    base_link: int = -1,
    offset_in_base: np.ndarray | None = None,
    follow_base: bool = False,
) -> HarvestBox:
    """Create the box with its floor's underside centre at ``position`` (world) [m].

    With ``robot`` given the box-to-base collisions are disabled, and with ``follow_base`` a
    fixed constraint joins the (dynamic, ``cfg.mass_kg``) box to ``base_link`` at
    ``offset_in_base`` (the box frame in the URDF base link frame [m], box axes along the
    link's; ``position`` should be that same place); without it the box is a static body where
    it was placed (the base must then not drive, see the module docstring).
    """
    half, centres = _parts(cfg)
    col = p.createCollisionShapeArray([p.GEOM_BOX] * 5, halfExtents=half,
                                      collisionFramePositions=centres, physicsClientId=client)
    vis = p.createVisualShapeArray([p.GEOM_BOX] * 5, halfExtents=half,
                                   visualFramePositions=centres, physicsClientId=client)
    if col < 0 or vis < 0:
        raise SimulationError("PyBullet refused the harvest box shapes")
    follow = robot is not None and follow_base
    mass = cfg.mass_kg if follow else 0.0
    body = int(p.createMultiBody(mass, col, vis, np.asarray(position, dtype=float).tolist(),
                                 list(orientation), physicsClientId=client))
    p.changeVisualShape(body, -1, rgbaColor=[*cfg.colour, 1.0], physicsClientId=client)
    constraint = None
    if robot is not None:
        p.setCollisionFilterPair(robot, body, base_link, -1, 0, physicsClientId=client)
    if follow:
        if offset_in_base is None:
            raise SimulationError("create_box: offset_in_base is required with follow_base")
        # PyBullet's constraint frames are the links' centre-of-mass frames, not the URDF
        # link frames: express the offset in base_link's inertial frame
        info = p.getDynamicsInfo(robot, base_link, physicsClientId=client)
        inv_pos, inv_orn = p.invertTransform(info[3], info[4])
        in_com, orn_com = p.multiplyTransforms(
            inv_pos, inv_orn, np.asarray(offset_in_base, dtype=float).tolist(), [0, 0, 0, 1])
        constraint = int(p.createConstraint(
            robot, base_link, body, -1, p.JOINT_FIXED, [0.0, 0.0, 0.0],
            parentFramePosition=list(in_com), childFramePosition=[0.0, 0.0, 0.0],
            parentFrameOrientation=list(orn_com), physicsClientId=client,
        ))
        p.changeConstraint(constraint, maxForce=1e4, physicsClientId=client)
    return HarvestBox(body=body, constraint=constraint, size=tuple(cfg.size_m), wall=cfg.wall_m)
