"""The random-feature Wasserstein dual in JAX, where a gradient must flow through λ into a
policy (the WD trust region of :mod:`bges.trpo`, BGPG).

The test functions are linear in random Fourier features of the RBF kernel
exp(−‖x − y‖²/σ²), λ = φ(x)ᵀp (Sec. 3.2, Eq. 5); :func:`dual_per_state` is the exp form of
the dual (Eq. 12 with β = 1), whose gradient in p is Lemma C.2's, for a batch of independent
problems (one per state) at once. The NumPy estimator of :mod:`bges.dual` is the one BGES
uses; ``tests/test_trpo.py`` checks this one against an exact entropic OT solver.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

__all__ = ["dual_from_features", "dual_per_state", "phi", "wd_features"]

_EXP_CAP = 50.0  # the exp-form dual's exponent is capped here (e^50 ≈ 5e21): no overflow


def wd_features(
    rng: np.random.Generator, act_dim: int, num_features: int, width: float
) -> tuple[np.ndarray, np.ndarray]:
    """(W (a, D), b (D,)) of φ(a) = sqrt(2/D) cos(aW + b) ≈ the kernel exp(−‖x − y‖²/σ²):
    frequencies N(0, 2/σ²) (not N(0, 1/σ²), which would be exp(−‖x − y‖²/2σ²))."""
    w = rng.standard_normal((act_dim, num_features)) * (math.sqrt(2.0) / width)
    b = rng.uniform(0.0, 2.0 * math.pi, size=num_features)
    return w, b


def phi(z: jnp.ndarray, w: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    return jnp.sqrt(2.0 / w.shape[1]) * jnp.cos(z @ w + b)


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
