"""The random-feature Wasserstein dual: its two forms, values and gradients (Lemma C.2, Eq. 12).

Problem
-------
For empirical measures μ = (1/n) Σ δ_{x_i} (the perturbed policies' embeddings) and
ν = (1/m) Σ δ_{y_j} (the reference embeddings) the entropy-regularised Wasserstein distance is

    WD_γ(μ, ν) = min_π ⟨π, C⟩ + γ KL(π ‖ μ⊗ν).

Its dual, in the paper's sign convention (λ2 enters with a minus, Eq. 12 with β = 1), is

    max_{λ1, λ2}  E_μ λ1 − E_ν λ2 − γ E_{μ⊗ν} exp((λ1(x) − λ2(y) − C(x, y)) / γ) + γ   (exp form)

with behavioural test functions linear in random Fourier features (Sec. 3.2, Eq. 5):
λ1 = p_μᵀ φ, λ2 = p_νᵀ φ, p_μ, p_ν ∈ R^D. Lemma C.2 gives its gradient,
∇ = E_{μ⊗ν}[(1 − exp(·/γ)) (φ(x), −φ(y))]. This module holds both forms of the dual
(``form="exp"``, the literal one above, and ``form="log_partition"``, below) behind one
value-and-gradient code path: :func:`dual_objective`, :func:`dual_gradient` and
:func:`log_partition_dual`. The JAX dual that policy gradients differentiate through is
:mod:`bges.behavior.jax_dual`.

What Algorithm 1 optimises here (the choice, and why)
------------------------------------------------------
The exp form overflows as soon as λ1 − λ2 − C exceeds ~700 γ, and it is only 1/γ-smooth,
so plain gradient ascent with an unscaled step diverges for small γ. We therefore maximise
the **log-partition form**, the exp form optimised over a constant shift of λ1 in closed form:

    L(p) = E_μ λ1 − E_ν λ2 − γ log E_{μ⊗ν} exp((λ1(x) − λ2(y) − C(x, y)) / γ).

Every value of L is the exp form at some (λ1 + c, λ2), hence a lower bound on WD_γ (weak
duality), and both forms share their maximum. L is evaluated with a log-sum-exp (never
overflows). Its gradient is Lemma C.2 with the exp weights normalised into a softmax plan
π_p(x_i, y_j) ∝ exp((λ1(x_i) − λ2(y_j) − C_ij)/γ):
∇_{p_μ} L = E_μ φ(x) − E_{π_p} φ(x),  ∇_{p_ν} L = −E_ν φ(y) + E_{π_p} φ(y)
(:func:`log_partition_dual`). Both forms are ``E_μ λ1 − E_ν λ2 − γ Ψ`` with gradient
``(φ_xᵀ(1/n − r), φ_yᵀ(c − 1/m))``, where r, c are the row and column sums of ∂Ψ/∂Z on
Z = (λ1 − λ2 − C)/γ: the exp weights exp(Z)/(nm) for the exp form, the plan π_p for the
log-partition form. At the optimal constant shift of λ1 the two forms have the same value
and gradient (``tests/test_dual.py``).

Algorithm 1 on one pair of point sets — the standardisation, the step rule, the final value
and the minibatches — is :mod:`bges.behavior.ascent`.
"""

from __future__ import annotations

import functools
import math
from typing import Literal, get_args

import numpy as np
from numpy.typing import ArrayLike

from bges.behavior.features import RandomFeatures

__all__ = [
    "DUAL_FORMS",
    "DualForm",
    "check_dual_args",
    "check_form",
    "check_gamma",
    "dual_gradient",
    "dual_objective",
    "log_partition",
    "log_partition_dual",
    "unit_features",
]


def log_partition(
    l1: np.ndarray, l2: np.ndarray, costs: np.ndarray, gamma: float, want_plan: bool
) -> tuple[float, np.ndarray | None, np.ndarray | None]:
    """``log E_{μ⊗ν} exp((λ1 − λ2 − C)/γ)`` and, optionally, the softmax plan's marginals.

    Uses ``u = logits − max ≤ 0`` and expm1 so that the log-mean is accurate also when all
    logits are nearly equal (large γ). Returns (log_mean, row_marginal (n,), col_marginal (m,)).
    """
    logits = l1[:, None] - l2[None, :]
    logits -= costs
    logits *= 1.0 / gamma
    top = float(logits.max())
    logits -= top
    np.expm1(logits, out=logits)
    total = float(logits.sum())
    n, m = logits.shape
    log_mean = top + math.log1p(total / (n * m))
    if not want_plan:
        return log_mean, None, None
    z = n * m + total
    rows = (logits.sum(1) + m) / z
    cols = (logits.sum(0) + n) / z
    return log_mean, rows, cols


DualForm = Literal["log_partition", "exp"]
DUAL_FORMS: tuple[str, ...] = get_args(DualForm)  # the forms of the dual, see the module doc


def check_gamma(gamma: float) -> float:
    if not (isinstance(gamma, (int, float, np.floating, np.integer)) and np.isfinite(gamma)):
        raise ValueError(f"gamma must be a finite positive number, got {gamma!r}")
    if gamma <= 0:
        raise ValueError(f"gamma must be > 0, got {gamma!r}")
    return float(gamma)


def check_form(form: str) -> DualForm:
    if form not in DUAL_FORMS:
        raise ValueError(f"form must be one of {', '.join(map(repr, DUAL_FORMS))}, got {form!r}")
    return form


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


def _exp_form(
    l1: np.ndarray, l2: np.ndarray, costs: np.ndarray, gamma: float, want_plan: bool
) -> tuple[float, np.ndarray | None, np.ndarray | None]:
    """Exp form: ``(value, r (n,), c (m,))`` with r, c the row and column sums of the
    weights exp(Z)/(nm), Z = (λ1 − λ2 − C)/γ (may overflow for Z above ~700)."""
    soft = np.exp((l1[:, None] - l2[None, :] - costs) / gamma)
    value = float(l1.mean() - l2.mean() - gamma * soft.mean() + gamma)
    if not want_plan:
        return value, None, None
    n, m = costs.shape
    return value, soft.sum(1) / (n * m), soft.sum(0) / (n * m)


def _log_partition_form(
    l1: np.ndarray, l2: np.ndarray, costs: np.ndarray, gamma: float, want_plan: bool
) -> tuple[float, np.ndarray | None, np.ndarray | None]:
    """Log-partition form: ``(value, r (n,), c (m,))`` with r, c the marginals of the plan
    π_p = softmax(Z) (never overflows)."""
    log_mean, rows, cols = log_partition(l1, l2, costs, gamma, want_plan)
    return float(l1.mean() - l2.mean() - gamma * log_mean), rows, cols


_FORMS = {"log_partition": _log_partition_form, "exp": _exp_form}


def _dual(p_mu, p_nu, phi_x, phi_y, costs, gamma, form: str, want_gradient: bool):
    """The one code path of :func:`dual_objective`, :func:`dual_gradient` and
    :func:`log_partition_dual`: ``(value, grad_mu (D,) or None, grad_nu (D,) or None)``."""
    form = check_form(form)
    p_mu, p_nu, phi_x, phi_y, costs, gamma = check_dual_args(p_mu, p_nu, phi_x, phi_y, costs, gamma)
    l1, l2 = phi_x @ p_mu, phi_y @ p_nu
    value, rows, cols = _FORMS[form](l1, l2, costs, gamma, want_gradient)
    if not want_gradient:
        return value, None, None
    n, m = costs.shape
    # Lemma C.2: ∇_{p_μ} = φ_xᵀ(1/n − r),  ∇_{p_ν} = φ_yᵀ(c − 1/m)
    return value, phi_x.T @ (1.0 / n - rows), phi_y.T @ (cols - 1.0 / m)


def dual_objective(
    p_mu: ArrayLike,
    p_nu: ArrayLike,
    phi_x: ArrayLike,
    phi_y: ArrayLike,
    costs: ArrayLike,
    gamma: float,
    *,
    form: DualForm = "exp",
) -> float:
    """The dual of WD_γ on empirical measures with random-feature test functions.

    ``form="exp"`` (default): the literal exp form (Eq. 12 with β = 1),
    ``E_μ λ1 − E_ν λ2 − γ E_{μ⊗ν} exp((λ1(x) − λ2(y) − C)/γ) + γ`` with λ1 = φ_x p_μ and
    λ2 = φ_y p_ν; the ``+ γ`` makes it a lower bound on WD_γ (weak duality). It can overflow
    for large (λ1 − λ2 − C)/γ. ``form="log_partition"``:
    ``E_μ λ1 − E_ν λ2 − γ log E_{μ⊗ν} exp((λ1 − λ2 − C)/γ)``, the exp form maximised over a
    constant shift of λ1 (still ≤ WD_γ, never overflows): what Algorithm 1 maximises here.

    Args:
        p_mu: (D,) coefficients of λ1.
        p_nu: (D,) coefficients of λ2.
        phi_x: (n, D) features of μ's support points.
        phi_y: (m, D) features of ν's support points.
        costs: (n, m) cost matrix C(x_i, y_j).
        gamma: γ > 0, in the units of ``costs``.
        form: ``"exp"`` or ``"log_partition"`` (:data:`DUAL_FORMS`).
    """
    return _dual(p_mu, p_nu, phi_x, phi_y, costs, gamma, form, want_gradient=False)[0]


def dual_gradient(
    p_mu: ArrayLike,
    p_nu: ArrayLike,
    phi_x: ArrayLike,
    phi_y: ArrayLike,
    costs: ArrayLike,
    gamma: float,
    *,
    form: DualForm = "exp",
) -> tuple[np.ndarray, np.ndarray]:
    """Lemma C.2: gradient of :func:`dual_objective` (same ``form``) in (p_μ, p_ν).

    Exp form: ``E_{μ⊗ν}[(1 − exp((λ1(x) − λ2(y) − C(x, y))/γ)) · (φ(x), −φ(y))]``;
    log-partition form: the same with the exp weights normalised into the softmax plan π_p,
    ``(E_μ φ − E_{π_p} φ(x), −E_ν φ + E_{π_p} φ(y))``. Computed with the (n, m) weight matrix
    contracted against the features (no loop over pairs).

    Returns:
        ``(grad_mu, grad_nu)``, each of shape (D,).
    """
    _, grad_mu, grad_nu = _dual(p_mu, p_nu, phi_x, phi_y, costs, gamma, form, want_gradient=True)
    return grad_mu, grad_nu


def log_partition_dual(
    p_mu: ArrayLike,
    p_nu: ArrayLike,
    phi_x: ArrayLike,
    phi_y: ArrayLike,
    costs: ArrayLike,
    gamma: float,
) -> tuple[float, np.ndarray, np.ndarray]:
    """The log-partition form (what Algorithm 1 maximises here) and its gradient, in one pass:
    :func:`dual_objective` and :func:`dual_gradient` with ``form="log_partition"``.

    Args: as :func:`dual_objective`.

    Returns:
        ``(value, grad_mu (D,), grad_nu (D,))``.
    """
    return _dual(p_mu, p_nu, phi_x, phi_y, costs, gamma, "log_partition", want_gradient=True)


@functools.lru_cache(maxsize=8)
def unit_features(input_dim: int, num_features: int, seed: int) -> RandomFeatures:
    """Unit-bandwidth feature map; deterministic, so caching it is only a speed-up."""
    return RandomFeatures(input_dim, num_features, bandwidth=1.0, seed=seed)
