"""Benchmark the compiled HQP step on the seed's FR safety hierarchy (seed §3.1.2.1).

Hierarchy: [joint position + velocity limits] > [horizontal base-fixed wall for elbows, wrists,
tools] > [self-collision pairs of seed_self_collision_pairs] > [sinusoidal joint velocity].
Compares, on the same matrices along one simulated run (q_d integrated from the HQP output):
``HqpController.step`` (one compiled call), ``step_per_level_calls`` (one conic call per level
from Python) and DAQP's hierarchical mode (``daqp.solve`` with break points, fed the per-level
matrices that the compiled problem function returns; its time excludes building them).
Then the same step with the problem function compiled to native code
(``HqpController(native=True)``, :mod:`control.native`; compiled once, then cached), and the
growth of the step cost with the number of self-collision rows and of levels.

Usage: PYTHONPATH=. python tools/bench_hqp.py [--steps N] [--robot NAME]
"""

from __future__ import annotations

import argparse
import time

import daqp
import numpy as np

from control.hierarchies import seed_safety_hierarchy
from control.hqp import HqpController
from control.kinematics import RobotModel

WALL_DMIN = 0.3  # m below the home points (the seed's 0.5 m is infeasible for this geometry)


def hierarchy(model, pairs=None, n_posture_levels=1):
    return seed_safety_hierarchy(model, pairs, n_posture_levels, wall_d_min=WALL_DMIN)


def daqp_hier(ctrl, q):
    """DAQP hierarchical solve of the same levels (bounds level as simple bounds)."""
    vals = list(ctrl.evaluate_problem(q).values())  # in output order = plan slots
    n = ctrl.nzeta
    lo, hi = np.full(n, -1e30), np.full(n, 1e30)
    rows, bu, bl, sense, breaks = [], [], [], [], []
    for plan in ctrl._plans:
        s = plan.out_slot
        if plan.closed_form:
            lo = np.maximum(lo, vals[s["lo"]].ravel())
            hi = np.minimum(hi, vals[s["hi"]].ravel())
            continue
        ae, be, ai, bi = vals[s["Ae"]], vals[s["be"]].ravel(), vals[s["Ai"]], vals[s["bi"]].ravel()
        rows += [ae, ai]
        bu += [be, bi]
        bl += [be, np.full(len(bi), -1e30)]
        sense += [np.full(len(be), 5), np.zeros(len(bi))]
        breaks.append(sum(len(b) for b in bu))
    a = np.vstack(rows)
    bu_all = np.r_[np.clip(hi, -1e30, 1e30), np.concatenate(bu)]
    bl_all = np.r_[np.clip(lo, -1e30, 1e30), np.concatenate(bl)]
    sense_all = np.r_[np.zeros(n), np.concatenate(sense)].astype(np.int32)
    brk = np.r_[n, n + np.array(breaks)].astype(np.int32)
    args = (np.eye(n), np.zeros(n), a, np.minimum(bu_all, 1e30), np.maximum(bl_all, -1e30),
            sense_all)
    t0 = time.perf_counter()
    x, _, flag, _ = daqp.solve(*args, break_points=brk, eps_prox=0)
    return time.perf_counter() - t0, x, flag


def run(model, levels, steps, with_baselines=True, native=False):
    ctrl = HqpController(model, levels, native=native)
    q = model.home_q()
    t_step, t_per, t_daqp, dz, zetas = [], [], [], [], []
    for k in range(steps):
        ctrl.set_params(sinusoid__time=0.01 * k)
        res = ctrl.step(q)
        t_step.append(res.solve_time_s)
        zetas.append(res.zeta)
        if with_baselines:
            res2 = ctrl.step_per_level_calls(q)
            t_per.append(res2.solve_time_s)
            td, _, _ = daqp_hier(ctrl, q)
            t_daqp.append(td)
            dz.append(np.abs(res2.zeta - res.zeta).max())
        q = model.integrate(q, res.zeta, 0.01)
    return np.array(t_step), np.array(t_per), np.array(t_daqp), np.array(dz), np.array(zetas)


def stats(t):
    return np.median(t) * 1e6, np.percentile(t, 99) * 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--robot", default="farming_robot")
    args = parser.parse_args()
    model = RobotModel.load(args.robot)
    levels = hierarchy(model)
    n_sc = len(levels[2].tasks[0].pairs)
    ts, tp, td, dz, zetas = run(model, levels, args.steps)
    ms, ps = stats(ts)
    mp, pp = stats(tp)
    md, pd = stats(td)
    print(f"robot {model.name}: nzeta={model.nzeta}, 4 levels, {n_sc} self-collision rows, "
          f"{args.steps} steps")
    print(f"hqp_step (one compiled call)   median {ms:8.1f} us  p99 {ps:8.1f} us")
    print(f"hqp_step_per_level_calls       median {mp:8.1f} us  p99 {pp:8.1f} us  "
          f"ratio {mp / ms:5.2f}x")
    print(f"DAQP hierarchical (solve only) median {md:8.1f} us  p99 {pd:8.1f} us  "
          f"ratio {md / ms:5.2f}x")
    print(f"max |zeta_step - zeta_per_level| = {dz.max():.2e}")
    tn, _, _, _, zetas_native = run(model, levels, args.steps, with_baselines=False, native=True)
    mn, pn = stats(tn)
    print("hqp_step, native problem (run after the above, warm caches: harvest-sim bench "
          "steps the two alternately)")
    print(f"                               median {mn:8.1f} us  p99 {pn:8.1f} us  "
          f"ratio interpreted/native {ms / mn:5.2f}x, "
          f"max |dzeta| = {np.abs(zetas_native - zetas).max():.1e}")
    print("growth with self-collision rows (median us of hqp_step):")
    all_pairs = levels[2].tasks[0].pairs
    for n in (8, 16, 32, len(all_pairs)):
        t, *_ = run(model, hierarchy(model, all_pairs[:n]), 200, with_baselines=False)
        print(f"  {n:3d} rows: {stats(t)[0]:8.1f}")
    print("growth with levels (extra posture levels below the sinusoid):")
    for extra in (1, 2, 4, 6):
        t, *_ = run(model, hierarchy(model, n_posture_levels=extra), 200, with_baselines=False)
        print(f"  {3 + extra:2d} levels: {stats(t)[0]:8.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
