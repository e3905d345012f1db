"""The vineyard world of one episode: row, bunches, leaves, robot, box, lights and the camera.

Build it with :meth:`World.build` from the scenario's ``world`` and ``camera`` sections and the
episode seed; every random choice comes from one ``numpy.random.Generator`` seeded with it, so the
same seed gives the same bunches and the same images. The world owns no PyBullet connection: the
caller connects (``p.connect(p.DIRECT)``) and passes the client id.

Bunch handling: each bunch hangs from its cane by a point-to-point constraint at the top of its
peduncle. The robot acts on bunches by hand side through ``world.grasping``
(:class:`harvest_sim.world.grasping.Grasping`: force-limited fingers on physical stems, a grip
found from the pads' contacts, a blade that cuts the stem it crosses) and ``world.contacts``
(:class:`harvest_sim.world.grasping.ContactMonitor`) tallies its contacts with the vine and with
bunches it does not hold. By bunch id, for the evaluator and tests only: :meth:`World.cut`
removes the hanging constraint, :meth:`World.attach` fixes the bunch's cut point to a robot
link, :meth:`World.release` lets go.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import pybullet as p
import yaml

from harvest_sim.config.camera import CameraConfig
from harvest_sim.config.world import WorldConfig
from harvest_sim.exceptions import HarvestSimError
from harvest_sim.sim.camera import HeadCamera, Lighting
from harvest_sim.world import appearance, vineyard
from harvest_sim.world.box import HarvestBox, create_box
from harvest_sim.world.grapes import (
    PEDUNCLE_LINK,
    BunchGeometry,
    berries_mesh,
    create_bunch_body,
    sample_bunch,
)
from harvest_sim.world.grasping import (
    ContactMonitor,
    Grasping,
    GraspSettings,
    apply_collision_table,
)
from harvest_sim.world.ground_truth import BunchTruth

logger = logging.getLogger(__name__)

#: Gap left between the deck top and the box floor when it is placed [m] (project's choice).
BOX_DECK_GAP = 0.002
#: The harvest box on the robot: False = a static body placed on the deck at build time (cheap;
#: right while the base stands still, as in every harvesting scenario: the HQP locks the base);
#: True = a dynamic body held to base_link by a fixed constraint, which a base that drives with
#: the box needs (project's choice; harvest_sim/world/box.py).
BOX_FOLLOWS_BASE = False
#: The frame of base_link the box offset (offset_m, deck height) is taken in. "inertial": the
#: link's centre-of-mass frame, where the old fixed constraint put the box (PyBullet constraint
#: frames are inertial frames): on farming_robot 0.135 m above the deck top, the geometry every
#: harvest so far was tuned with (waypoints, deck wall, IK references). "link": the URDF link
#: frame, i.e. the box on the deck top (the design: box_mount_link, assets/robots/farming_robot/
#: README.md); the harvest needs retuning for it (measured, seed 0: every bunch then times out
#: at pre_release, the deck wall blocks the arm). Project's choice until then: "inertial".
BOX_OFFSET_FRAME = "inertial"


@dataclass
class Bunch:
    """A bunch in the world (mutable: constraints come and go)."""

    index: int
    body: int
    geometry: BunchGeometry
    mass: float
    cut_fraction: float
    hang_point: np.ndarray
    hang_constraint: int | None
    attach_constraint: int | None = None
    attached_to: tuple[int, int] | None = None

    @property
    def on_vine(self) -> bool:
        """True while the hanging constraint exists (not cut yet)."""
        return self.hang_constraint is not None


def _robot_home(robot_name: str) -> dict[str, float]:
    from control.resources import assets_dir

    path = assets_dir() / "robots" / robot_name / "robot.yaml"
    data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    return {str(k): float(v) for k, v in (data.get("home") or {}).items()}


class World:
    """One built vineyard scene in a PyBullet client (see the module docstring)."""

    #: the box follows the base (a constraint) in this world: a base that drives (a whole row)
    box_follows_base = False

    def __init__(self, client: int, cfg: WorldConfig, camera_cfg: CameraConfig, seed: int) -> None:
        self.client = int(client)
        self.cfg = cfg
        self.camera_cfg = camera_cfg
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.bunches: list[Bunch] = []
        self.robot = None
        self.box: HarvestBox | None = None
        self.camera: HeadCamera | None = None
        self.grasping: Grasping | None = None
        self.contacts: ContactMonitor | None = None
        self.vine: dict[int, str] = {}
        self.vine_pieces: list[vineyard.SolidPiece] = []
        self.build_time_s = 0.0

    # ---- construction -----------------------------------------------------------------------
    @classmethod
    def build(cls, client: int, cfg: WorldConfig, camera_cfg: CameraConfig | None = None, *,
              seed: int = 0, robot: str | None = None, finger_force_n: float | None = None,
              grasp: GraspSettings | None = None) -> World:
        """Build the scene; with ``robot`` (a folder name under assets/robots/) load it too.

        The robot is placed by ``cfg.placement`` at its home configuration (robot.yaml); without
        a robot, the camera is a free camera at the base position and ``free_camera_height_m``.
        ``finger_force_n``: the finger motors' force limit [N] (default
        :data:`harvest_sim.sim.robot.FINGER_FORCE_N`); ``grasp``: the grasp model's numbers.
        """
        world = cls(client, cfg, camera_cfg or CameraConfig(), seed)
        t0 = time.perf_counter()
        p.configureDebugVisualizer(p.COV_ENABLE_RENDERING, 0, physicsClientId=client)
        try:
            world._build(robot, finger_force_n, grasp)
        finally:
            p.configureDebugVisualizer(p.COV_ENABLE_RENDERING, 1, physicsClientId=client)
        world.build_time_s = time.perf_counter() - t0
        logger.info("world built in %.2f s: %d bunches", world.build_time_s, len(world.bunches))
        return world

    def _build(self, robot_name: str | None, finger_force_n: float | None = None,
               grasp: GraspSettings | None = None) -> None:
        cfg, rng, client = self.cfg, self.rng, self.client
        p.setGravity(0.0, 0.0, -cfg.gravity_m_s2, physicsClientId=client)
        place = cfg.placement
        self.layout = vineyard.sample_layout(cfg, rng,
                                             place.along_row_m + cfg.row.centre_offset_m)
        h = self.layout.canopy_height
        palette = appearance.make_palette(cfg.appearance, self.seed)
        bc = cfg.bunches

        n = int(rng.integers(bc.count[0], bc.count[1] + 1))
        free = max(bc.span_m - bc.min_spacing_m * max(n - 1, 0), 0.0)
        offsets = np.sort(rng.uniform(0.0, free, n)) + bc.min_spacing_m * np.arange(n)
        xs = place.along_row_m + bc.centre_offset_m - 0.5 * bc.span_m + offsets
        specs = []
        for x in xs:
            variety = str(rng.choice(bc.varieties))
            geometry = sample_bunch(
                rng, length=rng.uniform(*bc.length_m), width=rng.uniform(*bc.width_m),
                berry_radius=rng.uniform(*bc.berry_radius_m),
                berries=int(rng.integers(bc.berries[0], bc.berries[1] + 1)), variety=variety,
                colour_jitter=bc.colour_jitter,
                peduncle_length=rng.uniform(*bc.peduncle_length_m),
                peduncle_radius=bc.peduncle_radius_m,
            )
            y = rng.uniform(*bc.lateral_offset_m)
            hang = np.array([x, y, h - rng.uniform(*bc.drop_m)])
            top = hang - np.array([0.0, 0.0, geometry.peduncle_length])
            specs.append((geometry, hang, top, float(rng.uniform(*bc.mass_kg)),
                          float(rng.uniform(-math.pi, math.pi)), berries_mesh(geometry, palette)))

        shoots = [(np.array([hang[0], hang[1], h + 0.005]), hang + [0.0, 0.0, -0.004])
                  for _, hang, *_ in specs]
        solid: list[vineyard.SolidPiece] = []
        trellis_mesh = vineyard.build_trellis_mesh(cfg, self.layout, rng, palette, shoots, solid)
        leaves_mesh = vineyard.build_leaves_mesh(
            cfg, self.layout, rng, palette, [s[2] for s in specs], [s[0].length for s in specs])
        if cfg.appearance == "field":  # its own generator: the same bunches as the clean preset
            appearance.add_foliage(leaves_mesh, self.layout, palette.rng, cfg.leaves.size_m,
                                   vineyard.LEAF_RGB, [s[2] for s in specs],
                                   [s[0].length for s in specs], cfg.row.canopy_width_m)
        self.lighting = Lighting.sample(cfg.lighting, rng)
        palette.load(client)

        self.ground = vineyard.create_ground(client)
        self.trellis_mesh = trellis_mesh  # kept for harvest_sim.fast_render's overview copy
        self.trellis = vineyard.create_trellis(client, cfg, self.layout, trellis_mesh, palette,
                                               collision=False)
        self.leaves = vineyard.create_leaves(client, leaves_mesh, palette)
        for index, (geometry, hang, top, mass, yaw, mesh) in enumerate(specs):
            body = create_bunch_body(client, geometry, palette, mesh, top, mass, yaw)
            constraint = p.createConstraint(
                body, PEDUNCLE_LINK, -1, -1, p.JOINT_POINT2POINT, [0.0, 0.0, 0.0],
                parentFramePosition=[0.0, 0.0, 0.0], childFramePosition=hang.tolist(),
                physicsClientId=client)
            self.bunches.append(Bunch(index=index, body=body, geometry=geometry, mass=mass,
                                      cut_fraction=bc.cut_fraction, hang_point=hang,
                                      hang_constraint=int(constraint)))
        if robot_name is not None:
            self._load_robot(robot_name, finger_force_n)
        self._create_box()
        self.backdrop = None if cfg.appearance != "field" else appearance.build_backdrop(
            client, self.layout, self.base_pose()[:2], palette.rng)
        # the vine's collision bodies come last, so the visual bodies keep their ids
        self.vine = vineyard.create_vine_collision(client, solid)
        self.vine_pieces = solid
        if self.robot is not None:
            self.grasping = Grasping(client, self.robot, self.bunches, grasp)
            surfaces = {self.ground: "ground"}
            if self.box is not None:
                surfaces[self.box.body] = "crate"
            self.contacts = ContactMonitor(client, self.robot, self.vine, self.bunches,
                                           self.grasping, surfaces)
        else:
            apply_collision_table(client, None, [], [b.body for b in self.bunches])
        self.camera = HeadCamera(client, self.camera_cfg, self.robot, lighting=self.lighting,
                                 noise=cfg.depth_noise, rng=rng)
        if self.backdrop is not None:
            self.camera.no_depth_bodies = tuple(self.backdrop.no_depth)
        else:  # the plain ground alone: its pixels are filled in, not rasterized (the same image)
            from harvest_sim.fast_render import GroundFill, ground_rgba

            self.camera.ground_fill = (self.ground, GroundFill(
                ground_rgba(client, self.ground), self.camera_cfg.near_m, self.camera_cfg.far_m))
        if self.robot is None:
            base = self.base_pose()
            yaw = base[2]
            eye = np.array([base[0], base[1], self.camera_cfg.free_camera_height_m])
            ahead = eye + np.array([math.cos(yaw), math.sin(yaw), 0.0])
            from harvest_sim.sim.camera import look_at_pose

            self.camera.set_free_pose(look_at_pose(eye, ahead))

    def base_pose(self) -> tuple[float, float, float]:
        """Planar base pose (x, y, yaw) [m, m, rad] the scenario asks for."""
        place = self.cfg.placement
        return (place.along_row_m, -place.distance_from_row_m,
                0.5 * math.pi + math.radians(place.yaw_deg))

    def _load_robot(self, robot_name: str, finger_force_n: float | None = None) -> None:
        from control.resources import robot_urdf
        from harvest_sim.sim.robot import FINGER_FORCE_N, SimRobot

        try:
            urdf = robot_urdf(robot_name)
        except Exception as exc:  # ControlError from control.resources
            raise HarvestSimError(str(exc)) from exc
        self.robot = SimRobot(urdf, self.client, finger_force_n=FINGER_FORCE_N
                              if finger_force_n is None else finger_force_n)
        q = _robot_home(robot_name)
        x, y, yaw = self.base_pose()
        q.update({"base_x": x, "base_y": y, "base_yaw": yaw})
        q = {k: v for k, v in q.items() if k in self.robot.movable_joints}
        self.robot.reset(q)

    def _create_box(self) -> None:
        cfg = self.cfg.box
        if self.robot is None:
            x, y, yaw = self.base_pose()
            rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
            xy = np.array([x, y]) + rot @ np.asarray(cfg.offset_m)
            orn = p.getQuaternionFromEuler([0.0, 0.0, yaw])
            self.box = create_box(self.client, cfg, [xy[0], xy[1], 0.0], orn)
            return
        base = self.robot.link_index("base_link")
        lo, hi = p.getAABB(self.robot.body_id, base, physicsClientId=self.client)
        base_pose = self.robot.link_pose("base_link")
        deck_z_local = hi[2] - base_pose[2, 3] + BOX_DECK_GAP  # base is level: world z offset
        offset = np.array([cfg.offset_m[0], cfg.offset_m[1], deck_z_local])
        if BOX_OFFSET_FRAME == "inertial":
            info = p.getDynamicsInfo(self.robot.body_id, base, physicsClientId=self.client)
            rot_in = np.asarray(p.getMatrixFromQuaternion(info[4])).reshape(3, 3)
            offset = rot_in @ offset + np.asarray(info[3])
        elif BOX_OFFSET_FRAME != "link":
            raise HarvestSimError(
                f"BOX_OFFSET_FRAME {BOX_OFFSET_FRAME!r}; allowed: 'inertial', 'link'")
        world_pos = base_pose[:3, :3] @ offset + base_pose[:3, 3]
        quat = p.getLinkState(self.robot.body_id, base, computeForwardKinematics=True,
                              physicsClientId=self.client)[5]
        self.box = create_box(self.client, cfg, world_pos, quat, robot=self.robot.body_id,
                              base_link=base, offset_in_base=offset,
                              follow_base=BOX_FOLLOWS_BASE or self.box_follows_base)

    # ---- bunches ----------------------------------------------------------------------------
    def _bunch(self, bunch_id: int) -> Bunch:
        if not 0 <= int(bunch_id) < len(self.bunches):
            raise HarvestSimError(
                f"no bunch {bunch_id}; allowed: 0..{len(self.bunches) - 1}")
        return self.bunches[int(bunch_id)]

    def cut(self, bunch_id: int) -> None:
        """Cut the peduncle: remove the constraint that hangs the bunch from the cane."""
        bunch = self._bunch(bunch_id)
        if bunch.hang_constraint is None:
            raise HarvestSimError(f"bunch {bunch_id} is already cut")
        p.removeConstraint(bunch.hang_constraint, physicsClientId=self.client)
        bunch.hang_constraint = None

    def attach(self, bunch_id: int, robot_body: int, link: int,
               offset: np.ndarray | None = None,
               collision_links: list[int] | None = None) -> int:
        """Hold the bunch's cut point at a point of ``link`` of ``robot_body`` (a grasp: a ball
        joint at the fingers, the bunch free to swing about it).

        Args:
            offset: where the cut point sits in the link's centre-of-mass frame (PyBullet's
                constraint frame; the URDF link frame when the link's inertial origin is zero)
                [m]; None keeps the current
                relative pose (no jump). With an offset the bunch keeps its current orientation
                relative to the link.
            collision_links: links of ``robot_body`` whose collisions with the held bunch are
                off (default: every link); the others still touch it.
        Returns the constraint id.
        """
        bunch = self._bunch(bunch_id)
        if bunch.attach_constraint is not None:
            raise HarvestSimError(f"bunch {bunch_id} is already attached; release it first")
        link_pos, link_orn = self._link_world(robot_body, link)
        cut_local = self.cut_point_local(bunch)
        ped = p.getLinkState(bunch.body, PEDUNCLE_LINK, computeForwardKinematics=True,
                             physicsClientId=self.client)
        ped_pos, ped_orn = ped[4], ped[5]
        inv_pos, inv_orn = p.invertTransform(link_pos, link_orn)
        rel_pos, rel_orn = p.multiplyTransforms(inv_pos, inv_orn, ped_pos, ped_orn)
        cut_in_link = np.asarray(p.multiplyTransforms(rel_pos, rel_orn, cut_local.tolist(),
                                                      [0, 0, 0, 1])[0])
        if offset is not None:
            cut_in_link = np.asarray(offset, dtype=float)
        # a pinch on a thin stem: the bunch hangs from the fingers like a pendulum (a ball
        # joint), so it swings and loads the wrist with its weight, not with a rigid torque
        constraint = int(p.createConstraint(
            robot_body, link, bunch.body, PEDUNCLE_LINK, p.JOINT_POINT2POINT, [0.0, 0.0, 0.0],
            parentFramePosition=cut_in_link.tolist(), childFramePosition=cut_local.tolist(),
            parentFrameOrientation=list(rel_orn), childFrameOrientation=[0.0, 0.0, 0.0, 1.0],
            physicsClientId=self.client))
        p.changeConstraint(constraint, maxForce=200.0, physicsClientId=self.client)
        self._set_collisions(bunch, robot_body, enable=False, links=collision_links)
        bunch.attach_constraint = constraint
        bunch.attached_to = (int(robot_body), int(link))
        return constraint

    def release(self, bunch_id: int) -> None:
        """Let go of a held bunch (it falls, e.g. into the box)."""
        bunch = self._bunch(bunch_id)
        if bunch.attach_constraint is None:
            raise HarvestSimError(f"bunch {bunch_id} is not attached")
        p.removeConstraint(bunch.attach_constraint, physicsClientId=self.client)
        robot_body = bunch.attached_to[0] if bunch.attached_to else None
        bunch.attach_constraint = None
        bunch.attached_to = None
        if robot_body is not None:
            self._set_collisions(bunch, robot_body, enable=True)

    def set_robot_collisions(self, bunch_id: int, robot_body: int, enabled: bool,
                             links: list[int] | None = None) -> None:
        """Turn collisions between one bunch and ``links`` of ``robot_body`` (default: every
        link) on or off (the harvester disables them for its hand while the fingers close round
        the peduncle: the pinch itself is the :meth:`attach` constraint, and box-shaped fingers
        squeezing a rigid stem would only kick the arm)."""
        self._set_collisions(self._bunch(bunch_id), robot_body, enable=enabled, links=links)

    def _set_collisions(self, bunch: Bunch, other: int, enable: bool,
                        links: list[int] | None = None) -> None:
        # enabling restores the collision table (a stem touches the finger pads only)
        pads = self.grasping.pad_links() if self.grasping is not None and \
            other == self.robot.body_id else set()
        if links is None:
            links = [-1] + list(range(p.getNumJoints(other, physicsClientId=self.client)))
        for link in links:
            for own in (-1, PEDUNCLE_LINK):
                on = enable and (own != PEDUNCLE_LINK or link in pads)
                p.setCollisionFilterPair(other, bunch.body, link, own, int(on),
                                         physicsClientId=self.client)

    def _link_world(self, body: int, link: int) -> tuple[tuple, tuple]:
        """Pose of a link's centre-of-mass frame, the frame PyBullet constraints refer to."""
        if link == -1:
            return p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        st = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=self.client)
        return st[0], st[1]

    @staticmethod
    def cut_point_local(bunch: Bunch) -> np.ndarray:
        """Cut point in the peduncle link frame (its top, z up) [m]."""
        return np.array([0.0, 0.0, -bunch.cut_fraction * bunch.geometry.peduncle_length])

    def truth(self, bunch_id: int) -> BunchTruth:
        """Ground truth of one bunch at its current pose."""
        bunch = self._bunch(bunch_id)
        pos, orn = p.getBasePositionAndOrientation(bunch.body, physicsClientId=self.client)
        # getBasePositionAndOrientation gives the inertial (centre-of-mass) frame; move back to
        # the base link frame (the top of the berries).
        local_com = bunch.geometry.centroid
        rot = np.asarray(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        origin = np.asarray(pos) - rot @ local_com
        centres = bunch.geometry.centres @ rot.T + origin
        ped_len = bunch.geometry.peduncle_length
        top = origin + rot @ np.array([0.0, 0.0, ped_len])
        bottom = origin
        cut = origin + rot @ np.array([0.0, 0.0, ped_len * (1.0 - bunch.cut_fraction)])
        return BunchTruth(
            index=bunch.index, body=bunch.body, cut_point=cut, peduncle_top=top,
            peduncle_bottom=bottom, centroid=centres.mean(axis=0), berry_centres=centres,
            berry_radii=bunch.geometry.radii, length=bunch.geometry.length,
            width=bunch.geometry.width, variety=bunch.geometry.variety, mass=bunch.mass,
            attached=bunch.on_vine,
        )

    def bunch_speed(self, bunch_id: int) -> float:
        """Linear speed of a bunch's centre of mass [m/s]."""
        v, _ = p.getBaseVelocity(self._bunch(bunch_id).body, physicsClientId=self.client)
        return float(np.linalg.norm(v))

    def ground_truth(self) -> list[BunchTruth]:
        """Ground truth of every bunch at the current state."""
        return [self.truth(b.index) for b in self.bunches]

    # ---- camera -----------------------------------------------------------------------------
    def scan_targets(self) -> list[np.ndarray]:
        """Look-at points of the scan: along the row at the bunch zone (camera.scan) [m]."""
        scan = self.camera_cfg.scan
        x0 = self.cfg.placement.along_row_m + self.cfg.bunches.centre_offset_m
        xs = [x0] if scan.views == 1 else np.linspace(x0 - 0.5 * scan.span_m,
                                                      x0 + 0.5 * scan.span_m, scan.views)
        y = float(np.mean(self.cfg.bunches.lateral_offset_m)) + scan.target_offset_m
        return [np.array([float(x), y, scan.target_height_m]) for x in xs]

    def scan(self):
        """Point the camera at each scan target and render; returns a list of CameraFrame."""
        frames = []
        for target in self.scan_targets():
            residual = self.camera.look_at(target)
            frame = self.camera.render()
            frame.meta.update({"target": target.tolist(), "pointing_residual_rad": residual})
            frames.append(frame)
        return frames
