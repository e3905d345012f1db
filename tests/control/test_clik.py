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
from control.tasks.base import LinearTask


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


def test_row_removed_against_a_row_removed_after_it_is_put_back(model):
    """Two limit rows in their activation band: with row B held, the rest of the hierarchy moves
    row A inward (A's deactivation test passes), but B is removed next and without both the
    solution drives A outward. Checked one after the other, the rows both left and A ran past
    its safety threshold (movo_harvest_single_arm seed 17: the torso lift 1.7 mm past its URDF
    limit); the final solution must keep every band row off its safety threshold."""
    ja, jb = "arm_right_1_joint", "arm_right_2_joint"
    ia, ib = model.zeta_index(ja), model.zeta_index(jb)
    # op: ζ_a + ζ_b = -0.5 and ζ_b = -1: with ζ_b held ≥ 0 it lowers A, free it raises A (+0.5)
    a = np.zeros((2, model.nzeta))
    a[0, [ia, ib]] = 1.0
    a[1, ib] = 1.0
    op = LinearTask("op", 2)
    hier = [Level([JointPositionLimits("limits", joints=[ja, jb]), JointVelocityLimits()]), op]
    th = Thresholds(0.05, 0.05)
    clik = SetBasedClik(model, hier, thresholds={"limits": th})
    q = model.home_q()
    hi = {j: model.q_upper[model.q_index(j)] for j in (ja, jb)}
    q[model.q_index(ja)] = hi[ja] - th.safety - 0.02  # both inside the activation band
    q[model.q_index(jb)] = hi[jb] - th.safety - 0.02
    res = clik.step(q, {"op.A": LinearTask.pack_matrix(a), "op.b": np.array([-0.5, -1.0])})
    rate_a = float(res.zeta[ia])
    # A active (pulled to its safety threshold at K_s) or at least not driven past it
    assert rate_a <= clik.set_gain * 0.02 + 1e-9
    assert "limits" in res.active_rows and 0 in list(res.active_rows["limits"])
    assert float(res.zeta[ib]) < 0.0  # B leaves inward on its own: it stays removed
