"""Baseline behavioural regularisers for the paper's Fig. 6 comparison (App. A.1).

Hellinger, Jensen–Shannon, KL and total variation between the distribution P of the
perturbed policies' embeddings (samples x) and the reference distribution Q (samples y),
behind the same interface as :class:`bges.wasserstein.WassersteinRegularizer`:
``update(x, y) -> float``, ``scores(x) -> (n,)``, ``state_dict`` / ``load_state_dict``.
:func:`make_regularizer` builds any of them, or the WD one, by name.

Estimator (and why)
-------------------
These are f-divergences, D_f(P‖Q) = ∫ q f(p/q), so they need densities. We use Gaussian
kernel density estimates p̂, q̂ on the inputs standardised as for the WD (pooled centre, one
scalar scale = pooled RMS radius), with one bandwidth for both,

    h = bandwidth · median pairwise distance of the pooled points · N^(−1/(d+4)),

the median heuristic (the data's own distance scale, which already accounts for the
dimension: squared distances grow ∝ d) shrunk by Scott's sample-size factor (≈ 1 in high
dimension, ≈ Silverman's rule in 1-D). Normalising constants of the kernels cancel in the
ratio r = p̂/q̂, which is computed in log space (ℓ = log r by log-sum-exp), so nothing
underflows or overflows even in d = 1000 with values in the hundreds.

The integral is estimated by importance sampling from the mixture M = ½P + ½Q, whose
samples are exactly x ∪ y (weights 1/(2n), 1/(2m)):

    D_f ≈ ½ mean_k h(ℓ(x_k)) + ½ mean_j h(ℓ(y_j)),   h = (q/m) f(r) = 2 f(r) / (1 + r),

with each generator normalised so that f(1) = f'(1) = 0 (adding c(r − 1) does not change
D_f), which makes every per-point contribution ≥ 0 and exactly 0 where p̂ = q̂:

=========  =====================================  ===========================================
name       divergence                             h(ℓ)
=========  =====================================  ===========================================
hellinger  H² = ½∫(√p − √q)²  ∈ [0, 1]            (1 − a)² / (1 + a²),  a = e^(−|ℓ|/2)
js         JS = ½KL(P‖M) + ½KL(Q‖M) ∈ [0, log 2]  σ(ℓ)·ℓ − softplus(ℓ) + log 2
kl         KL(P‖Q)                                2(σ(ℓ)·ℓ − tanh(ℓ/2))
tv         TV = ½∫|p − q|  ∈ [0, 1]               |tanh(ℓ/2)|
=========  =====================================  ===========================================

Why the mixture and not E_P[f(r)/r] with the x samples alone: the latter misses the mass of
Q where P has none (it reports ½ instead of 1 for the TV of disjoint sets) and its
integrands grow like 1/r. With the mixture h is bounded for Hellinger, JS and TV (by 1,
log 2, 1) and grows only like 2ℓ for KL, identical sets give exactly 0, and disjoint sets
give the right limits. Each kernel density includes the evaluation point's own kernel
(no leave-one-out), which is what makes identical sets give exactly 0.

Per-policy score (Alg. 7 step 5 with D instead of WD): ``score_k = ½ h(ℓ(x_k)) +
½ mean_j h(ℓ(y_j))``, the contribution of x_k plus the reference term, so the scores of the
update's x average exactly to its estimate; larger = farther from the reference.

When n or m exceed ``max_samples`` the kernel centres (and the reference term's points) are a
random subset of that size; per-point scores are still computed for every x.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from bges.wasserstein import (
    WassersteinRegularizer,
    pooled_standardization,
    squared_distances,
    validate_point_sets,
    validate_points,
)

__all__ = [
    "DIVERGENCES",
    "REGULARIZERS",
    "HellingerRegularizer",
    "JensenShannonRegularizer",
    "KDEDivergenceRegularizer",
    "KLRegularizer",
    "TVRegularizer",
    "divergence_integrand",
    "make_regularizer",
]

DIVERGENCES = ("hellinger", "js", "kl", "tv")
REGULARIZERS = ("wd", *DIVERGENCES)
# keywords of the WD regularizer that have no meaning for a density-ratio divergence;
# make_regularizer drops them so that one configuration can build every regulariser.
_WD_ONLY_KEYWORDS = (
    "gamma",
    "cost",
    "num_features",
    "steps",
    "lr",
    "warm_start",
    "relative_gamma",
)
_CHUNK_ELEMENTS = 1 << 22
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


def _log_kde(points: np.ndarray, centres: np.ndarray, bandwidth: float) -> np.ndarray:
    """(len(points),) log of the mean Gaussian kernel exp(−‖z − c‖²/(2h²)) over the centres.

    Unnormalised (the (2πh²)^(d/2) factor cancels in density ratios); row chunks bound memory.
    """
    out = np.empty(points.shape[0])
    rows = max(1, _CHUNK_ELEMENTS // max(1, centres.shape[0]))
    scale = -0.5 / bandwidth**2
    for s in range(0, points.shape[0], rows):
        logits = squared_distances(points[s : s + rows], centres) * scale
        top = logits.max(1)
        out[s : s + rows] = top + np.log(np.exp(logits - top[:, None]).mean(1))
    return out


def _median_distance(points: np.ndarray) -> float:
    """Median Euclidean distance over distinct pairs (0 if fewer than two points)."""
    if points.shape[0] < 2:
        return 0.0
    iu = np.triu_indices(points.shape[0], k=1)
    return float(np.sqrt(np.median(squared_distances(points, points)[iu])))


class KDEDivergenceRegularizer:
    """Kernel-density f-divergence between embedding distributions (Fig. 6 baselines).

    Args:
        input_dim: d, embedding dimension.
        divergence: one of :data:`DIVERGENCES`.
        seed: seed of the subsampling used when n or m exceed ``max_samples``.
        bandwidth: multiplier of the median-heuristic × Scott bandwidth (module docstring).
        max_samples: most kernel centres kept per set.

    State: the standardised kernel centres of the last update (x_c (n_c, d), y_c (m_c, d)),
    the standardisation (center (d,), scale), the kernel bandwidth h, the reference term and
    the last estimate.
    """

    def __init__(
        self,
        input_dim: int,
        divergence: str = "hellinger",
        seed: int = 0,
        *,
        bandwidth: float = 1.0,
        max_samples: int = 2000,
    ) -> None:
        if int(input_dim) != input_dim or input_dim < 1:
            raise ValueError(f"input_dim must be a positive integer, got {input_dim!r}")
        if divergence not in DIVERGENCES:
            raise ValueError(f"unknown divergence {divergence!r}; expected one of {DIVERGENCES}")
        if not (np.isfinite(bandwidth) and bandwidth > 0):
            raise ValueError(f"bandwidth must be a finite positive number, got {bandwidth!r}")
        if int(max_samples) != max_samples or max_samples < 1:
            raise ValueError(f"max_samples must be a positive integer, got {max_samples!r}")
        self.input_dim = int(input_dim)
        self.divergence = divergence
        self.seed = int(seed)
        self.bandwidth = float(bandwidth)
        self.max_samples = int(max_samples)
        self.num_updates = 0
        self.center = np.zeros(self.input_dim)
        self.scale = 1.0
        self.kernel_width = 1.0
        self.offset = 0.0
        self.last_value = 0.0
        self._x_centres = np.zeros((0, self.input_dim))
        self._y_centres = np.zeros((0, self.input_dim))

    def _log_ratio(self, z: np.ndarray) -> np.ndarray:
        """ℓ = log p̂ − log q̂ at standardised points z (k, d)."""
        return _log_kde(z, self._x_centres, self.kernel_width) - _log_kde(
            z, self._y_centres, self.kernel_width
        )

    def _subsample(self, rng: np.random.Generator, z: np.ndarray) -> np.ndarray:
        if z.shape[0] <= self.max_samples:
            return z
        return z[np.sort(rng.choice(z.shape[0], size=self.max_samples, replace=False))]

    def update(self, x: ArrayLike, y: ArrayLike) -> float:
        """Fit p̂ to x (perturbed policies, P) and q̂ to y (reference, Q); return D(P‖Q).

        Args:
            x: (n, d) embeddings of the perturbed policies.
            y: (m, d) reference embeddings.

        Returns:
            The mixture-sampled estimate ``½ mean_k h(ℓ(x_k)) + ½ mean_j h(ℓ(y_j))`` (≥ 0).
        """
        x, y = validate_point_sets(x, y)
        if x.shape[1] != self.input_dim:
            raise ValueError(f"expected embeddings of dimension {self.input_dim}, got {x.shape[1]}")
        rng = np.random.default_rng([self.seed, self.num_updates])
        center, scale = pooled_standardization(x, y)
        zx, zy = (x - center) / scale, (y - center) / scale
        self._x_centres = self._subsample(rng, zx)
        self._y_centres = self._subsample(rng, zy)
        pooled = np.concatenate([self._x_centres, self._y_centres])
        median = _median_distance(self._subsample(rng, pooled))
        d = self.input_dim
        width = self.bandwidth * median * pooled.shape[0] ** (-1.0 / (d + 4))
        self.kernel_width = width if width > 1e-12 else 1.0  # identical points: any width
        self.center, self.scale = center, scale
        self.offset = 0.5 * float(
            divergence_integrand(self._log_ratio(self._y_centres), self.divergence).mean()
        )
        self.num_updates += 1
        self.last_value = float(self._scores_std(zx).mean())
        return self.last_value

    def _scores_std(self, z: np.ndarray) -> np.ndarray:
        return 0.5 * divergence_integrand(self._log_ratio(z), self.divergence) + self.offset

    def scores(self, x: ArrayLike) -> np.ndarray:
        """Per-perturbed-policy scores ``½ h(ℓ(x_k)) + ½ mean_j h(ℓ(y_j))`` (≥ 0).

        Args:
            x: (n, d) embeddings.

        Returns:
            (n,) scores; for the last update's x they average to its estimate. Larger =
            farther from the reference (the densities disagree more at x_k).
        """
        if self.num_updates == 0:
            raise RuntimeError("call update(x, y) before scores(x)")
        x = validate_points(x, "x")
        if x.shape[1] != self.input_dim:
            raise ValueError(f"expected embeddings of dimension {self.input_dim}, got {x.shape[1]}")
        return self._scores_std((x - self.center) / self.scale)

    def state_dict(self) -> dict[str, np.ndarray | float | int | str]:
        """Arrays and JSON-able scalars only; restoring continues bit-for-bit."""
        return {
            "kind": self.divergence,
            "input_dim": self.input_dim,
            "seed": self.seed,
            "bandwidth": self.bandwidth,
            "max_samples": self.max_samples,
            "num_updates": self.num_updates,
            "center": self.center.copy(),
            "scale": self.scale,
            "kernel_width": self.kernel_width,
            "offset": self.offset,
            "last_value": self.last_value,
            "x_centres": self._x_centres.copy(),
            "y_centres": self._y_centres.copy(),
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
        arrays = {}
        for key in ("center", "x_centres", "y_centres"):
            arr = np.asarray(state[key], dtype=np.float64)
            if arr.shape[-1:] != (self.input_dim,):
                raise ValueError(f"state dict entry {key!r} has shape {arr.shape}")
            arrays[key] = arr.copy()
        self.seed = int(state["seed"])
        self.bandwidth = float(state["bandwidth"])
        self.max_samples = int(state["max_samples"])
        self.num_updates = int(state["num_updates"])
        self.center = arrays["center"]
        self.scale = float(state["scale"])
        self.kernel_width = float(state["kernel_width"])
        self.offset = float(state["offset"])
        self.last_value = float(state["last_value"])
        self._x_centres = arrays["x_centres"].reshape(-1, self.input_dim)
        self._y_centres = arrays["y_centres"].reshape(-1, self.input_dim)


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


_CLASSES = {
    "hellinger": HellingerRegularizer,
    "js": JensenShannonRegularizer,
    "kl": KLRegularizer,
    "tv": TVRegularizer,
}


def make_regularizer(
    name: str, input_dim: int, **kwargs: Any
) -> WassersteinRegularizer | KDEDivergenceRegularizer:
    """Build a behavioural regulariser by name.

    Args:
        name: ``"wd"`` (:class:`~bges.wasserstein.WassersteinRegularizer`) or one of
            ``"hellinger"``, ``"js"``, ``"kl"``, ``"tv"`` (:class:`KDEDivergenceRegularizer`).
        input_dim: embedding dimension d.
        **kwargs: constructor keywords. For the divergences the WD-only keywords
            (gamma, cost, num_features, steps, lr, warm_start, relative_gamma) are dropped, so one
            configuration can build every regulariser; any other unknown keyword raises.

    Raises:
        ValueError: unknown name (the message lists the valid ones).
    """
    if name == "wd":
        return WassersteinRegularizer(input_dim, **kwargs)
    if name not in _CLASSES:
        raise ValueError(f"unknown regularizer {name!r}; expected one of {REGULARIZERS}")
    kept = {k: v for k, v in kwargs.items() if k not in _WD_ONLY_KEYWORDS}
    return _CLASSES[name](input_dim, **kept)
