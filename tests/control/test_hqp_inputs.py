"""HqpController input checks: non-finite q, bad quaternion targets, bad dt, nothing on stdout.

Each of these was a fault on the controller before the checks (issue 18): a NaN in a joint
outside the hierarchy returned ``ok=True``, a zero quaternion target was accepted, ``dt=0``
raised ZeroDivisionError and ``dt=nan`` was accepted, and a qpOASES solve printed its licence
banner on stdout (file descriptor 1, below Python's sys.stdout).
"""

from __future__ import annotations

import numpy as np
import pytest

from control import (
    DofSwitch,
    Hierarchy,
    HqpController,
    JointPositionLimits,
    JointVelocityLimits,
    Level,
    PoseTask,
    RobotModel,
)
from control.exceptions import ControlError
from control.spatial import matrix_to_quat
from control.tasks.base import LinearTask

N = 5


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.load("farming_robot")


def _reach_hierarchy(model: RobotModel) -> Hierarchy:
    return Hierarchy([
        Level([JointPositionLimits(), JointVelocityLimits(), DofSwitch(locked=("base",))],
              name="limits"),
        Level([PoseTask("reach", model.tcp_frame("right"))], name="pose"),
    ])


@pytest.fixture(scope="module")
def reach(model: RobotModel) -> HqpController:
    """The README's reaching controller (DAQP, qpOASES fallback), aimed at the home pose."""
    hqp = HqpController(model, _reach_hierarchy(model), dt=0.01)
    pose = model.frame_pose(model.tcp_frame("right"), model.home_q())
    hqp.set_params({"reach.position": pose[:3, 3], "reach.quaternion": matrix_to_quat(pose[:3, :3])})
    return hqp


@pytest.mark.parametrize("joint", ["head_1_joint", "arm_right_2_joint", "base_x"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_q_is_refused_naming_the_joint(reach, model, joint, bad, capfd) -> None:
    """head_1_joint is in no task of the hierarchy: with NaN there the step used to say ok."""
    q = model.home_q()
    q[model.q_index(joint)] = bad
    with pytest.raises(ControlError, match=rf"q_d.*non-finite.*{joint}"):
        reach.step(q)
    out = capfd.readouterr()
    assert out.out == ""  # neither CasADi's dump of the QP nor anything else on stdout
    assert "Input 0" not in out.err  # the QP was not even built from the NaN state
    assert reach.step(model.home_q()).ok  # the controller still works after the refusal


@pytest.mark.parametrize("quat", [[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, np.nan, 1.0],
                                  [0.0, np.inf, 0.0, 1.0], [1e-12, 0.0, 0.0, 0.0]])
def test_zero_or_non_finite_quaternion_target_is_refused(reach, model, quat) -> None:
    before = reach.get_param("reach.quaternion")
    with pytest.raises(ControlError, match=r"reach\.quaternion.*allowed: a finite quaternion"):
        reach.set_params({"reach.quaternion": quat})
    with pytest.raises(ControlError, match=r"reach\.quaternion"):
        reach.step(model.home_q(), reach__quaternion=quat)
    np.testing.assert_array_equal(reach.get_param("reach.quaternion"), before)  # kept


def test_a_unit_quaternion_in_any_scale_is_still_accepted(reach, model) -> None:
    pose = model.frame_pose(model.tcp_frame("right"), model.home_q())
    reach.set_params({"reach.quaternion": 3.0 * matrix_to_quat(pose[:3, :3])})
    assert reach.step(model.home_q()).ok


@pytest.mark.parametrize("dt", [0.0, -0.01, np.nan, np.inf])
def test_non_positive_or_non_finite_dt_is_refused_at_construction(dt) -> None:
    with pytest.raises(ControlError, match=r"dt must be a finite period > 0"):
        HqpController(None, [LinearTask("t", 2)], nzeta=N, dt=dt)


def test_qpoases_solves_print_nothing_on_stdout(model, capfd) -> None:
    """qpOASES prints its licence banner when a level's solver is first used (not silenced by
    printLevel); the step must keep file descriptor 1 clean."""
    hqp = HqpController(model, _reach_hierarchy(model), dt=0.01, solver="qpoases",
                        fallback_solver=None)
    capfd.readouterr()
    pose = model.frame_pose(model.tcp_frame("right"), model.home_q())
    pose[:3, 3] += [0.05, 0.0, 0.05]
    res = hqp.step(model.home_q(), {"reach.position": pose[:3, 3],
                                    "reach.quaternion": matrix_to_quat(pose[:3, :3])})
    assert res.ok, res.status
    per_level = hqp.step_per_level_calls(model.home_q())  # the benchmark's path
    assert per_level.ok, per_level.status
    assert capfd.readouterr().out == ""


def test_failed_primary_and_fallback_print_nothing_on_stdout(capfd) -> None:
    """A level the primary backend fails is re-solved by qpOASES; neither prints on fd 1."""
    tasks = [LinearTask("t0", 2, "inequality"), LinearTask("t1", 3), LinearTask("t2", N)]
    hqp = HqpController(None, Hierarchy(tasks), nzeta=N)
    rng = np.random.default_rng(3)
    hqp.set_params({"t0.A": LinearTask.pack_matrix(np.eye(N)[:2]), "t0.b": np.full(2, 0.3),
                    "t1.A": LinearTask.pack_matrix(rng.normal(size=(3, N))),
                    "t1.b": np.full(3, np.nan),
                    "t2.A": LinearTask.pack_matrix(np.eye(N)), "t2.b": np.ones(N)})
    capfd.readouterr()
    res = hqp.step(np.zeros(0))
    assert not res.ok and "safe stop" in res.status
    assert capfd.readouterr().out == ""


def _crippled_osqp_cascade(fallback: str | None) -> HqpController:
    """Limits-free three-level cascade whose primary backend (OSQP stopped after 3 iterations)
    fails the last level's constraint check; levels from 1 on are best effort."""
    tasks = [Level([LinearTask("t0", 2, "inequality")], name="l0"),
             Level([LinearTask("t1", 2)], name="l1"), Level([LinearTask("t2", N)], name="l2")]
    hqp = HqpController(None, Hierarchy(tasks), nzeta=N, solver="osqp",
                        solver_options={"osqp": {"max_iter": 3, "verbose": False}},
                        fallback_solver=fallback, best_effort_from=1)
    rng = np.random.default_rng(3)
    hqp.set_params({"t0.A": LinearTask.pack_matrix(np.eye(N)[:2]), "t0.b": np.full(2, 0.3),
                    "t1.A": LinearTask.pack_matrix(rng.normal(size=(2, N))), "t1.b": np.ones(2),
                    "t2.A": LinearTask.pack_matrix(np.eye(N)), "t2.b": np.ones(N)})
    return hqp


def test_a_best_effort_level_is_solved_by_the_fallback_when_it_can() -> None:
    """A best-effort level the primary backend fails is re-solved by the fallback: when that
    solves every level, its step (the fallback backend's own cascade) replaces the
    upper level's answer, and the step counts as a fallback, not a best effort."""
    alone = _crippled_osqp_cascade(None)
    kept = alone.step(np.zeros(0))
    assert kept.ok and kept.failed_level == 2 and "best effort" in kept.status
    assert alone.best_effort_steps == 1 and alone.level_failures[2] == 1

    rescued = _crippled_osqp_cascade("qpoases")
    res = rescued.step(np.zeros(0))
    assert res.ok and res.failed_level is None and "qpoases fallback" in res.status
    assert rescued.best_effort_steps == 0 and rescued.fallback_steps == 1
    assert rescued.level_failures[2] == 0
    tasks = [Level([LinearTask("t0", 2, "inequality")], name="l0"),
             Level([LinearTask("t1", 2)], name="l1"), Level([LinearTask("t2", N)], name="l2")]
    reference = HqpController(None, Hierarchy(tasks), nzeta=N, solver="qpoases",
                              fallback_solver=None, best_effort_from=1)
    reference.set_params({k: rescued.get_param(k) for k in ("t0.A", "t0.b", "t1.A", "t1.b",
                                                              "t2.A", "t2.b")})
    np.testing.assert_allclose(res.zeta, reference.step(np.zeros(0)).zeta, rtol=0.0, atol=1e-6)
    # the answer differs from the best-effort one: level 2 is met (ζ ≈ t2.b where the levels
    # above leave it free)
    assert not np.allclose(res.zeta, kept.zeta, atol=1e-3)
