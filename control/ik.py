"""Inverse kinematics on a :class:`~control.kinematics.RobotModel`: reference postures for planning.

The whole-body HQP is a local, velocity-level controller: it follows a Cartesian trajectory but
leaves the redundant joints to drift wherever the higher levels push them. For waypoint plans the
application therefore asks this module, once per waypoint, for a configuration that reaches the
waypoint inside the joint limits and close to a preferred posture, and hands it to the
lowest-priority posture task. The same solve answers "is this waypoint reachable?" with a
measured residual instead of a workspace-sphere guess.

Method: Levenberg–Marquardt on the stacked pose errors of the target frames, over a chosen subset
of joints, with the joint limits enforced by clipping each step (projected damped least squares;
Nakamura & Hanafusa 1986 for the damping, Chiaverini 1997 for the error definition) and a small
pull towards the preferred posture in the null space of the pose task. Restarts from seeded random
configurations when the first solve does not converge.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from control.exceptions import ControlError
from control.kinematics import RobotModel
from control.spatial import log_so3

log = logging.getLogger(__name__)

#: Default convergence tolerances (project's choice): 1 mm and about 0.06° of rotation.
POSITION_TOLERANCE_M = 1e-3
ROTATION_TOLERANCE_RAD = 1e-3
#: Weight of rotation errors against position errors: 1 rad counts as this many metres [m].
ROTATION_WEIGHT_M = 0.3
#: Largest joint step of one iteration [rad or m] (project's choice).
MAX_STEP_RAD = 0.3
#: A start is given up when its cost has dropped by less than 1 − STALL_RATIO over the last
#: STALL_WINDOW iterations (project's choice: in the harvesting episodes such runs were random
#: or far starts creeping towards an unreachable pose; converging runs shrink the cost by orders
#: of magnitude in that many iterations).
STALL_WINDOW = 10
STALL_RATIO = 0.9
#: A constraint margin counts as held down to this much below zero [m] (project's choice).
CONSTRAINT_TOLERANCE_M = 1e-3

#: ``constraints(q) -> (margins (m,), d margins / d ζ (m, nζ))``: the solution needs every
#: margin ≥ 0 (e.g. wall distance − d_min − clearance) [m].
ConstraintFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class IkResult:
    """Outcome of :func:`solve_ik`.

    Attributes:
        q: the configuration found (whole q of the model; joints not solved keep the seed values).
        converged: every target within the tolerances.
        position_error_m: largest position error over the targets [m].
        rotation_error_rad: largest rotation error over the targets [rad].
        min_limit_margin: smallest distance of a solved joint to its limits [rad or m].
        min_constraint_margin: smallest margin of the ``constraints`` (inf without them) [m].
        iterations: iterations used by the accepted attempt (all attempts summed).
        attempts: number of starts tried.
    """

    q: np.ndarray
    converged: bool
    position_error_m: float
    rotation_error_rad: float
    min_limit_margin: float
    iterations: int
    attempts: int
    min_constraint_margin: float = math.inf


def _pose_errors(poses: Sequence[np.ndarray], targets: Sequence[np.ndarray],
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


def solve_ik(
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
    """Find q with ``frame_pose(frame, q) ≈ targets[frame]`` for every target, inside the limits.

    Args:
        model: the robot model.
        targets: frame name → desired ``frame_to_world`` 4×4 pose (world frame).
        q_seed: starting configuration (nq,); joints not in ``joints`` keep their seed values.
        joints: names of the joints to solve for (must be ζ joints: torso and arm joints).
        q_preferred: posture pulled towards in the pose task's null space (default: ``q_seed``).
        position_only: frames whose orientation is free.
        limit_margin: the solution keeps this distance from every joint limit [rad or m]; one
            number, or one per joint of ``joints``.
        posture_weight: weight of the posture pull relative to the pose error [-].
        max_iterations: iterations per start.
        restarts: extra starts from random configurations (seeded ``rng``) if the first fails.
        rng: generator for the restarts (default: seeded with 0, so results are reproducible).
        position_tolerance_m, rotation_tolerance_rad: convergence tolerances.
        constraints: optional one-sided constraints (:data:`ConstraintFn`), e.g. the wall and
            self-collision distances of the controller's safety level; a violated margin adds a
            row to the least-squares problem (soft, one-sided), and a solution counts as
            converged only when every margin is ≥ −:data:`CONSTRAINT_TOLERANCE_M`.
        joint_scales: (len(joints),) relative step sizes of the joints [-]: each LM step is the
            least-norm step in the metric diag(1/scale²), so a joint with a small scale moves
            only where the others cannot reach (e.g. the joints' speed limits, so that the
            solution is a short motion in time). Default: all ones.

    Returns:
        The best :class:`IkResult` over the starts (converged first, then smallest error).
    """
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
        result, used = _solve_from(model, frames, goal, pos_only, seed, q_idx, z_idx, x0, lower,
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


def _limit_margin(model: RobotModel, q_idx: np.ndarray, x: np.ndarray) -> float:
    """Smallest distance of the solved joints to their (unshrunk) limits [rad or m]."""
    return float(np.min(np.minimum(x - model.q_lower[q_idx], model.q_upper[q_idx] - x)))


def _better(a: IkResult, b: IkResult) -> bool:
    if a.converged != b.converged:
        return a.converged
    def badness(r: IkResult) -> float:
        return r.position_error_m + 0.1 * r.rotation_error_rad + max(0.0, -r.min_constraint_margin)

    return badness(a) < badness(b)


def _solve_from(model, frames, goal, pos_only, seed, q_idx, z_idx, x0, lower, upper, preferred,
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
        err, e_p, e_r = _pose_errors(poses, goal, pos_only)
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
