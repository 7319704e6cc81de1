"""Baseline behavioural regularisers for the paper's Fig. 6 comparison (App. A.1).

Hellinger, Jensen–Shannon, KL and total variation, behind the same interface as
:class:`bges.behavior.wasserstein.WassersteinRegularizer`: ``update(x, y) -> float``,
``scores(x) -> (n,)``, ``state_dict`` / ``load_state_dict``.
:func:`bges.behavior.regularizers.make_regularizer`
builds any of them, or the WD one, by name.

What a score is (Alg. 7 step 5 with D instead of WD)
----------------------------------------------------
Each perturbed policy k is scored by the divergence between *its own* behaviour
distribution and the reference's,

    score_k = D_f(P_k ‖ Q),   P_k = N(x_k, h² I),   Q = (1/m) Σ_j N(y_j, h² I),

i.e. its embedding x_k smoothed by the same Gaussian kernel as the kernel density estimate Q
of the reference embeddings y_1 … y_m. A score depends on x_k and the reference alone (not
on where the other perturbations landed), is 0 only where P_k = Q (a one-point reference
at x_k) and grows as x_k leaves the reference's mass: a perturbation that goes back toward
the previous policies scores less than one that stays, which scores less than one that goes
further. ``update(x, y)`` fits Q to y and returns the mean score of the x_k, which by joint
convexity of f-divergences bounds D_f(P̂ ‖ Q) of the whole population from above.

Bandwidth rule (from the reference alone)
-----------------------------------------
``h = bandwidth · median_{i<j} ‖y_i − y_j‖ · m^(−1/(d+4))``: the median heuristic (the
reference's own distance scale, which already grows like √d) shrunk by Scott's sample-size
factor (≈ 1 in high dimension, ≈ Silverman's rule in 1-D). When the reference has fewer than
two distinct points (the first iteration of BGES, whose reference is θ_0's single
embedding) the median distance from the x_k to the reference stands in; with a one-point
reference every f-divergence between P_k and Q is an increasing function of ‖x_k − y‖ / h,
so the ranking of the scores does not depend on that choice.

Estimator
---------
D_f(P‖Q) = ∫ q f(p/q) is estimated by importance sampling from the mixture M = ½P + ½Q,

    D_f ≈ ½ E_{z∼P_k} h(ℓ(z)) + ½ E_{z∼Q} h(ℓ(z)),   ℓ = log p_k − log q,
    h(ℓ) = 2 f(e^ℓ) / (1 + e^ℓ),

with S common standard-normal draws ξ_s (antithetic pairs, seeded by the update count):
z = x_k + h ξ_s for P_k and z = y_i + h ξ_s for Q. Because P_k and the components of Q share
the kernel width, ‖ξ‖² cancels from ℓ and only the projections ξ_s·(x_k − y_j) / h enter:

    ℓ(x_k + hξ_s) = ξ_s·u_k − LSE_j(−‖u_k − v_j‖²/2 + ξ_s·v_j) + log m,
    ℓ(y_i + hξ_s) = −‖u_k − v_i‖²/2 + ξ_s·u_k − LSE_j(−‖v_i − v_j‖²/2 + ξ_s·v_j) + log m,

in units of h (u = (x − c)/h, v = (y − c)/h, c the reference mean), so the cost is one
(S, d) projection of the points and (n, m, S) log-sum-exps, whatever d is, and nothing under-
or overflows in d = 8000 or with values in the hundreds. The common draws make every score
a smooth, deterministic function of x_k within an update. Each generator is normalised so
that f(1) = f'(1) = 0, which makes every integrand ≥ 0 and 0 where p = q:

=========  =====================================  ===========================================
name       divergence                             h(ℓ)
=========  =====================================  ===========================================
hellinger  H² = ½∫(√p − √q)²  ∈ [0, 1]            (1 − a)² / (1 + a²),  a = e^(−|ℓ|/2)
js         JS = ½KL(P‖M) + ½KL(Q‖M) ∈ [0, log 2]  σ(ℓ)·ℓ − softplus(ℓ) + log 2
kl         KL(P‖Q)                                2(σ(ℓ)·ℓ − tanh(ℓ/2))
tv         TV = ½∫|p − q|  ∈ [0, 1]               |tanh(ℓ/2)|
=========  =====================================  ===========================================

Sampling from the mixture (rather than from P_k alone) counts the mass of Q where P_k has
none and keeps h bounded (by 1, log 2 and 1) for Hellinger, JS and TV; KL's grows like 2ℓ.
So when x_k is far from every y_j (ℓ → ±∞ at the samples), Hellinger, JS and TV saturate at
their maxima and stop telling a far perturbation from a farther one, while KL keeps growing
with the squared distance in units of h: that saturation is the paper's argument for the WD.

When m exceeds ``max_samples`` the kernel centres of Q are a random subset of that size.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from bges.behavior.geometry import squared_distances, validate_point_sets, validate_points

__all__ = [
    "DIVERGENCES",
    "HellingerRegularizer",
    "JensenShannonRegularizer",
    "KDEDivergenceRegularizer",
    "KLRegularizer",
    "TVRegularizer",
    "divergence_integrand",
]

DIVERGENCES = ("hellinger", "js", "kl", "tv")
_CHUNK_ELEMENTS = 1 << 21
_LOG2 = math.log(2.0)


def _sigmoid(t: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * t))


def divergence_integrand(log_ratio: ArrayLike, divergence: str) -> np.ndarray:
    """Mixture-sampled integrand h(ℓ) = 2 f(r) / (1 + r) of an f-divergence, r = e^ℓ.

    Args:
        log_ratio: ℓ = log p(z) − log q(z) at points z, any shape.
        divergence: one of :data:`DIVERGENCES` (see the module docstring's table).

    Returns:
        h(ℓ), same shape, ≥ 0 and 0 at ℓ = 0; finite for every finite ℓ.
    """
    ell = np.asarray(log_ratio, dtype=np.float64)
    if divergence == "tv":
        return np.abs(np.tanh(0.5 * ell))
    if divergence == "hellinger":
        a = np.exp(-0.5 * np.abs(ell))
        return (1.0 - a) ** 2 / (1.0 + a * a)
    if divergence == "js":
        return np.maximum(_sigmoid(ell) * ell - np.logaddexp(0.0, ell) + _LOG2, 0.0)
    if divergence == "kl":
        return np.maximum(2.0 * (_sigmoid(ell) * ell - np.tanh(0.5 * ell)), 0.0)
    raise ValueError(f"unknown divergence {divergence!r}; expected one of {DIVERGENCES}")


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    top = a.max(axis=axis, keepdims=True)
    return np.squeeze(top, axis) + np.log(np.exp(a - top).sum(axis=axis))


def _median_distance(a: np.ndarray, b: np.ndarray | None = None) -> float:
    """Median Euclidean distance over distinct pairs of ``a`` (or over a × b); 0 if none."""
    if b is None:
        if a.shape[0] < 2:
            return 0.0
        sq = squared_distances(a, a)[np.triu_indices(a.shape[0], k=1)]
    else:
        sq = squared_distances(a, b).ravel()
    return float(np.sqrt(np.median(sq)))


class KDEDivergenceRegularizer:
    """Per-policy f-divergence between a kernel-smoothed embedding and the reference KDE.

    See the module docstring for the score, the bandwidth rule and the estimator.

    Args:
        input_dim: d, embedding dimension.
        divergence: one of :data:`DIVERGENCES`.
        seed: seed of the standard-normal draws and of the reference subsample.
        bandwidth: multiplier of the median-heuristic × Scott bandwidth.
        max_samples: most kernel centres kept for Q.
        num_samples: S, common draws per point of the Monte Carlo estimate (even).

    State: the reference's kernel centres in units of h (v (m, d)), their mean c (d,), the
    kernel width h, the update count (it seeds the draws) and the last estimate.
    """

    def __init__(
        self,
        input_dim: int,
        divergence: str = "hellinger",
        seed: int = 0,
        *,
        bandwidth: float = 1.0,
        max_samples: int = 1000,
        num_samples: int = 64,
    ) -> None:
        if int(input_dim) != input_dim or input_dim < 1:
            raise ValueError(f"input_dim must be a positive integer, got {input_dim!r}")
        if divergence not in DIVERGENCES:
            raise ValueError(f"unknown divergence {divergence!r}; expected one of {DIVERGENCES}")
        if not (np.isfinite(bandwidth) and bandwidth > 0):
            raise ValueError(f"bandwidth must be a finite positive number, got {bandwidth!r}")
        if int(max_samples) != max_samples or max_samples < 1:
            raise ValueError(f"max_samples must be a positive integer, got {max_samples!r}")
        if int(num_samples) != num_samples or num_samples < 2 or num_samples % 2:
            raise ValueError(f"num_samples must be an even integer >= 2, got {num_samples!r}")
        self.input_dim = int(input_dim)
        self.divergence = divergence
        self.seed = int(seed)
        self.bandwidth = float(bandwidth)
        self.max_samples = int(max_samples)
        self.num_samples = int(num_samples)
        self.num_updates = 0
        self.center = np.zeros(self.input_dim)
        self.kernel_width = 1.0
        self.last_value = 0.0
        self._reference = np.zeros((0, self.input_dim))
        self._derived: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    @classmethod
    def from_config(cls, cfg: Any, input_dim: int) -> KDEDivergenceRegularizer:
        """The regulariser of a run config, seeded by the run seed (no other key applies)."""
        if cls is KDEDivergenceRegularizer:
            return cls(input_dim, cfg.regularizer, seed=cfg.seed)
        return cls(input_dim, seed=cfg.seed)

    # -- the reference density Q ------------------------------------------------------------
    def _draws(self) -> np.ndarray:
        """(S, d) antithetic standard-normal draws of the current update."""
        rng = np.random.default_rng([self.seed, self.num_updates - 1, 1])
        half = rng.standard_normal((self.num_samples // 2, self.input_dim))
        return np.concatenate([half, -half])

    def _reference_terms(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ξ (S, d), the projections ξ_s·v_j (m, S) and LQ (m, S) = log q at y_i + hξ_s
        up to the terms that cancel (see the module docstring); computed once per update."""
        if self._derived is None:
            xi = self._draws()
            v = self._reference
            proj_v = v @ xi.T
            lq = np.empty_like(proj_v)
            rows = max(1, _CHUNK_ELEMENTS // (v.shape[0] * self.num_samples))
            for s in range(0, v.shape[0], rows):
                logits = -0.5 * squared_distances(v[s : s + rows], v)[:, :, None] + proj_v[None]
                lq[s : s + rows] = _logsumexp(logits, axis=1)
            self._derived = (xi, proj_v, lq)
        return self._derived

    def update(self, x: ArrayLike, y: ArrayLike) -> float:
        """Fit Q to the reference y; return the mean score of the perturbed policies x.

        Args:
            x: (n, d) embeddings of the perturbed policies.
            y: (m, d) reference embeddings.

        Returns:
            ``mean_k D_f(P_k ‖ Q)`` (≥ 0), see the module docstring.
        """
        x, y = validate_point_sets(x, y)
        if x.shape[1] != self.input_dim:
            raise ValueError(f"expected embeddings of dimension {self.input_dim}, got {x.shape[1]}")
        rng = np.random.default_rng([self.seed, self.num_updates])
        if y.shape[0] > self.max_samples:
            y = y[np.sort(rng.choice(y.shape[0], size=self.max_samples, replace=False))]
        center = y.mean(0)
        yc, xc = y - center, x - center
        median = _median_distance(yc)
        if not median > 1e-12 * max(1.0, float(np.abs(yc).max())):
            median = _median_distance(xc, yc)  # fewer than two distinct reference points
        m, d = y.shape
        width = self.bandwidth * median * m ** (-1.0 / (d + 4))
        self.kernel_width = width if width > 1e-12 else 1.0  # every point equal: any width
        self.center = center
        self._reference = yc / self.kernel_width
        self.num_updates += 1
        self._derived = self._last = None
        scores = self.scores(x)
        self._last = (x.copy(), scores)
        self.last_value = float(scores.mean())
        return self.last_value

    def scores(self, x: ArrayLike) -> np.ndarray:
        """Per-perturbed-policy scores ``D_f(P_k ‖ Q)`` (≥ 0; Alg. 7 step 5).

        Args:
            x: (n, d) embeddings.

        Returns:
            (n,) scores: each depends on x_k and the reference alone and grows as x_k moves
            away from the reference's mass.
        """
        if self.num_updates == 0:
            raise RuntimeError("call update(x, y) before scores(x)")
        x = validate_points(x, "x")
        if x.shape[1] != self.input_dim:
            raise ValueError(f"expected embeddings of dimension {self.input_dim}, got {x.shape[1]}")
        if self._last is not None and np.array_equal(x, self._last[0]):
            return self._last[1].copy()
        xi, proj_v, lq = self._reference_terms()
        u = (x - self.center) / self.kernel_width
        v = self._reference
        proj_u = u @ xi.T  # (n, S)
        dist = squared_distances(u, v)  # (n, m)
        log_m = math.log(v.shape[0])
        out = np.empty(x.shape[0])
        rows = max(1, _CHUNK_ELEMENTS // (v.shape[0] * self.num_samples))
        for s in range(0, x.shape[0], rows):
            d_blk, pu = dist[s : s + rows], proj_u[s : s + rows]
            # z = x_k + hξ_s (samples of P_k): log p_k − log q
            ell_p = pu + log_m - _logsumexp(-0.5 * d_blk[:, :, None] + proj_v[None], axis=1)
            # z = y_i + hξ_s (samples of Q)
            ell_q = -0.5 * d_blk[:, :, None] + pu[:, None, :] - lq[None] + log_m
            h_p = divergence_integrand(ell_p, self.divergence).mean(1)
            h_q = divergence_integrand(ell_q, self.divergence).mean((1, 2))
            out[s : s + rows] = 0.5 * (h_p + h_q)
        return out

    # -- checkpoints -------------------------------------------------------------------------
    def state_dict(self) -> dict[str, np.ndarray | float | int | str]:
        """Arrays and JSON-able scalars only; restoring continues bit-for-bit."""
        return {
            "kind": self.divergence,
            "input_dim": self.input_dim,
            "seed": self.seed,
            "bandwidth": self.bandwidth,
            "max_samples": self.max_samples,
            "num_samples": self.num_samples,
            "num_updates": self.num_updates,
            "center": self.center.copy(),
            "kernel_width": self.kernel_width,
            "last_value": self.last_value,
            "reference": self._reference.copy(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict` of a regulariser of the same kind and dimension."""
        missing = [k for k in self.state_dict() if k not in state]
        if missing:
            raise ValueError(f"state dict lacks keys {missing}")
        if state["kind"] != self.divergence:
            raise ValueError(
                f"state dict is for a {state['kind']!r} regularizer, not {self.divergence!r}"
            )
        if int(state["input_dim"]) != self.input_dim:
            raise ValueError(
                f"state dict has input_dim={state['input_dim']!r}, expected {self.input_dim}"
            )
        center = np.asarray(state["center"], dtype=np.float64)
        reference = np.asarray(state["reference"], dtype=np.float64)
        if center.shape != (self.input_dim,):
            raise ValueError(f"state dict entry 'center' has shape {center.shape}")
        if reference.size and reference.shape[-1:] != (self.input_dim,):
            raise ValueError(f"state dict entry 'reference' has shape {reference.shape}")
        self.seed = int(state["seed"])
        self.bandwidth = float(state["bandwidth"])
        self.max_samples = int(state["max_samples"])
        self.num_samples = int(state["num_samples"])
        self.num_updates = int(state["num_updates"])
        self.center = center.copy()
        self.kernel_width = float(state["kernel_width"])
        self.last_value = float(state["last_value"])
        self._reference = reference.reshape(-1, self.input_dim).copy()
        self._derived = None
        self._last = None


class HellingerRegularizer(KDEDivergenceRegularizer):
    """Squared Hellinger distance H²(P, Q) (see :class:`KDEDivergenceRegularizer`)."""

    def __init__(self, input_dim: int, seed: int = 0, **kwargs: Any) -> None:
        super().__init__(input_dim, "hellinger", seed, **kwargs)


class JensenShannonRegularizer(KDEDivergenceRegularizer):
    """Jensen–Shannon divergence JS(P, Q) in nats (see :class:`KDEDivergenceRegularizer`)."""

    def __init__(self, input_dim: int, seed: int = 0, **kwargs: Any) -> None:
        super().__init__(input_dim, "js", seed, **kwargs)


class KLRegularizer(KDEDivergenceRegularizer):
    """KL(P ‖ Q), P = perturbed, Q = reference (see :class:`KDEDivergenceRegularizer`)."""

    def __init__(self, input_dim: int, seed: int = 0, **kwargs: Any) -> None:
        super().__init__(input_dim, "kl", seed, **kwargs)


class TVRegularizer(KDEDivergenceRegularizer):
    """Total variation TV(P, Q) (see :class:`KDEDivergenceRegularizer`)."""

    def __init__(self, input_dim: int, seed: int = 0, **kwargs: Any) -> None:
        super().__init__(input_dim, "tv", seed, **kwargs)
