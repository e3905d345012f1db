"""Set-Based CLIK: convergence, set-based activation/deactivation, DLS properties."""

from __future__ import annotations

import numpy as np
import pytest

from control.clik import SetBasedClik, Thresholds
from control.dls import damped_pinv
from control.hqp import HqpController, Level
from control.kinematics import RobotModel
from control.spatial import log_so3, matrix_to_quat, rot_x
from control.tasks import JointPositionLimits, JointVelocityLimits, PoseTask, VirtualWall


@pytest.fixture(scope="module")
def model():
    return RobotModel.load("farming_robot")


def test_dls_equals_pinv_away_from_singularity_and_is_bounded():
    rng = np.random.default_rng(0)
    u, _, vt = np.linalg.svd(rng.normal(size=(3, 6)), full_matrices=False)
    j = (u * [1.0, 0.5, 0.2]) @ vt
    np.testing.assert_allclose(damped_pinv(j, 0.05, 0.05), np.linalg.pinv(j), atol=1e-12)
    for s in (1e-2, 1e-4, 1e-8, 0.0):
        js = (u * [1.0, 0.5, s]) @ vt
        assert np.linalg.norm(damped_pinv(js, 0.05, 0.05), 2) <= 1.0 / (2 * 0.05) * 1.3 + 2.0


def test_pose_converges_and_wall_set_task_holds(model):
    q = model.home_q()
    frame = model.tcp_frame("left")
    start = model.frame_pose(frame, q)
    wall_z = start[2, 3] - 0.05  # a wall 5 cm below the tool, target 15 cm below
    wall = VirtualWall("wall", [[0, 0, wall_z], [1, 0, wall_z], [0, 1, wall_z]], [frame])
    pose = PoseTask("left", frame)
    hier = [Level([JointPositionLimits(), JointVelocityLimits()]), wall, pose]
    clik = SetBasedClik(model, hier, thresholds={"wall": Thresholds(0.01, 0.02)})
    target_rot = start[:3, :3] @ rot_x(0.2)
    clik.set_params({"left.position": start[:3, 3] + [0.05, 0.0, -0.15],
                     "left.quaternion": matrix_to_quat(target_rot)})
    activated = False
    for _ in range(400):
        res = clik.step(q)
        assert res.ok
        q = model.integrate(q, res.zeta, 0.01)
        tcp = model.frame_pose(frame, q)
        assert tcp[2, 3] >= wall_z - 1e-3  # never behind the physical threshold
        activated |= "wall" in res.active_rows
    assert activated
    assert tcp[2, 3] == pytest.approx(wall_z + 0.01, abs=2e-3)  # rests on its safety threshold
    assert np.linalg.norm(log_so3(tcp[:3, :3].T @ target_rot)) < 1e-2
    # a target above the wall again: the set task is removed and the pose converges
    clik.set_params({"left.position": start[:3, 3] + [0.05, 0.0, 0.05]})
    for _ in range(300):
        res = clik.step(q)
        q = model.integrate(q, res.zeta, 0.01)
    assert "wall" not in res.active_rows
    tcp = model.frame_pose(frame, q)
    np.testing.assert_allclose(tcp[:3, 3], start[:3, 3] + [0.05, 0.0, 0.05], atol=1e-3)


def test_same_hierarchy_runs_in_hqp_and_clik(model):
    frame = model.tcp_frame("right")
    hier = [Level([JointPositionLimits(), JointVelocityLimits()]), PoseTask("right", frame)]
    q = model.home_q()
    pose = model.frame_pose(frame, q)
    params = {"right.position": pose[:3, 3] + 0.002,
              "right.quaternion": matrix_to_quat(pose[:3, :3])}
    hqp, clik = HqpController(model, hier), SetBasedClik(model, hier)
    zh = hqp.step(q, params).zeta
    zc = clik.step(q, params).zeta
    jac = model.frame_jacobian(frame, q)
    np.testing.assert_allclose(jac @ zh, jac @ zc, atol=1e-4)
