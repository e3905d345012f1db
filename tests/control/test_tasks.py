"""Tasks on the real robot model: Jacobians vs finite differences, definitions, switching."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from control.exceptions import TaskDefinitionError
from control.hqp import Hierarchy, HqpController, Level
from control.kinematics import RobotModel
from control.spatial import log_so3, matrix_to_quat, quat_error, rot_z
from control.tasks import (
    Coordinated,
    DofSwitch,
    JointPositionLimits,
    JointVelocityLimits,
    Midpoint,
    Point,
    PoseTask,
    Posture,
    SelfCollision,
    Swivel,
    Uncoordinated,
    VirtualWall,
    absolute_relative,
    coordinated_targets,
    forearm_capsule,
    forearm_pairs,
    seed_point,
    seed_self_collision_pairs,
    swivel_angle,
    swivel_point_gradients,
    uncoordinated_targets,
)
from control.tasks.base import BuildContext


@pytest.fixture(scope="module")
def model():
    return RobotModel.load("farming_robot")


def random_q(model, rng):
    q = model.home_q().copy()
    q[:3] = rng.uniform(-1, 1, 3)
    joints = [model.q_index(n) for n in model.zeta_names if not n.startswith("base_")]
    lo, hi = model.q_lower[joints], model.q_upper[joints]
    q[joints] = lo + (hi - lo) * rng.uniform(0.2, 0.8, len(joints))
    return q


def compiled(model, task):
    ctx = BuildContext.create(model)
    out = task.build(ctx)
    fun = ca.Function("f", [ctx.q, ctx.params.vector()], [out.value, out.jacobian])
    return fun, ctx.params.defaults()


@pytest.mark.parametrize("make", [
    lambda m: VirtualWall("wall", [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
                          [m.elbow_frame("left"), Midpoint(Point(m.wrist_frame("right")),
                                                           Point(m.tcp_frame("right")))],
                          frame="base_link"),
    lambda m: VirtualWall("wall", [[0, 0, 0.3], [0, 1, 0.3], [1, 0, 0.3]],
                          [Point(m.tcp_frame("left"), (0.0, 0.02, 0.05))]),
    lambda m: SelfCollision("sc", seed_self_collision_pairs(m)),
    lambda m: SelfCollision("forearms", forearm_pairs(m, 0.03)),
    lambda m: Swivel("swivel", "left"),
])
def test_scalar_task_jacobians_match_finite_differences(model, make):
    rng = np.random.default_rng(0)
    fun, p = compiled(model, make(model))
    for _ in range(3):
        q = random_q(model, rng)
        zeta = rng.normal(size=model.nzeta)
        h = 1e-6
        val_p = np.asarray(fun(model.integrate(q, zeta, h), p)[0]).ravel()
        val_m = np.asarray(fun(model.integrate(q, zeta, -h), p)[0]).ravel()
        jac = np.asarray(fun(q, p)[1])
        np.testing.assert_allclose(jac @ zeta, (val_p - val_m) / (2 * h), atol=1e-6)


def test_pose_and_coordinated_jacobians_match_finite_differences(model):
    rng = np.random.default_rng(1)
    for alpha in (0.0, 0.3, 1.0):
        fun, p = compiled(model, Coordinated("c", alpha=alpha))
        q = random_q(model, rng)
        zeta = rng.normal(size=model.nzeta)
        h = 1e-6
        v0, jac = (np.asarray(x) for x in fun(q, p))
        vp = np.asarray(fun(model.integrate(q, zeta, h), p)[0]).ravel()
        twist = jac @ zeta
        # linear rows: exact derivatives of p_a and p_rel
        np.testing.assert_allclose(twist[0:3], (vp[0:3] - v0.ravel()[0:3]) / h, atol=1e-4)
        np.testing.assert_allclose(twist[6:9], (vp[7:10] - v0.ravel()[7:10]) / h, atol=1e-4)
        if alpha in (0.0, 1.0):  # then ω_a is exactly one tool's angular velocity
            from control.spatial import quat_to_matrix
            r0, r1 = quat_to_matrix(v0.ravel()[3:7]), quat_to_matrix(vp[3:7])
            np.testing.assert_allclose(twist[3:6], log_so3(r1 @ r0.T) / h, atol=1e-4)


def test_coordinated_frames_alpha(model):
    q = model.home_q()
    pl = model.frame_pose(model.tcp_frame("left"), q)
    pr = model.frame_pose(model.tcp_frame("right"), q)
    p_a, r_a, p_rel, r_rel = absolute_relative(pl, pr, 1.0)
    np.testing.assert_allclose(p_a, pl[:3, 3])
    np.testing.assert_allclose(r_a, pl[:3, :3], atol=1e-12)
    p_a, r_a, _, _ = absolute_relative(pl, pr, 0.0)
    np.testing.assert_allclose(r_a, pr[:3, :3], atol=1e-12)
    p_a, r_a, _, _ = absolute_relative(pl, pr, 0.5)
    np.testing.assert_allclose(p_a, 0.5 * (pl[:3, 3] + pr[:3, 3]))
    half = log_so3(pl[:3, :3].T @ r_a)
    np.testing.assert_allclose(2 * half, log_so3(r_rel), atol=1e-12)
    # the compiled task value agrees with the numeric frames
    fun, p = compiled(model, Coordinated("c", alpha=0.5))
    val = np.asarray(fun(q, p)[0]).ravel()
    np.testing.assert_allclose(val[0:3], p_a, atol=1e-12)
    np.testing.assert_allclose(abs(val[3:7] @ matrix_to_quat(r_a)), 1.0, atol=1e-12)


def test_swivel_ad_matches_blondel_karplus(model):
    rng = np.random.default_rng(2)
    task = Swivel("swivel", "right")
    fun, p = compiled(model, task)
    for _ in range(3):
        q = random_q(model, rng)
        frames = task.points(model)
        pts = [model.frame_pose(f, q)[:3, 3] for f in frames]
        grads = swivel_point_gradients(*pts)
        jac = sum(grads[k] @ model.frame_jacobian(f, q)[:3] for k, f in zip("BSEW", frames))
        np.testing.assert_allclose(np.asarray(fun(q, p)[1]).ravel(), jac, atol=1e-9)
        assert float(fun(q, p)[0]) == pytest.approx(swivel_angle(*pts), abs=1e-12)


@pytest.mark.parametrize("offset", [-0.05, 0.05])
def test_swivel_error_is_wrapped_across_pi(model, offset):
    """Near the ±π seam (farming_robot's home swivel is ≈ −2.75 rad) the row's right-hand side
    is k (ψ_d − ψ) wrapped to (−π, π], never the 2π-long way round."""
    q = model.home_q()
    task = Swivel("swivel", "right", gain=2.0)
    ctx = BuildContext.create(model)
    out = task.build(ctx)
    (row,) = out.rows
    fun = ca.Function("f", [ctx.q, ctx.params.vector()], [out.value, row.b])
    p = ctx.params.defaults()
    psi = float(fun(q, p)[0])
    assert psi == pytest.approx(-2.75, abs=0.1)
    # a desired angle just across the seam from the current one: the true error is small
    psi_d = psi + offset
    psi_d = (psi_d + np.pi) % (2 * np.pi) - np.pi
    seam = -np.pi + 1e-3 if offset < 0 else np.pi - 1e-3
    for target in (psi_d, seam):
        p[ctx.params.slice("swivel.psi")] = target
        err = (target - psi + np.pi) % (2 * np.pi) - np.pi
        assert float(fun(q, p)[1]) == pytest.approx(2.0 * err, abs=1e-9)
        assert abs(float(fun(q, p)[1])) <= 2.0 * np.pi + 1e-9


def test_quaternion_error_sign_fix():
    qd = matrix_to_quat(rot_z(0.3))
    qc = matrix_to_quat(rot_z(0.1))
    np.testing.assert_allclose(quat_error(qd, qc), quat_error(-qd, qc))
    np.testing.assert_allclose(quat_error(qc, qc), 0.0, atol=1e-15)


def test_joint_limits_never_crossed_under_sinusoid(model):
    lim = JointPositionLimits(gain=100.0)
    sin = Posture.seed_sinusoid(model)
    ctrl = HqpController(model, [Level([lim, JointVelocityLimits()]), sin])
    ctrl.set_params({"sinusoid.amplitude": 3.0, "sinusoid.frequency": 0.5})
    q = model.home_q()
    idx = [model.q_index(n) for n in lim.joint_names]
    for k in range(150):
        res = ctrl.step(q, sinusoid__time=0.01 * k)
        assert res.ok
        q = model.integrate(q, res.zeta, 0.01)
        assert np.all(q[idx] <= model.q_upper[idx] + 1e-12)
        assert np.all(q[idx] >= model.q_lower[idx] - 1e-12)
        assert np.all(np.abs(res.zeta) <= model.zeta_max + 1e-9)
    assert "joint_position_limits" in res.active_rows or "joint_velocity_limits" in res.active_rows
    with pytest.raises(TaskDefinitionError, match="T\\*K_q = 0.01\\*200.0 > 1"):
        HqpController(model, [JointPositionLimits(gain=200.0)])


def test_dof_switch_locks_blocks_online(model):
    pose = PoseTask("left", model.tcp_frame("left"))
    ctrl = HqpController(model, [DofSwitch(), pose])
    q = model.home_q()
    target = model.frame_pose(model.tcp_frame("left"), q)
    ctrl.set_params({"left.position": target[:3, 3] + [0.1, 0.0, 0.05],
                     "left.quaternion": matrix_to_quat(target[:3, :3])})
    free = ctrl.step(q).zeta
    base = [model.zeta_index("base_v"), model.zeta_index("base_omega")]
    assert np.abs(free[base]).max() > 1e-4
    locked = ctrl.step(q, dof_switch__lock_base=1.0, dof_switch__lock_torso_lift=1.0).zeta
    np.testing.assert_allclose(locked[base + [model.zeta_index("torso_lift_joint")]], 0.0,
                               atol=1e-12)
    assert np.abs(locked).max() > 1e-3


def test_switch_uncoordinated_to_coordinated_without_jump(model):
    unc, coo = Uncoordinated(), Coordinated(alpha=0.5)
    ctrl = HqpController(model, [JointVelocityLimits(), Level([unc, coo])])
    q = model.home_q()
    pl = model.frame_pose(model.tcp_frame("left"), q)
    pr = model.frame_pose(model.tcp_frame("right"), q)
    pl_d, pr_d = pl.copy(), pr.copy()
    pl_d[:3, 3] += [0.01, 0.0, 0.01]
    pr_d[:3, :3] = pr[:3, :3] @ rot_z(0.02)
    tl = np.r_[0.05, 0.0, 0.0, 0.0, 0.0, 0.1]
    ctrl.set_params({**uncoordinated_targets("uncoordinated", pl_d, pr_d, tl, None),
                     **coordinated_targets("coordinated", pl_d, pr_d, 0.5, tl, None),
                     "coordinated.enabled": 0.0})
    before = ctrl.step(q).zeta
    after = ctrl.step(q, uncoordinated__enabled=0.0, coordinated__enabled=1.0).zeta
    assert np.linalg.norm(after - before) < 1e-2 * np.linalg.norm(before)


def test_task_definition_errors(model):
    with pytest.raises(TaskDefinitionError, match="collinear"):
        VirtualWall("w", [[0, 0, 0], [1, 0, 0], [2, 0, 0]], ["base_link"])
    with pytest.raises(TaskDefinitionError, match="must be an identifier"):
        PoseTask("left pose", "base_link")
    with pytest.raises(TaskDefinitionError, match="alpha must be in \\[0, 1\\]"):
        Coordinated(alpha=1.5)
    with pytest.raises(TaskDefinitionError, match="not in zeta; allowed joints"):
        HqpController(model, [Posture(joints=["head_1_joint"])])
    with pytest.raises(TaskDefinitionError, match="unknown self-collision primitive 'knee'"):
        from control.tasks import SegmentPoint
        SegmentPoint.from_primitive(model, "knee")
    _ = Hierarchy([Level([JointVelocityLimits()])])


def test_acceleration_limits_bound_the_change_of_the_command(model):
    """A task asking for a velocity reversal gets it spread over ticks, a_max·dt at a time."""
    from control.tasks import JointAccelerationLimits, JointVelocityLimits, Posture

    dt, a_max = 0.01, 10.0
    joints = ["arm_right_4_joint"]
    hier = Hierarchy([
        Level([JointVelocityLimits()], name="velocity"),
        Level([JointAccelerationLimits(names=joints, a_max=a_max)], name="acceleration"),
        Level([Posture("post", joints=joints, gain=0.0)], name="posture"),
    ])
    ctrl = HqpController(model, hier, dt=dt)
    q = model.home_q()
    i = model.zeta_index(joints[0])
    prev = np.array([1.5])
    commands = []
    for _ in range(5):
        res = ctrl.step(q, {"joint_acceleration_limits.previous": prev,
                            "post.velocity": np.array([-1.5])})
        assert res.ok, res.status
        commands.append(res.zeta[i])
        assert abs(res.zeta[i] - prev[0]) <= a_max * dt + 1e-9
        prev = np.array([res.zeta[i]])
    np.testing.assert_allclose(np.diff([1.5, *commands]), -a_max * dt, atol=1e-6)


@pytest.mark.parametrize("robot", ["farming_robot", "tiago_farming", "movo"])
def test_seed_self_collision_points_are_elbow_wrist_and_their_midpoint(robot):
    """robots.md §A.5: the seed's joints 3, 4, 6, 8 are the origins of arm_1, arm_2, arm_4 (the
    elbow) and arm_6 (the wrist centre); each arm's points are joint 6, mid 6–8, joint 8, EE."""
    m = RobotModel.load(robot)
    q = m.home_q()
    pairs = seed_self_collision_pairs(m)
    assert len(pairs) == 48 and len(set(pairs)) == 48
    pos = lambda f: m.frame_pose(f, q)[:3, 3]  # noqa: E731
    for side in ("left", "right"):
        np.testing.assert_allclose(pos(seed_point(side, 6).frame), pos(m.elbow_frame(side)))
        np.testing.assert_allclose(pos(seed_point(side, 8).frame), pos(m.wrist_frame(side)))
        np.testing.assert_allclose(pos(seed_point(side, 3).frame), pos(m.mount_frame(side)))
    labels = {p.label for pair in pairs for p in pair}
    assert labels == {"head", "torso"} | {
        f"{kind}" for s in ("left", "right") for kind in (
            f"arm_{s}_4_link", f"arm_{s}_6_link", f"mid(arm_{s}_4_link,arm_{s}_6_link)",
            m.tcp_frame(s), f"mid(arm_{s}_1_link,arm_{s}_2_link)",
            f"mid(arm_{s}_2_link,arm_{s}_4_link)")}
    # the mid 6–8 point lies on the forearm, halfway from the elbow to the wrist
    mid = Midpoint(seed_point("left", 6), seed_point("left", 8))
    fun, p = compiled(m, SelfCollision("one", [(mid, Point(m.tcp_frame("right")))]))
    expected = np.linalg.norm(0.5 * (pos(m.elbow_frame("left")) + pos(m.wrist_frame("left")))
                              - pos(m.tcp_frame("right")))
    assert float(fun(q, p)[0]) == pytest.approx(expected, abs=1e-9)
    with pytest.raises(TaskDefinitionError, match="seed joint 5 is not a collision point"):
        seed_point("left", 5)


def test_forearm_capsule_runs_from_the_elbow_to_the_wrist_roll_joint(model):
    """The capsule's distance is the distance to the segment elbow (arm_4) → arm_5 joint in the
    world, minus its radius, at any posture."""
    rng = np.random.default_rng(3)
    pairs = forearm_pairs(model, 0.03)
    fun, params = compiled(model, SelfCollision("forearms", pairs))
    for _ in range(5):
        q = random_q(model, rng)
        values = np.asarray(fun(q, params)[0]).ravel()
        for (point, capsule), value in zip(pairs, values):
            a = model.frame_pose(capsule.link, q)[:3, 3]
            b = model.frame_pose(capsule.link.replace("_4_", "_5_"), q)[:3, 3]
            if isinstance(point, Midpoint):
                p = 0.5 * (model.frame_pose(point.a.frame, q)[:3, 3]
                           + model.frame_pose(point.b.frame, q)[:3, 3])
            else:
                p = model.frame_pose(point.frame, q)[:3, 3]
            s = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
            assert value == pytest.approx(np.linalg.norm(p - (a + s * (b - a))) - 0.03, abs=1e-9)
    assert {c.name for _, c in pairs} == {"forearm_left", "forearm_right"}
    with pytest.raises(TaskDefinitionError, match="arm_<side>_4/5"):
        forearm_capsule(model, "middle", 0.03)
