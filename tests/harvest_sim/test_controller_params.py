"""HarvestController.step writes its parameters straight into the HQP's vector: the same numbers,
bit for bit, as ``set_params(params(u))`` (the dict by name), for every kind of input of both
modes (Cartesian, coordinated, joint-space moves, rest blends, extras overriding a parameter),
with targets held and changing, except the coordinated task's targets while it is off (kept),
and the same steps bit for bit; bad inputs fail as before."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from control.exceptions import ControlError, TaskDefinitionError
from control.kinematics import RobotModel
from control.spatial import rot_z
from harvest_sim.harvest.clik_controller import build_harvest_controller
from harvest_sim.robot_profile import RobotProfile
from harvest_sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module", params=["harvest_dual_arm", "harvest_single_arm"])
def harvest(request):
    sc = load_scenario(ROOT / "scenarios" / f"{request.param}.yaml")
    model = RobotModel.load(sc.robot)
    ctl = build_harvest_controller(model, RobotProfile.load(model), sc.harvest, sc.control,
                                   0.3, sc.world.box.size_m[2])
    q = model.home_q()
    for name, value in sc.harvest.ready_pose.items():
        q[model.q_index(name)] = value
    return model, ctl, q


def _inputs(ctl, q):
    """A sequence of inputs as the skills make them: held and moving targets, every branch."""
    rng = np.random.default_rng(2)
    u = ctl.holding_input(q)
    n = len(u.rest_target)
    out = [u.copy()]
    for k in range(12):
        u = u.copy()
        if k % 3 != 2:  # the right tool moves; the left one is held (the same array)
            pose = u.poses["right"].copy()
            pose[:3, 3] += rng.normal(scale=0.01, size=3)
            pose[:3, :3] = pose[:3, :3] @ rot_z(0.01 * k)
            u.poses["right"] = pose
            u.twists["right"] = rng.normal(scale=0.05, size=6)
        u.coordinated = k % 4 == 1
        u.rest_velocity = rng.normal(scale=0.01, size=n) if k % 2 else None
        u.swivel = {s: 0.1 * k for s in u.swivel}
        u.zeta_prev = rng.normal(scale=0.1, size=n)
        out.append(u)
    joint = u.copy()
    joint.joint_target = u.rest_target + 0.02
    out.append(joint)
    joint = joint.copy()
    joint.joint_velocity = np.full(n, 0.01)
    out.append(joint)
    odd = u.copy()
    odd.rest_target = u.rest_target.tolist()  # not an array: set_params converts it
    odd.twists = {"left": None, "right": u.twists["right"]}
    odd.extra = {"rest.enabled": 0.0, "rest.gain": np.array([2.0])}  # extras override
    out.append(odd)
    return out


def _vector_after(ctl, start: np.ndarray, write) -> np.ndarray:
    ctl.hqp.set_param_values(np.arange(start.size), start)
    write()
    return ctl.hqp.param_vector


#: the coordinated task's targets, left as they were while the task is off
COORDINATED_TARGETS = [f"coordinated.{f}" for f in ("abs_position", "abs_quaternion", "abs_twist",
                                                    "rel_position", "rel_quaternion", "rel_twist")]


def test_step_writes_the_parameters_of_params_bit_for_bit(harvest) -> None:
    model, ctl, q = harvest
    start = np.random.default_rng(4).normal(size=ctl.hqp.param_vector.size)
    kept = np.zeros(start.size, bool)
    for name in COORDINATED_TARGETS if ctl.dual else ():
        kept[ctl.hqp.ctx.params.slice(name)] = True
    for u in _inputs(ctl, q):
        direct = _vector_after(ctl, start, lambda u=u: ctl._write_params(u))
        by_name = _vector_after(ctl, start, lambda u=u: ctl.hqp.set_params(ctl.params(u)))
        assert not np.array_equal(direct, start)
        converted = not isinstance(u.rest_target, np.ndarray)  # takes params() as it is
        if not ctl.dual or (u.coordinated and u.joint_target is None) or converted:
            assert direct.tobytes() == by_name.tobytes()
        else:  # the coordinated targets are kept (the task is off), all else is written
            assert direct[~kept].tobytes() == by_name[~kept].tobytes()
            assert direct[kept].tobytes() == start[kept].tobytes()


def test_steps_are_the_steps_on_params(harvest) -> None:
    """The same ζ bit for bit along inputs that switch the coordinated task on and off, whatever
    its kept targets hold (here noise) while it is off."""
    model, ctl, q = harvest
    inputs = _inputs(ctl, q)
    switches = {(a.coordinated, b.coordinated) for a, b in zip(inputs, inputs[1:])}
    assert {(True, False), (False, True)} <= switches  # on, off and on again
    kept = ctl.hqp.param_index(COORDINATED_TARGETS if ctl.dual else [])
    ctl.hqp.set_param_values(kept, np.random.default_rng(6).normal(size=kept.size))
    direct, qq = [], q.copy()
    for u in inputs:
        direct.append(ctl.step(qq, u))
        qq = model.integrate(qq, direct[-1].zeta, ctl.hqp.dt)
    qq = q.copy()
    for u, res in zip(inputs, direct):
        ref = ctl.hqp.step(qq, ctl.params(u))
        assert res.zeta.tobytes() == ref.zeta.tobytes() and res.status == ref.status
        qq = model.integrate(qq, ref.zeta, ctl.hqp.dt)


def test_an_extra_on_a_pose_task_sets_every_target(harvest) -> None:
    model, ctl, q = harvest
    if not ctl.dual:
        pytest.skip("the coordinated task is the dual arm's")
    u = _inputs(ctl, q)[3]
    assert not u.coordinated
    u.extra = {"coordinated.enabled": 1.0, "uncoordinated.enabled": 0.0}
    start = np.random.default_rng(7).normal(size=ctl.hqp.param_vector.size)
    direct = _vector_after(ctl, start, lambda: ctl._write_params(u))
    by_name = _vector_after(ctl, start, lambda: ctl.hqp.set_params(ctl.params(u)))
    assert direct.tobytes() == by_name.tobytes()


def test_bad_inputs_fail_as_through_set_params(harvest) -> None:
    model, ctl, q = harvest
    u = ctl.holding_input(q)
    u.poses["right"] = u.poses["right"].copy()
    u.poses["right"][0, 0] = np.nan
    with pytest.raises(ControlError, match="quaternion'.*is not a rotation"):
        ctl.step(q, u)
    u = ctl.holding_input(q)
    u.extra = {"rest.colour": 1.0}
    with pytest.raises(TaskDefinitionError, match="unknown parameter 'rest.colour'"):
        ctl.step(q, u)
    u = ctl.holding_input(q)
    u.rest_target = u.rest_target[:-1]
    with pytest.raises(TaskDefinitionError, match="'ready.target' needs"):
        ctl.step(q, u)
