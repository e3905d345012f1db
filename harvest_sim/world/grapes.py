"""Grape bunches: berry clusters built with trimesh, one PyBullet multibody per bunch.

A bunch body has two links:

- the base link (index -1): the berries as one visual mesh (icospheres, one palette colour per
  berry) and, as collision, the convex hull of the berries; its frame sits at the top of the
  berry cluster (the rachis top), z up, and the centre of mass at the berries' centroid;
- link 0, the peduncle: a thin brown-green cylinder above the berries, joined to the base by a
  fixed joint. Its link frame is at the peduncle's top, where a point-to-point constraint hangs it
  from the cane. It collides as a capsule of its radius, with the finger pads only (the collision
  table of harvest_sim/world/grasping.py): the fingers close on it and stop.

Segmentation (``ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX``) therefore separates the berries
(link -1) from the peduncle (link 0) of every bunch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p
import trimesh

from harvest_sim.world.meshes import MeshBuilder, Palette, apply_palette, mesh_visual

PEDUNCLE_LINK = 0
BERRIES_LINK = -1

#: Base colours of the varieties, RGB in [0, 1] (project's choices, picked by eye from photos of
#: table grapes: 'Italia' white-green, 'Red Globe' red, 'Black Magic'/'Michele Palieri' black).
VARIETY_RGB: dict[str, tuple[float, float, float]] = {
    "white": (0.80, 0.86, 0.48),
    "red": (0.60, 0.14, 0.20),
    "black": (0.17, 0.10, 0.21),
}
#: Peduncle colour, RGB (project's choice: a green-brown stem).
PEDUNCLE_RGB = (0.45, 0.42, 0.18)
#: Icosphere subdivisions per berry (project's choice: 42 vertices; round at ~5 px radius).
BERRY_SUBDIVISIONS = 1
#: Smallest distance between berry centres as a multiple of the berry radius (berries press
#: into each other a little; project's choice).
BERRY_MIN_GAP = 1.7
#: Icosphere subdivisions of each berry's points for the collision hull (project's choice:
#: 12 points a berry; the hull's facets cut into a berry by at most 0.2 of its radius).
HULL_SUBDIVISIONS = 0


@dataclass(frozen=True)
class BunchGeometry:
    """A bunch in its local frame (origin at the top of the berries, z up) [m].

    Attributes:
        centres: (N, 3) berry centres; radii: (N,) berry radii; colours: (N, 3) RGB in [0, 1].
        length: top of the berries to the lowest berry's bottom [m].
        width: widest extent across the axis [m].
        peduncle_length, peduncle_radius: the stem above the berries [m].
        variety: colour variety name.
    """

    centres: np.ndarray
    radii: np.ndarray
    colours: np.ndarray
    length: float
    width: float
    peduncle_length: float
    peduncle_radius: float
    variety: str

    @property
    def centroid(self) -> np.ndarray:
        """Mean berry centre in the local frame [m]."""
        return self.centres.mean(axis=0)


def envelope_radius(s: np.ndarray, width: float) -> np.ndarray:
    """Radius of the tapered bunch envelope at fraction ``s`` of its length from the top [m].

    Shoulders widen over the first quarter, then the cluster tapers to a quarter of the width at
    the tip (project's choice of shape, a rounded cone like a table-grape bunch).
    """
    s = np.clip(s, 0.0, 1.0)
    shoulder = np.sqrt(np.minimum(1.0, (s + 0.08) / 0.25))
    return 0.5 * width * shoulder * (1.0 - 0.75 * s)


def sample_bunch(
    rng: np.random.Generator,
    *,
    length: float,
    width: float,
    berry_radius: float,
    berries: int,
    variety: str,
    colour_jitter: float,
    peduncle_length: float,
    peduncle_radius: float,
) -> BunchGeometry:
    """Place berries in a tapered cluster by dart throwing inside the envelope.

    Candidates lie in the outer part of the envelope (where they are seen); a candidate is kept when
    it is at least ``BERRY_MIN_GAP · r`` from every kept berry. Berry radii vary ±8 % around
    ``berry_radius`` and colours jitter around the variety's base colour.
    """
    target = max(int(berries), 1)
    centres = np.zeros((0, 3))
    radii = np.zeros(0)
    usable = max(length - 2.0 * berry_radius, berry_radius)
    batch = 256
    for _ in range(max(8, (60 * target) // batch)):
        if len(centres) >= target:
            break
        s = rng.random(batch)
        # Weight candidates by the envelope's cross-section so the density is even.
        keep = rng.random(batch) < (envelope_radius(s, width) / (0.5 * width)) ** 2
        theta = rng.uniform(0.0, 2.0 * np.pi, batch)
        r_berry = berry_radius * rng.uniform(0.92, 1.08, batch)
        rho_max = np.maximum(envelope_radius(s, width) - r_berry, 0.0)
        rho = rho_max * np.sqrt(rng.uniform(0.2, 1.0, batch))
        cand = np.stack([rho * np.cos(theta), rho * np.sin(theta),
                         -(berry_radius + s * usable)], axis=1)[keep]
        r_cand = r_berry[keep]
        if len(centres):
            # Drop candidates that collide with berries already kept (vectorized), then
            # resolve the rest among themselves in order.
            gap = np.linalg.norm(cand[:, None, :] - centres[None, :, :], axis=2)
            need = BERRY_MIN_GAP * 0.5 * (r_cand[:, None] + radii[None, :])
            ok = np.all(gap >= need, axis=1)
            cand, r_cand = cand[ok], r_cand[ok]
        for i in range(len(cand)):
            if len(centres) >= target:
                break
            if len(centres):
                gap = np.linalg.norm(centres - cand[i], axis=1)
                if np.any(gap < BERRY_MIN_GAP * 0.5 * (r_cand[i] + radii)):
                    continue
            centres = np.vstack([centres, cand[i]])
            radii = np.append(radii, r_cand[i])
    centres_a, radii_a = centres, radii
    base = np.asarray(VARIETY_RGB[variety])
    jitter = rng.normal(0.0, colour_jitter, size=(len(centres_a), 1)) * np.array([1.0, 1.0, 1.0])
    tint = rng.normal(0.0, 0.5 * colour_jitter, size=(len(centres_a), 3))
    colours = np.clip(base + jitter * base + tint * 0.5, 0.0, 1.0)
    lowest = float(np.max(-centres_a[:, 2] + radii_a))
    radial = np.linalg.norm(centres_a[:, :2], axis=1) + radii_a
    return BunchGeometry(
        centres=centres_a, radii=radii_a, colours=colours, length=lowest,
        width=float(2.0 * radial.max()), peduncle_length=float(peduncle_length),
        peduncle_radius=float(peduncle_radius), variety=variety,
    )


def berries_mesh(geometry: BunchGeometry, palette: Palette) -> MeshBuilder:
    """One mesh of every berry (an icosphere each), coloured through the palette."""
    sphere = trimesh.creation.icosphere(subdivisions=BERRY_SUBDIVISIONS, radius=1.0)
    builder = MeshBuilder(palette)
    for centre, radius, colour in zip(geometry.centres, geometry.radii, geometry.colours):
        builder.add(sphere.vertices * radius + centre, sphere.faces, colour, "berry")
    return builder


def berries_hull_vertices(geometry: BunchGeometry) -> np.ndarray:
    """Vertices (n, 3) of the convex hull of the berries in the bunch frame [m]."""
    dirs = trimesh.creation.icosphere(subdivisions=HULL_SUBDIVISIONS, radius=1.0).vertices
    points = (geometry.centres[:, None, :] + geometry.radii[:, None, None] * dirs[None]).reshape(
        -1, 3)
    return np.asarray(trimesh.convex.convex_hull(points).vertices, dtype=float)


#: Rolling and spinning friction of a bunch's collision shapes [m] (project's choice).
BUNCH_ROLLING_FRICTION = 0.02
#: Angular damping of a bunch body [-] (project's choice; PyBullet's default is 0.04).
BUNCH_ANGULAR_DAMPING = 0.5
#: Contact stiffness [N/m] and damping [N s/m] of a bunch (project's choice: a 1 kg bunch resting
#: on the crate floor sinks about 2.5 mm; grape clusters are soft).
BUNCH_CONTACT_STIFFNESS = 4000.0
BUNCH_CONTACT_DAMPING = 80.0


def create_bunch_body(
    client: int,
    geometry: BunchGeometry,
    palette: Palette,
    builder: MeshBuilder,
    top_position: np.ndarray,
    mass: float,
    yaw: float,
) -> int:
    """Create the bunch multibody with its base frame at ``top_position`` (world) [m].

    ``top_position`` is the top of the berries; the peduncle link frame is ``peduncle_length``
    above it. ``yaw`` [rad] turns the bunch about the vertical. Returns the body uid.
    """
    # Collision: the convex hull of the berries (it ends where the berries end: at the top, so
    # fingers on the stem's cut point clear it, and at the bottom, where a supporting hand meets it)
    collision = p.createCollisionShape(
        p.GEOM_MESH, vertices=berries_hull_vertices(geometry).tolist(), physicsClientId=client)
    visual = mesh_visual(client, builder)
    ped_len, ped_r = geometry.peduncle_length, geometry.peduncle_radius
    ped_visual = p.createVisualShape(
        p.GEOM_CYLINDER, radius=ped_r, length=ped_len + 0.01,
        visualFramePosition=[0.0, 0.0, -0.5 * ped_len + 0.005],
        rgbaColor=[*PEDUNCLE_RGB, 1.0], physicsClientId=client,
    )
    # the peduncle collides as a capsule of its radius along its axis (top of the stem to the
    # berries): the fingers close on it and stop (harvest_sim/world/grasping.py)
    ped_collision = p.createCollisionShape(
        p.GEOM_CAPSULE, radius=ped_r, height=ped_len,
        collisionFramePosition=[0.0, 0.0, -0.5 * ped_len], physicsClientId=client,
    )
    centroid = geometry.centroid
    ped_mass = 0.005  # kg; a light stem (project's choice)
    body = p.createMultiBody(
        baseMass=float(mass),
        baseCollisionShapeIndex=collision,
        baseVisualShapeIndex=visual,
        basePosition=np.asarray(top_position, dtype=float).tolist(),
        baseOrientation=p.getQuaternionFromEuler([0.0, 0.0, float(yaw)]),
        baseInertialFramePosition=centroid.tolist(),
        linkMasses=[ped_mass],
        linkCollisionShapeIndices=[ped_collision],
        linkVisualShapeIndices=[ped_visual],
        linkPositions=[[0.0, 0.0, ped_len]],
        linkOrientations=[[0.0, 0.0, 0.0, 1.0]],
        # Inertial frame at the link frame: PyBullet constraint frames are given relative to the
        # centre of mass, so the hanging point (the peduncle top) is simply the origin.
        linkInertialFramePositions=[[0.0, 0.0, 0.0]],
        linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]],
        linkParentIndices=[0],
        linkJointTypes=[p.JOINT_FIXED],
        linkJointAxis=[[0.0, 0.0, 1.0]],
        physicsClientId=client,
    )
    apply_palette(client, body, BERRIES_LINK, palette)
    # a bunch is a soft, lumpy cluster, not a rigid capsule: without rolling resistance the
    # capsule keeps rolling on the box floor (project's choice of values)
    # and berries give way: a compliant contact, so a hand that brushes a bunch is slowed, not
    # kicked back by the rigid-body solver
    for link in (-1, BERRIES_LINK):
        p.changeDynamics(body, link, rollingFriction=BUNCH_ROLLING_FRICTION,
                         spinningFriction=BUNCH_ROLLING_FRICTION,
                         contactStiffness=BUNCH_CONTACT_STIFFNESS,
                         contactDamping=BUNCH_CONTACT_DAMPING, physicsClientId=client)
    p.changeDynamics(body, -1, angularDamping=BUNCH_ANGULAR_DAMPING, physicsClientId=client)
    return int(body)
