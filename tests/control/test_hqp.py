"""HQP: cross-checks against DAQP's hierarchical mode and a quadprog cascade, HQP properties."""

from __future__ import annotations

import daqp
import numpy as np
import pytest
import quadprog

from control.dls import damped_pinv, damping_matrix
from control.exceptions import ControlError, TaskDefinitionError
from control.hqp import Damping, Hierarchy, HqpController, Level
from control.tasks.base import Bounds, BuildContext, LinearTask, Task, TaskOutput

N = 7


def random_levels(rng, n_levels):
    """Random (kind, A, b) levels; some inequality levels are infeasible on purpose."""
    levels = []
    for k in range(n_levels):
        kind = rng.choice(["equality", "inequality"])
        m = int(rng.integers(1, 5))
        # unit rows: DAQP scales rows to unit norm, so only then are its slacks ours
        a = rng.normal(size=(m, N))
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        if kind == "inequality":
            b = rng.normal(size=m)
            if k > 0 and rng.random() < 0.4:  # a ζ <= -1 and -a ζ <= -1: infeasible
                a = np.vstack([a, -a[:1]])
                b = np.r_[b, -1.0]
                b[0] = -1.0
        else:
            b = rng.normal(size=m)
        levels.append((str(kind), a, b))
    return levels


def make_controller(levels, damping=None, **kw):
    """One level per (kind, A, b); ``damping``: {level index: Damping}."""
    damping = damping or {}
    tasks = [Level([LinearTask(f"t{k}", a.shape[0], kind)], damping=damping.get(k))
             for k, (kind, a, b) in enumerate(levels)]
    ctrl = HqpController(None, Hierarchy(tasks), nzeta=N, **kw)
    for k, (_, a, b) in enumerate(levels):
        ctrl.set_params({f"t{k}.A": LinearTask.pack_matrix(a), f"t{k}.b": b})
    return ctrl


def slack_norms(levels, z):
    out = []
    for kind, a, b in levels:
        r = a @ z - b
        out.append(np.linalg.norm(r if kind == "equality" else np.maximum(r, 0)))
    return np.array(out)


def daqp_hierarchical(levels):
    a = np.vstack([lv[1] for lv in levels])
    bu = np.concatenate([lv[2] for lv in levels])
    bl = np.concatenate([lv[2] if lv[0] == "equality" else np.full(len(lv[2]), -1e30)
                         for lv in levels])
    sense = np.concatenate([np.full(len(lv[2]), 5 if lv[0] == "equality" else 0)
                            for lv in levels]).astype(np.int32)
    breaks = np.cumsum([len(lv[2]) for lv in levels]).astype(np.int32)
    # control-anchors §3 finding 2: PD H (final tie-breaker) and eps_prox = 0
    x, _, flag, _ = daqp.solve(np.eye(N), np.zeros(N), a, bu, bl, sense, break_points=breaks,
                               eps_prox=0)
    assert flag in (1, 2), flag
    return x


def quadprog_cascade(levels, mu=1e-9, prox=0.0, damping=None):
    """Plain cascade with explicit slack variables (math.md §B.8), quadprog per level; every
    equality level below the first one adds ½ prox ‖ζ − ζ_above‖² (the HQP's proximal term), a
    damped one (``damping``: {level index: Damping}) ½ ζᵀWζ of the seed's law."""
    fa, fb = [], []  # frozen rows as  fa ζ <= fb  (equalities as two inequalities)
    z = np.zeros(N)
    eq_seen = False
    damping = damping or {}
    for k, (kind, a, b) in enumerate(levels):
        m = a.shape[0]
        if kind == "equality":
            rho = prox if eq_seen else 0.0
            eq_seen = True
            h = a.T @ a + (mu + rho) * np.eye(N)
            if k in damping:
                h += damping_matrix(a, damping[k].epsilon, damping[k].lambda_max)
            g = a.T @ b + rho * z
            cons = (np.vstack(fa), np.concatenate(fb)) if fa else (np.zeros((0, N)), np.zeros(0))
            cg, ch = cons
            sol = quadprog.solve_qp(h, g, -cg.T, -ch) if len(ch) else quadprog.solve_qp(h, g)
            z = sol[0]
            fa += [a, -a]
            fb += [a @ z + 1e-9, -(a @ z) + 1e-9]
        else:
            nv = N + m
            h = np.diag(np.r_[np.full(N, mu), np.ones(m)])
            g = np.zeros(nv)
            rows = [np.hstack([f, np.zeros((f.shape[0], m))]) for f in fa]
            rows += [np.hstack([a, -np.eye(m)]), np.hstack([np.zeros((m, N)), -np.eye(m)])]
            rhs = list(fb) + [b, np.zeros(m)]
            cg, ch = np.vstack(rows), np.concatenate(rhs)
            z = quadprog.solve_qp(h, g, -cg.T, -ch)[0][:N]
            fa.append(a)
            fb.append(b + np.maximum(a @ z - b, 0) + 1e-9)
    return z


@pytest.mark.parametrize("seed", range(12))
def test_random_hierarchies_match_daqp_and_quadprog(seed):
    rng = np.random.default_rng(seed)
    levels = random_levels(rng, int(rng.integers(2, 5)))
    ctrl = make_controller(levels)  # default mu = 1e-6, band = 1e-9
    res = ctrl.step(np.zeros(0))
    assert res.ok, res.status
    # The per-level optima depend on the Tikhonov weight mu and the proximal weight prox by
    # O((mu + prox) |b| / sigma^2) (sigma: the smallest singular value of a level's task
    # restricted to what the levels above leave), so an independent solver must solve the same
    # regularised hierarchy: quadprog with our mu and prox.
    ref_qp = slack_norms(levels, quadprog_cascade(levels, mu=ctrl.mu, prox=ctrl.prox))
    np.testing.assert_allclose(res.level_slack_norms, ref_qp, atol=1e-6)
    # DAQP's hierarchical mode regularises internally (its own soft-constraint weight), so it
    # is compared with the nearly unregularised cascade; this validates the reference cascade.
    np.testing.assert_allclose(slack_norms(levels, daqp_hierarchical(levels)),
                               slack_norms(levels, quadprog_cascade(levels)), atol=1e-6)
    np.testing.assert_allclose(slack_norms(levels, res.zeta), res.level_slack_norms, atol=1e-9)
    per_level = ctrl.step_per_level_calls(np.zeros(0))
    np.testing.assert_allclose(per_level.level_slack_norms, res.level_slack_norms, atol=1e-9)


@pytest.mark.parametrize("seed", range(8))
def test_random_hierarchies_with_a_damped_near_singular_level_match_quadprog(seed):
    """The cross-check with the seed's damping on: one equality level gets singular values below
    ε (and the damping), the others as before; quadprog solves the same cascade with W."""
    rng = np.random.default_rng(100 + seed)
    levels = random_levels(rng, int(rng.integers(2, 5)))
    eq = [k for k, lv in enumerate(levels) if lv[0] == "equality"]
    if not eq:
        levels.append(("equality", rng.normal(size=(3, N)), rng.normal(size=3)))
        eq = [len(levels) - 1]
    k = int(rng.choice(eq))
    kind, a, b = levels[k]
    u, s, vt = np.linalg.svd(a, full_matrices=False)
    s[-1] = 10.0 ** rng.uniform(-6, -1.5)  # below ε = 0.05
    levels[k] = (kind, (u * s) @ vt, b)
    damping = {k: SEED_DAMPING}
    ctrl = make_controller(levels, damping=damping)
    res = ctrl.step(np.zeros(0))
    assert res.ok, res.status
    ref = quadprog_cascade(levels, mu=ctrl.mu, prox=ctrl.prox, damping=damping)
    np.testing.assert_allclose(res.level_slack_norms, slack_norms(levels, ref), atol=1e-6)
    per_level = ctrl.step_per_level_calls(np.zeros(0))
    np.testing.assert_allclose(per_level.level_slack_norms, res.level_slack_norms, atol=1e-9)


def test_feasible_higher_inequality_never_violated_and_infeasible_slack_kept():
    rng = np.random.default_rng(3)
    for _ in range(20):
        a1 = rng.normal(size=(3, N))
        b1 = rng.normal(size=3)
        a_inf = rng.normal(size=(1, N))  # a ζ <= -1 and -a ζ <= -1: optimal slack √2
        lv = [("inequality", a1, b1),
              ("inequality", np.vstack([a_inf, -a_inf]), np.array([-1.0, -1.0])),
              ("equality", rng.normal(size=(N, N)), 10 * rng.normal(size=N))]
        res = make_controller(lv).step(np.zeros(0))
        assert np.max(a1 @ res.zeta - b1) <= 1e-6  # the QP solver's primal tolerance
        assert res.level_slack_norms[1] == pytest.approx(np.sqrt(2.0), abs=1e-6)
        assert res.active_rows.get("t0") is not None or np.all(a1 @ res.zeta < b1)


class _BoxTask(Task):
    """ζ inside a parameter box [lower, upper]: a level made only of bounds."""

    def _build(self, ctx: BuildContext) -> TaskOutput:
        lower = self.param(ctx, "lower", ctx.nzeta, -1.0)
        upper = self.param(ctx, "upper", ctx.nzeta, 1.0)
        return TaskOutput([Bounds(list(range(ctx.nzeta)), lower, upper)])


@pytest.mark.parametrize("case", ["box holds zero", "box away from zero", "box against level 0"])
def test_bounds_level_below_a_general_level_matches_the_cascade(case):
    """The acceleration-limit shape: a bounds-only level under an inequality level. Its closed
    form (when the box's least-norm point meets level 0) and its freezing as bounds of ζ give the
    cascade's slacks, in the compiled step and in the per-level path alike."""
    rng = np.random.default_rng(5)
    a0 = rng.normal(size=(4, N))
    a0 /= np.linalg.norm(a0, axis=1, keepdims=True)
    b0 = np.full(4, 0.5)
    lower, upper = np.full(N, -0.3), np.full(N, 0.3)
    if case == "box away from zero":
        lower[:3], upper[:3] = 0.1, 0.2
    elif case == "box against level 0":
        lower[:], upper[:] = 1.0, 1.2  # a0 ζ <= 0.5 cannot hold everywhere in it
        a0[0] = np.ones(N) / np.sqrt(N)
    a2 = rng.normal(size=(N, N))
    b2 = rng.normal(size=N)
    tasks = [LinearTask("t0", 4, "inequality"), _BoxTask("box"), LinearTask("t2", N)]
    ctrl = HqpController(None, Hierarchy(tasks), nzeta=N)
    ctrl.set_params({"t0.A": LinearTask.pack_matrix(a0), "t0.b": b0, "box.lower": lower,
                     "box.upper": upper, "t2.A": LinearTask.pack_matrix(a2), "t2.b": b2})
    res = ctrl.step(np.zeros(0))
    assert res.ok, res.status
    box_rows = ("inequality", np.vstack([np.eye(N), -np.eye(N)]), np.r_[upper, -lower])
    levels = [("inequality", a0, b0), box_rows, ("equality", a2, b2)]
    reference = slack_norms(levels, quadprog_cascade(levels, mu=ctrl.mu, prox=ctrl.prox))
    np.testing.assert_allclose(slack_norms(levels, res.zeta), reference, atol=2e-5)
    assert np.max(a0 @ res.zeta - b0) <= 1e-6 or case == "box against level 0"
    if case != "box against level 0":
        assert np.all(res.zeta >= lower - 1e-9) and np.all(res.zeta <= upper + 1e-9)
    per_level = ctrl.step_per_level_calls(np.zeros(0))
    np.testing.assert_allclose(per_level.zeta, res.zeta, atol=1e-9)


def test_a_switched_off_bounds_level_below_a_general_level_is_no_constraint():
    """Disabling the acceleration-limit shape (bounds of ±inf, b = +inf rows) leaves the step
    as if the level were absent, instead of failing it as non-finite data."""
    rng = np.random.default_rng(9)
    a0, a2, b2 = rng.normal(size=(3, N)), rng.normal(size=(N, N)), rng.normal(size=N)
    tasks = [LinearTask("t0", 3, "inequality"), _BoxTask("box"), LinearTask("t2", N)]
    ctrl = HqpController(None, Hierarchy(tasks), nzeta=N)
    ctrl.set_params({"t0.A": LinearTask.pack_matrix(a0), "t0.b": np.ones(3), "box.enabled": 0.0,
                     "box.lower": np.full(N, -0.01), "box.upper": np.full(N, 0.01),
                     "t2.A": LinearTask.pack_matrix(a2), "t2.b": b2})
    res = ctrl.step(np.zeros(0))
    assert res.ok, res.status
    without = make_controller([("inequality", a0, np.ones(3)), ("equality", a2, b2)])
    np.testing.assert_allclose(res.zeta, without.step(np.zeros(0)).zeta, atol=1e-9)
    np.testing.assert_allclose(ctrl.step_per_level_calls(np.zeros(0)).zeta, res.zeta, atol=1e-9)
    assert np.abs(res.zeta).max() > 0.01  # the switched-off box did not hold it


def test_fulfilled_task_gives_zero_velocity():
    rng = np.random.default_rng(5)
    lv = [("inequality", rng.normal(size=(4, N)), np.ones(4)), ("equality", rng.normal(size=(6, N)),
                                                                np.zeros(6))]
    res = make_controller(lv).step(np.zeros(0))
    np.testing.assert_allclose(res.zeta, 0.0, atol=1e-9)


def _with_singular_values(rng, sv, m=4):
    u, _, vt = np.linalg.svd(rng.normal(size=(m, N)), full_matrices=False)
    return (u * np.asarray(sv, float)) @ vt


def test_damping_matrix_is_the_seeds_law_on_the_row_space_only():
    rng = np.random.default_rng(3)
    sv = np.array([2.0, 0.5, 0.04, 1e-3])
    a = _with_singular_values(rng, sv)
    _, s, vt = np.linalg.svd(a, full_matrices=False)
    lam2 = np.where(s < 0.05, (1 - (s / 0.05) ** 2) * 0.05**2, 0.0)
    np.testing.assert_allclose(damping_matrix(a, 0.05, 0.05), (vt.T * lam2) @ vt, atol=1e-15)
    # the null space of a (N - 4 directions) and directions with sigma >= eps: not damped
    w = damping_matrix(np.vstack([a, np.zeros((2, N))]), 0.05, 0.05)  # zero rows: switched off
    null = np.linalg.svd(a)[2][4:]
    np.testing.assert_allclose(w @ null.T, 0.0, atol=1e-15)
    np.testing.assert_allclose(w @ vt[:2].T, 0.0, atol=1e-15)
    assert w @ vt[3] @ vt[3] == pytest.approx((1 - (1e-3 / 0.05) ** 2) * 0.05**2, rel=1e-9)
    np.testing.assert_array_equal(damping_matrix(_with_singular_values(rng, [2, 1, 0.5, 0.06]),
                                                 0.05, 0.05), 0.0)
    np.testing.assert_array_equal(damping_matrix(a, 0.05, 0.0), 0.0)  # lambda_max = 0: off


SEED_DAMPING = Damping(0.05, 0.05)


def damped_controller(a, b, damping=SEED_DAMPING, **kw):
    ctrl = HqpController(None, [Level([LinearTask("t", a.shape[0])], name="task",
                                      damping=damping)], nzeta=N, **kw)
    ctrl.set_params({"t.A": LinearTask.pack_matrix(a), "t.b": b})
    return ctrl


def test_damped_level_equals_undamped_away_from_singularity_and_selective_dls_near_it():
    rng = np.random.default_rng(7)
    b = rng.normal(size=4)
    for sv in ([2.0, 1.0, 0.5, 0.3], [2.0, 1.0, 0.5, 0.05], [2.0, 1.0, 0.04, 1e-4],
               [1.0, 0.5, 0.2, 0.0], [0.03, 0.02, 1e-6, 1e-9]):
        a = _with_singular_values(rng, sv)
        z = damped_controller(a, b).step(np.zeros(0)).zeta
        z_plain = damped_controller(a, b, damping=None).step(np.zeros(0)).zeta
        np.testing.assert_allclose(z, damped_pinv(a, 0.05, 0.05, mu=1e-6) @ b, atol=1e-9)
        if min(sv) >= 0.05:  # no sigma below epsilon: exactly the undamped level
            np.testing.assert_allclose(z, z_plain, atol=1e-9)
        if min(sv) >= 0.3:
            np.testing.assert_allclose(z, np.linalg.pinv(a) @ b, atol=1e-4)  # up to O(mu / s²)
        # bounded: sigma / (sigma² + lambda²) <= 1 / (2 lambda_max sqrt(1 - ...)) ~ 10.4
        assert np.linalg.norm(z) <= 1.0 / (2 * 0.05) * 1.05 * np.linalg.norm(b) + 1.0 / 0.3 * 2
    # the compiled step and the per-level path agree, and set_damping switches it
    a = _with_singular_values(rng, [1.0, 0.5, 0.04, 1e-3])
    ctrl = damped_controller(a, b)
    damped = ctrl.step(np.zeros(0)).zeta
    np.testing.assert_allclose(ctrl.step_per_level_calls(np.zeros(0)).zeta, damped, atol=1e-9)
    ctrl.set_damping("task", lambda_max=0.0)
    np.testing.assert_allclose(ctrl.step(np.zeros(0)).zeta,
                               damped_controller(a, b, damping=None).step(np.zeros(0)).zeta,
                               atol=1e-9)
    ctrl.set_damping("task", epsilon=0.05, lambda_max=0.05)
    np.testing.assert_allclose(ctrl.step(np.zeros(0)).zeta, damped, atol=1e-12)


def test_near_a_singularity_zeta_stays_bounded_and_the_levels_above_and_below_hold():
    """limits (box) > a wall-like inequality > the damped task > a posture: as the task's last
    singular value goes to 0, |ζ| stays bounded (the undamped task asks |b|/σ along it), the
    inequality holds, and the posture level keeps the damped task's residual (strict priority)."""
    rng = np.random.default_rng(4)
    wall = rng.normal(size=(2, N))
    wall /= np.linalg.norm(wall, axis=1, keepdims=True)
    tasks = [_BoxTask("box"), LinearTask("wall", 2, "inequality"), LinearTask("t", 3),
             LinearTask("posture", N)]
    b = np.array([0.3, -0.2, 0.4])

    damped = HqpController(None, [Level([tasks[0]]), Level([tasks[1]]),
                                  Level([tasks[2]], name="task", damping=Damping(0.05, 0.05)),
                                  Level([tasks[3]])], nzeta=N)
    for sigma in (1e-1, 1e-2, 1e-3, 1e-5, 1e-8):
        a = _with_singular_values(rng, [1.0, 0.6, sigma], m=3)
        params = {"box.lower": np.full(N, -1e3), "box.upper": np.full(N, 1e3),
                  "wall.A": LinearTask.pack_matrix(wall), "wall.b": np.full(2, 0.2),
                  "t.A": LinearTask.pack_matrix(a), "t.b": b,
                  "posture.A": LinearTask.pack_matrix(np.eye(N)), "posture.b": rng.normal(size=N)}
        res = damped.step(np.zeros(0), params)
        assert res.ok, res.status
        z = res.zeta
        assert np.linalg.norm(z) < 15.0
        assert np.max(wall @ z - 0.2) <= 1e-6
        # the task level alone (no posture below): the posture level keeps its residual
        alone = HqpController(None, [Level([LinearTask("box2", 1, "inequality")]),
                                     Level([LinearTask("wall", 2, "inequality")]),
                                     Level([LinearTask("t", 3)], damping=Damping(0.05, 0.05))],
                              nzeta=N)
        alone.set_params({"box2.A": LinearTask.pack_matrix(np.zeros((1, N))), "box2.b": [1.0],
                          "wall.A": params["wall.A"], "wall.b": params["wall.b"],
                          "t.A": params["t.A"], "t.b": b})
        z_alone = alone.step(np.zeros(0)).zeta
        np.testing.assert_allclose(a @ z, a @ z_alone, atol=1e-6)


def test_damping_sees_the_rows_on_the_free_dofs_only():
    """A locked DoF (box lo = hi) cannot help: with column 0 locked, a task regular only through
    that column is damped as the CLIK damps its zeroed-column Jacobian."""
    rng = np.random.default_rng(6)
    u, _, vt = np.linalg.svd(rng.normal(size=(3, N - 1)), full_matrices=False)
    a = np.zeros((3, N))
    a[:, 1:] = (u * [1.0, 0.5, 1e-3]) @ vt
    a[:, 0] = u[:, 2]  # regular through the locked column: sigma_min(a) ~ 1
    b = rng.normal(size=3)
    lower, upper = np.full(N, -1e3), np.full(N, 1e3)
    lower[0] = upper[0] = 0.0
    ctrl = HqpController(None, [Level([_BoxTask("box")]),
                                Level([LinearTask("t", 3)], name="task", damping=SEED_DAMPING)],
                         nzeta=N)
    ctrl.set_params({"box.lower": lower, "box.upper": upper,
                     "t.A": LinearTask.pack_matrix(a), "t.b": b})
    z = ctrl.step(np.zeros(0)).zeta
    expected = np.r_[0.0, damped_pinv(a[:, 1:], 0.05, 0.05, mu=1e-6) @ b]
    np.testing.assert_allclose(z, expected, atol=1e-9)
    np.testing.assert_allclose(ctrl.step_per_level_calls(np.zeros(0)).zeta, z, atol=1e-9)
    assert np.linalg.norm(z) < 15.0  # undamped: |b_3| / 1e-3 along the weak direction


def test_damping_argument_switches_a_level_on_and_checks_its_name():
    rng = np.random.default_rng(2)
    a, b = _with_singular_values(rng, [1.0, 0.5, 0.01, 1e-3]), rng.normal(size=4)
    task = LinearTask("t", 4)
    ctrl = HqpController(None, [Level([task], name="operational")], nzeta=N,
                         damping={"operational": Damping(0.05, 0.05)})
    ctrl.set_params({"t.A": LinearTask.pack_matrix(a), "t.b": b})
    np.testing.assert_allclose(ctrl.step(np.zeros(0)).zeta,
                               damped_pinv(a, 0.05, 0.05, mu=1e-6) @ b, atol=1e-9)
    with pytest.raises(ControlError, match="damping for unknown level 'ops'; levels: operational"):
        HqpController(None, [Level([LinearTask("t", 4)], name="operational")], nzeta=N,
                      damping={"ops": Damping()})
    with pytest.raises(ControlError, match="level 'x' has no damping; damped levels: operational"):
        ctrl.set_damping("x", lambda_max=0.1)
    with pytest.raises(ControlError, match="lambda_max >= 0"):
        ctrl.set_damping("operational", lambda_max=-1.0)


def test_safe_stop_on_nan_names_the_level():
    lv = [("equality", np.eye(N)[:3], np.ones(3)), ("equality", np.eye(N), np.ones(N))]
    ctrl = make_controller(lv)
    ctrl.set_params({"t1.b": np.full(N, np.nan)})
    res = ctrl.step(np.zeros(0))
    assert not res.ok
    assert "level 1" in res.status and "t1" in res.status
    np.testing.assert_array_equal(res.zeta, 0.0)


def test_best_effort_level_failure_returns_the_solution_of_the_levels_above():
    """A failed best-effort level costs only itself: the step returns what the levels above it
    give on their own (not a safe stop), a failure above it is still a safe stop."""
    rng = np.random.default_rng(5)
    lv = [("inequality", np.eye(N)[:2], np.full(2, 0.3)),
          ("equality", rng.normal(size=(3, N)), rng.normal(size=3)),
          ("equality", np.eye(N), np.ones(N))]
    alone = make_controller(lv[:2]).step(np.zeros(0))
    ctrl = make_controller(lv, best_effort_from=2)
    assert ctrl.step(np.zeros(0)).ok
    ctrl.set_params({"t2.b": np.full(N, np.nan)})
    res = ctrl.step(np.zeros(0))
    assert res.ok and "best effort" in res.status and "level 2" in res.status
    np.testing.assert_allclose(res.zeta, alone.zeta, atol=1e-9)
    assert ctrl.best_effort_steps == 1
    assert res.failed_level == 2 and ctrl.level_failure_counts() == {"t0": 0, "t1": 0, "t2": 1}
    ctrl.set_params({"t1.b": np.full(3, np.nan)})  # NaN bounds for level 2: casadi raises
    res = ctrl.step(np.zeros(0))
    assert not res.ok and "safe stop" in res.status
    assert f"level {res.failed_level} " in res.status  # the whole graph raised: level 0
    np.testing.assert_array_equal(res.zeta, 0.0)
    assert ctrl.level_failures.sum() == 2 and ctrl.level_failures[2] == 1
    with pytest.raises(ControlError, match="best_effort_from"):
        make_controller(lv, best_effort_from=0)


def test_scratch_steps_leave_parameters_and_counters_as_they_were():
    """A look-ahead inside ``scratch()`` may change parameters and fail levels; afterwards the
    controller steps exactly as before it."""
    rng = np.random.default_rng(8)
    lv = [("inequality", np.eye(N)[:2], np.full(2, 0.3)),
          ("equality", rng.normal(size=(3, N)), rng.normal(size=3)),
          ("equality", np.eye(N), np.ones(N))]
    ctrl = make_controller(lv, best_effort_from=2)
    before = ctrl.step(np.zeros(0)).zeta
    with ctrl.scratch():
        ctrl.set_params({"t2.b": np.full(N, np.nan), "t1.b": np.zeros(3)})
        ahead = ctrl.step(np.zeros(0))
        assert "best effort" in ahead.status
        assert ctrl.best_effort_steps == 1 and ctrl.level_failures[2] == 1
    assert ctrl.best_effort_steps == 0 and not ctrl.level_failures.any()
    np.testing.assert_array_equal(ctrl.step(np.zeros(0)).zeta, before)
    ctrl.count_replayed(1, 0, failed_level=ahead.failed_level)  # the look-ahead step used now
    assert ctrl.best_effort_steps == 1 and ctrl.level_failures.tolist() == [0, 0, 1]


@pytest.mark.parametrize("solver,tol", [("qpoases", 1e-5), ("osqp", 1e-3), ("proxqp", 1e-4)])
def test_other_backends_agree(solver, tol):
    rng = np.random.default_rng(11)
    lv = [("inequality", rng.normal(size=(3, N)), rng.normal(size=3)),
          ("equality", rng.normal(size=(3, N)), rng.normal(size=3)),
          ("equality", np.eye(N), np.zeros(N))]
    ref = make_controller(lv).step(np.zeros(0))
    res = make_controller(lv, solver=solver).step(np.zeros(0))
    assert res.ok, res.status
    np.testing.assert_allclose(res.level_slack_norms, ref.level_slack_norms, atol=tol)


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ControlError, match="unknown QP solver 'gurobi'; allowed: daqp"):
        HqpController(None, [LinearTask("t", 1)], nzeta=N, solver="gurobi")
    ctrl = HqpController(None, [LinearTask("t", 1)], nzeta=N)
    msg = "unknown parameter 't.c'; known parameters: t.enabled, t.A, t.b"
    with pytest.raises(TaskDefinitionError, match=msg):
        ctrl.set_params({"t.c": 1.0})
    with pytest.raises(TaskDefinitionError, match="needs 1 numbers, got 2"):
        ctrl.set_params(t__b=[1.0, 2.0])
    with pytest.raises(TaskDefinitionError, match="task names must be unique; repeated: t"):
        Hierarchy([LinearTask("t", 1), LinearTask("t", 2)])


def robot_quadprog_cascade(ctrl, q):
    """quadprog cascade (same mu and prox) of ``ctrl``'s levels at q; returns ζ and the general
    levels."""
    vals = list(ctrl.evaluate_problem(q).values())  # output order = plan slots
    n, mu = ctrl.nzeta, ctrl.mu
    lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
    fa, fb, levels, z = [], [], [], np.zeros(n)
    for plan in ctrl._plans:
        s = plan.out_slot
        if plan.closed_form:  # bounds levels: feasible on this run, so simply the box
            lo, hi = np.maximum(lo, vals[s["lo"]].ravel()), np.minimum(hi, vals[s["hi"]].ravel())
            continue
        ae, be, ai, bi = vals[s["Ae"]], vals[s["be"]].ravel(), vals[s["Ai"]], vals[s["bi"]].ravel()
        levels.append((ae, be, ai, bi))
        mi = len(bi)
        h = np.zeros((n + mi, n + mi))
        rho = ctrl.prox if plan.prox else 0.0
        h[:n, :n], h[n:, n:] = ae.T @ ae + (mu + rho) * np.eye(n), np.eye(mi)
        box = np.hstack([np.eye(n), np.zeros((n, mi))])
        up, dn = np.isfinite(hi), np.isfinite(lo)
        rows = [np.hstack([f, np.zeros((f.shape[0], mi))]) for f in fa]
        rows += [np.hstack([ai, -np.eye(mi)]), box[up], -box[dn]]
        rhs = [*fb, bi, hi[up], -lo[dn]]
        x = quadprog.solve_qp(h, np.r_[ae.T @ be + rho * z, np.zeros(mi)], -np.vstack(rows).T,
                              -np.concatenate(rhs))[0]
        z = x[:n]
        if len(be):
            fa += [ae, -ae]
            fb += [ae @ z + 1e-9, -(ae @ z) + 1e-9]
        if mi:
            fa.append(ai)
            fb.append(bi + np.maximum(ai @ z - bi, 0) + 1e-9)
    return z, levels


def robot_daqp_hierarchical(ctrl, q):
    """DAQP hierarchical mode on ``ctrl``'s levels at q (bounds levels as simple bounds)."""
    vals = list(ctrl.evaluate_problem(q).values())
    n = ctrl.nzeta
    lo, hi = np.full(n, -1e30), np.full(n, 1e30)
    rows, bu, bl, sense, breaks = [], [], [], [np.zeros(n)], [n]
    for plan in ctrl._plans:
        s = plan.out_slot
        if plan.closed_form:
            lo, hi = np.maximum(lo, vals[s["lo"]].ravel()), np.minimum(hi, vals[s["hi"]].ravel())
            continue
        be, bi = vals[s["be"]].ravel(), vals[s["bi"]].ravel()
        rows += [vals[s["Ae"]], vals[s["Ai"]]]
        bu += [be, bi]
        bl += [be, np.full(len(bi), -1e30)]
        sense += [np.full(len(be), 5), np.zeros(len(bi))]
        breaks.append(breaks[-1] + len(be) + len(bi))
    x, _, flag, _ = daqp.solve(np.eye(n), np.zeros(n), np.vstack(rows),
                               np.r_[np.minimum(hi, 1e30), np.concatenate(bu)],
                               np.r_[np.maximum(lo, -1e30), np.concatenate(bl)],
                               np.concatenate(sense).astype(np.int32),
                               break_points=np.array(breaks, dtype=np.int32), eps_prox=0)
    assert flag in (1, 2), flag
    return x


def level_norms(levels, z):
    return np.array([np.linalg.norm(np.r_[ae @ z - be, np.maximum(ai @ z - bi, 0)])
                     for ae, be, ai, bi in levels])


def test_robot_safety_hierarchy_matches_daqp_and_quadprog():
    """The seed's FR safety hierarchy (limits > wall > self-collision > sinusoid) on the robot."""
    from control.hierarchies import seed_safety_hierarchy
    from control.kinematics import RobotModel

    model = RobotModel.load("farming_robot")
    ctrl = HqpController(model, seed_safety_hierarchy(model, wall_d_min=0.3))
    q = model.home_q()
    for k in range(60):
        ctrl.set_params(sinusoid__time=0.01 * k)
        res = ctrl.step(q)
        assert res.ok, res.status
        if k % 6 == 0:
            z_qp, levels = robot_quadprog_cascade(ctrl, q)
            ours = res.level_slack_norms[1:]  # level 0 (bounds) has no general rows
            np.testing.assert_allclose(ours, level_norms(levels, z_qp), atol=1e-6)
            np.testing.assert_allclose(ours, level_norms(levels, robot_daqp_hierarchical(ctrl, q)),
                                       atol=1e-6)
        q = model.integrate(q, res.zeta, 0.01)


def test_pose_task_converges_on_the_robot_with_decreasing_error():
    from control.kinematics import RobotModel
    from control.spatial import log_so3, matrix_to_quat, rot_y
    from control.tasks import JointPositionLimits, JointVelocityLimits, PoseTask

    model = RobotModel.load("farming_robot")
    frame = model.tcp_frame("left")
    hier = [Level([JointPositionLimits(), JointVelocityLimits()]),
            Level([PoseTask("left", frame)], damping=Damping())]
    ctrl = HqpController(model, hier)
    q = model.home_q()
    start = model.frame_pose(frame, q)
    p_d, r_d = start[:3, 3] + [0.08, -0.05, 0.05], start[:3, :3] @ rot_y(0.25)
    ctrl.set_params({"left.position": p_d, "left.quaternion": matrix_to_quat(r_d)})
    errors = []
    for _ in range(250):
        res = ctrl.step(q)
        assert res.ok, res.status
        q = model.integrate(q, res.zeta, 0.01)
        pose = model.frame_pose(frame, q)
        errors.append(np.linalg.norm(np.r_[p_d - pose[:3, 3], log_so3(r_d @ pose[:3, :3].T)]))
    errors = np.array(errors)
    assert np.all(np.diff(errors[errors > 1e-9]) < 0)
    assert errors[-1] < 1e-3
    assert np.linalg.norm(ctrl.step(q).zeta) < 0.1 * np.linalg.norm(errors[0])


def test_stacked_task_values_and_jacobians_match_finite_differences():
    """task_value_and_jacobian stacks several tasks in one call; dσ/dζ against central FD."""
    from control.hierarchies import seed_safety_hierarchy
    from control.kinematics import RobotModel

    model = RobotModel.load("farming_robot")
    ctrl = HqpController(model, seed_safety_hierarchy(model, wall_d_min=0.3))
    names = [t.name for lvl in ctrl.hierarchy.levels for t in lvl.tasks
             if t.output is not None and t.output.jacobian is not None and
             t.name in ("wall", "self_collision")]
    assert len(names) == 2, names
    rng = np.random.default_rng(5)
    q = model.home_q()
    idx = [model.q_index(n) for n in model.zeta_names if not n.startswith("base_")]
    q[idx] += rng.uniform(-0.2, 0.2, len(idx))
    value, jac = ctrl.task_value_and_jacobian(names, q)
    np.testing.assert_allclose(value, np.r_[ctrl.task_values(names[0], q),
                                            ctrl.task_values(names[1], q)], atol=1e-12)
    h = 1e-6
    for k in range(ctrl.nzeta):
        e = np.zeros(ctrl.nzeta)
        e[k] = 1.0
        plus = ctrl.task_value_and_jacobian(names, model.integrate(q, e, h))[0]
        minus = ctrl.task_value_and_jacobian(names, model.integrate(q, e, -h))[0]
        np.testing.assert_allclose(jac[:, k], (plus - minus) / (2 * h), atol=1e-6)
    with pytest.raises(ControlError, match="no task value"):
        ctrl.task_value_and_jacobian(["wall", "nope"], q)
