"""The dual of WD_γ in its literal exp form (Eq. 12 with β = 1) and its gradient (Lemma C.2),
on empirical measures with random-feature test functions: the reference that
:mod:`bges.behavior.dual`'s log-partition form (what Algorithm 1 optimises here) is checked against,
and the argument checks both forms share.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["check_dual_args", "check_gamma", "dual_gradient", "dual_objective"]


def check_gamma(gamma: float) -> float:
    if not (isinstance(gamma, (int, float, np.floating, np.integer)) and np.isfinite(gamma)):
        raise ValueError(f"gamma must be a finite positive number, got {gamma!r}")
    if gamma <= 0:
        raise ValueError(f"gamma must be > 0, got {gamma!r}")
    return float(gamma)


def check_dual_args(p_mu, p_nu, phi_x, phi_y, costs, gamma):
    """The arguments as float64 arrays of matching shapes, and γ checked; ValueError if not."""
    phi_x = np.asarray(phi_x, dtype=np.float64)
    phi_y = np.asarray(phi_y, dtype=np.float64)
    p_mu = np.asarray(p_mu, dtype=np.float64)
    p_nu = np.asarray(p_nu, dtype=np.float64)
    costs = np.asarray(costs, dtype=np.float64)
    if phi_x.ndim != 2 or phi_y.ndim != 2 or phi_x.shape[1] != phi_y.shape[1]:
        raise ValueError(
            f"phi_x and phi_y must be (n, D) and (m, D), got {phi_x.shape} and {phi_y.shape}"
        )
    num_features = phi_x.shape[1]
    if p_mu.shape != (num_features,) or p_nu.shape != (num_features,):
        raise ValueError(
            f"p_mu and p_nu must have shape ({num_features},), got {p_mu.shape} and {p_nu.shape}"
        )
    if costs.shape != (phi_x.shape[0], phi_y.shape[0]):
        raise ValueError(
            f"costs must have shape {(phi_x.shape[0], phi_y.shape[0])}, got {costs.shape}"
        )
    return p_mu, p_nu, phi_x, phi_y, costs, check_gamma(gamma)


def dual_objective(
    p_mu: ArrayLike,
    p_nu: ArrayLike,
    phi_x: ArrayLike,
    phi_y: ArrayLike,
    costs: ArrayLike,
    gamma: float,
) -> float:
    """Literal exp-form dual of WD_γ on empirical measures (Eq. 12 with β = 1).

    ``E_μ λ1 − E_ν λ2 − γ E_{μ⊗ν} exp((λ1(x) − λ2(y) − C)/γ) + γ`` with λ1 = φ_x p_μ and
    λ2 = φ_y p_ν. The ``+ γ`` makes it a lower bound on WD_γ (weak duality). It can overflow
    for large (λ1 − λ2 − C)/γ; Algorithm 1 here maximises
    :func:`bges.behavior.dual.log_partition_dual` instead.

    Args:
        p_mu: (D,) coefficients of λ1.
        p_nu: (D,) coefficients of λ2.
        phi_x: (n, D) features of μ's support points.
        phi_y: (m, D) features of ν's support points.
        costs: (n, m) cost matrix C(x_i, y_j).
        gamma: γ > 0, in the units of ``costs``.
    """
    p_mu, p_nu, phi_x, phi_y, costs, gamma = check_dual_args(p_mu, p_nu, phi_x, phi_y, costs, gamma)
    l1, l2 = phi_x @ p_mu, phi_y @ p_nu
    soft = np.exp((l1[:, None] - l2[None, :] - costs) / gamma)
    return float(l1.mean() - l2.mean() - gamma * soft.mean() + gamma)


def dual_gradient(
    p_mu: ArrayLike,
    p_nu: ArrayLike,
    phi_x: ArrayLike,
    phi_y: ArrayLike,
    costs: ArrayLike,
    gamma: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Lemma C.2: gradient of :func:`dual_objective` with respect to (p_μ, p_ν).

    ``E_{μ⊗ν}[(1 − exp((λ1(x) − λ2(y) − C(x, y))/γ)) · (φ(x), −φ(y))]``, computed with the
    (n, m) weight matrix contracted against the features (no loop over pairs).

    Returns:
        ``(grad_mu, grad_nu)``, each of shape (D,).
    """
    p_mu, p_nu, phi_x, phi_y, costs, gamma = check_dual_args(p_mu, p_nu, phi_x, phi_y, costs, gamma)
    n, m = costs.shape
    l1, l2 = phi_x @ p_mu, phi_y @ p_nu
    soft = np.exp((l1[:, None] - l2[None, :] - costs) / gamma)
    w_x = 1.0 / n - soft.sum(1) / (n * m)  # E_ν[1 − exp] / n for each x_i
    w_y = 1.0 / m - soft.sum(0) / (n * m)
    return phi_x.T @ w_x, -(phi_y.T @ w_y)
