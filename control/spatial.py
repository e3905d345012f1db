"""Small SO(3) / quaternion helpers, in numpy and in CasADi (SX or MX).

Conventions (project-wide, see docs/CONTRACTS.md and shared/reference/math.md §B):

* Quaternions are stored ``[x, y, z, w]`` (PyBullet/ROS order); the scalar part is ``w``.
* ``rpy`` is the URDF fixed-axis roll-pitch-yaw: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
* ``skew(a) @ b == cross(a, b)``.
* Rotation vectors (``log_so3``) are axis * angle [rad], angle in [0, pi].

Functions without a suffix take and return numpy arrays (float64). Functions ending in ``_expr``
take CasADi expressions (SX, MX or DM) and return CasADi expressions of the same kind, so that the
controllers can build them into one compiled CasADi Function.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import casadi as ca
import numpy as np

from control.exceptions import ControlError

__all__ = [
    "axis_angle_matrix",
    "exp_so3",
    "log_so3",
    "matrix_to_quat",
    "matrix_to_quat_expr",
    "matrix_to_rpy",
    "matrices_to_quats",
    "pose_rows_to_quat",
    "quat_conjugate",
    "quat_error",
    "quat_error_expr",
    "quat_error_scalars",
    "quat_errors",
    "quat_multiply",
    "quat_multiply_expr",
    "quat_to_matrix",
    "quat_to_matrix_expr",
    "rot_x",
    "rot_x_expr",
    "rot_y",
    "rot_y_expr",
    "rot_z",
    "rot_z_expr",
    "rpy_to_matrix",
    "rpy_to_matrix_expr",
    "skew",
    "skew_expr",
    "transform",
    "vee",
]

# Below this angle [rad] series expansions replace the closed forms (avoids 0/0). Project's choice:
# the truncation error of the series used is < 1e-17 at this angle.
_SMALL_ANGLE = 1e-6


def _vec3(v, what: str) -> np.ndarray:
    arr = np.asarray(v, dtype=float).reshape(-1)
    if arr.shape != (3,):
        raise ControlError(f"{what} must have 3 elements, got shape {np.shape(v)}")
    return arr


def _mat3(m, what: str) -> np.ndarray:
    arr = np.asarray(m, dtype=float)
    if arr.shape != (3, 3):
        raise ControlError(f"{what} must be a 3x3 matrix, got shape {arr.shape}")
    return arr


def _quat(qv, what: str) -> np.ndarray:
    arr = np.asarray(qv, dtype=float).reshape(-1)
    if arr.shape != (4,):
        raise ControlError(f"{what} must be a quaternion [x, y, z, w], got shape {np.shape(qv)}")
    return arr


# --------------------------------------------------------------------------------------- numpy


def rot_x(angle: float) -> np.ndarray:
    """Rotation about x by ``angle`` [rad]."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    """Rotation about y by ``angle`` [rad]."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    """Rotation about z by ``angle`` [rad]."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_matrix(rpy) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw [rad] to a rotation matrix ``Rz(y) Ry(p) Rx(r)``."""
    r, p, y = _vec3(rpy, "rpy")
    return rot_z(y) @ rot_y(p) @ rot_x(r)


def matrix_to_rpy(rot) -> np.ndarray:
    """Rotation matrix to URDF roll-pitch-yaw [rad]; pitch in [-pi/2, pi/2].

    At the gimbal lock (|pitch| = pi/2) roll is set to 0 and yaw carries the whole rotation.
    """
    rot = _mat3(rot, "rotation")
    pitch = np.arctan2(-rot[2, 0], np.hypot(rot[0, 0], rot[1, 0]))
    if np.hypot(rot[0, 0], rot[1, 0]) < 1e-12:
        roll = 0.0
        yaw = np.arctan2(-rot[0, 1], rot[1, 1])
    else:
        roll = np.arctan2(rot[2, 1], rot[2, 2])
        yaw = np.arctan2(rot[1, 0], rot[0, 0])
    return np.array([roll, pitch, yaw])


def wrap_angle(a: float) -> float:
    """``a`` wrapped to (−π, π] [rad]."""
    return math.atan2(math.sin(a), math.cos(a))


def skew(v) -> np.ndarray:
    """Skew-symmetric matrix S(v) with S(v) @ b = v x b."""
    x, y, z = _vec3(v, "vector")
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def vee(m) -> np.ndarray:
    """Inverse of :func:`skew` applied to the skew-symmetric part of ``m``."""
    m = _mat3(m, "matrix")
    return 0.5 * np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])


def axis_angle_matrix(axis, angle: float) -> np.ndarray:
    """Rotation by ``angle`` [rad] about the unit vector ``axis`` (Rodrigues)."""
    k = _vec3(axis, "axis")
    norm = np.linalg.norm(k)
    if norm == 0.0:
        raise ControlError("rotation axis must be non-zero")
    k = k / norm
    kx = skew(k)
    return np.eye(3) + np.sin(angle) * kx + (1.0 - np.cos(angle)) * (kx @ kx)


def exp_so3(rotvec) -> np.ndarray:
    """Rotation matrix of the rotation vector ``rotvec`` (axis * angle [rad])."""
    w = _vec3(rotvec, "rotation vector")
    theta = float(np.linalg.norm(w))
    wx = skew(w)
    if theta < _SMALL_ANGLE:
        return np.eye(3) + wx + 0.5 * (wx @ wx)
    return (
        np.eye(3)
        + (np.sin(theta) / theta) * wx
        + ((1.0 - np.cos(theta)) / theta**2) * (wx @ wx)
    )


def log_so3(rot) -> np.ndarray:
    """Rotation vector (axis * angle, angle in [0, pi]) of a rotation matrix.

    Goes through the quaternion so that it is accurate everywhere, including near 0 and near pi.
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = _mat3(rot, "rotation").tolist()
    return np.array(_log_so3_scalars(m00, m01, m02, m10, m11, m12, m20, m21, m22))


def _log_so3_scalars(m00: float, m01: float, m02: float, m10: float, m11: float, m12: float,
                     m20: float, m21: float, m22: float) -> tuple[float, float, float]:
    """:func:`log_so3` of the rotation matrix with these elements (row by row), as Python floats
    (control.ik forms its error rotations in scalar arithmetic, ~10⁴ of them an episode)."""
    x, y, z, w = _quat_scalars(m00, m01, m02, m10, m11, m12, m20, m21, m22)
    s = math.sqrt(x * x + y * y + z * z)
    if s < _SMALL_ANGLE:
        # angle = 2 asin(s) ~ 2 s; rotvec = vec * 2 / w to second order.
        return 2.0 * x / w, 2.0 * y / w, 2.0 * z / w
    k = 2.0 * math.atan2(s, w) / s
    return x * k, y * k, z * k


def matrix_to_quat(rot) -> np.ndarray:
    """Rotation matrix to unit quaternion ``[x, y, z, w]`` with ``w >= 0``.

    Shepperd's method: use the largest of (trace, R00, R11, R22) as the pivot so that the square
    root is never taken of a small number.
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = _mat3(rot, "rotation").tolist()
    return np.array(_quat_scalars(m00, m01, m02, m10, m11, m12, m20, m21, m22))


def _matrix_to_quat_scalars(m: np.ndarray) -> tuple[float, float, float, float]:
    """:func:`matrix_to_quat` of a checked 3×3 array, as Python floats."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m.tolist()
    return _quat_scalars(m00, m01, m02, m10, m11, m12, m20, m21, m22)


def _quat_scalars(m00: float, m01: float, m02: float, m10: float, m11: float, m12: float,
                  m20: float, m21: float, m22: float) -> tuple[float, float, float, float]:
    """:func:`matrix_to_quat` of the matrix with these elements (row by row), as Python floats
    (scalar arithmetic: a tenth of the time of the numpy element-wise version, which the IK
    calls ~10⁴ times)."""
    tr = m00 + m11 + m22
    if tr >= max(m00, m11, m22):
        s = 2.0 * math.sqrt(1.0 + tr)
        quat = ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s)
    elif m00 >= m11 and m00 >= m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        quat = (0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    elif m11 >= m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        quat = ((m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        quat = ((m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s)
    x, y, z, w = quat
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if w < 0.0:
        norm = -norm
    return x / norm, y / norm, z / norm, w / norm


def quat_to_matrix(quat) -> np.ndarray:
    """Unit quaternion ``[x, y, z, w]`` to rotation matrix (the input is normalised first)."""
    qv = _quat(quat, "quaternion")
    # the norm as np.linalg.norm forms it (sqrt of the dot product), then plain float
    # arithmetic: the same numbers in a fifth of the time (called every dual-arm tick)
    norm = math.sqrt(qv.dot(qv))
    if norm == 0.0:
        raise ControlError("quaternion must be non-zero")
    x, y, z, w = (qv / norm).tolist()
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_multiply(a, b) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of quaternions ``[x, y, z, w]`` (R(a⊗b) = R(a) R(b))."""
    ax, ay, az, aw = _quat(a, "quaternion a")
    bx, by, bz, bw = _quat(b, "quaternion b")
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_conjugate(quat) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion) ``[-x, -y, -z, w]``."""
    qv = _quat(quat, "quaternion")
    return np.array([-qv[0], -qv[1], -qv[2], qv[3]])


def quat_error(quat_desired, quat_current) -> np.ndarray:
    """Orientation error e_O = η ε_d − η_d ε − S(ε_d) ε (math.md §B.3), world frame.

    This is the vector part of Q_d ⊗ Q⁻¹, i.e. of the quaternion of R_d Rᵀ; it equals
    sin(θ/2)·k for the rotation (k, θ) that takes the current frame to the desired one. Q_d is
    flipped first if η η_d + ε_dᵀ ε < 0, so the error takes the short way round and does not
    change when Q_d → −Q_d.
    """
    return np.array(quat_error_scalars(_quat(quat_desired, "desired quaternion").tolist(),
                                       _quat(quat_current, "current quaternion").tolist()))


def quat_error_scalars(quat_desired: Sequence[float],
                       quat_current: Sequence[float]) -> tuple[float, float, float]:
    """:func:`quat_error` of two quaternions [x, y, z, w] given as Python floats (unchecked:
    for callers on a per-tick path)."""
    dx, dy, dz, dw = quat_desired
    cx, cy, cz, cw = quat_current
    if dx * cx + dy * cy + dz * cz + dw * cw < 0.0:
        dx, dy, dz, dw = -dx, -dy, -dz, -dw
    # η ε_d − η_d ε − ε_d × ε
    return (cw * dx - dw * cx - (dy * cz - dz * cy),
            cw * dy - dw * cy - (dz * cx - dx * cz),
            cw * dz - dw * cz - (dx * cy - dy * cx))


def matrices_to_quats(rot: np.ndarray) -> np.ndarray:
    """:func:`matrix_to_quat` of each rotation in ``rot`` (n, 3, 3) [or of the rotation block of
    (n, 4, 4) poses], as (n, 4) ``[x, y, z, w]``: the same branches and the same IEEE operations
    in the same order, so each row equals the scalar function's answer bit for bit (rows with
    NaN give NaN). Unchecked: for recordings converted after the run."""
    m = np.asarray(rot, dtype=float)[:, :3, :3]
    m00, m01, m02 = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
    m10, m11, m12 = m[:, 1, 0], m[:, 1, 1], m[:, 1, 2]
    m20, m21, m22 = m[:, 2, 0], m[:, 2, 1], m[:, 2, 2]
    tr = m00 + m11 + m22
    # Python's max(a, b, c) for non-NaN floats; a NaN element makes every output NaN anyway
    by_trace = tr >= np.maximum(np.maximum(m00, m11), m22)
    by_x = ~by_trace & (m00 >= m11) & (m00 >= m22)
    by_y = ~by_trace & ~by_x & (m11 >= m22)
    by_z = ~(by_trace | by_x | by_y)
    out = np.full((m.shape[0], 4), np.nan)
    with np.errstate(invalid="ignore"):
        i = by_trace
        s = 2.0 * np.sqrt(1.0 + tr[i])
        out[i] = np.stack([(m21[i] - m12[i]) / s, (m02[i] - m20[i]) / s, (m10[i] - m01[i]) / s,
                           0.25 * s], axis=1)
        i = by_x
        s = 2.0 * np.sqrt(1.0 + m00[i] - m11[i] - m22[i])
        out[i] = np.stack([0.25 * s, (m01[i] + m10[i]) / s, (m02[i] + m20[i]) / s,
                           (m21[i] - m12[i]) / s], axis=1)
        i = by_y
        s = 2.0 * np.sqrt(1.0 + m11[i] - m00[i] - m22[i])
        out[i] = np.stack([(m01[i] + m10[i]) / s, 0.25 * s, (m12[i] + m21[i]) / s,
                           (m02[i] - m20[i]) / s], axis=1)
        i = by_z
        s = 2.0 * np.sqrt(1.0 + m22[i] - m00[i] - m11[i])
        out[i] = np.stack([(m02[i] + m20[i]) / s, (m12[i] + m21[i]) / s, 0.25 * s,
                           (m10[i] - m01[i]) / s], axis=1)
        x, y, z, w = out.T
        norm = np.sqrt(x * x + y * y + z * z + w * w)
        norm = np.where(w < 0.0, -norm, norm)
        return out / norm[:, None]


def quat_errors(quat_desired: np.ndarray, quat_current: np.ndarray) -> np.ndarray:
    """:func:`quat_error` row by row of (n, 4) quaternions ``[x, y, z, w]``, as (n, 3): the same
    operations in the same order as :func:`quat_error_scalars` (bit for bit). Unchecked."""
    d = np.array(quat_desired, dtype=float)
    c = np.asarray(quat_current, dtype=float)
    dx, dy, dz, dw = d.T
    cx, cy, cz, cw = c.T
    flip = dx * cx + dy * cy + dz * cz + dw * cw < 0.0
    d[flip] = -d[flip]
    dx, dy, dz, dw = d.T
    return np.stack([cw * dx - dw * cx - (dy * cz - dz * cy),
                     cw * dy - dw * cy - (dz * cx - dx * cz),
                     cw * dz - dw * cz - (dx * cy - dy * cx)], axis=1)


def pose_rows_to_quat(rows: Sequence[Sequence[float]]) -> tuple[float, float, float, float]:
    """:func:`matrix_to_quat` of the rotation in the first three rows of a pose or rotation
    given as nested lists of floats (``pose.tolist()``; unchecked, for per-tick callers)."""
    (m00, m01, m02, *_), (m10, m11, m12, *_), (m20, m21, m22, *_) = rows[:3]
    return _quat_scalars(m00, m01, m02, m10, m11, m12, m20, m21, m22)


def transform(rot=None, pos=None) -> np.ndarray:
    """4x4 homogeneous transform from a rotation matrix and a translation [m]."""
    out = np.eye(4)
    if rot is not None:
        out[:3, :3] = _mat3(rot, "rotation")
    if pos is not None:
        out[:3, 3] = _vec3(pos, "translation")
    return out


# -------------------------------------------------------------------------------------- CasADi


def _col(v):
    """A 3-vector as a CasADi column (accepts lists of expressions, numpy arrays, SX/MX/DM)."""
    if isinstance(v, (ca.SX, ca.MX, ca.DM)):
        if v.shape == (1, 3):
            return v.T
        return v
    if isinstance(v, np.ndarray):
        return ca.DM(v.reshape(-1, 1))
    return ca.vertcat(*v)


def rot_x_expr(angle):
    """Rotation about x by a CasADi scalar ``angle`` [rad]."""
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))


def rot_y_expr(angle):
    """Rotation about y by a CasADi scalar ``angle`` [rad]."""
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))


def rot_z_expr(angle):
    """Rotation about z by a CasADi scalar ``angle`` [rad]."""
    c, s = ca.cos(angle), ca.sin(angle)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


def rpy_to_matrix_expr(rpy):
    """URDF roll-pitch-yaw (CasADi 3-vector) to ``Rz(y) Ry(p) Rx(r)``."""
    v = _col(rpy)
    return rot_z_expr(v[2]) @ rot_y_expr(v[1]) @ rot_x_expr(v[0])


def skew_expr(v):
    """Skew-symmetric matrix of a CasADi 3-vector."""
    v = _col(v)
    return ca.vertcat(
        ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0)
    )


def quat_to_matrix_expr(quat):
    """Unit quaternion ``[x, y, z, w]`` (CasADi 4-vector, assumed unit) to rotation matrix."""
    qv = quat if isinstance(quat, (ca.SX, ca.MX, ca.DM)) else ca.vertcat(*quat)
    x, y, z, w = qv[0], qv[1], qv[2], qv[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        ca.horzcat(2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        ca.horzcat(2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )


def matrix_to_quat_expr(rot):
    """Rotation matrix (CasADi 3x3) to quaternion ``[x, y, z, w]`` (4x1), ``w >= 0``.

    Shepperd's four branches selected with ``ca.if_else`` on the largest pivot, so the result is
    accurate for every rotation (the plain trace formula loses all precision near 180°). Every
    branch divides by a pivot of at least 1/2, so no branch produces NaN even when not selected;
    the derivative is exact inside each branch. The result is normalised and its sign chosen so
    that ``w >= 0``.
    """
    m = rot
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    d0, d1, d2 = m[0, 0], m[1, 1], m[2, 2]

    def branch(sq, build):
        # sqrt of a clamped argument: an unselected branch must stay finite.
        s = 2.0 * ca.sqrt(ca.fmax(sq, 1e-12))
        return build(s)

    q_w = branch(
        1.0 + tr,
        lambda s: ca.vertcat(
            (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s
        ),
    )
    q_x = branch(
        1.0 + d0 - d1 - d2,
        lambda s: ca.vertcat(
            0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s
        ),
    )
    q_y = branch(
        1.0 + d1 - d0 - d2,
        lambda s: ca.vertcat(
            (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s
        ),
    )
    q_z = branch(
        1.0 + d2 - d0 - d1,
        lambda s: ca.vertcat(
            (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s
        ),
    )
    use_w = ca.logic_and(ca.logic_and(tr >= d0, tr >= d1), tr >= d2)
    use_x = ca.logic_and(d0 >= d1, d0 >= d2)
    use_y = d1 >= d2
    quat = ca.if_else(use_w, q_w, ca.if_else(use_x, q_x, ca.if_else(use_y, q_y, q_z)))
    quat = quat / ca.norm_2(quat)
    return ca.if_else(quat[3] < 0, -quat, quat)


def quat_multiply_expr(a, b):
    """Hamilton product ``a ⊗ b`` of CasADi quaternions ``[x, y, z, w]``."""
    ax, ay, az, aw = a[0], a[1], a[2], a[3]
    bx, by, bz, bw = b[0], b[1], b[2], b[3]
    return ca.vertcat(
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quat_error_expr(quat_desired, quat_current):
    """CasADi version of :func:`quat_error` (3x1), with the same sign fix via ``ca.if_else``."""
    qd = quat_desired
    qc = quat_current
    dot = qd[0] * qc[0] + qd[1] * qc[1] + qd[2] * qc[2] + qd[3] * qc[3]
    qd = ca.if_else(dot < 0, -qd, qd)
    eps_d, eta_d = qd[0:3], qd[3]
    eps, eta = qc[0:3], qc[3]
    return eta * eps_d - eta_d * eps - ca.cross(eps_d, eps)
