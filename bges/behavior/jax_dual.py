"""The random-feature Wasserstein dual in JAX, where a gradient must flow through λ into a
policy (the WD trust region of :mod:`bges.pg.trpo`, BGPG).

The test functions are linear in random Fourier features of the RBF kernel
exp(−‖x − y‖²/σ²), λ = φ(x)ᵀp (Sec. 3.2, Eq. 5); :func:`dual_per_state` is the exp form of
the dual (Eq. 12 with β = 1), whose gradient in p is Lemma C.2's, for a batch of independent
problems (one per state) at once. The NumPy estimator of :mod:`bges.behavior.dual` is the one BGES
uses; ``tests/test_trpo.py`` checks this one against an exact entropic OT solver.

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

__all__ = ["dual_from_features", "dual_per_state", "fast_cos", "phi", "wd_features"]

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
    cost = jnp.sum((x[:, :, None, :] - y[:, None, :, :]) ** 2, axis=-1)  # (S, M, M)
    expo = jnp.minimum((l1[:, :, None] - l2[:, None, :] - cost) / gamma, _EXP_CAP)
    return l1.mean(1) - l2.mean(1) - gamma * jnp.exp(expo).mean((1, 2)) + gamma
