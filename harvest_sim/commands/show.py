"""``harvest-sim show ROBOT``: render one robot, draw its key frames and print its joint table.

The robot is loaded in a private PyBullet DIRECT client, set to its home configuration (from
``robot.yaml``) or to all-zero joints, and rendered with TinyRenderer from a three-quarter view.
The tcp, elbow, wrist and camera frames are drawn into the picture as RGB axis triads (x red,
y green, z blue) projected with the same view and projection matrices; debug lines would not
show in TinyRenderer images.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import cv2
import numpy as np
import pybullet as p
import yaml

from control.exceptions import ControlError
from control.resources import robot_urdf
from harvest_sim.commands.arguments import check_out_file
from harvest_sim.exceptions import AssetNotFound, HarvestSimError
from harvest_sim.sim.robot import SimRobot

logger = logging.getLogger(__name__)

# ---- project's choices: picture layout -------------------------------------------------------
IMAGE_SIZE = (1280, 960)  # px (width, height)
CAMERA_EYE = (2.45, 1.55, 1.55)  # m, world: front-left three-quarter view (robot faces +x)
CAMERA_TARGET = (0.15, 0.0, 0.80)  # m, world
FOV_DEG = 38.0  # vertical field of view
AXIS_LENGTH_M = 0.09  # drawn frame triads
LIGHT_DIRECTION = (1.0, 0.8, 2.2)  # towards the light, world
GROUND_RGBA = (0.74, 0.72, 0.64, 1.0)
SKY_RGB = (226, 233, 240)


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``show`` on the CLI's subparsers."""
    parser = subparsers.add_parser(
        "show", help="render a robot with its key frames and print its joint table",
        description=__doc__.splitlines()[0],
    )
    parser.add_argument("robot", help="robot name (folder under assets/robots/)")
    parser.add_argument("--q", default="home", choices=["home", "zero"],
                        help="configuration to show (default: home from robot.yaml)")
    parser.add_argument("--out", default="robot.png", help="output PNG path (default robot.png)")
    parser.add_argument("--width", type=int, default=IMAGE_SIZE[0], help="image width [px]")
    parser.add_argument("--height", type=int, default=IMAGE_SIZE[1], help="image height [px]")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Render the robot and write ``args.out``; 0 on success, 2 on bad input."""
    try:
        urdf = robot_urdf(args.robot)
    except ControlError as e:
        sys.stderr.write(f"show: {e}\n")
        return 2
    if args.width < 64 or args.height < 48:
        sys.stderr.write(f"show: image {args.width}x{args.height} too small; allowed: >= 64x48\n")
        return 2
    check_out_file(args.out)
    try:
        image, table = render_robot(urdf, args.q, (args.width, args.height))
    except HarvestSimError as e:
        sys.stderr.write(f"show: {e}\n")
        return 2
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        sys.stderr.write(f"show: cannot write {out}\n")
        return 2
    sys.stdout.write(table)
    sys.stdout.write(f"wrote {out}\n")
    return 0


def load_home(urdf: Path) -> dict[str, float]:
    """Home configuration of ``robot.yaml`` beside ``urdf`` (absent joints are 0)."""
    path = urdf.parent / "robot.yaml"
    if not path.is_file():
        raise AssetNotFound(f"{path} does not exist (robot {urdf.stem})")
    data = yaml.safe_load(path.read_text()) or {}
    return {str(k): float(v) for k, v in (data.get("home") or {}).items()}


def joint_table(robot: SimRobot) -> str:
    """Text table of the movable joints: name, type, lower, upper, velocity limit (SI)."""
    rows = [f"{'joint':34s} {'type':10s} {'lower':>10s} {'upper':>10s} {'vel max':>9s}"]
    for name in robot.movable_joints:
        rows.append(
            f"{name:34s} {robot.joint_types[name]:10s} {robot.joint_lower[name]:10.4f} "
            f"{robot.joint_upper[name]:10.4f} {robot.joint_velocity_limit[name]:9.4f}"
        )
    return "\n".join(rows) + "\n"


def _project(points_world: np.ndarray, view: np.ndarray, proj: np.ndarray, size) -> np.ndarray:
    """Pixel coordinates (N, 2) of world points with PyBullet's column-major matrices."""
    w, h = size
    pts = np.c_[points_world, np.ones(len(points_world))]
    clip = (proj @ view @ pts.T).T
    ndc = clip[:, :3] / clip[:, 3:4]
    u = (ndc[:, 0] + 1.0) * 0.5 * w
    v = (1.0 - ndc[:, 1]) * 0.5 * h
    return np.c_[u, v]


def _draw_frame(img: np.ndarray, T: np.ndarray, label: str, view, proj, size,
                label_offset=(12, -12)) -> None:
    o = T[:3, 3]
    pts = np.array([o, o + AXIS_LENGTH_M * T[:3, 0], o + AXIS_LENGTH_M * T[:3, 1],
                    o + AXIS_LENGTH_M * T[:3, 2]])
    px = np.round(_project(pts, view, proj, size)).astype(int)
    scale = size[0] / 1280.0
    thick = max(2, int(round(3 * scale)))
    for k, color in enumerate([(230, 30, 30), (20, 170, 40), (30, 60, 235)]):
        cv2.line(img, tuple(px[0]), tuple(px[k + 1]), (255, 255, 255), thick + 2, cv2.LINE_AA)
        cv2.line(img, tuple(px[0]), tuple(px[k + 1]), color, thick, cv2.LINE_AA)
    cv2.circle(img, tuple(px[0]), thick + 1, (20, 20, 20), -1, cv2.LINE_AA)
    at = (int(px[0][0] + label_offset[0] * scale), int(px[0][1] + label_offset[1] * scale))
    font_scale = 0.55 * scale
    cv2.putText(img, label, at, cv2.FONT_HERSHEY_SIMPLEX, font_scale, (255, 255, 255),
                max(3, int(4 * scale)), cv2.LINE_AA)
    cv2.putText(img, label, at, cv2.FONT_HERSHEY_SIMPLEX, font_scale, (15, 15, 15),
                max(1, int(1.5 * scale)), cv2.LINE_AA)


def render_robot(urdf: Path, which_q: str, size=IMAGE_SIZE) -> tuple[np.ndarray, str]:
    """Render ``urdf`` in configuration ``which_q`` ("home" or "zero").

    Returns the RGB image (H, W, 3) uint8 with the frames drawn in, and the joint table text.
    """
    if which_q not in ("home", "zero"):
        raise HarvestSimError(f"configuration {which_q!r} unknown; allowed: home, zero")
    client = p.connect(p.DIRECT)
    try:
        robot = SimRobot(urdf, client, self_collision=False)
        if which_q == "home":
            robot.reset(load_home(urdf))
        ground_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[6, 6, 0.005],
                                         rgbaColor=GROUND_RGBA, physicsClientId=client)
        p.createMultiBody(0, baseVisualShapeIndex=ground_vis, basePosition=[0, 0, -0.005],
                          physicsClientId=client)
        w, h = size
        view_list = p.computeViewMatrix(CAMERA_EYE, CAMERA_TARGET, [0, 0, 1],
                                        physicsClientId=client)
        proj_list = p.computeProjectionMatrixFOV(FOV_DEG, w / h, 0.05, 20.0,
                                                 physicsClientId=client)
        _, _, rgba, _, _ = p.getCameraImage(
            w, h, view_list, proj_list, renderer=p.ER_TINY_RENDERER, shadow=1,
            lightDirection=LIGHT_DIRECTION, lightColor=[1, 1, 1], lightDistance=6.0,
            lightAmbientCoeff=0.55, lightDiffuseCoeff=0.55, lightSpecularCoeff=0.08,
            physicsClientId=client,
        )
        img = np.ascontiguousarray(np.reshape(rgba, (h, w, 4))[:, :, :3], dtype=np.uint8)
        seg_bg = np.all(img == 255, axis=2)  # TinyRenderer clears to white
        img[seg_bg] = SKY_RGB
        view = np.asarray(view_list).reshape(4, 4).T
        proj = np.asarray(proj_list).reshape(4, 4).T
        frames = [("xtion_optical_frame", "camera", (12, -14))]
        for side in ("left", "right"):
            off = (14, -10) if side == "left" else (-70, 22)
            frames += [(f"arm_{side}_tcp_link", f"tcp {side[0]}", off),
                       (f"arm_{side}_elbow_link", f"elbow {side[0]}", off),
                       (f"arm_{side}_wrist_link", f"wrist {side[0]}", off)]
        for link, label, off in frames:
            if link in robot.link_names:
                _draw_frame(img, robot.link_pose(link), label, view, proj, size, off)
        title = f"{urdf.stem}  q = {which_q}"
        cv2.putText(img, title, (int(24 * w / 1280), int(48 * h / 960)), cv2.FONT_HERSHEY_SIMPLEX,
                    1.0 * w / 1280, (30, 30, 30), max(1, int(2 * w / 1280)), cv2.LINE_AA)
        return img, joint_table(robot)
    finally:
        p.disconnect(physicsClientId=client)
