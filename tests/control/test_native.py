"""Native compilation of CasADi Functions: same results bit for bit, cached, clean fallback."""

from __future__ import annotations

import logging
import shutil
import subprocess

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
    q = model.home_q()
    for k in range(30):
        for ctrl in (plain, fast):
            ctrl.set_params(sinusoid__time=0.01 * k)
        a, b = plain.step(q), fast.step(q)
        assert a.ok and b.ok
        np.testing.assert_array_equal(a.zeta, b.zeta)
        for va, vb in zip(plain.task_value_and_jacobian(("wall", "self_collision"), q),
                          fast.task_value_and_jacobian(("wall", "self_collision"), q)):
            np.testing.assert_array_equal(va, vb)
        q = model.integrate(q, a.zeta, 0.01)
    assert len(list(tmp_path.rglob("*.so"))) == 2
