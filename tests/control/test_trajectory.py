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
        acc_values.append(traj.sample_dofs(t)[2])
    acc = np.array(acc_values)
    lim = np.abs(acc).max(axis=0)
    k = int(np.argmax(lim / np.r_[0.5, 0.5, 0.5, 1.0]))  # the limiting DoF reaches its a_max
    a_max = 1.0 if k == 3 else 0.5
    vals = np.abs(acc[:, k])
    assert np.all(np.isclose(vals, 0.0, atol=1e-9) | np.isclose(vals, a_max, atol=1e-9))
    p0, r0, v0, _ = traj.sample(0.0)
    p1, r1, v1, w1 = traj.sample(traj.duration)
    np.testing.assert_allclose(p0, a[:3, 3], atol=1e-12)
    np.testing.assert_allclose(p1, b[:3, 3], atol=1e-8)
    np.testing.assert_allclose(log_so3(r1.T @ b[:3, :3]), 0.0, atol=1e-8)
    np.testing.assert_allclose(np.r_[v0, v1, w1], 0.0, atol=1e-9)


def test_no_rotation_and_bad_input():
    a = transform(np.eye(3), [0, 0, 0])
    b = transform(np.eye(3), [0.1, 0, 0])
    traj = CartesianTrajectory(a, b, 0.2, 0.5, 0.6, 1.0)
    assert traj.angle == 0.0 and traj.duration > 0
    with pytest.raises(TrajectoryError, match="limits must be finite and > 0"):
        CartesianTrajectory(a, b, 0.0, 0.5, 0.6, 1.0)
    with pytest.raises(TrajectoryError, match="pose_b must be a finite 4x4"):
        CartesianTrajectory(a, np.eye(3), 0.2, 0.5, 0.6, 1.0)
