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


def _elbow_height_constraint(model: RobotModel, z_min: float):
    """margin = elbow z − z_min with its ζ-Jacobian row (the world z row of the elbow)."""
    elbow = model.elbow_frame("right")

    def margins(q: np.ndarray):
        pose, jac = model.frame_kinematics([elbow], q)
        return np.array([pose[0][2, 3] - z_min]), jac[0][2:3, :]

    return margins


def test_constraints_are_held_where_the_unconstrained_solution_breaks_them(model: RobotModel) -> None:
    tcp, elbow = model.tcp_frame("right"), model.elbow_frame("right")
    idx = [model.q_index(j) for j in JOINTS]
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(30):
        # a target with a known solution whose elbow is higher than where the unconstrained
        # solve from home puts it: the constraint "elbow at least that high" is feasible
        q_true = model.home_q()
        inset = np.where(np.asarray(JOINTS) == "torso_lift_joint", 0.02, 0.2)
        q_true[idx] = rng.uniform(model.q_lower[idx] + inset, model.q_upper[idx] - inset)
        target = model.frame_pose(tcp, q_true)
        z_min = model.frame_pose(elbow, q_true)[2, 3] - 0.005
        free = solve_ik(model, {tcp: target}, model.home_q(), JOINTS)
        if not free.converged or model.frame_pose(elbow, free.q)[2, 3] > z_min - 0.03:
            continue
        held = solve_ik(model, {tcp: target}, model.home_q(), JOINTS,
                        constraints=_elbow_height_constraint(model, z_min))
        if not held.converged:
            continue
        checked += 1
        assert np.linalg.norm(model.frame_pose(tcp, held.q)[:3, 3] - target[:3, 3]) < 1e-3
        assert model.frame_pose(elbow, held.q)[2, 3] >= z_min - 1e-3
        assert held.min_constraint_margin >= -1e-3
    assert checked >= 2
    # an impossible constraint is reported, not silently dropped
    target = model.frame_pose(tcp, model.home_q())
    never = solve_ik(model, {tcp: target}, model.home_q(), JOINTS, restarts=1,
                     constraints=_elbow_height_constraint(model, 5.0))
    assert not never.converged and never.min_constraint_margin < -1.0


def test_joint_scales_keep_a_slow_joint_still(model: RobotModel) -> None:
    tcp = model.tcp_frame("right")
    target = model.frame_pose(tcp, model.home_q())
    target[:3, 3] += [0.05, 0.0, 0.12]
    lift = model.q_index("torso_lift_joint")
    plain = solve_ik(model, {tcp: target}, model.home_q(), JOINTS)
    scales = np.ones(len(JOINTS))
    scales[0] = 0.01  # the lift moves 100 times less per step than the arm joints
    slow = solve_ik(model, {tcp: target}, model.home_q(), JOINTS, joint_scales=scales)
    assert plain.converged and slow.converged
    moved_plain = abs(plain.q[lift] - model.home_q()[lift])
    moved_slow = abs(slow.q[lift] - model.home_q()[lift])
    assert moved_plain > 0.01
    assert moved_slow < 0.2 * moved_plain
    with pytest.raises(ControlError, match="joint_scales"):
        solve_ik(model, {tcp: target}, model.home_q(), JOINTS, joint_scales=[1.0, -1.0])
