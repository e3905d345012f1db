"""control.RobotModel against PyBullet on the same URDF: FK of every link and the Jacobians.

PyBullet is loaded in DIRECT mode with its own client; joints are set with resetJointState and
the world is never stepped. The link frame compared is the URDF link frame
(getLinkState(..., computeForwardKinematics=True)[4:6], "worldLinkFrame"), not the inertial frame.

Precision (measured, PyBullet 3.2.x pip build): the link frames from getLinkState carry
single-precision rounding. On a one-joint URDF (test below) a 0.1234567891234 m offset comes back
as float32(0.1234567891234) and a fixed rpy (0.3, 0.2, 0.1) frame 6e-8 rad off, even when every
number in the file is float32-exact. Over a whole robot this adds up to a few 1e-7 m and rad, so
the FK comparison uses FK_TOL below instead of 1e-9. That still catches every modelling error
(a wrong rpy order, axis sign or joint offset shows up as >= 1e-4). calculateJacobian is computed
by PyBullet in double precision and agrees with our model to ~1e-14, so the Jacobians are compared
at 1e-9.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet
import pytest
from kinematics_helpers import random_q
from pybullet_utils import bullet_client

from control.kinematics import RobotModel
from control.resources import robot_names, robot_urdf
from control.spatial import log_so3, quat_to_matrix

DATA = Path(__file__).resolve().parents[1] / "data"
# Not tests/data/test_fixed_arm.urdf: it has a non-unit prismatic axis on purpose, which the URDF
# specification (and RobotModel) normalise but PyBullet applies unnormalised (measured), and a root
# link with an inertia (PyBullet's fixed base is then the inertial frame, not the link frame).
CASES = [str(DATA / "test_mobile_dual_arm.urdf")] + [
    str(robot_urdf(name)) for name in robot_names()
]
FK_TOL = 2e-6  # m and rad: single-precision link states over ~15 frames (see module docstring)
JAC_TOL = 1e-9
N_CONFIGS = 100




@pytest.fixture
def client():
    bc = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
    yield bc
    bc.disconnect()


def _load(bc, path: str):
    body = bc.loadURDF(path, useFixedBase=True)
    joints = [bc.getJointInfo(body, i) for i in range(bc.getNumJoints(body))]
    return body, joints


def _set_q(bc, body, joints, model, q) -> None:
    for i, info in enumerate(joints):
        if info[2] != pybullet.JOINT_FIXED:
            bc.resetJointState(body, i, q[model.q_index(info[1].decode())])


@pytest.mark.parametrize("path", CASES, ids=[Path(c).stem for c in CASES])
def test_fk_of_every_link_matches_pybullet(client, path: str) -> None:
    model = RobotModel.from_urdf(path)
    body, joints = _load(client, path)
    links = [info[12].decode() for info in joints]
    assert sorted(links + [model.urdf.root]) == sorted(model.frame_names)
    movable = [info[1].decode() for info in joints if info[2] != pybullet.JOINT_FIXED]
    assert sorted(movable) == sorted(model.q_names)
    rng = np.random.default_rng(77)
    worst_pos = worst_rot = 0.0
    for _ in range(N_CONFIGS):
        q = random_q(model, rng)
        _set_q(client, body, joints, model, q)
        states = client.getLinkStates(body, list(range(len(joints))), computeForwardKinematics=True)
        poses = model.frame_poses(links, q)
        for link, state, pose in zip(links, states, poses):
            pos_err = np.abs(np.asarray(state[4]) - pose[:3, 3]).max()
            rot_err = np.linalg.norm(log_so3(quat_to_matrix(state[5]).T @ pose[:3, :3]))
            worst_pos, worst_rot = max(worst_pos, pos_err), max(worst_rot, rot_err)
            assert pos_err < FK_TOL, f"{link}: position differs by {pos_err:.2e} m"
            assert rot_err < FK_TOL, f"{link}: orientation differs by {rot_err:.2e} rad"
    print(f"{Path(path).stem}: max FK error {worst_pos:.1e} m, {worst_rot:.1e} rad")


@pytest.mark.parametrize("path", CASES, ids=[Path(c).stem for c in CASES])
def test_jacobian_of_every_link_matches_pybullet(client, path: str) -> None:
    """calculateJacobian with localPosition 0 is the Jacobian of the link frame origin
    (measured: it matches to 1e-14, while the centre of mass would be centimetres off)."""
    model = RobotModel.from_urdf(path)
    body, joints = _load(client, path)
    movable = [i for i, info in enumerate(joints) if info[2] != pybullet.JOINT_FIXED]
    cols = [model.q_index(joints[i][1].decode()) for i in movable]
    rng = np.random.default_rng(78)
    worst = 0.0
    for _ in range(5):
        q = random_q(model, rng)
        _set_q(client, body, joints, model, q)
        q_pb = [float(q[c]) for c in cols]
        zeros = [0.0] * len(q_pb)
        for i, info in enumerate(joints):
            lin, ang = client.calculateJacobian(body, i, [0.0, 0.0, 0.0], q_pb, zeros, zeros)
            ours = model.frame_jacobian_q(info[12].decode(), q)[:, cols]
            err = np.abs(np.vstack([lin, ang]) - ours).max()
            worst = max(worst, err)
            assert err < JAC_TOL, f"{info[12].decode()}: Jacobian differs by {err:.2e}"
    print(f"{Path(path).stem}: max Jacobian error {worst:.1e}")


def test_pybullet_link_states_are_single_precision(client, tmp_path: Path) -> None:
    """Why FK_TOL is not 1e-9: PyBullet rounds link frames to float32 (characterisation)."""
    inertia = ('<inertial><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" '
               'iyz="0" izz="1e-3"/></inertial>')
    urdf = tmp_path / "one_offset.urdf"
    urdf.write_text(
        f'<robot name="t"><link name="world"/><link name="a">{inertia}</link>'
        '<joint name="j" type="fixed"><parent link="world"/><child link="a"/>'
        '<origin xyz="0.1234567891234 0 0" rpy="0.3 0.2 0.1"/></joint></robot>'
    )
    body = client.loadURDF(str(urdf), useFixedBase=True)
    state = client.getLinkState(body, 0, computeForwardKinematics=True)
    model = RobotModel.from_urdf(urdf, config={})
    pose = model.frame_pose("a", np.zeros(0))
    assert state[4][0] == float(np.float32(0.1234567891234))
    assert 1e-10 < abs(state[4][0] - pose[0, 3]) < 1e-8
    rot_err = np.linalg.norm(log_so3(quat_to_matrix(state[5]).T @ pose[:3, :3]))
    assert 1e-9 < rot_err < 1e-6
