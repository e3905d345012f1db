"""CartesianTrajectory: straight line, trapezoid, exact endpoints, rotation about a fixed axis."""

from __future__ import annotations

import numpy as np
import pytest

from control.exceptions import TrajectoryError
from control.spatial import log_so3, rpy_to_matrix, transform
from control.trajectory import CartesianTrajectory


def make():
    a = transform(rpy_to_matrix([0.1, -0.2, 0.3]), [0.5, -0.2, 0.9])
    b = transform(rpy_to_matrix([0.4, 0.3, -0.5]), [0.8, 0.1, 1.1])
    return a, b, CartesianTrajectory(a, b, 0.2, 0.5, 0.6, 1.0)


def test_straight_line_trapezoid_and_endpoints():
    a, b, traj = make()
    ts = np.linspace(0.0, traj.duration, 801)
    line = b[:3, 3] - a[:3, 3]
    u = line / np.linalg.norm(line)
    acc_values = []
    for t in ts:
        p, rot, v, w = traj.sample(t)
        off = p - a[:3, 3]
        assert np.linalg.norm(off - (off @ u) * u) < 1e-9
        # ω stays about the fixed axis R_A r
        axis = a[:3, :3] @ traj.axis
        assert np.linalg.norm(np.cross(w, axis)) < 1e-12
        acc_values.append(traj.sample_path(t)[2])
    acc = np.array(acc_values)
    lim = np.abs(acc).max(axis=0)
    k = int(np.argmax(lim / np.r_[0.5, 1.0]))  # the limiting DoF (path or angle) reaches its a_max
    a_max = (0.5, 1.0)[k]
    vals = np.abs(acc[:, k])
    assert np.all(np.isclose(vals, 0.0, atol=1e-9) | np.isclose(vals, a_max, atol=1e-9))
    p0, r0, v0, _ = traj.sample(0.0)
    p1, r1, v1, w1 = traj.sample(traj.duration)
    np.testing.assert_allclose(p0, a[:3, 3], atol=1e-12)
    np.testing.assert_allclose(p1, b[:3, 3], atol=1e-8)
    np.testing.assert_allclose(log_so3(r1.T @ b[:3, :3]), 0.0, atol=1e-8)
    np.testing.assert_allclose(np.r_[v0, v1, w1], 0.0, atol=1e-9)


def speeds(traj, n=2001):
    """Sampled ‖v‖ [m/s], ‖ω‖ [rad/s], and the speed of the sampled positions and rotations by
    finite differences."""
    ts = np.linspace(0.0, traj.duration, n)
    samples = [traj.sample(t) for t in ts]
    v = np.array([np.linalg.norm(x[2]) for x in samples])
    w = np.array([np.linalg.norm(x[3]) for x in samples])
    dt = ts[1] - ts[0]
    fd_v = [np.linalg.norm(y[0] - x[0]) / dt for x, y in zip(samples, samples[1:])]
    fd_w = [np.linalg.norm(log_so3(y[1] @ x[1].T)) / dt for x, y in zip(samples, samples[1:])]
    return v, w, np.array(fd_v), np.array(fd_w)


def test_diagonal_segment_keeps_the_tool_speed_below_v_max():
    """Per-axis limits let a (1, 1, 1) diagonal move at √3 v_max (0.866 m/s for 0.5 m/s); the
    path-length DoF keeps the tool's speed along its path at most v_max, and reaches it."""
    a = transform(np.eye(3), [0.2, -0.1, 0.8])
    b = transform(np.eye(3), [0.8, 0.5, 1.4])
    traj = CartesianTrajectory(a, b, 0.5, 1.0, 0.6, 1.0)
    v, w, fd_v, _ = speeds(traj)
    assert v.max() <= 0.5 * (1 + 1e-6) and fd_v.max() <= 0.5 * (1 + 1e-6)
    assert v.max() == pytest.approx(0.5, rel=1e-6)  # a trapezoid that cruises at v_max
    np.testing.assert_allclose(w, 0.0, atol=1e-12)
    length = np.sqrt(3) * 0.6
    assert traj.length == pytest.approx(length)
    assert traj.duration == pytest.approx(length / 0.5 + 0.5 / 1.0, rel=1e-9)  # L/v + v/a


def test_pure_rotation_keeps_the_angular_speed_below_omega_max():
    a = transform(rpy_to_matrix([0.1, -0.2, 0.3]), [0.5, -0.2, 0.9])
    b = transform(a[:3, :3] @ rpy_to_matrix([0.9, 0.6, -1.1]), [0.5, -0.2, 0.9])
    traj = CartesianTrajectory(a, b, 0.5, 1.0, 0.6, 1.5)
    v, w, fd_v, fd_w = speeds(traj)
    assert traj.length == 0.0
    np.testing.assert_allclose(np.r_[v, fd_v], 0.0, atol=1e-12)
    assert w.max() <= 0.6 * (1 + 1e-6) and fd_w.max() <= 0.6 * (1 + 1e-6)
    assert w.max() == pytest.approx(0.6, rel=1e-6)
    _, r1, _, _ = traj.sample(traj.duration)
    np.testing.assert_allclose(log_so3(r1.T @ b[:3, :3]), 0.0, atol=1e-9)


@pytest.mark.parametrize("limits", [(0.5, 1.0, 0.6, 1.5), (0.05, 0.1, 2.0, 4.0)])
def test_translation_and_rotation_stay_synchronised_within_both_limits(limits):
    """s(t)/L = ϑ(t)/ϑ_f at every t, whichever DoF limits the duration."""
    a, b, _ = make()
    traj = CartesianTrajectory(a, b, *limits)
    v_max, _, w_max, _ = limits
    v, w, fd_v, fd_w = speeds(traj)
    assert v.max() <= v_max * (1 + 1e-6) and w.max() <= w_max * (1 + 1e-6)
    assert fd_v.max() <= v_max * (1 + 1e-6) and fd_w.max() <= w_max * (1 + 1e-6)
    assert max(v.max() / v_max, w.max() / w_max) == pytest.approx(1.0, rel=1e-6)
    for t in np.linspace(0.0, traj.duration, 101):
        s, ds, _ = traj.sample_path(t)
        assert s[0] / traj.length == pytest.approx(s[1] / traj.angle, abs=1e-9)
        assert ds[0] / traj.length == pytest.approx(ds[1] / traj.angle, abs=1e-9)


def test_no_rotation_and_bad_input():
    a = transform(np.eye(3), [0, 0, 0])
    b = transform(np.eye(3), [0.1, 0, 0])
    traj = CartesianTrajectory(a, b, 0.2, 0.5, 0.6, 1.0)
    assert traj.angle == 0.0 and traj.duration > 0
    with pytest.raises(TrajectoryError, match="limits must be finite and > 0"):
        CartesianTrajectory(a, b, 0.0, 0.5, 0.6, 1.0)
    with pytest.raises(TrajectoryError, match="pose_b must be a finite 4x4"):
        CartesianTrajectory(a, np.eye(3), 0.2, 0.5, 0.6, 1.0)
