"""The random-feature Wasserstein dual in JAX, where a gradient must flow through λ into a
policy (the WD trust region of :mod:`bges.pg.trpo`, BGPG of :mod:`bges.pg.bgpg`).

The test functions are linear in random Fourier features of the RBF kernel
exp(−‖x − y‖²/σ²), λ = φ(x)ᵀp (Sec. 3.2, Eq. 5; :func:`wd_features`, :func:`phi`), the cost
is C = ‖x − y‖² (:func:`sqeuclidean_cost`), and the dual is its exp form (Eq. 12 with β = 1)

    E_μ λ1 − E_ν λ2 − γ E_{μ⊗ν} exp((λ1(x) − λ2(y) − C(x, y))/γ) + γ,

whose gradient in p is Lemma C.2's (by autodiff), on two kinds of data:

- :func:`dual_per_state` (:func:`dual_from_features`): a batch of independent problems, one
  per state, with uniform weights (the WD trust region);
- :func:`weighted_dual`: one problem between weighted point sets (BGPG).

Both compute the exponent with :func:`_exponent` (capped at ``_EXP_CAP``: no overflow), so
another form of the dual (the log-partition form of :mod:`bges.behavior.dual`, the NumPy
dual BGES uses) changes only the term that averages exp of it. :func:`sinkhorn` is the
exact entropic OT in the log domain (the particle trust region). ``tests/test_trpo.py``
checks the per-state dual against an exact entropic OT solver, ``tests/test_dual.py`` both
duals against the NumPy one.

The features' cosines are most of a WD trust-region step's time, and XLA's CPU cosine (and
sine, in the gradient) costs ≈ 7 ns an element: :func:`fast_cos` is a range reduction and a
polynomial that XLA fuses and vectorises, ≈ 10 × faster, within 1e-6 of ``jnp.cos``
(``tests/test_trpo.py``).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "c_transform",
    "dual_from_features",
    "dual_per_state",
    "fast_cos",
    "gaussian_w2",
    "phi",
    "semi_dual",
    "sinkhorn",
    "sinkhorn_potential",
    "sqeuclidean_cost",
    "wd_features",
    "weighted_dual",
]

_EXP_CAP = 50.0  # the exp-form dual's exponent is capped here (e^50 ≈ 5e21): no overflow


def wd_features(
    rng: np.random.Generator, act_dim: int, num_features: int, width: float
) -> tuple[np.ndarray, np.ndarray]:
    """(W (a, D), b (D,)) of φ(a) = sqrt(2/D) cos(aW + b) ≈ the kernel exp(−‖x − y‖²/σ²):
    frequencies N(0, 2/σ²) (not N(0, 1/σ²), which would be exp(−‖x − y‖²/2σ²))."""
    w = rng.standard_normal((act_dim, num_features)) * (math.sqrt(2.0) / width)
    b = rng.uniform(0.0, 2.0 * math.pi, size=num_features)
    return w, b


# 2π as a short head (8 significant bits: k·head is exact for |k| < 2^15) and its tail, so
# that z − 2πk loses nothing to rounding (Cody and Waite's reduction)
_TWO_PI_HEAD = 6.28125
_TWO_PI_TAIL = 2.0 * math.pi - _TWO_PI_HEAD
# Taylor coefficients in r² of cos r (to r^20) and of sin(r)/r (to r^18): on [−π, π] the
# truncation errors are below 4e-9 and 4e-10
_COS = [(-1.0) ** n / math.factorial(2 * n) for n in range(11)]
_SIN = [(-1.0) ** n / math.factorial(2 * n + 1) for n in range(10)]


def _reduce(z: jnp.ndarray) -> jnp.ndarray:
    """z − 2πk ∈ [−π, π] with k the nearest integer to z / 2π (|z| < 2e5)."""
    k = jnp.round(z * (1.0 / (2.0 * math.pi)))
    return (z - k * _TWO_PI_HEAD) - k * _TWO_PI_TAIL


def _horner(coefficients: list[float], r2: jnp.ndarray) -> jnp.ndarray:
    out = jnp.full_like(r2, coefficients[-1])
    for c in reversed(coefficients[:-1]):
        out = out * r2 + c
    return out


@jax.custom_jvp
def fast_cos(z: jnp.ndarray) -> jnp.ndarray:
    """cos z for |z| < 2e5, elementwise: within 1e-6 of ``jnp.cos`` in float32 (its
    derivative, −sin z, likewise)."""
    r = _reduce(z)
    return _horner(_COS, r * r)


@fast_cos.defjvp
def _fast_cos_jvp(primals, tangents):
    (z,), (dz,) = primals, tangents
    r = _reduce(z)
    r2 = r * r
    return _horner(_COS, r2), -(r * _horner(_SIN, r2)) * dz


def phi(z: jnp.ndarray, w: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """φ(z) = sqrt(2/D) cos(zW + b), (..., a) → (..., D)."""
    return jnp.sqrt(2.0 / w.shape[1]) * fast_cos(z @ w + b)


def sqeuclidean_cost(x: jnp.ndarray, y: jnp.ndarray) -> jnp.ndarray:
    """C_ij = ‖x_i − y_j‖²: x (..., n, a), y (..., m, a) → (..., n, m)."""
    return jnp.sum((x[..., :, None, :] - y[..., None, :, :]) ** 2, axis=-1)


def _exponent(l1: jnp.ndarray, l2: jnp.ndarray, cost: jnp.ndarray, gamma: float) -> jnp.ndarray:
    """Z = (λ1(x_i) − λ2(y_j) − C_ij)/γ, capped at ``_EXP_CAP``: l1 (..., n), l2 (..., m),
    cost (..., n, m) → (..., n, m)."""
    return jnp.minimum((l1[..., :, None] - l2[..., None, :] - cost) / gamma, _EXP_CAP)


def dual_per_state(
    p1: jnp.ndarray,
    p2: jnp.ndarray,
    x: jnp.ndarray,
    y: jnp.ndarray,
    w: jnp.ndarray,
    b: jnp.ndarray,
    gamma: float,
) -> jnp.ndarray:
    """The exp-form dual of WD_γ at every state (Eq. 12 with β = 1), shape (S,).

    ``x`` (S, M, a) samples of μ_s (the old policy), ``y`` (S, M, a) of ν_s (π_θ); λ1 = φ p1,
    λ2 = φ p2 with p1, p2 (S, D). Each value is a lower bound on that state's WD_γ.
    """
    return dual_from_features(p1, p2, phi(x, w, b), x, y, w, b, gamma)


def dual_from_features(p1, p2, phi_x, x, y, w, b, gamma) -> jnp.ndarray:
    """:func:`dual_per_state` with the features φ(x) (S, M, D) of the samples x given."""
    l1 = jnp.einsum("smd,sd->sm", phi_x, p1)
    l2 = jnp.einsum("smd,sd->sm", phi(y, w, b), p2)
    expo = _exponent(l1, l2, sqeuclidean_cost(x, y), gamma)  # (S, M, M)
    return l1.mean(1) - l2.mean(1) - gamma * jnp.exp(expo).mean((1, 2)) + gamma


def weighted_dual(p1, p2, phi_x, phi_y, x, y, wx, wy, gamma) -> jnp.ndarray:
    """The exp-form dual of WD_γ between weighted point sets (Eq. 12 with β = 1):

    Σ_i wx_i λ1(x_i) − Σ_j wy_j λ2(y_j) − γ Σ_ij wx_i wy_j exp((λ1(x_i) − λ2(y_j) − C_ij)/γ) + γ,

    C_ij = ‖x_i − y_j‖²,

    with λ1 = phi_x p1, λ2 = phi_y p2; x (n, d), y (m, d), weights summing to 1. A lower bound
    on WD_γ for every p1, p2.
    """
    l1, l2 = phi_x @ p1, phi_y @ p2
    expo = _exponent(l1, l2, sqeuclidean_cost(x, y), gamma)
    return wx @ l1 - wy @ l2 - gamma * (wx @ jnp.exp(expo) @ wy) + gamma


def sinkhorn(x: jnp.ndarray, y: jnp.ndarray, gamma: float, iters: int):
    """Entropic OT between the particle sets of every state, in the log domain.

    ``x``, ``y`` (S, M, a) with uniform weights, cost ‖x − y‖². Returns the plans (S, M, M)
    after ``iters`` Sinkhorn iterations and WD_γ = ⟨π, C⟩ + γ KL(π ‖ μ⊗ν) per state (S,).
    """
    cost = sqeuclidean_cost(x, y)
    log_w = -math.log(x.shape[1])

    def body(_, fg):
        f, g = fg
        f = -gamma * jax.nn.logsumexp((g[:, None, :] - cost) / gamma + log_w, axis=2)
        g = -gamma * jax.nn.logsumexp((f[:, :, None] - cost) / gamma + log_w, axis=1)
        return f, g

    zeros = jnp.zeros(x.shape[:2], x.dtype)
    f, g = jax.lax.fori_loop(0, iters, body, (zeros, zeros))
    log_plan = (f[:, :, None] + g[:, None, :] - cost) / gamma + 2 * log_w
    plan = jnp.exp(log_plan)
    value = jnp.sum(plan * cost, axis=(1, 2)) + gamma * jnp.sum(plan * (log_plan - 2 * log_w),
                                                                axis=(1, 2))  # fmt: skip
    return plan, value


# -- the log-partition dual on the support, solved by Sinkhorn ------------------------------


def c_transform(f: jnp.ndarray, cost: jnp.ndarray, log_wx: jnp.ndarray, gamma) -> jnp.ndarray:
    """λ2's exact maximiser given λ1 (the soft c-transform), at every y:

    λ2ᶜ(y_j) = γ log Σ_i wx_i exp((λ1(x_i) − C(x_i, y_j))/γ),

    ``f`` (..., n) the values λ1(x_i), ``cost`` (..., n, m), ``log_wx`` (..., n) → (..., m).
    With it the log-partition term of the dual is 0 (every column of the plan sums to 1)."""
    z = (f[..., :, None] - cost) / gamma + log_wx[..., :, None]
    return gamma * jax.nn.logsumexp(z, axis=-2)


def semi_dual(f, cost, log_wx, wx, wy, gamma) -> jnp.ndarray:
    """The log-partition dual at λ2 = λ1's soft c-transform:

    V(λ1) = Σ_i wx_i λ1(x_i) − Σ_j wy_j λ2ᶜ(y_j)   (..., ),

    a lower bound on WD_γ(μ, ν) for every λ1 (weak duality), equal to it at the optimum
    (:func:`sinkhorn_potential`'s fixed point). Differentiated in y at fixed λ1 it is the
    envelope gradient ∂WD_γ/∂y_j = Σ_i π_ij ∂C(x_i, y_j)/∂y_j, exact at the optimum."""
    return jnp.sum(wx * f, -1) - jnp.sum(wy * c_transform(f, cost, log_wx, gamma), -1)


def sinkhorn_potential(f, cost, log_wx, log_wy, gamma, iters: int) -> jnp.ndarray:
    """λ1 on μ's support after ``iters`` Sinkhorn iterations from ``f`` (a warm start):
    each is an exact block-coordinate ascent step of the log-partition dual, first in λ2
    (:func:`c_transform`), then in λ1 (its transform back,
    λ1(x_i) = −γ log Σ_j wy_j exp((−λ2(y_j) − C_ij)/γ)). ``f`` (..., n), ``cost``
    (..., n, m), log-weights (..., n), (..., m). :func:`semi_dual` never decreases along them."""

    def body(_, f):
        g = c_transform(f, cost, log_wx, gamma)
        z = (-g[..., None, :] - cost) / gamma + log_wy[..., None, :]
        return -gamma * jax.nn.logsumexp(z, axis=-1)

    return jax.lax.fori_loop(0, iters, body, f)


def gaussian_w2(mean_a, log_std_a, mean_b, log_std_b, scale=None) -> jnp.ndarray:
    """W2² between diagonal Gaussians N(mean_a, diag σ_a²) and N(mean_b, diag σ_b²) in closed
    form, ‖m_a − m_b‖² + ‖σ_a − σ_b‖², with each coordinate divided by ``scale`` (a whitened
    cost) when given: means (..., a), log-stds (a,) or (..., a) → (...)."""
    dm = mean_a - mean_b
    ds = jnp.exp(log_std_a) - jnp.exp(log_std_b)
    if scale is not None:
        dm, ds = dm / scale, ds / scale
    return jnp.sum(dm**2, -1) + jnp.sum(jnp.broadcast_to(ds, dm.shape) ** 2, -1)
