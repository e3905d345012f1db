"""Check and time control.ik against its implementation before the per-iteration speed-up.

The old ``solve_ik`` / ``_solve_from`` / ``_pose_errors`` (control/ik.py of commit 5f90bac) are
copied below verbatim but for the names and the docstring of ``old_solve_ik``; the old code's
``log_so3`` is control.spatial's, which gives the same bits as at 5f90bac. On the real dual-arm
harvest setup (``harvest_dual_arm``, seed 1: its robot model, IK joints, joint scales and margins,
and the planner's collision constraints function) both solve the same cases: random seeds
``ready_q + N(0, 0.3)`` on the IK joints and targets = the TCP poses at ``ready_q`` times a random
offset; single-arm (torso + one arm) and dual-arm targets (left orientation free, or both full),
with and without the constraints, some with a preferred posture, a restart or 100 iterations.

Check: the same converged flags, iteration and attempt counts, and q within 1e-9 [rad or m].
Timing: the two implementations solve each case alternately (the order swapping every round) in
one process, so that machine load hits both alike; prints time per LM iteration [µs] of each and
the ratio old / new (above 1: the new code is faster).

Usage (from the repository root): PYTHONPATH=. python tools/bench_ik.py [--cases 56] [--rounds 5]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from collections.abc import Mapping, Sequence

import numpy as np
import pybullet as p

from control.exceptions import ControlError
from control.ik import (
    CONSTRAINT_TOLERANCE_M,
    MAX_STEP_RAD,
    POSITION_TOLERANCE_M,
    ROTATION_TOLERANCE_RAD,
    ROTATION_WEIGHT_M,
    STALL_RATIO,
    STALL_WINDOW,
    ConstraintFn,
    IkResult,
    _better,
    _limit_margin,
    solve_ik,
)
from control.kinematics import RobotModel
from control.spatial import exp_so3, log_so3

Q_TOLERANCE = 1e-9  # largest allowed |Δq| between the old and the new solution [rad or m]


# ------------------------------------------------------------------------------------------------
# control/ik.py at 5f90bac (verbatim but for the names)
# ------------------------------------------------------------------------------------------------
def _old_pose_errors(poses: Sequence[np.ndarray], targets: Sequence[np.ndarray],
                     position_only: Sequence[bool]) -> tuple[np.ndarray, float, float]:
    """Stacked (dp, rotation vector) errors of the frames and the largest of each [m, rad]."""
    err = np.zeros(6 * len(poses))
    e_pos, e_rot = 0.0, 0.0
    for k, (pose, target, pos_only) in enumerate(zip(poses, targets, position_only)):
        dp = target[:3, 3] - pose[:3, 3]
        err[6 * k:6 * k + 3] = dp
        e_pos = max(e_pos, math.sqrt(float(dp @ dp)))
        if not pos_only:
            dr = log_so3(target[:3, :3] @ pose[:3, :3].T)
            err[6 * k + 3:6 * k + 6] = dr
            e_rot = max(e_rot, math.sqrt(float(dr @ dr)))
    return err, e_pos, e_rot


def old_solve_ik(
    model: RobotModel,
    targets: Mapping[str, np.ndarray],
    q_seed: np.ndarray,
    joints: Sequence[str],
    *,
    q_preferred: np.ndarray | None = None,
    position_only: Sequence[str] = (),
    limit_margin: float | Sequence[float] = 0.05,
    posture_weight: float = 1e-2,
    max_iterations: int = 200,
    restarts: int = 6,
    rng: np.random.Generator | None = None,
    position_tolerance_m: float = POSITION_TOLERANCE_M,
    rotation_tolerance_rad: float = ROTATION_TOLERANCE_RAD,
    constraints: ConstraintFn | None = None,
    joint_scales: Sequence[float] | None = None,
) -> IkResult:
    """control.ik.solve_ik before this change (verbatim but for this docstring)."""
    frames = list(targets)
    if not frames:
        raise ControlError("solve_ik: no targets; allowed: a mapping frame name -> 4x4 pose")
    unknown = [n for n in joints if n not in model.zeta_names or n.startswith("base_")]
    if unknown:
        allowed = [n for n in model.zeta_names if not n.startswith("base_")]
        raise ControlError(f"solve_ik: cannot solve for {unknown}; allowed: {', '.join(allowed)}")
    goal = [np.asarray(targets[f], float).reshape(4, 4) for f in frames]
    pos_only = [f in position_only for f in frames]
    q_idx = np.array([model.q_index(n) for n in joints])
    z_idx = np.array([model.zeta_index(n) for n in joints])
    margins = np.broadcast_to(np.asarray(limit_margin, float), (len(q_idx),))
    lower = model.q_lower[q_idx] + margins
    upper = model.q_upper[q_idx] - margins
    if np.any(lower > upper):
        bad = [joints[i] for i in np.flatnonzero(lower > upper)]
        raise ControlError(f"solve_ik: limit_margin leaves no range for {', '.join(bad)}; "
                           "allowed: less than half of each joint's range")
    lower = np.where(np.isfinite(lower), lower, -np.pi)
    upper = np.where(np.isfinite(upper), upper, np.pi)
    seed = np.asarray(q_seed, float).copy()
    preferred = seed[q_idx].copy() if q_preferred is None else np.asarray(q_preferred, float)[q_idx]
    preferred = np.clip(preferred, lower, upper)
    rng = rng if rng is not None else np.random.default_rng(0)
    scales = np.ones(len(q_idx)) if joint_scales is None else np.asarray(joint_scales, float)
    if scales.shape != (len(q_idx),) or np.any(scales <= 0.0) or not np.all(np.isfinite(scales)):
        raise ControlError(f"solve_ik: joint_scales must be {len(q_idx)} positive numbers")
    scales = scales / np.max(scales)
    starts = [np.clip(seed[q_idx], lower, upper)]
    starts += [rng.uniform(lower, upper) for _ in range(restarts)]
    best: IkResult | None = None
    total_iterations = 0
    for attempt, x0 in enumerate(starts, start=1):
        result, used = _old_solve_from(model, frames, goal, pos_only, seed, q_idx, z_idx, x0, lower,
                                   upper, preferred, posture_weight, max_iterations,
                                   position_tolerance_m, rotation_tolerance_rad, constraints,
                                   scales)
        total_iterations += used
        result = dataclasses.replace(result, iterations=total_iterations, attempts=attempt)
        if best is None or _better(result, best):
            best = result
        if result.converged:
            break
    return best


def _old_solve_from(model, frames, goal, pos_only, seed, q_idx, z_idx, x0, lower, upper, preferred,
                posture_weight, max_iterations, tol_p, tol_r, constraints: ConstraintFn | None,
                scales: np.ndarray) -> tuple[IkResult, int]:
    q = seed.copy()
    x = x0.copy()
    # rotation rows weighted so that 1 rad counts like ROTATION_WEIGHT_M metres (project's choice)
    weights = np.concatenate([np.r_[np.ones(3), np.full(3, 0.0 if po else ROTATION_WEIGHT_M)]
                              for po in pos_only])
    rows = weights > 0.0
    weights = weights[rows]
    jac_rows = np.ix_(np.flatnonzero(rows), z_idx)
    weight_col = weights[:, None]

    def evaluate(x_val: np.ndarray):
        q[q_idx] = x_val
        poses, jacs = model.frame_kinematics(frames, q)
        err, e_p, e_r = _old_pose_errors(poses, goal, pos_only)
        e_all = weights * err[rows]
        j_all = np.vstack(jacs)[jac_rows] * weight_col
        c_min = math.inf
        if constraints is not None:
            margins, c_jac = constraints(q)
            margins = np.asarray(margins, float).ravel()
            c_min = float(np.min(margins)) if margins.size else math.inf
            # a violated margin asks for its own increase (one-sided, active rows only)
            active = margins < 0.0
            if c_min < 0.0:
                e_all = np.r_[e_all, -margins[active]]
                j_all = np.vstack([j_all, np.asarray(c_jac)[active][:, z_idx]])
        return e_all, j_all, e_p, e_r, c_min

    def done(e_p: float, e_r: float, c_min: float) -> bool:
        return e_p < tol_p and e_r < tol_r and c_min >= -CONSTRAINT_TOLERANCE_M

    at_bound_lower, at_bound_upper = lower + 1e-9, upper - 1e-9
    e, jac, e_pos, e_rot, c_min = evaluate(x)
    cost = float(e @ e)
    costs = [cost]  # cost after each iteration (for the stall test)
    damping = 1e-3
    iterations = 0
    while iterations < max_iterations:
        if done(e_pos, e_rot, c_min):
            break
        if iterations >= STALL_WINDOW and cost > STALL_RATIO * costs[-1 - STALL_WINDOW]:
            break  # creeping (a far start or an unreachable target): let the caller move on
        iterations += 1
        # joints resting on a bound and pushed outwards are held (projected LM step)
        pinned_low, pinned_high = x <= at_bound_lower, x >= at_bound_upper
        free = None  # all joints free on the first pass
        for _ in range(2):
            # the step in the scaled joints y = x / scale (weighted least-norm step in x)
            sf = scales if free is None else scales[free]
            jf = (jac if free is None else jac[:, free]) * sf
            jjt = jf @ jf.T
            jjt.flat[::jjt.shape[0] + 1] += damping
            null_pull = posture_weight * (preferred - x if free is None
                                          else (preferred - x)[free]) / sf
            # one factorization for both right-hand sides: the pose step and the null-space pull
            sol = np.linalg.solve(jjt, np.column_stack([e, jf @ null_pull]))
            free_step = sf * (jf.T @ (sol[:, 0] - sol[:, 1]) + null_pull)
            if free is None:
                step = free_step
            else:
                step = np.zeros(len(x))
                step[free] = free_step
            blocked = (pinned_low & (step < 0)) | (pinned_high & (step > 0))
            if free is not None:
                blocked &= free
            if not blocked.any():
                break
            free = ~blocked if free is None else free & ~blocked
        norm = math.sqrt(float(step @ step))
        if norm > MAX_STEP_RAD:  # Gauss–Newton is local: bound the step far from the goal
            step *= MAX_STEP_RAD / norm
        x_new = np.clip(x + step, lower, upper)
        e_new, jac_new, e_pos_new, e_rot_new, c_min_new = evaluate(x_new)
        cost_new = float(e_new @ e_new)
        if cost_new < cost:
            x, e, jac, e_pos, e_rot, c_min = x_new, e_new, jac_new, e_pos_new, e_rot_new, c_min_new
            cost = cost_new
            damping = max(damping * 0.3, 1e-6)
        else:
            damping = min(damping * 10.0, 1e3)
            if damping >= 1e3:
                break  # stuck in a local minimum: let the caller restart elsewhere
            q[q_idx] = x  # back to the accepted x (its errors and Jacobian are kept)
        costs.append(cost)
    q[q_idx] = x
    converged = bool(done(e_pos, e_rot, c_min))
    return IkResult(q.copy(), converged, float(e_pos), float(e_rot),
                    _limit_margin(model, q_idx, x), iterations, 1, c_min), iterations


# ------------------------------------------------------------------------------------------------
# cases, check, timing
# ------------------------------------------------------------------------------------------------
def make_cases(n: int) -> tuple[list[dict], dict]:
    """``n`` solve_ik argument sets on the dual-arm harvest setup, and the counters of the
    constraints wrapper (evaluations with a violated margin)."""
    from harvest_sim.harvest.episode import HarvestEpisode
    from harvest_sim.scenario import load_scenario

    ep = HarvestEpisode(load_scenario("harvest_dual_arm"), 1, p.connect(p.DIRECT))
    pl, ctl = ep.planning, ep.controller
    m, ready = pl.model, ep.ready_q.copy()
    tcp = {side: ctl.tcp[side] for side in ("right", "left")}
    home = {side: m.frame_pose(f, ready) for side, f in tcp.items()}
    cons = pl.constraints(False)
    counts = {"calls": 0, "violated": 0}

    def counted(q: np.ndarray):
        margins, jac = cons(q)
        counts["calls"] += 1
        counts["violated"] += int(np.min(margins) < 0.0)
        return margins, jac

    joints = list(pl.ik_joints)
    out = []
    for i in range(n):
        rng = np.random.default_rng(i)
        kind = ("right", "left", "dual", "dual_full")[i % 4]
        sides = ("right", "left") if kind.startswith("dual") else (kind,)
        sel = [k for k, name in enumerate(joints)
               if not name.startswith("arm_") or any(f"arm_{s}_" in name for s in sides)]
        names = [joints[k] for k in sel]
        seed = ready.copy()
        idx = [m.q_index(name) for name in names]
        seed[idx] += rng.normal(0.0, 0.3, len(idx))
        far = i % 3 == 2  # larger offsets: some targets out of reach or blocked
        targets = {}
        for s in sides:
            offset = np.eye(4)
            offset[:3, :3] = exp_so3(rng.normal(0.0, 0.5 if far else 0.2, 3))
            offset[:3, 3] = rng.normal(0.0, 0.15 if far else 0.05, 3)
            targets[tcp[s]] = home[s] @ offset
        out.append({
            "model": m, "targets": targets, "q_seed": seed, "joints": names,
            "q_preferred": ready if i % 3 == 0 else None,
            "position_only": [tcp["left"]] if kind == "dual" else [],
            "limit_margin": pl._margins[sel], "joint_scales": pl._scales[sel],  # noqa: SLF001
            "constraints": counted if (i // 4) % 2 == 0 else None,
            "restarts": 1 if i % 7 == 0 else 0,
            "max_iterations": 100 if i % 5 == 0 else 200,
            "_kind": kind, "_plain_constraints": cons,
        })
    return out, counts


def _args(case: dict, counted: bool) -> tuple[tuple, dict]:
    kw = {k: v for k, v in case.items() if not k.startswith("_")}
    if not counted and kw["constraints"] is not None:
        kw["constraints"] = case["_plain_constraints"]
    return (kw.pop("model"), kw.pop("targets"), kw.pop("q_seed"), kw.pop("joints")), kw


def check(cases: list[dict], counts: dict) -> bool:
    """Old and new on every case: same flags and counts, q within Q_TOLERANCE."""
    worst, bad = 0.0, []
    iters = conv = 0
    for i, case in enumerate(cases):
        args, kw = _args(case, counted=True)
        a = old_solve_ik(*args, **kw)
        b = solve_ik(*args, **kw)
        dq = float(np.max(np.abs(a.q - b.q)))
        worst = max(worst, dq)
        iters += a.iterations
        conv += a.converged
        same = (a.converged == b.converged and a.iterations == b.iterations
                and a.attempts == b.attempts and dq <= Q_TOLERANCE)
        if not same:
            bad.append(i)
            print(f"case {i} ({case['_kind']}): old converged={a.converged} it={a.iterations} "
                  f"att={a.attempts}; new converged={b.converged} it={b.iterations} "
                  f"att={b.attempts}; |dq|={dq:.3g}")
    print(f"check: {len(cases)} cases ({conv} converged, {iters} iterations; "
          f"{counts['violated']} of {counts['calls']} constraint evaluations violated), "
          f"max |dq| = {worst:.3g}, differing cases: {bad or 'none'}")
    return not bad


def bench(cases: list[dict], rounds: int) -> float:
    """Old vs new, alternating per case; time per iteration [µs] and the ratio old / new."""
    clock = time.perf_counter
    t = {"old": 0.0, "new": 0.0}
    n = {"old": 0, "new": 0}
    fns = {"old": old_solve_ik, "new": solve_ik}
    for r in range(rounds):
        for i, case in enumerate(cases):
            args, kw = _args(case, counted=False)
            order = ("old", "new") if (r + i) % 2 == 0 else ("new", "old")
            for key in order:
                t0 = clock()
                res = fns[key](*args, **kw)
                t[key] += clock() - t0
                n[key] += res.iterations
    per = {k: t[k] / n[k] * 1e6 for k in t}
    ratio = per["old"] / per["new"]
    print(f"timing: {rounds} rounds x {len(cases)} cases, {n['new']} iterations each: "
          f"old {per['old']:.1f} us/iteration, new {per['new']:.1f} us/iteration, "
          f"ratio old/new = {ratio:.2f}")
    return ratio


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=56)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    cases, counts = make_cases(args.cases)
    ok = check(cases, counts)
    if args.rounds > 0:
        bench(cases, args.rounds)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
