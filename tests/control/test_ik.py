"""control.ik: reference postures reach reachable targets inside the limits."""

from __future__ import annotations

import numpy as np
import pytest

from control import ControlError, RobotModel
from control.ik import solve_ik

JOINTS = ["torso_lift_joint", "torso_yaw_joint"] + [f"arm_right_{i}_joint" for i in range(1, 8)]


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.load("farming_robot")


def test_reaches_poses_of_random_configurations_inside_the_limits(model: RobotModel) -> None:
    rng = np.random.default_rng(7)
    idx = [model.q_index(j) for j in JOINTS]
    tcp = model.tcp_frame("right")
    solved = 0
    for _ in range(8):
        q_true = model.home_q()
        q_true[idx] = rng.uniform(model.q_lower[idx] + 0.15, model.q_upper[idx] - 0.15)
        target = model.frame_pose(tcp, q_true)
        res = solve_ik(model, {tcp: target}, model.home_q(), JOINTS, limit_margin=0.05)
        if res.converged:
            solved += 1
            pose = model.frame_pose(tcp, res.q)
            assert np.linalg.norm(pose[:3, 3] - target[:3, 3]) < 1e-3
            q_sol = res.q[idx]
            assert np.all(q_sol >= model.q_lower[idx] + 0.05 - 1e-9)
            assert np.all(q_sol <= model.q_upper[idx] - 0.05 + 1e-9)
            # joints outside the solved set keep their seed values
            others = [i for i in range(model.nq) if i not in idx]
            np.testing.assert_array_equal(res.q[others], model.home_q()[others])
    assert solved >= 7


def test_unreachable_target_is_reported_not_converged(model: RobotModel) -> None:
    target = np.eye(4)
    target[:3, 3] = [3.0, 0.0, 1.0]  # three metres away: beyond any arm
    res = solve_ik(model, {model.tcp_frame("right"): target}, model.home_q(), JOINTS, restarts=1)
    assert not res.converged
    assert res.position_error_m > 1.0


def test_same_inputs_give_the_same_solution(model: RobotModel) -> None:
    target = model.frame_pose(model.tcp_frame("right"), model.home_q())
    target[:3, 3] += [0.1, -0.05, 0.2]
    a = solve_ik(model, {model.tcp_frame("right"): target}, model.home_q(), JOINTS)
    b = solve_ik(model, {model.tcp_frame("right"): target}, model.home_q(), JOINTS)
    np.testing.assert_array_equal(a.q, b.q)


def test_bad_joint_names_are_rejected_with_the_allowed_ones(model: RobotModel) -> None:
    with pytest.raises(ControlError, match=r"cannot solve for \['base_v'\]; allowed: torso_lift_joint"):
        solve_ik(model, {model.tcp_frame("right"): np.eye(4)}, model.home_q(), ["base_v"])
    with pytest.raises(ControlError, match="no targets"):
        solve_ik(model, {}, model.home_q(), JOINTS)
