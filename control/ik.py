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
import functools
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from control.exceptions import ControlError
from control.kinematics import RobotModel
from control.spatial import _log_so3_scalars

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


def _pose_errors(poses: Sequence[np.ndarray], targets: Sequence[tuple[list[float], np.ndarray]],
                 position_only: Sequence[bool]) -> tuple[list[float], float, float]:
    """The weighted error rows of the frames and the largest position and rotation error [m, rad].

    Rows, frame by frame: dp [m], then ROTATION_WEIGHT_M · rotation vector of target · poseᵀ [m]
    unless the frame is position-only. ``targets``: per frame the target position (3 floats [m])
    and rotation (3×3 array). Scalar arithmetic on Python floats where it gives the same numbers:
    the numpy version spent ~1 µs of overhead on each of its ~10 small array operations per frame.
    The rotation product stays numpy's: its rounding differs from a scalar product's in the last
    bit, which a non-converging LM run amplified to 5e-9 in q within 24 iterations (measured).
    """
    rows: list[float] = []
    e_pos, e_rot = 0.0, 0.0
    for pose, (t_pos, t_rot), pos_only in zip(poses, targets, position_only):
        (_, _, _, px), (_, _, _, py), (_, _, _, pz), _ = pose.tolist()
        tx, ty, tz = t_pos
        dx, dy, dz = tx - px, ty - py, tz - pz
        rows += (dx, dy, dz)
        e_pos = max(e_pos, math.sqrt(dx * dx + dy * dy + dz * dz))
        if pos_only:
            continue
        wx, wy, wz = _log_so3_scalars(*(t_rot @ pose[:3, :3].T).ravel().tolist())
        rows += (ROTATION_WEIGHT_M * wx, ROTATION_WEIGHT_M * wy, ROTATION_WEIGHT_M * wz)
        e_rot = max(e_rot, math.sqrt(wx * wx + wy * wy + wz * wz))
    return rows, e_pos, e_rot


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
    goal_parts = [(g[:3, 3].tolist(), g[:3, :3]) for g in goal]  # see _pose_errors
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
        result, used = _solve_from(model, frames, goal_parts, pos_only, seed, q_idx, z_idx, x0,
                                   lower, upper, preferred, posture_weight, max_iterations,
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
    """One Levenberg–Marquardt run from ``x0`` (the solved joints); the result and its iterations.

    ``goal``: the target poses as (position, rotation) pairs (see :func:`_pose_errors`). About
    10⁴ iterations an episode, most of their time Python and numpy overhead: what does not change
    across iterations is built here once, and what depends on the accepted x only is kept across
    rejected steps.
    """
    dposv = _lapack_dposv()
    q = seed.copy()
    x = x0.copy()
    # pose rows of the least-squares problem: position rows of every frame, rotation rows unless
    # position-only, weighted so that 1 rad counts like ROTATION_WEIGHT_M metres (project's choice)
    rows = [6 * k + i for k, po in enumerate(pos_only) for i in range(3 if po else 6)]
    weight_col = np.array([1.0 if r % 6 < 3 else ROTATION_WEIGHT_M for r in rows])[:, None]
    # flat indices of those rows' solved columns in the frames' stacked (6 · frames, nζ)
    # Jacobian: one gather instead of np.vstack and a two-index fancy index
    jac_take = np.array(rows)[:, None] * model.nzeta + z_idx
    kinematics = model.frame_kinematics

    def evaluate(x_val: np.ndarray):
        q[q_idx] = x_val
        poses, jacs = kinematics(frames, q)
        e_rows, e_p, e_r = _pose_errors(poses, goal, pos_only)
        e_all = np.array(e_rows)
        j_all = (jacs[0] if len(jacs) == 1 else np.concatenate(jacs)).take(jac_take)
        j_all *= weight_col
        c_min = math.inf
        if constraints is not None:
            margins, c_jac = constraints(q)
            margins = np.asarray(margins, float).ravel()
            if margins.size:
                c_min = float(margins.min())
            if c_min < 0.0:
                # a violated margin asks for its own increase (one-sided, active rows only)
                active = (margins < 0.0).nonzero()[0]
                e_all = np.concatenate((e_all, -margins[active]))
                j_all = np.concatenate((j_all, np.asarray(c_jac)[active[:, None], z_idx]))
        return e_all, j_all, e_p, e_r, c_min

    def solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        # a = J Jᵀ + λI is symmetric positive definite (λ ≥ 1e-6): LAPACK's Cholesky solve,
        # ~1.5 µs at these sizes against ~7 µs for np.linalg.solve (LU and its wrapper)
        _, sol, info = dposv(a, b)
        return sol if info == 0 else np.linalg.solve(a, b)

    def done(e_p: float, e_r: float, c_min: float) -> bool:
        return e_p < tol_p and e_r < tol_r and c_min >= -CONSTRAINT_TOLERANCE_M

    at_bound_lower, at_bound_upper = lower + 1e-9, upper - 1e-9
    e, jac, e_pos, e_rot, c_min = evaluate(x)
    cost = float(e @ e)
    costs = [cost]  # cost after each iteration (for the stall test)
    damping = 1e-3
    iterations = 0
    moved = True  # x is new (the start or an accepted step): refresh what depends on x only
    eyes: dict[int, np.ndarray] = {}  # identity matrices by size (rows vary with the constraints)
    while iterations < max_iterations:
        if done(e_pos, e_rot, c_min):
            break
        if iterations >= STALL_WINDOW and cost > STALL_RATIO * costs[-1 - STALL_WINDOW]:
            break  # creeping (a far start or an unreachable target): let the caller move on
        iterations += 1
        if moved:
            moved = False
            # the step in the scaled joints y = x / scale (weighted least-norm step in x)
            js = jac * scales
            jjt = js @ js.T
            eye = eyes.get(len(e))
            if eye is None:
                eye = eyes[len(e)] = np.eye(len(e))
            null_pull = posture_weight * (preferred - x) / scales
            # one solve for both right-hand sides, the pose step and the null-space pull:
            # A⁻¹ e − A⁻¹ J pull = A⁻¹ (e − J pull), A = J Jᵀ + λI
            rhs = e - js @ null_pull
            # joints resting on a bound and pushed outwards are held (projected LM step)
            pinned_low, pinned_high = x <= at_bound_lower, x >= at_bound_upper
            pinned = bool((pinned_low | pinned_high).any())
        step = scales * (js.T @ solve(jjt + damping * eye, rhs) + null_pull)
        if pinned:
            blocked = (pinned_low & (step < 0)) | (pinned_high & (step > 0))
            if blocked.any():
                # once more without the blocked joints (once: what this step still pushes
                # outwards is left to the clip below)
                free = ~blocked
                sf = scales[free]
                jf = js[:, free]  # = jac[:, free] * sf
                pull = null_pull[free]
                step = np.zeros(len(x))
                step[free] = sf * (jf.T @ solve(jf @ jf.T + damping * eye, e - jf @ pull) + pull)
        norm = math.sqrt(float(step @ step))
        if norm > MAX_STEP_RAD:  # Gauss–Newton is local: bound the step far from the goal
            step *= MAX_STEP_RAD / norm
        # np.clip, without its wrapper's ~1 µs
        x_new = np.minimum(np.maximum(x + step, lower), upper)
        e_new, jac_new, e_pos_new, e_rot_new, c_min_new = evaluate(x_new)
        cost_new = float(e_new @ e_new)
        if cost_new < cost:
            x, e, jac, e_pos, e_rot, c_min = x_new, e_new, jac_new, e_pos_new, e_rot_new, c_min_new
            cost = cost_new
            damping = max(damping * 0.3, 1e-6)
            moved = True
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


def load_lapack() -> None:
    """Import the LAPACK solve the IK uses now (~0.3 s, once per process), so that the first
    :func:`solve_ik` inside a timed loop (a harvest's first plan) does not pay for the import."""
    _lapack_dposv()


@functools.cache
def _lapack_dposv() -> Callable:
    """scipy's LAPACK ``dposv`` (Cholesky solve), imported on first use: scipy.linalg takes ~0.3 s
    to import, which users of control that never solve IK need not pay."""
    from scipy.linalg.lapack import dposv

    return dposv
