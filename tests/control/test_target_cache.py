"""The per-tick shortcuts of the controller give the numbers of the plain computation, bit for bit:
TargetCache against coordinated_targets / uncoordinated_targets as the poses change (in place,
by a copy, in the sign of a zero), quat_to_matrix against its numpy formulation, the HQP's
indexed parameter writes against set_params, the quaternion check on float tuples and the step's
unpacking of a finite / non-finite ζ."""

from __future__ import annotations

import numpy as np
import pytest

from control.exceptions import ControlError, TaskDefinitionError
from control.hqp import HqpController, check_quaternion
from control.spatial import exp_so3, matrix_to_quat, quat_to_matrix
from control.tasks import LinearTask, TargetCache, coordinated_targets, uncoordinated_targets


def _pose(rng: np.random.Generator) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = exp_so3(rng.normal(size=3))
    pose[:3, 3] = rng.normal(size=3)
    return pose


def _assert_same(cache: TargetCache, pose_l: np.ndarray, pose_r: np.ndarray,
                 alpha: float) -> None:
    """Every cached number equals a fresh computation exactly."""
    fresh_c = coordinated_targets("c", pose_l, pose_r, alpha)
    fresh_u = uncoordinated_targets("u", pose_l, pose_r)
    p_a, q_a, p_rel, q_rel = cache.coordinated(pose_l, pose_r, alpha)
    assert p_a == tuple(fresh_c["c.abs_position"].tolist())
    assert p_rel == tuple(fresh_c["c.rel_position"].tolist())
    assert q_a == tuple(fresh_c["c.abs_quaternion"].tolist())
    assert q_rel == tuple(fresh_c["c.rel_quaternion"].tolist())
    for slot, pose in (("left", pose_l), ("right", pose_r)):
        position, quat = cache.pose(slot, pose)
        assert position == tuple(fresh_u[f"u.{slot}_position"].tolist())
        assert quat == tuple(fresh_u[f"u.{slot}_quaternion"].tolist())
        assert quat == tuple(matrix_to_quat(pose[:3, :3]).tolist())
    for value in (p_a, q_a, p_rel, q_rel, position, quat):  # bits, not only values (-0.0)
        assert all(type(x) is float for x in value)
    assert np.array(p_a).tobytes() == fresh_c["c.abs_position"].tobytes()
    assert np.array(quat).tobytes() == fresh_u["u.right_quaternion"].tobytes()


def test_target_cache_follows_every_change_of_the_poses() -> None:
    rng = np.random.default_rng(3)
    cache = TargetCache()
    pose_l, pose_r = _pose(rng), _pose(rng)
    _assert_same(cache, pose_l, pose_r, 0.5)
    first = cache.coordinated(pose_l, pose_r, 0.5)
    assert cache.coordinated(pose_l.copy(), pose_r.copy(), 0.5) is first  # equal poses: cached
    assert cache.pose("left", pose_l.copy()) is cache.pose("left", pose_l)
    pose_r[:3, :3] = pose_r[:3, :3] @ exp_so3([0.0, 0.0, 1e-9])  # the same array, changed
    _assert_same(cache, pose_l, pose_r, 0.5)
    assert cache.coordinated(pose_l, pose_r, 0.5)[1] != first[1]
    pose_l[0, 3] = 0.0
    _assert_same(cache, pose_l, pose_r, 0.5)
    pose_l[0, 3] = -0.0  # equal as numbers, another bit: recomputed (and still equal)
    _assert_same(cache, pose_l, pose_r, 0.5)
    assert str(cache.pose("left", pose_l)[0][0]) == "-0.0"
    _assert_same(cache, pose_l, pose_r, 0.3)  # another α
    for _ in range(20):  # new targets every call, some held from the last one
        pose_l = pose_l if rng.random() < 0.5 else _pose(rng)
        pose_r = pose_r if rng.random() < 0.5 else _pose(rng)
        _assert_same(cache, pose_l, pose_r, 0.5)


def test_target_cache_checks_like_the_functions_it_replaces() -> None:
    cache, pose = TargetCache(), np.eye(4)
    with pytest.raises(ControlError, match="3x3"):
        cache.pose("right", np.eye(2))
    with pytest.raises(TaskDefinitionError, match="alpha must be in"):
        cache.coordinated(pose, pose, 1.5)


def _quat_to_matrix_numpy(quat) -> np.ndarray:
    """quat_to_matrix as it was written with numpy scalars (np.linalg.norm)."""
    qv = np.asarray(quat, dtype=float).reshape(-1)
    x, y, z, w = qv / np.linalg.norm(qv)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_quat_to_matrix_is_its_numpy_formulation_bit_for_bit() -> None:
    rng = np.random.default_rng(5)
    quats = [rng.normal(size=4) * rng.choice([1e-3, 1.0, 1e3]) for _ in range(2000)]
    quats += [(0.0, 0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, -1e-9, 1.0)]
    for quat in quats:
        assert np.array_equal(quat_to_matrix(quat), _quat_to_matrix_numpy(quat))
    with pytest.raises(ControlError, match="non-zero"):
        quat_to_matrix((0.0, 0.0, 0.0, 0.0))


def test_set_param_values_writes_what_set_params_writes() -> None:
    ctrl = HqpController(None, [LinearTask("t", 2)], nzeta=3)
    index = ctrl.param_index(["t.b", "t.enabled"])
    assert index.tolist() == [*range(ctrl.ctx.params.slice("t.b").start,
                                     ctrl.ctx.params.slice("t.b").stop),
                              ctrl.ctx.params.slice("t.enabled").start]
    ctrl.set_param_values(index, [0.25, -1.5, 0.0])
    by_index = ctrl.param_vector
    ctrl.set_params({"t.b": [7.0, 8.0], "t.enabled": 1.0})
    ctrl.set_params({"t.b": [0.25, -1.5], "t.enabled": 0.0})
    assert np.array_equal(ctrl.param_vector, by_index)
    with pytest.raises(ValueError):
        ctrl.set_param_values(index, [1.0, 2.0])  # one value short
    assert ctrl.param_index([]).size == 0
    with pytest.raises(TaskDefinitionError, match="unknown parameter 't.c'"):
        ctrl.param_index(["t.c"])


def test_check_quaternion_on_float_tuples_and_arrays_alike() -> None:
    check_quaternion("p.quaternion", (0.0, 0.0, 0.0, 1.0))
    check_quaternion("p.quaternion", np.array([0.0, 0.6, 0.0, 0.8]))
    for bad in [(float("nan"), 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 0.0),
                (float("inf"), 0.0, 0.0, 1.0), (1e-7, 0.0, 0.0, 0.0)]:
        for value in (bad, np.array(bad)):
            with pytest.raises(ControlError, match="'p.quaternion'.*is not a rotation"):
                check_quaternion("p.quaternion", value)


def test_unpack_reads_a_finite_and_a_non_finite_zeta_exactly() -> None:
    """The step's shortcut (a finite sum of ζ) agrees with the entry-wise test: huge finite
    entries whose sum overflows are a solved step, a NaN or infinite entry is a safe stop."""
    ctrl = HqpController(None, [LinearTask("t", 2)], nzeta=3)
    n, nl = ctrl.nzeta, len(ctrl.level_names)
    out = np.zeros(ctrl._out_buf.size)
    out[n + nl : n + 2 * nl] = 1.0  # every level solved
    out[:n] = [1e308, 1e308, -1.0]
    res = ctrl._unpack(out, 0.0)
    assert res.ok and res.status == "ok" and res.zeta.tolist() == [1e308, 1e308, -1.0]
    assert res.level_names == ["t"] and res.failed_level is None
    res.level_names.append("mine")  # each result its own list
    assert ctrl.level_names == ["t"]
    for bad in (np.nan, np.inf):
        out[1] = bad
        res = ctrl._unpack(out, 0.0, warn=False)
        assert not res.ok and "safe stop" in res.status and not res.zeta.any()
