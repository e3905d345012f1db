"""Singularity-robust (damped least-squares) inverses, math.md §B.10.

Two damping laws share the parameters ε (singular-value threshold) and λ_max (maximum damping):

* ``"piecewise"`` — the seed's selective law (Chiaverini, Siciliano, Egeland 1994; Chiaverini
  1997): λ_i² = (1 − (σ_i/ε)²) λ_max² for σ_i < ε, 0 otherwise; used by the Set-Based CLIK,
  which has the numeric SVD at hand.
* ``"rational"`` — the smooth law the compiled HQP uses, because a CasADi graph cannot take the
  SVD of a symbolic matrix cheaply. It is a matrix function of M = J Jᵀ computed with two linear
  solves (see :func:`rational_damping_matrix_expr`):
  λ̃_i² = λ_max² · σ_i²/(σ_i² + δ) · 1/(1 + (σ_i/ε)⁴).
  It equals λ_max²/2 at σ = ε, decays like (ε/σ)⁴ above it (< 1e-4 λ_max² at σ = 10 ε) and rises
  to ≈ λ_max² below it; the factor σ²/(σ² + δ) keeps the exact null space of J undamped (lower
  priority levels need it, math.md §B.10 advice) while, together with the Tikhonov term μ‖ζ‖²
  (δ = μ), the gain σ/(σ² + λ̃² + μ) stays bounded by about 1/(2 λ_max) as σ → 0, like classic DLS.

``damped_pinv(J, ...)`` returns V diag(σ_i/(σ_i² + λ_i² + μ)) Uᵀ (numpy).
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
    "rational_damping_matrix_expr",
]

# The seed's ε and λ_max were lost [GAP]; seed-scenarios.md suggests these. Project's choice.
DEFAULT_EPSILON = 0.05
DEFAULT_LAMBDA_MAX = 0.05


def damping_law(sigma, epsilon: float, lambda_max: float, law: str = "piecewise", delta=1e-6):
    """λ² for singular values ``sigma`` (array) under ``law`` ("piecewise" or "rational")."""
    s = np.asarray(sigma, dtype=float)
    if epsilon <= 0 or lambda_max < 0:
        raise ControlError(f"epsilon must be > 0 and lambda_max >= 0, got {epsilon}, {lambda_max}")
    if law == "piecewise":
        return np.where(s < epsilon, (1.0 - (s / epsilon) ** 2) * lambda_max**2, 0.0)
    if law == "rational":
        s2 = s * s
        return lambda_max**2 * s2 / (s2 + delta) / (1.0 + (s2 / epsilon**2) ** 2)
    raise ControlError(f"unknown damping law {law!r}; allowed: 'piecewise', 'rational'")


def damped_pinv(
    jac,
    epsilon: float = DEFAULT_EPSILON,
    lambda_max: float = DEFAULT_LAMBDA_MAX,
    law: str = "piecewise",
    mu: float = 0.0,
    delta: float = 1e-6,
) -> np.ndarray:
    """Selective damped pseudo-inverse J^# (n × m) of ``jac`` (m × n), math.md §B.10.

    With every σ_i ≥ ε (piecewise law) and μ = 0 it is the Moore–Penrose pseudo-inverse.
    ``mu`` adds a uniform Tikhonov term (the HQP's μ‖ζ‖²); ``delta`` is the rational law's δ.
    """
    j = np.atleast_2d(np.asarray(jac, dtype=float))
    if j.size == 0:
        return np.zeros((j.shape[1], j.shape[0]))
    u, s, vt = np.linalg.svd(j, full_matrices=False)
    lam2 = damping_law(s, epsilon, lambda_max, law, delta)
    denom = s * s + lam2 + mu
    gain = np.divide(s, denom, out=np.zeros_like(s), where=denom > 1e-300)
    return (vt.T * gain) @ u.T


def rational_damping_matrix_expr(a, epsilon: float, lambda_max: float, delta: float):
    """W = λ_max² Aᵀ (I + (M/ε²)²)⁻¹ (M + δ I)⁻¹ A with M = A Aᵀ (CasADi SX, n × n, symmetric).

    Adding W to AᵀA gives the rational law of the module docstring on every singular direction
    of A (they are matrix functions of M, so the two inverses commute). Only linear solves, no
    eigen-decomposition, so it fits inside the compiled step.
    """
    m = a.shape[0]
    if m == 0:
        return ca.SX.zeros(a.shape[1], a.shape[1])
    mm = a @ a.T
    eye = ca.SX.eye(m)
    y = ca.solve(mm + delta * eye, a)
    r = mm / epsilon**2
    z = ca.solve(eye + r @ r, y)
    w = lambda_max**2 * (a.T @ z)
    return 0.5 * (w + w.T)
