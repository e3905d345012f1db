"""Native compilation of CasADi Functions: same results bit for bit, cached, clean fallback."""

from __future__ import annotations

import logging
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from control import native
from control.hierarchies import seed_safety_hierarchy
from control.hqp import HqpController
from control.kinematics import RobotModel

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")


def _small_function() -> ca.Function:
    x = ca.SX.sym("x", 3)
    p = ca.SX.sym("p", 2)
    out = ca.vertcat(ca.sin(x[0]) * ca.exp(p[0]), ca.atan2(x[1], x[2]) + p[1] ** 3,
                     ca.sqrt(ca.sumsqr(x)) / (1 + p[0] ** 2))
    return ca.Function("small", [x, p], [out, ca.jacobian(out, x)])


@needs_cc
def test_compiled_function_agrees_bit_for_bit_and_is_cached(tmp_path, monkeypatch):
    fun = _small_function()
    compiled = native.compile_function(fun, tmp_path)
    assert compiled.name() != fun.name() and compiled.name().startswith("small_")
    rng = np.random.default_rng(3)
    for _ in range(20):
        x, p = rng.normal(size=3), rng.normal(size=2)
        for a, b in zip(fun(x, p), compiled(x, p)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert len(list(tmp_path.glob("*.so"))) == 1

    # a second build of the same Function loads the cached library: no compiler run
    def no_compiler(*args, **kwargs):
        raise AssertionError("the cached library should have been used")

    monkeypatch.setattr(subprocess, "run", no_compiler)
    again = native.compile_function(_small_function(), tmp_path)
    assert again.name() == compiled.name()
    np.testing.assert_array_equal(np.asarray(again(x, p)[0]), np.asarray(fun(x, p)[0]))


def test_without_a_compiler_the_function_stays_interpreted(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("CC", "no-such-compiler-harvest-sim")
    fun = _small_function()
    with caplog.at_level(logging.WARNING, logger="control.native"):
        out = native.compile_function(fun, tmp_path)
    assert out is fun
    assert "no C compiler" in caplog.text
    assert not list(tmp_path.iterdir())


@needs_cc
def test_a_failing_compile_falls_back_with_the_compiler_message(tmp_path, monkeypatch, caplog):
    monkeypatch.setattr(native, "COMPILE_FLAGS", ("-fno-such-flag-harvest-sim",))
    fun = _small_function()
    with caplog.at_level(logging.WARNING, logger="control.native"):
        out = native.compile_function(fun, tmp_path)
    assert out is fun
    assert "compiling small failed" in caplog.text and "no-such-flag" in caplog.text
    assert not list(tmp_path.glob("*.so"))


def test_cache_directory_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv(native.CACHE_ENV, str(tmp_path))
    assert native.cache_dir() == tmp_path / f"casadi-{ca.__version__}"


@needs_cc
def test_native_hqp_steps_and_task_jacobians_equal_the_interpreted_ones(tmp_path, monkeypatch):
    """The robot's safety hierarchy: the compiled controller gives the same ζ and safety
    distances, bit for bit, along a trajectory."""
    monkeypatch.setenv(native.CACHE_ENV, str(tmp_path))
    model = RobotModel.load("farming_robot")
    plain = HqpController(model, seed_safety_hierarchy(model, wall_d_min=0.3))
    fast = HqpController(model, seed_safety_hierarchy(model, wall_d_min=0.3), native=True)
    assert fast._problem.name() != plain._problem.name()
    assert fast.native_step and not plain.native_step
    q = model.home_q()
    for k in range(30):
        for ctrl in (plain, fast):
            ctrl.set_params(sinusoid__time=0.01 * k)
        a, b = plain.step(q), fast.step(q)
        assert a.ok and b.ok
        np.testing.assert_array_equal(a.zeta, b.zeta)
        # the whole packed output of the step: ζ, slack norms, level flags, violations, active rows
        np.testing.assert_array_equal(plain._out_buf, fast._out_buf)
        for va, vb in zip(plain.task_value_and_jacobian(("wall", "self_collision"), q),
                          fast.task_value_and_jacobian(("wall", "self_collision"), q)):
            np.testing.assert_array_equal(va, vb)
        q = model.integrate(q, a.zeta, 0.01)
    assert fast.native_step_declined == 0
    # the problem, the step (linked against the problem's library) and the task Jacobians
    assert len(list(tmp_path.rglob("*.so"))) == 3


@pytest.fixture(scope="module")
def shared_cache(tmp_path_factory):
    """One cache for the tests below (the problem function compiles once, ~5-10 s)."""
    return tmp_path_factory.mktemp("native_cache")


def _random_inputs(model, rng, n):
    """States round the home posture and random sinusoid times: (q, time) pairs."""
    lo, hi = model.q_lower, model.q_upper
    home = model.home_q()
    for _ in range(n):
        q = home + rng.normal(scale=0.3, size=home.shape)
        yield np.clip(q, np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi,
                                                                            np.pi)), rng.uniform(0, 5)


@needs_cc
def test_compiled_step_equals_the_interpreted_one_on_random_states(shared_cache, monkeypatch):
    """Random joint states (some near limits, some with active safety rows): the compiled step's
    whole output equals the interpreted graph's bit for bit, and a step the C code declines (a
    NaN target: the plugin raises where the C code would go on) is the interpreted one."""
    monkeypatch.setenv(native.CACHE_ENV, str(shared_cache))
    model = RobotModel.load("farming_robot")
    plain = HqpController(model, seed_safety_hierarchy(model, wall_d_min=0.3), fallback_solver=None)
    fast = HqpController(model, seed_safety_hierarchy(model, wall_d_min=0.3), native=True,
                         fallback_solver=None)
    assert fast.native_step
    rng = np.random.default_rng(18)
    failed = 0
    for q, t in _random_inputs(model, rng, 200):
        a = plain.step(q, sinusoid__time=t)
        b = fast.step(q, sinusoid__time=t)
        np.testing.assert_array_equal(plain._out_buf, fast._out_buf)
        assert (a.status, a.ok) == (b.status, b.ok)
        failed += not a.ok
    assert fast.native_step_declined == failed
    q = model.home_q()
    a = plain.step(q, sinusoid__time=float("nan"))
    b = fast.step(q, sinusoid__time=float("nan"))
    assert not a.ok and not b.ok and a.status == b.status
    np.testing.assert_array_equal(a.zeta, b.zeta)
    assert fast.native_step_declined == failed + 1


@needs_cc
def test_the_compiled_step_can_be_switched_off(shared_cache, monkeypatch):
    monkeypatch.setenv(native.CACHE_ENV, str(shared_cache))
    monkeypatch.setenv(native.NATIVE_STEP_ENV, "0")
    model = RobotModel.load("farming_robot")
    ctrl = HqpController(model, seed_safety_hierarchy(model, wall_d_min=0.3), native=True)
    assert not ctrl.native_step
    assert ctrl._problem.name().startswith("hqp_problem_")  # the problem is still compiled
    assert ctrl.step(model.home_q()).ok


@needs_cc
def test_without_the_wheels_daqp_library_the_step_stays_interpreted(shared_cache, monkeypatch,
                                                                     caplog, tmp_path):
    monkeypatch.setenv(native.CACHE_ENV, str(shared_cache))
    monkeypatch.setattr(ca, "__file__", str(tmp_path / "casadi" / "__init__.py"))
    model = RobotModel.load("farming_robot")
    with caplog.at_level(logging.WARNING, logger="control.native"):
        ctrl = HqpController(model, seed_safety_hierarchy(model, wall_d_min=0.3), native=True)
    assert not ctrl.native_step
    assert "no DAQP library" in caplog.text
    assert ctrl.step(model.home_q()).ok


def test_a_step_with_a_callback_is_not_compiled(monkeypatch):
    """A graph CasADi cannot generate C for (the damping's Python callback) stays interpreted,
    without a compiler run."""
    from control import hqp
    from control.hqp import Damping

    calls = []

    def fake_compile(fun, *args, **kwargs):  # the problem "compiled": a distinct Function
        calls.append(kwargs.get("daqp", False))
        sym = [ca.MX.sym(fun.name_in(i), fun.sparsity_in(i)) for i in range(fun.n_in())]
        return ca.Function(f"{fun.name()}_fake", sym, fun.call(sym))

    monkeypatch.setattr(hqp, "compile_function", fake_compile)
    model = RobotModel.load("farming_robot")
    levels = seed_safety_hierarchy(model, wall_d_min=0.3)
    ctrl = HqpController(model, levels, native=True, damping={levels[-1].name: Damping()})
    assert calls == [False]  # the problem only
    assert not ctrl.native_step and ctrl.step(model.home_q()).ok


@needs_cc
def test_a_function_calling_a_compiled_one_links_against_its_library(tmp_path, monkeypatch,
                                                                      caplog):
    """An MX graph calling a compiled Function (the HQP step calls the problem function) is
    compiled against that Function's library, recorded by absolute path (a relative cache
    directory still loads from elsewhere); a callee that is not compiled keeps the graph
    interpreted, with a warning."""
    monkeypatch.chdir(tmp_path)
    inner = native.compile_function(_small_function(), Path("cache"))  # relative on purpose
    x, p = ca.MX.sym("x", 3), ca.MX.sym("p", 2)
    value, jac = inner(x, p)
    outer = ca.Function("outer", [x, p], [2.0 * value, ca.mtimes(jac.T, value)])
    compiled = native.compile_function(outer, Path("cache"), link=(inner,))
    assert compiled is not outer
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    library = native._LIBRARIES[compiled.name()]
    assert library.is_absolute()
    loaded = ca.external(compiled.name(), str(library))
    rng = np.random.default_rng(5)
    for _ in range(10):
        xv, pv = rng.normal(size=3), rng.normal(size=2)
        for a, b in zip(outer(xv, pv), loaded(xv, pv)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    plain = _small_function()
    value, _ = plain(x, p)
    with caplog.at_level(logging.WARNING, logger="control.native"):
        out = native.compile_function(ca.Function("outer2", [x, p], [value]), Path("cache"),
                                      link=(plain,))
    assert out.name() == "outer2" and "not compiled" in caplog.text
