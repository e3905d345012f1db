"""control.spatial: rotations, quaternions [x, y, z, w], log/exp; numpy and CasADi agree."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from control import spatial
from control.exceptions import ControlError


def _random_rotations(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    out = [spatial.exp_so3(rng.normal(size=3)) for _ in range(n)]
    # the hard cases: identity, 180° about each axis and about a skew axis, near 180°
    out.append(np.eye(3))
    for axis in (np.eye(3)[0], np.eye(3)[1], np.eye(3)[2], np.array([1.0, -2.0, 0.5])):
        out.append(spatial.axis_angle_matrix(axis, np.pi))
        out.append(spatial.axis_angle_matrix(axis, np.pi - 1e-7))
        out.append(spatial.axis_angle_matrix(axis, 1e-9))
    return out


def test_rpy_is_fixed_axis_zyx() -> None:
    r, p, y = 0.3, -0.7, 1.2
    expected = spatial.rot_z(y) @ spatial.rot_y(p) @ spatial.rot_x(r)
    np.testing.assert_allclose(spatial.rpy_to_matrix([r, p, y]), expected, atol=1e-15)
    np.testing.assert_allclose(spatial.matrix_to_rpy(expected), [r, p, y], atol=1e-12)
    # a known value: yaw 90° maps x to y
    np.testing.assert_allclose(spatial.rpy_to_matrix([0, 0, np.pi / 2]) @ [1, 0, 0], [0, 1, 0],
                               atol=1e-15)
    sym = ca.SX.sym("rpy", 3)
    f = ca.Function("f", [sym], [spatial.rpy_to_matrix_expr(sym)])
    np.testing.assert_allclose(f([r, p, y]).full(), expected, atol=1e-15)


def test_quaternion_round_trip_and_order() -> None:
    rng = np.random.default_rng(7)
    # [x, y, z, w]: 90° about z
    quat = spatial.matrix_to_quat(spatial.rot_z(np.pi / 2))
    np.testing.assert_allclose(quat, [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-15)
    sym = ca.SX.sym("R", 3, 3)
    f = ca.Function("f", [sym], [spatial.matrix_to_quat_expr(sym)])
    for rot in _random_rotations(rng, 200):
        quat = spatial.matrix_to_quat(rot)
        assert quat[3] >= 0.0
        np.testing.assert_allclose(np.linalg.norm(quat), 1.0, atol=1e-15)
        np.testing.assert_allclose(spatial.quat_to_matrix(quat), rot, atol=1e-14)
        quat_sym = f(rot).full().ravel()
        # same quaternion up to sign (both pick w >= 0; at w = 0 the sign is free)
        assert min(np.abs(quat_sym - quat).max(), np.abs(quat_sym + quat).max()) < 1e-14
        np.testing.assert_allclose(spatial.quat_to_matrix(quat_sym), rot, atol=1e-14)


def test_quaternion_product_matches_matrix_product() -> None:
    rng = np.random.default_rng(3)
    a_sym, b_sym = ca.SX.sym("a", 4), ca.SX.sym("b", 4)
    f = ca.Function("f", [a_sym, b_sym], [spatial.quat_multiply_expr(a_sym, b_sym)])
    for _ in range(50):
        ra, rb = spatial.exp_so3(rng.normal(size=3)), spatial.exp_so3(rng.normal(size=3))
        qa, qb = spatial.matrix_to_quat(ra), spatial.matrix_to_quat(rb)
        qab = spatial.quat_multiply(qa, qb)
        np.testing.assert_allclose(spatial.quat_to_matrix(qab), ra @ rb, atol=1e-14)
        np.testing.assert_allclose(f(qa, qb).full().ravel(), qab, atol=1e-15)
        np.testing.assert_allclose(
            spatial.quat_to_matrix(spatial.quat_conjugate(qa)), ra.T, atol=1e-14
        )


def test_log_exp_inverse_including_pi() -> None:
    rng = np.random.default_rng(11)
    for rot in _random_rotations(rng, 200):
        w = spatial.log_so3(rot)
        assert np.linalg.norm(w) <= np.pi + 1e-12
        np.testing.assert_allclose(spatial.exp_so3(w), rot, atol=1e-12)
    w = np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(spatial.log_so3(spatial.exp_so3(w)), w, atol=1e-15)
    np.testing.assert_allclose(spatial.log_so3(spatial.exp_so3(1e-9 * w)), 1e-9 * w, rtol=1e-9)


def test_skew_and_vee() -> None:
    a, b = np.array([1.0, -2.0, 3.0]), np.array([0.5, 0.1, -4.0])
    np.testing.assert_allclose(spatial.skew(a) @ b, np.cross(a, b))
    np.testing.assert_allclose(spatial.vee(spatial.skew(a)), a)
    f = ca.Function("f", [s := ca.SX.sym("a", 3)], [spatial.skew_expr(s)])
    np.testing.assert_allclose(f(a).full(), spatial.skew(a))


def test_quat_error_zero_at_target_sign_invariant_and_small_angle() -> None:
    """math.md §B.3 / §F: e_O = 0 at R = R_d; unchanged when Q_d → −Q_d; ≈ θ/2·k."""
    rng = np.random.default_rng(5)
    qd_sym, q_sym = ca.SX.sym("qd", 4), ca.SX.sym("q", 4)
    f = ca.Function("f", [qd_sym, q_sym], [spatial.quat_error_expr(qd_sym, q_sym)])
    for _ in range(50):
        rot = spatial.exp_so3(rng.normal(size=3))
        quat = spatial.matrix_to_quat(rot)
        np.testing.assert_allclose(spatial.quat_error(quat, quat), 0.0, atol=1e-15)
        np.testing.assert_allclose(spatial.quat_error(-quat, quat), 0.0, atol=1e-15)
        # desired = exp(w) · current (world-frame rotation w): e_O = sin(|w|/2) w/|w|
        w = rng.normal(size=3)
        w *= rng.uniform(0.0, 3.0) / np.linalg.norm(w)
        quat_d = spatial.matrix_to_quat(spatial.exp_so3(w) @ rot)
        expected = np.sin(np.linalg.norm(w) / 2) * w / np.linalg.norm(w)
        np.testing.assert_allclose(spatial.quat_error(quat_d, quat), expected, atol=1e-13)
        np.testing.assert_allclose(spatial.quat_error(-quat_d, quat), expected, atol=1e-13)
        np.testing.assert_allclose(f(-quat_d, quat).full().ravel(), expected, atol=1e-13)


def test_bad_shapes_raise() -> None:
    with pytest.raises(ControlError, match="rpy must have 3 elements"):
        spatial.rpy_to_matrix([1.0, 2.0])
    with pytest.raises(ControlError, match=r"quaternion \[x, y, z, w\]"):
        spatial.quat_to_matrix([0, 0, 1])
    with pytest.raises(ControlError, match="3x3"):
        spatial.matrix_to_quat(np.eye(4))


def test_scalar_forms_are_the_array_functions_bit_for_bit() -> None:
    from control.spatial import matrix_to_quat, pose_rows_to_quat, quat_error, quat_error_scalars, rpy_to_matrix

    rng = np.random.default_rng(11)
    for _ in range(200):
        pose_d, pose_a = np.eye(4), np.eye(4)
        pose_d[:3, :3] = rpy_to_matrix(rng.uniform(-np.pi, np.pi, 3))
        pose_a[:3, :3] = rpy_to_matrix(rng.uniform(-np.pi, np.pi, 3))
        q_d = pose_rows_to_quat(pose_d.tolist())
        q_a = pose_rows_to_quat(pose_a[:3, :3].tolist())
        assert q_d == tuple(matrix_to_quat(pose_d[:3, :3]).tolist())
        assert q_a == tuple(matrix_to_quat(pose_a[:3, :3]).tolist())
        assert quat_error_scalars(q_d, q_a) == tuple(quat_error(q_d, q_a).tolist())


def test_the_row_wise_forms_are_the_scalar_functions_bit_for_bit() -> None:
    """matrices_to_quats and quat_errors (a recording converted after the run) give each row
    exactly what matrix_to_quat and quat_error give it: random rotations, rotations by π about
    each axis (every branch of Shepperd's pivot), nearly opposite quaternions (the flip), and a
    NaN row (NaN out, the other rows untouched)."""
    from control.spatial import (
        matrices_to_quats,
        matrix_to_quat,
        quat_error,
        quat_errors,
        rot_x,
        rot_y,
        rot_z,
        rpy_to_matrix,
    )

    rng = np.random.default_rng(12)
    rots = [rpy_to_matrix(rng.uniform(-np.pi, np.pi, 3)) for _ in range(300)]
    rots += [rot(np.pi - eps) for rot in (rot_x, rot_y, rot_z) for eps in (0.0, 1e-9, 0.3)]
    poses = np.tile(np.eye(4), (len(rots) + 1, 1, 1))
    poses[: len(rots), :3, :3] = rots
    poses[-1, 1, 2] = np.nan
    quats = matrices_to_quats(poses)
    branches = set()
    for rot, quat in zip(rots, quats[:-1]):
        expected = matrix_to_quat(rot)
        assert quat.tolist() == expected.tolist()
        branches.add(int(np.argmax([np.trace(rot), rot[0, 0], rot[1, 1], rot[2, 2]])))
    assert branches == {0, 1, 2, 3}
    assert np.isnan(quats[-1]).all()
    desired = quats[:-1]
    current = np.roll(desired, 1, axis=0)
    current[::7] = -desired[::7] + 1e-3   # nearly opposite: the error takes the short way round
    errors = quat_errors(desired, current)
    for e, q_d, q_a in zip(errors, desired, current):
        assert e.tolist() == quat_error(q_d, q_a).tolist()
