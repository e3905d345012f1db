"""``harvest-sim bench``: every timing figure of the project side by side, in one run, as ratios.

Times are wall-clock medians and 99th percentiles of single calls [µs]. Variants compared with each
other are timed round-robin in the same loop, the order rotating every call, so that machine drift
and cold caches hit all of them alike (the method of ``tools/bench_kinematics.py``). An entry has
``vs`` (the entry it is compared with) and ``ratio`` = median of ``vs`` / median of this entry
(above 1: this one is faster). Figures that are not times (real-time factor, parallel efficiency)
carry ``value`` and ``unit`` instead. An entry whose module is missing or which fails is reported
``skipped`` with the reason; the bench never stops on it.

Entries:

* ``hqp_step`` (one compiled CasADi call) vs ``hqp_step_per_level_calls`` (one conic call per level
  from Python) and vs ``daqp_hierarchical`` (DAQP's hierarchical mode, ``daqp.solve`` with break
  points, on the matrices of the same step; its time is the solve only), on the seed's FR safety
  hierarchy (§3.1.2.1: limits > wall > self-collision > sinusoid, the hierarchy of
  ``tools/bench_hqp.py``) along a run where q_d integrates the HQP output; ``hqp_step_native``
  (the same step with its problem function compiled to C) vs ``hqp_step``, and
  ``hqp_step_native_step`` (the whole step compiled, ``HqpController(native=True)``) vs both;
  plus ``hqp_growth``: the step's cost against the number of self-collision rows and of levels;
* ``kinematics_both_tools`` (``RobotModel.frame_jacobians`` for both TCPs, one call) vs
  ``pybullet_calculate_jacobian`` (two ``calculateJacobian`` calls for the same frames);
* ``detect_frame`` vs ``render_frame`` (the head camera of the default scenario, 640×480), and
  ``render_frame_field`` (the same view with ``world.appearance: field``) vs ``render_frame``;
* ``episode_realtime_factor`` of the default scenario without and with video, and
  ``hqp_step_harvest_native`` vs ``hqp_step_harvest_interpreted``: that episode's HQP step,
  compiled and interpreted, on states captured from the episode;
* ``sweep_2_workers`` vs ``sweep_1_worker`` on the same seeds, and their parallel efficiency;
* section ``render`` (harvest_sim/bench_render.py): the overview frame before/after
  harvest_sim.fast_render, and the README's first command with the inline video vs recorded
  and rendered on 1 and 2 workers.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import platform
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harvest_sim.report import package_versions, write_json

log = logging.getLogger(__name__)

BENCH_SCHEMA = "harvest-sim/bench/1"
#: The HQP benchmark's wall: horizontal plane through base_link, elbows, wrists and tools kept
#: this far above it [m] (the value of tools/bench_hqp.py; the seed's 0.5 m is infeasible here).
WALL_DMIN_M = 0.3
CONTROL_DT_S = 0.01  # control period of the HQP run [s] (100 Hz, the seed's rate)


@dataclass(frozen=True)
class BenchSettings:
    """Repetitions per figure (project's choices: the full run takes minutes, --quick seconds)."""

    hqp_steps: int
    growth_steps: int
    growth_rows: tuple[int | None, ...]  # None: every pair of the seed's set
    growth_extra_levels: tuple[int, ...]
    kinematics_calls: int
    frames: int
    episodes: bool  # run real episodes (RTF and the sweep on the real episode)
    sweep_seeds: int


FULL = BenchSettings(hqp_steps=500, growth_steps=200, growth_rows=(8, 16, 32, None),
                     growth_extra_levels=(1, 2, 4, 6), kinematics_calls=2000, frames=20,
                     episodes=True, sweep_seeds=2)
QUICK = BenchSettings(hqp_steps=30, growth_steps=10, growth_rows=(8, None),
                      growth_extra_levels=(1, 3), kinematics_calls=100, frames=3,
                      episodes=False, sweep_seeds=2)
#: Work of the stand-in episode of the --quick sweep figure: matrix products of this size...
_BUSY_SIZE = 160
#: ...this many times (about a second of one core; project's choice).
_BUSY_REPEATS = 400


# ------------------------------------------------------------------------------------------------
# entries
# ------------------------------------------------------------------------------------------------
def time_entry(name: str, times_s: Sequence[float], vs: str | None = None,
               vs_times_s: Sequence[float] | None = None, note: str | None = None) -> dict:
    """A measured time: median and p99 [µs] and, with ``vs``, ratio = median(vs) / median(this)."""
    t = np.asarray(times_s, dtype=float)
    med = float(np.median(t)) * 1e6
    entry: dict[str, Any] = {"name": name, "median_us": med,
                             "p99_us": float(np.percentile(t, 99)) * 1e6, "n": int(t.size),
                             "vs": vs, "ratio": None}
    if vs is not None and vs_times_s is not None:
        entry["ratio"] = float(np.median(vs_times_s)) * 1e6 / med if med > 0 else None
    if note:
        entry["note"] = note
    return entry


def value_entry(name: str, value: float | None, unit: str, note: str | None = None) -> dict:
    """A figure that is not a time (real-time factor, parallel efficiency)."""
    entry: dict[str, Any] = {"name": name, "value": value, "unit": unit, "vs": None,
                             "ratio": None}
    if note:
        entry["note"] = note
    return entry


def skipped_entry(name: str, reason: str, vs: str | None = None) -> dict:
    """An entry that could not run, with the reason."""
    return {"name": name, "vs": vs, "skipped": True, "reason": reason}


def round_robin(variants: dict[str, Callable[[int], Any]], n: int) -> dict[str, np.ndarray]:
    """Time every variant ``n`` times, rotating their order each round; seconds per call."""
    keys = list(variants)
    times = {k: np.empty(n) for k in keys}
    clock = time.perf_counter
    for i in range(n):
        for key in keys[i % len(keys):] + keys[: i % len(keys)]:
            fn = variants[key]
            t0 = clock()
            fn(i)
            times[key][i] = clock() - t0
    return times


def _section(names: Sequence[tuple[str, str | None]], fn: Callable[[], list[dict]]) -> list[dict]:
    """Run a section; if it cannot run, report each of its entries skipped with the reason."""
    try:
        return fn()
    except ImportError as exc:
        reason = f"module {exc.name or '?'} not available ({exc})"
    except Exception as exc:  # a bench entry that fails must not stop the others
        log.debug("bench section failed", exc_info=True)
        reason = f"failed: {type(exc).__name__}: {exc}"
    log.warning("bench: skipped %s: %s", ", ".join(n for n, _ in names), reason)
    return [skipped_entry(n, reason, vs) for n, vs in names]


# ------------------------------------------------------------------------------------------------
# HQP
# ------------------------------------------------------------------------------------------------
def safety_hierarchy(model: Any, pairs: Sequence | None = None, extra_levels: int = 1) -> list:
    """The seed's FR safety hierarchy (:func:`control.hierarchies.seed_safety_hierarchy`)."""
    from control.hierarchies import seed_safety_hierarchy

    return seed_safety_hierarchy(model, pairs, extra_levels, wall_d_min=WALL_DMIN_M)


def daqp_hierarchical_problem(ctrl: Any, q: np.ndarray) -> tuple[tuple, np.ndarray]:
    """DAQP's hierarchical form of the controller's levels at ``q`` (from ``evaluate_problem``).

    Closed-form bound levels become DAQP simple bounds (the first n constraints); every other level
    contributes its equality rows (sense 5) and inequality rows, one break point per level.
    Returns (positional arguments of ``daqp.solve``, break points).
    """
    vals = ctrl.evaluate_problem(q)
    n = ctrl.nzeta
    big = 1e30  # DAQP's "infinite" bound
    lo, hi = np.full(n, -big), np.full(n, big)
    rows, bu, bl, sense, breaks = [], [], [], [], []
    for k in range(len(ctrl.level_names)):
        if f"L{k}_lo" in vals:
            lo = np.maximum(lo, vals[f"L{k}_lo"].ravel())
            hi = np.minimum(hi, vals[f"L{k}_hi"].ravel())
            continue
        ae, be = vals[f"L{k}_Ae"].reshape(-1, n), vals[f"L{k}_be"].ravel()
        ai, bi = vals[f"L{k}_Ai"].reshape(-1, n), vals[f"L{k}_bi"].ravel()
        rows += [ae, ai]
        bu += [be, bi]
        bl += [be, np.full(bi.size, -big)]
        sense += [np.full(be.size, 5), np.zeros(bi.size)]
        breaks.append(sum(b.size for b in bu))
    a = np.vstack(rows)
    b_up = np.clip(np.r_[hi, np.concatenate(bu)], -big, big)
    b_lo = np.clip(np.r_[lo, np.concatenate(bl)], -big, big)
    sense_all = np.r_[np.zeros(n), np.concatenate(sense)].astype(np.int32)
    brk = np.r_[n, n + np.asarray(breaks)].astype(np.int32)
    return (np.eye(n), np.zeros(n), a, b_up, b_lo, sense_all), brk


def _hqp_run(model: Any, levels: list, steps: int, baselines: bool) -> dict[str, np.ndarray]:
    import daqp

    from control.hqp import HqpController

    ctrl = HqpController(model, levels, dt=CONTROL_DT_S)
    q = model.home_q()
    ctrl.step(q)  # warm-up (first call allocates)
    state = {"q": q, "dz_per_level": 0.0, "dz_daqp": 0.0, "flags": set()}

    def step(i: int) -> None:
        state["res"] = ctrl.step(state["q"])

    def per_level(i: int) -> None:
        state["res_pl"] = ctrl.step_per_level_calls(state["q"])

    def daqp_solve(i: int) -> None:
        x, _, flag, _ = daqp.solve(*state["daqp_args"], break_points=state["daqp_brk"],
                                   eps_prox=0)
        state["x_daqp"], state["flag"] = x, flag

    def daqp_full(i: int) -> None:
        args, brk = daqp_hierarchical_problem(ctrl, state["q"])
        daqp.solve(*args, break_points=brk, eps_prox=0)

    variants = {"hqp_step": step}
    if baselines:
        variants.update({"hqp_step_per_level_calls": per_level, "daqp_hierarchical": daqp_solve,
                         "daqp_hierarchical_incl_matrices": daqp_full})
    times = {k: np.empty(steps) for k in variants}
    keys, clock = list(variants), time.perf_counter
    for i in range(steps):
        ctrl.set_params({"sinusoid.time": CONTROL_DT_S * i})
        if baselines:  # the DAQP problem is built outside its timer (solve only)
            state["daqp_args"], state["daqp_brk"] = daqp_hierarchical_problem(ctrl, state["q"])
        for key in keys[i % len(keys):] + keys[: i % len(keys)]:  # rotating order, same q
            t0 = clock()
            variants[key](i)
            times[key][i] = clock() - t0
        if baselines:
            zeta = state["res"].zeta
            state["dz_per_level"] = max(state["dz_per_level"],
                                        float(np.abs(state["res_pl"].zeta - zeta).max()))
            state["dz_daqp"] = max(state["dz_daqp"], float(np.abs(state["x_daqp"] - zeta).max()))
            state["flags"].add(int(state["flag"]))
        state["q"] = model.integrate(state["q"], state["res"].zeta, CONTROL_DT_S)
    times["_info"] = state  # type: ignore[assignment]
    return times


def _hqp_native_run(model: Any, levels: list, steps: int) -> dict[str, Any]:
    """``hqp_step``, the same controller with its problem function compiled to C
    (``HqpController(native=True)`` with ``$HARVEST_SIM_NATIVE_STEP=0``) and with its whole step
    compiled (``native=True``; compiled once, then cached), stepped round-robin at the same q_d
    along one run; also the largest difference of their ζ and whether the compiled step's
    output equalled the interpreted one bit for bit at every step."""
    from control import native as native_mod
    from control.hqp import HqpController

    plain = HqpController(model, levels, dt=CONTROL_DT_S)
    saved = os.environ.get(native_mod.NATIVE_STEP_ENV)
    os.environ[native_mod.NATIVE_STEP_ENV] = "0"
    try:
        problem_only = HqpController(model, levels, dt=CONTROL_DT_S, native=True)
    finally:
        if saved is None:
            os.environ.pop(native_mod.NATIVE_STEP_ENV, None)
        else:
            os.environ[native_mod.NATIVE_STEP_ENV] = saved
    t0 = time.perf_counter()
    native = HqpController(model, levels, dt=CONTROL_DT_S, native=True)
    build_s = time.perf_counter() - t0
    ctrls = {"hqp_step": plain, "hqp_step_native": problem_only, "hqp_step_native_step": native}
    q = model.home_q()
    for ctrl in ctrls.values():
        ctrl.step(q)
    times = {k: np.empty(steps) for k in ctrls}
    keys, dz, identical, clock = list(ctrls), 0.0, True, time.perf_counter
    for i in range(steps):
        results = {}
        for key in keys[i % len(keys):] + keys[: i % len(keys)]:
            ctrl = ctrls[key]
            ctrl.set_params({"sinusoid.time": CONTROL_DT_S * i})
            t0 = clock()
            results[key] = ctrl.step(q)
            times[key][i] = clock() - t0
        for key in ("hqp_step_native", "hqp_step_native_step"):
            dz = max(dz, float(np.abs(results[key].zeta - results["hqp_step"].zeta).max()))
        identical = identical and bool(np.array_equal(problem_only._out_buf, native._out_buf))
        q = model.integrate(q, results["hqp_step"].zeta, CONTROL_DT_S)
    return {**times, "dz": dz, "identical": identical, "native_step": native.native_step,
            "declined": native.native_step_declined, "build_s": build_s}


def bench_hqp(settings: BenchSettings) -> tuple[list[dict], dict]:
    """hqp_step vs the per-level path and DAQP, and the growth table."""
    from control.kinematics import RobotModel

    model = RobotModel.load("farming_robot")
    levels = safety_hierarchy(model)
    n_pairs = len(levels[2].tasks[0].pairs)
    times = _hqp_run(model, levels, settings.hqp_steps, baselines=True)
    info = times.pop("_info")
    desc = (f"farming_robot, nzeta={model.nzeta}, 4 levels, {n_pairs} self-collision rows, "
            f"{settings.hqp_steps} steps")
    entries = [
        time_entry("hqp_step_per_level_calls", times["hqp_step_per_level_calls"],
                   note=f"{desc}; max |zeta - zeta_hqp_step| = {info['dz_per_level']:.1e}"),
        time_entry("daqp_hierarchical", times["daqp_hierarchical"],
                   note=f"daqp.solve with break points, solve only (matrices prepared outside "
                        f"the timer); exit flags {sorted(info['flags'])}; max |x - "
                        f"zeta_hqp_step| = {info['dz_daqp']:.1e} (DAQP's own regularization)"),
        time_entry("daqp_hierarchical_incl_matrices", times["daqp_hierarchical_incl_matrices"],
                   note="the same, plus evaluating the level matrices at q "
                        "(HqpController.evaluate_problem) and stacking them"),
        time_entry("hqp_step", times["hqp_step"], "hqp_step_per_level_calls",
                   times["hqp_step_per_level_calls"], note=desc),
        time_entry("hqp_step", times["hqp_step"], "daqp_hierarchical",
                   times["daqp_hierarchical"], note=desc + "; DAQP timed on the solve only"),
        time_entry("hqp_step", times["hqp_step"], "daqp_hierarchical_incl_matrices",
                   times["daqp_hierarchical_incl_matrices"], note=desc),
    ]
    native = _hqp_native_run(model, levels, settings.hqp_steps)
    entries += [
        time_entry("hqp_step", native["hqp_step"], note=f"{desc}; stepped round-robin with "
                   "hqp_step_native and hqp_step_native_step"),
        time_entry("hqp_step_native", native["hqp_step_native"], "hqp_step", native["hqp_step"],
                   note=f"{desc}; the problem function compiled to C (HqpController(native="
                        f"True) with HARVEST_SIM_NATIVE_STEP=0, control.native); max |zeta - "
                        f"zeta_hqp_step| = {native['dz']:.1e}"),
    ]
    step_note = (f"{desc}; the whole step compiled to C with the casadi wheel's DAQP "
                 f"(HqpController(native=True)): output bit-identical to hqp_step_native at "
                 f"every step: {native['identical']}; steps re-taken interpreted: "
                 f"{native['declined']}; controller build incl. compile or cache load "
                 f"{native['build_s']:.1f} s")
    entries.append(time_entry("hqp_step_native", native["hqp_step_native"],
                              note=f"{desc}; stepped round-robin with hqp_step_native_step"))
    if native["native_step"]:
        entries += [
            time_entry("hqp_step_native_step", native["hqp_step_native_step"], "hqp_step_native",
                       native["hqp_step_native"], note=step_note),
            time_entry("hqp_step_native_step", native["hqp_step_native_step"], "hqp_step",
                       native["hqp_step"], note=step_note),
        ]
    else:
        reason = ("the step stayed interpreted (no C compiler, no DAQP in the casadi wheel, or "
                  "HARVEST_SIM_NATIVE_STEP=0)")
        entries += [skipped_entry("hqp_step_native_step", reason, vs=vs)
                    for vs in ("hqp_step_native", "hqp_step")]
    growth: dict[str, list] = {"self_collision_rows": [], "levels": []}
    all_pairs = list(levels[2].tasks[0].pairs)
    for rows in settings.growth_rows:
        pairs = all_pairs if rows is None else all_pairs[:rows]
        t = _hqp_run(model, safety_hierarchy(model, pairs), settings.growth_steps, False)
        growth["self_collision_rows"].append({"rows": len(pairs), **_stats(t["hqp_step"])})
    for extra in settings.growth_extra_levels:
        t = _hqp_run(model, safety_hierarchy(model, extra_levels=extra), settings.growth_steps,
                     False)
        growth["levels"].append({"levels": 3 + extra, **_stats(t["hqp_step"])})
    return entries, growth


def _stats(t: np.ndarray) -> dict[str, float]:
    return {"median_us": float(np.median(t)) * 1e6, "p99_us": float(np.percentile(t, 99)) * 1e6}


# ------------------------------------------------------------------------------------------------
# kinematics, perception
# ------------------------------------------------------------------------------------------------
def bench_kinematics(settings: BenchSettings, seed: int = 0) -> list[dict]:
    """RobotModel.frame_jacobians for both TCPs vs two PyBullet calculateJacobian calls."""
    import pybullet
    from pybullet_utils import bullet_client

    from control.kinematics import RobotModel

    model = RobotModel.load("farming_robot")
    frames = [model.tcp_frame("left"), model.tcp_frame("right")]
    rng = np.random.default_rng(seed)
    lo, hi = model.q_lower.copy(), model.q_upper.copy()
    unbounded = ~np.isfinite(lo) | ~np.isfinite(hi)
    lo[unbounded], hi[unbounded] = -np.pi, np.pi
    qs = rng.uniform(lo, hi, size=(settings.kinematics_calls, model.nq))
    bc = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
    try:
        body = bc.loadURDF(str(model.urdf_path), useFixedBase=True)
        infos = [bc.getJointInfo(body, i) for i in range(bc.getNumJoints(body))]
        link_index = {info[12].decode(): i for i, info in enumerate(infos)}
        cols = [model.q_index(info[1].decode()) for info in infos
                if info[2] != pybullet.JOINT_FIXED]
        zeros = [0.0] * len(cols)
        model.frame_jacobians(frames, qs[0])  # warm-up: compiles and caches the Function

        def ours(i: int) -> Any:
            return model.frame_jacobians(frames, qs[i])

        def pyb(i: int) -> Any:
            q_pb = [float(qs[i][c]) for c in cols]
            return [bc.calculateJacobian(body, link_index[f], [0.0, 0.0, 0.0], q_pb, zeros, zeros)
                    for f in frames]

        times = round_robin({"ours": ours, "pybullet": pyb}, settings.kinematics_calls)
    finally:
        bc.disconnect()
    note = (f"frames {frames}; {settings.kinematics_calls} random configurations; PyBullet's "
            f"are link-origin Jacobians w.r.t. q_dot (ours: 6 x nzeta, through S(q))")
    return [time_entry("pybullet_calculate_jacobian", times["pybullet"], note=note),
            time_entry("kinematics_both_tools", times["ours"], "pybullet_calculate_jacobian",
                       times["pybullet"], note=note)]


def _detector(scenario: Any) -> Any:
    from perception.config import VARIETIES, DetectorConfig
    from perception.detector import GrapeDetector

    to_cfg = getattr(scenario.perception, "to_detector_config", None)
    if callable(to_cfg):
        return GrapeDetector(to_cfg())
    names = list(VARIETIES)  # every built-in variety, as the episode does
    return GrapeDetector(DetectorConfig(variety=VARIETIES[names[0]],
                                        extra_varieties=tuple(VARIETIES[n] for n in names[1:])))


def bench_perception(settings: BenchSettings, seed: int = 0) -> list[dict]:
    """One head-camera render (640×480) vs one detection on such a frame, and the render of the
    same view with the ``field`` appearance (its own client, the same bunches) vs the clean one."""
    import pybullet as p

    from harvest_sim.commands.perceive import with_appearance
    from harvest_sim.scenario import DEFAULT_SCENARIO, load_scenario
    from harvest_sim.world import World

    scenario = load_scenario(DEFAULT_SCENARIO)
    field = with_appearance(scenario, "field")
    client = p.connect(p.DIRECT)
    client_field = p.connect(p.DIRECT)
    try:
        world = World.build(client, scenario.world, scenario.camera, seed=seed,
                            robot=scenario.robot)
        world_field = World.build(client_field, field.world, field.camera, seed=seed,
                                  robot=field.robot)
        detector = _detector(scenario)
        target = world.scan_targets()[len(world.scan_targets()) // 2]
        world.camera.look_at(target)
        world_field.camera.look_at(target)
        state = {"frame": world.camera.render()}
        world_field.camera.render()  # warm-up
        detector.detect(state["frame"].to_rgbd())  # warm-up
        counts = []

        def render(i: int) -> None:
            state["frame"] = world.camera.render()

        def render_field(i: int) -> None:
            world_field.camera.render()

        def detect(i: int) -> None:
            counts.append(len(detector.detect(state["frame"].to_rgbd(stamp=float(i)))))

        times = round_robin({"render": render, "detect": detect, "field": render_field},
                            settings.frames)
        renderer = getattr(state["frame"], "renderer", scenario.camera.renderer)
    finally:
        p.disconnect(client_field)
        p.disconnect(client)
    size = f"{scenario.camera.width}x{scenario.camera.height}"
    note = (f"{DEFAULT_SCENARIO} seed {seed}, {size}, renderer {renderer}, "
            f"{settings.frames} frames, {int(np.median(counts)) if counts else 0} detections")
    return [time_entry("render_frame", times["render"], note=note),
            time_entry("detect_frame", times["detect"], "render_frame", times["render"],
                       note=note),
            time_entry("render_frame_field", times["field"], "render_frame", times["render"],
                       note=note + "; world.appearance field (textures, backdrop, shadows, "
                                   "extra leaves)")]


# ------------------------------------------------------------------------------------------------
# episodes and sweeps
# ------------------------------------------------------------------------------------------------
def bench_episodes(settings: BenchSettings, workdir: Path, seed: int = 0) -> list[dict]:
    """Real-time factor (simulated / wall time) of the default scenario, without and with video."""
    names = ("episode_realtime_factor", "episode_realtime_factor_video")
    if not settings.episodes:
        return [skipped_entry(n, "--quick: a harvesting episode takes about a minute")
                for n in names] + [skipped_entry("hqp_step_harvest_native", "--quick: the states "
                                                 "come from a harvesting episode",
                                                 vs="hqp_step_harvest_interpreted")]
    from harvest_sim.api import run_episode
    from harvest_sim.scenario import DEFAULT_SCENARIO

    out = []
    for name, video in zip(names, (False, True)):
        capture = _HqpStates() if not video else contextlib.nullcontext()
        with capture:
            _, report = run_episode(DEFAULT_SCENARIO, seed, workdir / name, video=video)
        summ = report.get("summary") or {}
        rtf = summ.get("real_time_factor")
        render_s = (report.get("video_render") or {}).get("wall_time_s")
        if rtf is not None and render_s is not None:  # the video is rendered after the episode
            rtf = summ["sim_time_s"] / (summ["wall_time_s"] + render_s)
        if rtf is None:
            out.append(skipped_entry(name, f"episode ended with {report.get('outcome')}: "
                                           f"{report.get('error')}"))
            continue
        out.append(value_entry(name, float(rtf), "x real time",
                               note=f"{DEFAULT_SCENARIO} seed {seed}, {'with' if video else 'no'} "
                                    f"video; simulated {summ.get('sim_time_s'):.1f} s in "
                                    f"{summ.get('wall_time_s'):.1f} s wall"
                                    + (f" + {render_s:.1f} s rendering on 2 workers"
                                       if render_s is not None else "")))
        if not video:
            out += stage_entries(report)
            out += capture.entries(f"{DEFAULT_SCENARIO} seed {seed}")
    return out


class _HqpStates:
    """While active, keeps every ``EVERY``-th (q_d, parameters) of the HQP controllers whose step
    is compiled (:attr:`control.hqp.HqpController.native_step`); :meth:`entries` then times the
    episode's controller on them, its compiled step against the same graph interpreted."""

    EVERY = 5  # project's choice: ~1,500 states of a harvesting episode

    def __init__(self) -> None:
        self.states: list[tuple[np.ndarray, np.ndarray]] = []
        self.ctrl: Any = None

    def __enter__(self) -> _HqpStates:
        from control.hqp import HqpController

        self._cls, self._orig, count = HqpController, HqpController._step, [0]
        states = self

        def step(ctrl, q_d, params=None, **kwargs):
            result = states._orig(ctrl, q_d, params, **kwargs)
            count[0] += 1
            if ctrl.native_step and count[0] % states.EVERY == 0:
                if ctrl is not states.ctrl:
                    states.ctrl, states.states = ctrl, []
                states.states.append((np.array(q_d, float), ctrl.param_vector))
            return result

        HqpController._step = step
        return self

    def __exit__(self, *exc) -> None:
        self._cls._step = self._orig

    def entries(self, what: str) -> list[dict]:
        names = ("hqp_step_harvest_interpreted", "hqp_step_harvest_native")
        ctrl = self.ctrl
        if ctrl is None or not self.states:
            return [skipped_entry(names[1], "the episode's HQP step was not compiled (no C "
                                  "compiler, or HARVEST_SIM_NATIVE_STEP=0)", vs=names[0])]
        runs = {}
        for key, fun in zip(names, (ctrl._step_interpreted, ctrl._step_fun)):
            out = np.zeros(ctrl._n_out)
            buf, evaluate = ctrl._bind(fun, out)
            runs[key] = (buf, evaluate, out, np.empty(len(self.states)))
        differ, declined, clock = 0, 0, time.perf_counter
        n, nl = ctrl.nzeta, len(ctrl.level_names)
        for i, (q, p) in enumerate(self.states):
            ctrl._q_buf[:] = q
            ctrl._p[:] = p
            for key in (names if i % 2 == 0 else names[::-1]):
                _, evaluate, out, times = runs[key]
                out[:] = np.nan
                t0 = clock()
                evaluate()
                times[i] = clock() - t0
            buf, _, out, _ = runs[names[1]]
            # the states whose compiled answer the controller does not use (it re-takes them
            # interpreted: HqpController._native_step_declined)
            if buf.ret() != 0 or not bool((out[n + nl: n + 2 * nl] > 0.5).all()):
                declined += 1
            elif not np.array_equal(runs[names[0]][2], out, equal_nan=True):
                differ += 1
        note = (f"the controller of {what} on {len(self.states)} of its states (every "
                f"{self.EVERY}th step), the compiled call alone; states whose output differs "
                f"from the interpreted one's: {differ}; states the controller re-takes "
                f"interpreted (a level failed, or the C code stopped): {declined}")
        return [time_entry(names[0], runs[names[0]][3], note=note),
                time_entry(names[1], runs[names[1]][3], names[0], runs[names[0]][3], note=note)]


def stage_entries(report: dict) -> list[dict]:
    """The share of an episode's wall time per stage of the tick (report.json
    ``controller.tick_wall_ms``), largest first: where a faster episode has to cut."""
    parts = (report.get("controller") or {}).get("tick_wall_ms") or {}
    total = sum(parts.values())
    if total <= 0.0:
        return []
    return [value_entry(f"episode_stage_{name}", 100.0 * ms / total, "% of wall time",
                        note=f"{ms:.3f} ms per tick of {total:.3f}")
            for name, ms in sorted(parts.items(), key=lambda kv: -kv[1])]


def busy_episode(scenario: str, seed: int, out_dir: Path) -> dict:
    """A stand-in episode of fixed CPU work (for the --quick sweep figure); a minimal report."""
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((_BUSY_SIZE, _BUSY_SIZE)) / math.sqrt(_BUSY_SIZE)
    x = np.eye(_BUSY_SIZE)
    for _ in range(_BUSY_REPEATS):
        x = np.tanh(a @ x)
    return {"schema": "harvest-sim/report/1", "kind": "bench", "scenario_name": scenario,
            "seed": seed, "outcome": "success", "error": None, "bunches": [],
            "checksum": float(x.sum())}


def bench_sweep(settings: BenchSettings, workdir: Path) -> list[dict]:
    """The same seeds on 1 and on 2 local workers: speed-up and parallel efficiency."""
    from harvest_sim.scenario import DEFAULT_SCENARIO
    from harvest_sim.sweep import run_sweep

    seeds = list(range(settings.sweep_seeds))
    episode = None if settings.episodes else busy_episode
    what = (f"{DEFAULT_SCENARIO} (real episodes)" if settings.episodes
            else "stand-in episode of fixed CPU work (--quick)")
    walls = {}
    for workers in (1, 2):
        res = run_sweep(DEFAULT_SCENARIO, seeds, workdir / f"sweep-{workers}", workers=workers,
                        episode=episode, progress=False, plots=False)
        errors = res.summary["episodes"]["outcomes"].get("error", 0)
        if errors:
            first = next(r for r in res.records.values() if r.get("outcome") == "error")
            raise RuntimeError(f"{errors} episode(s) failed: {first.get('error')}")
        walls[workers] = res.summary["wall_time_s"] / len(seeds)
    speedup = walls[1] / walls[2]
    note = (f"{what}, seeds {seeds[0]}..{seeds[-1]}, a fresh spawned process per episode; one "
            f"measurement per sweep: median = p99 = wall time / episodes")
    return [
        time_entry("sweep_1_worker", [walls[1]], note=note),
        time_entry("sweep_2_workers", [walls[2]], "sweep_1_worker", [walls[1]], note=note),
        value_entry("sweep_parallel_efficiency", speedup / 2.0, "fraction (1 = ideal)",
                    note=f"speed-up on 2 workers / 2 ({what}; {os.cpu_count()} CPUs)"),
    ]


# ------------------------------------------------------------------------------------------------
# the whole bench
# ------------------------------------------------------------------------------------------------
SECTIONS = ("hqp", "kinematics", "perception", "episode", "sweep", "render")


def run_bench(quick: bool = False, out: Path | None = None,
              sections: Sequence[str] = SECTIONS) -> dict:
    """Run the chosen sections; write ``out`` (JSON, schema harvest-sim/bench/1) if given."""
    bad = [s for s in sections if s not in SECTIONS]
    if bad:
        from harvest_sim.exceptions import ScenarioError

        raise ScenarioError(f"bench sections {', '.join(bad)}: allowed: {', '.join(SECTIONS)}")
    settings = QUICK if quick else FULL
    t0 = time.perf_counter()
    results: list[dict] = []
    growth: dict = {}
    with tempfile.TemporaryDirectory(prefix="harvest-bench-") as tmp:
        workdir = Path(tmp)
        if "hqp" in sections:
            def hqp() -> list[dict]:
                entries, table = bench_hqp(settings)
                growth.update(table)
                return entries

            results += _section([("hqp_step_per_level_calls", None), ("daqp_hierarchical", None),
                                 ("daqp_hierarchical_incl_matrices", None),
                                 ("hqp_step", "hqp_step_per_level_calls"),
                                 ("hqp_step", "daqp_hierarchical"),
                                 ("hqp_step", "daqp_hierarchical_incl_matrices"),
                                 ("hqp_step", None), ("hqp_step_native", "hqp_step"),
                                 ("hqp_step_native", None),
                                 ("hqp_step_native_step", "hqp_step_native"),
                                 ("hqp_step_native_step", "hqp_step")], hqp)
        if "kinematics" in sections:
            results += _section([("pybullet_calculate_jacobian", None),
                                 ("kinematics_both_tools", "pybullet_calculate_jacobian")],
                                lambda: bench_kinematics(settings))
        if "perception" in sections:
            results += _section([("render_frame", None), ("detect_frame", "render_frame"),
                                 ("render_frame_field", "render_frame")],
                                lambda: bench_perception(settings))
        if "episode" in sections:
            results += _section([("episode_realtime_factor", None),
                                 ("episode_realtime_factor_video", None),
                                 ("hqp_step_harvest_native", "hqp_step_harvest_interpreted")],
                                lambda: bench_episodes(settings, workdir))
        if "sweep" in sections:
            results += _section([("sweep_1_worker", None), ("sweep_2_workers", "sweep_1_worker"),
                                 ("sweep_parallel_efficiency", None)],
                                lambda: bench_sweep(settings, workdir))
        if "render" in sections:
            from harvest_sim import bench_render

            results += _section(bench_render.FRAME_NAMES,
                                lambda: bench_render.bench_frames(settings.frames))
            results += (_section(bench_render.VIDEO_NAMES,
                                 lambda: bench_render.bench_video(workdir))
                        if settings.episodes else
                        [skipped_entry(n, "--quick: the README's first command takes minutes", vs)
                         for n, vs in bench_render.VIDEO_NAMES])
    payload = {
        "schema": BENCH_SCHEMA,
        "quick": bool(quick),
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "processor": platform.processor() or None},
        "versions": package_versions(),
        "results": results,
        "hqp_growth": growth or None,
        "wall_time_s": time.perf_counter() - t0,
    }
    if out is not None:
        write_json(Path(out), payload)
    return payload


def format_table(payload: dict) -> str:
    """The results as a plain-text table, then the HQP growth table."""
    lines = [f"{'entry':<32} {'vs':<32} {'median':>11} {'p99':>11} {'ratio':>8}"]
    for e in payload["results"]:
        vs = e.get("vs") or ""
        if e.get("skipped"):
            lines.append(f"{e['name']:<32} {vs:<32} skipped: {e['reason']}")
        elif "value" in e:
            value = "n/a" if e["value"] is None else f"{e['value']:.3g}"
            lines.append(f"{e['name']:<32} {vs:<32} {value:>11} {e['unit']}")
        else:
            ratio = "" if e.get("ratio") is None else f"{e['ratio']:.2f}x"
            lines.append(f"{e['name']:<32} {vs:<32} {_us(e['median_us']):>11} "
                         f"{_us(e['p99_us']):>11} {ratio:>8}")
    growth = payload.get("hqp_growth") or {}
    if growth.get("self_collision_rows") or growth.get("levels"):
        lines.append("HQP step cost growth (hqp_step alone, median / p99):")
        for row in growth.get("self_collision_rows", []):
            lines.append(f"  {row['rows']:4d} self-collision rows: {_us(row['median_us']):>10} "
                         f"/ {_us(row['p99_us'])}")
        for row in growth.get("levels", []):
            lines.append(f"  {row['levels']:4d} levels:              {_us(row['median_us']):>10} "
                         f"/ {_us(row['p99_us'])}")
    return "\n".join(lines)


def _us(value: float) -> str:
    if value >= 1e6:
        return f"{value / 1e6:.3g} s"
    if value >= 1e3:
        return f"{value / 1e3:.3g} ms"
    return f"{value:.3g} us"
