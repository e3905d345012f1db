"""Singularity-robust inverses with the seed's singular-value-dependent damping (math.md §B.10).

The law (Chiaverini, Siciliano, Egeland 1994; Chiaverini 1997; seed §2.4): with J = U Σ Vᵀ,

    λ_i² = (1 − (σ_i/ε)²) λ_max²   for σ_i < ε,      λ_i² = 0   for σ_i >= ε,

so only the directions whose singular value falls below ε are damped, from 0 at σ_i = ε up to
λ_max² at σ_i = 0; every direction with σ_i >= ε is left exactly as the pseudo-inverse has it.

* :func:`damped_pinv` — J^# = V diag(σ_i/(σ_i² + λ_i² + μ)) Uᵀ, used by the Set-Based CLIK.
* :func:`damping_matrix` — the HQP's form of the same law: W = Σ_i λ_i² v_i v_iᵀ over the
  row-space directions of J (σ_i above the numerical rank tolerance). Added to a level's JᵀJ it
  gives argmin ‖Jζ − b‖² + ζᵀWζ + μ‖ζ‖² = J^# b with the same λ_i (math.md §B.10); the exact
  null space of J stays undamped, as the lower priority levels need it (math.md §B.10 advice).
  A Cholesky factorisation of J_live J_liveᵀ − ε² I tells cheaply whether every σ_i >= ε
  (then W = 0 exactly and no SVD is taken).
* :func:`damping_matrix_function` — :func:`damping_matrix` as a CasADi Function (a callback on
  numeric buffers), so the compiled HQP step takes the exact SVD of the numeric level Jacobian.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from control.exceptions import ControlError

__all__ = [
    "DEFAULT_EPSILON",
    "DEFAULT_LAMBDA_MAX",
    "damped_pinv",
    "damping_law",
    "damping_matrix",
    "damping_matrix_function",
]

# The seed's ε and λ_max were lost [GAP]; seed-scenarios.md suggests these. Project's choice.
DEFAULT_EPSILON = 0.05
DEFAULT_LAMBDA_MAX = 0.05
#: rows whose squared norm is below this are switched-off tasks (all-zero rows), not directions
_ZERO_ROW_NORM2 = 1e-18


def _check(epsilon: float, lambda_max: float) -> None:
    if not (np.isfinite(epsilon) and epsilon > 0 and np.isfinite(lambda_max)
            and lambda_max >= 0):
        raise ControlError(f"damping needs finite epsilon > 0 and lambda_max >= 0, got "
                           f"{epsilon}, {lambda_max}")


def damping_law(sigma, epsilon: float, lambda_max: float) -> np.ndarray:
    """λ_i² of the seed's law for singular values ``sigma`` (array, same units as ε)."""
    _check(epsilon, lambda_max)
    s = np.asarray(sigma, dtype=float)
    return np.where(s < epsilon, (1.0 - (s / epsilon) ** 2) * lambda_max**2, 0.0)


def damped_pinv(jac, epsilon: float = DEFAULT_EPSILON, lambda_max: float = DEFAULT_LAMBDA_MAX,
                mu: float = 0.0) -> np.ndarray:
    """Selective damped pseudo-inverse J^# (n × m) of ``jac`` (m × n), math.md §B.10.

    With every σ_i >= ε and μ = 0 it is the Moore–Penrose pseudo-inverse. ``mu`` adds a uniform
    Tikhonov term (the HQP's μ‖ζ‖²).
    """
    j = np.atleast_2d(np.asarray(jac, dtype=float))
    if j.size == 0:
        return np.zeros((j.shape[1], j.shape[0]))
    u, s, vt = np.linalg.svd(j, full_matrices=False)
    denom = s * s + damping_law(s, epsilon, lambda_max) + mu
    gain = np.divide(s, denom, out=np.zeros_like(s), where=denom > 1e-300)
    return (vt.T * gain) @ u.T


def damping_matrix(jac, epsilon: float = DEFAULT_EPSILON,
                   lambda_max: float = DEFAULT_LAMBDA_MAX) -> np.ndarray:
    """W = Σ_i λ_i² v_i v_iᵀ (n × n) of ``jac`` (m × n) under the seed's law (module docstring).

    Zero rows (switched-off tasks) do not count; directions with σ_i at or below the numerical
    rank tolerance (numpy's: max(m, n) · machine ε · σ_max) are the null space and stay
    undamped. ``lambda_max = 0`` switches the damping off (W = 0).
    """
    _check(epsilon, lambda_max)
    j = np.atleast_2d(np.asarray(jac, dtype=float))
    n = j.shape[1]
    if lambda_max == 0.0 or j.size == 0:
        return np.zeros((n, n))
    # this runs every control tick inside the HQP: few numpy calls on the live rows only
    live = j[np.einsum("ij,ij->i", j, j) > _ZERO_ROW_NORM2]
    if live.shape[0] == 0:
        return np.zeros((n, n))
    if live.shape[0] <= n:
        # every σ_i >= ε  <=>  J Jᵀ − ε² I is positive definite: no damping, no SVD needed
        gram = live @ live.T
        gram.flat[:: gram.shape[0] + 1] -= epsilon**2
        try:
            np.linalg.cholesky(gram)
            return np.zeros((n, n))
        except np.linalg.LinAlgError:
            pass
    _, s, vt = np.linalg.svd(live, full_matrices=False)
    row_space = s > max(live.shape) * np.finfo(float).eps * s[0]
    lam2 = np.where(row_space, damping_law(s, epsilon, lambda_max), 0.0)
    if not np.any(lam2 > 0.0):
        return np.zeros((n, n))
    w = (vt.T * lam2) @ vt
    return 0.5 * (w + w.T)


class _DampingCallback(ca.Callback):
    """CasADi callback ``(A m×n, ε, λ_max) -> W n×n`` on numeric buffers (no copies through DM)."""

    def __init__(self, name: str, m: int, n: int) -> None:
        ca.Callback.__init__(self)
        self._m, self._n = int(m), int(n)
        self.construct(name, {"enable_fd": False})

    def get_n_in(self) -> int:
        return 3

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self._m, self._n) if i == 0 else ca.Sparsity.dense(1, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self._n, self._n)

    def has_eval_buffer(self) -> bool:
        return True

    def eval_buffer(self, arg, res) -> int:
        m, n = self._m, self._n
        a = np.frombuffer(arg[0], dtype=float, count=m * n).reshape((n, m)).T  # column-major
        eps = float(np.frombuffer(arg[1], dtype=float, count=1)[0])
        lam = float(np.frombuffer(arg[2], dtype=float, count=1)[0])
        out = np.frombuffer(res[0], dtype=float, count=n * n)
        if not (np.all(np.isfinite(a)) and np.isfinite(eps) and eps > 0 and np.isfinite(lam)
                and lam >= 0):
            out[:] = np.nan  # the level reads as failed (non-finite data)
            return 0
        out[:] = damping_matrix(a, eps, lam).ravel(order="F")
        return 0


def damping_matrix_function(name: str, m: int, n: int) -> ca.Function:
    """:func:`damping_matrix` as a CasADi Function of (A (m × n), ε, λ_max) for MX graphs.

    Keep a reference to the returned object as long as any graph that calls it is alive (it is
    a Python callback).
    """
    return _DampingCallback(name, m, n)
