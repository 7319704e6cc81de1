"""Behavioural test functions and the random-feature Wasserstein dual (Alg. 1, Lemma C.2).

Problem
-------
For empirical measures μ = (1/n) Σ δ_{x_i} (the perturbed policies' embeddings) and
ν = (1/m) Σ δ_{y_j} (the reference embeddings) the entropy-regularised Wasserstein distance is

    WD_γ(μ, ν) = min_π ⟨π, C⟩ + γ KL(π ‖ μ⊗ν).

Its dual, in the paper's sign convention (λ2 enters with a minus, Eq. 12 with β = 1), is

    max_{λ1, λ2}  E_μ λ1 − E_ν λ2 − γ E_{μ⊗ν} exp((λ1(x) − λ2(y) − C(x, y)) / γ) + γ   (exp form)

with behavioural test functions linear in random Fourier features (Sec. 3.2, Eq. 5):
λ1 = p_μᵀ φ, λ2 = p_νᵀ φ, p_μ, p_ν ∈ R^D. Lemma C.2 gives its gradient,
∇ = E_{μ⊗ν}[(1 − exp(·/γ)) (φ(x), −φ(y))]; :func:`dual_objective` and :func:`dual_gradient`
implement that literal form (used as a reference and checked against finite differences).

What Algorithm 1 optimises here (the choice, and why)
------------------------------------------------------
The exp form overflows as soon as λ1 − λ2 − C exceeds ~700 γ, and it is only 1/γ-smooth,
so plain SGA with an unscaled step diverges for small γ. We therefore maximise the
**log-partition form**, obtained by optimising the exp form over a constant shift of λ1
in closed form:

    L(p) = E_μ λ1 − E_ν λ2 − γ log E_{μ⊗ν} exp((λ1(x) − λ2(y) − C(x, y)) / γ).

Every value of L is the exp form at some (λ1 + c, λ2), hence a lower bound on WD_γ
(weak duality), and both forms share their maximum. L is evaluated with a log-sum-exp (never
overflows). Its gradient is Lemma C.2 with the exp weights normalised into a softmax plan
π_p(x_i, y_j) ∝ exp((λ1(x_i) − λ2(y_j) − C_ij)/γ):
∇_{p_μ} L = E_μ φ(x) − E_{π_p} φ(x),  ∇_{p_ν} L = −E_ν φ(y) + E_{π_p} φ(y)
(:func:`log_partition_dual`).

Step rule (Algorithm 1 as run here; see :func:`_ascend`). Adam ascent on (p_μ, p_ν), moments
reset at every update, step ``lr · cos_k · sqrt(min(1, γ_k / 0.05))`` in standardised units
(cos_k: cosine decay from 1 to 0 within the call), with γ_k decaying geometrically from
max(γ_opt, 0.05) to γ_opt = max(γ_std, 1e-3) over the first half of the steps (ε-scaling).
Why this is safe for every γ: L and its gradient are computed with a max-shifted
log-sum-exp, so nothing can overflow; the gradient is bounded by 2·max‖φ‖ ≤ 2√2 whatever γ
is; Adam moves each coordinate by at most ~lr per step, so after k steps
|λ| ≤ k·lr·D·sqrt(2/D) stays finite; and the step shrinks with γ, where the dual is only
1/γ-smooth (an unscaled step is what makes plain SGA diverge). Below γ_std = 1e-3 the
ascent smooths at 1e-3 (the unregularised limit is non-smooth and Adam crawls on it); the
returned value is always evaluated at the true γ.

Final value. After the ascent, λ2 is replaced on ν's support by its exact maximiser given
λ1, the soft c-transform ``λ2ᶜ(y) = γ log E_μ exp((λ1(x) − C(x, y))/γ)`` (one half Sinkhorn
step), for which the log-partition term is 0: ``WD ≈ E_μ λ1 − E_ν λ2ᶜ``. This can only raise
the value above L(p), keeps it a lower bound on WD_γ, and λ1 (which scores new points) stays
the random-feature test function. The update keeps the best of the ascent's end point, its
start and p = 0 (all lower bounds; p = 0 gives ``−E_ν γ log E_μ exp(−C/γ) ≥ 0``), so the
estimate is never negative and never worse than where the update began.

Measured against POT's exact value (n = m = 100, d = 2 and 10; 150 × 120 in d = 5; 80 × 160
reward-to-go vectors, d = 1000; γ from 0.01 to 1 × mean cost): 300 cold steps (the
:func:`estimate_wd` default) within 0.04%, 100 cold steps within 3.2%. For γ = 1e-3 × mean
cost the 300-step estimate lies between OT and OT + γ log n, as WD_γ must. With far smaller
γ in standardised units (e.g. γ = 1 on reward-to-go vectors in the hundreds, γ_std ≈ 1e-6)
100 steps reach ~80% of the unregularised OT and 1000 steps ~98%.

Standardisation (inputs of any scale and dimension)
---------------------------------------------------
All work happens in standardised units. With the pooled mean ``c`` of x ∪ y and the pooled
RMS distance to it, ``s = sqrt(mean_i ‖z_i − c‖²)`` (one scalar; a floor guards identical
sets and single points), taken from the update that fitted the current frame (see Warm
start), the test functions see ``u = (x − c) / (s h)``, where the RBF
length scale ``h = bandwidth · N^(−1/(d+4))`` (Scott's factor, N = n + m; ``bandwidth`` =
0.5 by default) is relative to the RMS radius. Because that radius is measured in the full
norm, squared distances of standardised points are O(1) whatever d is (d = 1000
reward-to-go vectors included), so the bandwidth needs no extra √d factor. A narrower
kernel gives a richer test-function class on a finite sample (measured: 0.5 is within
0.04% where 1.0 loses up to 1.5% and 2.0 up to 4%); Scott's factor narrows it further where
points are dense (low d, large N). Costs are divided by their mean ``a`` over μ⊗ν (computed
on centred inputs, so large offsets cost no precision), so standardised costs average 1 for
every cost function and dimension (if every cost is 0, WD_γ = 0 and any ``a`` is exact).
Since WD is homogeneous,

    WD_γ(μ, ν; C) = a · WD_{γ/a}(μ, ν; C / a)        (exact, any a > 0),

the optimisation runs with γ_std = γ / a (floored at 1e-12, which changes the value by at
most a·1e-12·log(nm)) and every value and score is mapped back to cost units by the factor a.

Minibatches. When n·m ≤ ``max_pairs`` (default 10⁶) every step uses the full product μ⊗ν;
otherwise each step uses a random block of ``batch_size`` × ``batch_size`` pairs. The final
value is evaluated on the full product (in row chunks) when n·m ≤ 10⁸ and n·m·d ≤ 2·10⁹,
otherwise on a random block of that many pairs.

Warm start. :class:`WassersteinRegularizer` starts each update from the previous test
functions (Alg. 7), kept the same functions of the embedding: the random features are
evaluated in a :class:`Frame` (centre, radius and kernel width of the data it was fitted on)
that is kept while the new data's pooled centre stays within ``FRAME_SHIFT`` = 0.5 radii of
it and its radius within a factor ``FRAME_STRETCH`` = 1.5; only the cost scale a is then
updated, and p·a_old/a_new keeps λ exact in cost units. When the data leaves the frame, a new
one is fitted and p is re-fitted in it by least squares at the update's points, so λ1 and
λ2 keep their values there. ``warm_start=False`` starts every update from 0.

Which candidate is kept. After the ascent, the update keeps the best of its end point, its
start and p = 0 (:attr:`WassersteinRegularizer.kept`). When p = 0 wins, λ1 ≡ 0 and every
perturbed policy gets the same score (:attr:`WassersteinRegularizer.flat`): the WD term
carries no signal that iteration, though the estimate (the p = 0 lower bound) is positive.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from bges.features import RandomFeatures
from bges.optim import Adam

__all__ = [
    "COSTS",
    "Frame",
    "WassersteinRegularizer",
    "cost_matrix",
    "dual_gradient",
    "dual_objective",
    "estimate_wd",
    "log_partition_dual",
    "pooled_standardization",
    "validate_point_sets",
    "validate_points",
]

COSTS = ("sqeuclidean", "l1", "l2")
# cost(x, y) = s**k · cost((x − c)/s, (y − c)/s): degree of homogeneity of each cost.
_COST_DEGREE = {"sqeuclidean": 2, "l1": 1, "l2": 1}
_GAMMA_STD_MIN = 1e-12
_GAMMA_OPT_MIN = 1e-3  # smallest γ_std the ascent itself uses (see _ascend)
_GAMMA_REF = 0.05  # γ_std below which the Adam step shrinks like sqrt(γ_std / γ_REF)
_CHUNK_ELEMENTS = 1 << 22  # bound on temporaries of chunked computations (elements)
_EVAL_PAIRS = 10**8  # the final value uses the full product when n·m ≤ this ...
_EVAL_BUDGET = 2e9  # ... and n·m·d ≤ this; otherwise a random block of pairs
_FEATURE_DTYPE = np.float32  # hot loop precision; values are re-evaluated in float64
_FEATURE_CACHE_ELEMENTS = 1 << 24  # keep all features when (n + m)·D is at most this
FRAME_SHIFT = 0.5  # a frame is kept while the data's centre moves less than this many radii
FRAME_STRETCH = 1.5  # ... and its RMS radius changes by less than this factor
_TRANSFER_POINTS = 1000  # most points at which λ is carried into a new frame


# --------------------------------------------------------------------------------------------
# validation and geometry
# --------------------------------------------------------------------------------------------


def validate_points(a: ArrayLike, name: str) -> np.ndarray:
    """(num_points, dim) float64 copy of ``a``; ValueError naming ``name`` if it is not one.

    Rejects arrays that are not 2-D, empty ones and NaN/inf entries.
    """
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array (num_points, dim), got shape {arr.shape}")
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"{name} must hold at least one point of dimension >= 1, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def validate_point_sets(x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Validate two point sets (n, d) and (m, d) of the same dimension; float64 arrays."""
    x = validate_points(x, "x")
    y = validate_points(y, "y")
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x and y must have the same dimension, got x {x.shape} and y {y.shape}")
    return x, y


def _check_cost(cost: str) -> str:
    if cost not in COSTS:
        raise ValueError(f"unknown cost {cost!r}; expected one of {COSTS}")
    return cost


def _check_gamma(gamma: float) -> float:
    if not (isinstance(gamma, (int, float, np.floating, np.integer)) and np.isfinite(gamma)):
        raise ValueError(f"gamma must be a finite positive number, got {gamma!r}")
    if gamma <= 0:
        raise ValueError(f"gamma must be > 0, got {gamma!r}")
    return float(gamma)


def pooled_standardization(x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, float]:
    """Pooled centre and scalar scale of two point sets.

    Args:
        x: (n, d) points.
        y: (m, d) points.

    Returns:
        ``(center, scale)``: center (d,) is the mean of the n + m pooled points; scale is the
        pooled RMS distance to it, ``sqrt(mean_i ‖z_i − center‖²)``, floored at
        ``1e-12 · max|center|`` (and the smallest normal float) so that identical sets or a
        single point give a finite, positive scale.
    """
    x, y = validate_point_sets(x, y)
    n, m = x.shape[0], y.shape[0]
    center = (x.sum(0) + y.sum(0)) / (n + m)
    sq = np.einsum("ij,ij->", x - center, x - center) + np.einsum("ij,ij->", y - center, y - center)
    scale = math.sqrt(sq / (n + m))
    floor = max(1e-12 * float(np.abs(center).max()), np.finfo(np.float64).tiny)
    return center, max(scale, floor)


def squared_distances(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n, m) squared Euclidean distances via ‖u‖² + ‖v‖² − 2 u vᵀ, clipped at 0."""
    sq = np.einsum("ij,ij->i", u, u)[:, None] + np.einsum("ij,ij->i", v, v)[None, :]
    sq -= 2.0 * (u @ v.T)
    np.maximum(sq, 0.0, out=sq)
    return sq


def _raw_cost(u: np.ndarray, v: np.ndarray, cost: str) -> np.ndarray:
    """(n, m) cost matrix of already-validated (and ideally centred) points."""
    if cost == "sqeuclidean":
        return squared_distances(u, v)
    if cost == "l2":
        return np.sqrt(squared_distances(u, v))
    out = np.empty((u.shape[0], v.shape[0]))
    rows = max(1, _CHUNK_ELEMENTS // max(1, v.shape[0] * u.shape[1]))
    for start in range(0, u.shape[0], rows):  # chunks bound the (rows, m, d) temporary
        blk = u[start : start + rows]
        out[start : start + rows] = np.abs(blk[:, None, :] - v[None, :, :]).sum(-1)
    return out


def cost_matrix(x: ArrayLike, y: ArrayLike, cost: str = "sqeuclidean") -> np.ndarray:
    """Ground cost between two point sets, vectorised.

    Args:
        x: (n, d) points.
        y: (m, d) points.
        cost: ``"sqeuclidean"`` ‖x − y‖² (default; via ‖x‖² + ‖y‖² − 2 x yᵀ on inputs centred
            by their pooled mean, clipped at 0), ``"l2"`` ‖x − y‖, or ``"l1"`` ‖x − y‖₁.

    Returns:
        (n, m) float64 matrix C_ij = C(x_i, y_j) in the inputs' units.
    """
    x, y = validate_point_sets(x, y)
    _check_cost(cost)
    center = (x.sum(0) + y.sum(0)) / (x.shape[0] + y.shape[0])
    return _raw_cost(x - center, y - center, cost)


# --------------------------------------------------------------------------------------------
# the dual objective (Eq. 12, Lemma C.2) and its log-partition form
# --------------------------------------------------------------------------------------------


def _check_dual_args(p_mu, p_nu, phi_x, phi_y, costs, gamma):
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
    return p_mu, p_nu, phi_x, phi_y, costs, _check_gamma(gamma)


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
    for large (λ1 − λ2 − C)/γ; Algorithm 1 here maximises :func:`log_partition_dual` instead.

    Args:
        p_mu: (D,) coefficients of λ1.
        p_nu: (D,) coefficients of λ2.
        phi_x: (n, D) features of μ's support points.
        phi_y: (m, D) features of ν's support points.
        costs: (n, m) cost matrix C(x_i, y_j).
        gamma: γ > 0, in the units of ``costs``.
    """
    p_mu, p_nu, phi_x, phi_y, costs, gamma = _check_dual_args(
        p_mu, p_nu, phi_x, phi_y, costs, gamma
    )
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
    p_mu, p_nu, phi_x, phi_y, costs, gamma = _check_dual_args(
        p_mu, p_nu, phi_x, phi_y, costs, gamma
    )
    n, m = costs.shape
    l1, l2 = phi_x @ p_mu, phi_y @ p_nu
    soft = np.exp((l1[:, None] - l2[None, :] - costs) / gamma)
    w_x = 1.0 / n - soft.sum(1) / (n * m)  # E_ν[1 − exp] / n for each x_i
    w_y = 1.0 / m - soft.sum(0) / (n * m)
    return phi_x.T @ w_x, -(phi_y.T @ w_y)


def _log_partition(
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


def log_partition_dual(
    p_mu: ArrayLike,
    p_nu: ArrayLike,
    phi_x: ArrayLike,
    phi_y: ArrayLike,
    costs: ArrayLike,
    gamma: float,
) -> tuple[float, np.ndarray, np.ndarray]:
    """Log-partition form of the dual (what Algorithm 1 maximises here) and its gradient.

    ``L = E_μ λ1 − E_ν λ2 − γ log E_{μ⊗ν} exp((λ1 − λ2 − C)/γ)`` = the exp form maximised
    over a constant shift of λ1, hence still ≤ WD_γ. Gradient: Lemma C.2 with normalised
    (softmax) weights π_p: ``(E_μ φ − E_{π_p} φ(x), −E_ν φ + E_{π_p} φ(y))``.

    Args: as :func:`dual_objective`.

    Returns:
        ``(value, grad_mu (D,), grad_nu (D,))``.
    """
    p_mu, p_nu, phi_x, phi_y, costs, gamma = _check_dual_args(
        p_mu, p_nu, phi_x, phi_y, costs, gamma
    )
    n, m = costs.shape
    l1, l2 = phi_x @ p_mu, phi_y @ p_nu
    log_mean, rows, cols = _log_partition(l1, l2, costs, gamma, want_plan=True)
    value = float(l1.mean() - l2.mean() - gamma * log_mean)
    return value, phi_x.T @ (1.0 / n - rows), phi_y.T @ (cols - 1.0 / m)


# --------------------------------------------------------------------------------------------
# Algorithm 1: warm-started dual ascent on standardised inputs
# --------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=8)
def _unit_features(input_dim: int, num_features: int, seed: int) -> RandomFeatures:
    """Unit-bandwidth feature map; deterministic, so caching it is only a speed-up."""
    return RandomFeatures(input_dim, num_features, bandwidth=1.0, seed=seed)


@dataclass(frozen=True)
class Frame:
    """Where the test functions' random features are evaluated: u = (x − center) / input_scale.

    ``center`` (d,) and ``scale`` are the pooled mean and RMS radius of the points the frame
    was fitted on; ``input_scale = scale · bandwidth · N^(−1/(d+4))`` (Scott's factor, N the
    number of pooled points). λ = pᵀφ(u) is a fixed function of the embedding for as long as
    the frame is kept, which is what lets Algorithm 1 warm-start across iterations.
    """

    center: np.ndarray
    scale: float
    input_scale: float

    @classmethod
    def fit(cls, center: np.ndarray, scale: float, num_points: int, bandwidth: float) -> Frame:
        dim = center.shape[0]
        return cls(center, scale, scale * bandwidth * num_points ** (-1.0 / (dim + 4)))

    def holds(self, center: np.ndarray, scale: float) -> bool:
        """Whether data with pooled mean ``center`` and RMS radius ``scale`` stays in the frame.

        True while the data's centre lies within ``FRAME_SHIFT`` radii of the frame's and its
        radius within a factor ``FRAME_STRETCH`` of it, so the kernel width stays matched to
        the data.
        """
        shift = float(np.linalg.norm(center - self.center))
        ratio = scale / self.scale
        return shift <= FRAME_SHIFT * self.scale and 1 / FRAME_STRETCH <= ratio <= FRAME_STRETCH

    def feature_inputs(self, x: np.ndarray) -> np.ndarray:
        """Inputs of the unit-bandwidth feature map, (n, d)."""
        return (x - self.center) / self.input_scale


class _Problem:
    """One (x, y) pair in standardised units, with features and costs computed once.

    Attributes: ``zx`` (n, d), ``zy`` (m, d) centred points with RMS radius 1 (cost inputs);
    ``ux``, ``uy`` feature inputs; ``phi_x`` (n, D), ``phi_y`` (m, D) float32 features (or
    None when too large to keep); ``costs`` (n, m) standardised costs (full mode only);
    ``cost_scale`` a and ``gamma_std`` = γ / a.
    """

    def __init__(
        self,
        x: np.ndarray,
        y: np.ndarray,
        *,
        frame: Frame,
        features: RandomFeatures,
        cost: str,
        gamma: float,
        max_pairs: int,
        rng: np.random.Generator,
        relative_gamma: bool = False,
    ) -> None:
        n, m = x.shape[0], y.shape[0]
        self.n, self.m, self.cost, self.features = n, m, cost, features
        center, scale = frame.center, frame.scale
        self.zx, self.zy = (x - center) / scale, (y - center) / scale
        self.ux = frame.feature_inputs(x)
        self.uy = frame.feature_inputs(y)
        keep_features = (n + m) * features.num_features <= _FEATURE_CACHE_ELEMENTS
        self.full = n * m <= max_pairs and keep_features
        if self.full:
            c_std = _raw_cost(self.zx, self.zy, cost)
            kappa = float(c_std.mean())
        else:  # mean cost from a random block of about max_pairs pairs
            rows = _sample(rng, n, int(math.sqrt(max_pairs)))
            cols = _sample(rng, m, max_pairs // rows.size)
            c_std = None
            kappa = float(_raw_cost(self.zx[rows], self.zy[cols], cost).mean())
        if not kappa > 0.0:
            kappa = 1.0  # every cost is 0: WD_γ = 0 and any positive scale is exact
        self.kappa = kappa
        with np.errstate(over="ignore", under="ignore", divide="ignore"):
            self.cost_scale = float(np.float64(scale) ** _COST_DEGREE[cost] * kappa)  # a
            gamma_std = np.float64(gamma) / (1.0 if relative_gamma else np.float64(self.cost_scale))
        self.gamma_std = float(np.clip(gamma_std, _GAMMA_STD_MIN, 1.0 / _GAMMA_STD_MIN))
        self.costs = None if c_std is None else c_std / kappa
        self.phi_x = self.phi(self.ux) if keep_features else None
        self.phi_y = self.phi(self.uy) if keep_features else None

    def phi(self, u: np.ndarray) -> np.ndarray:
        """float32 features (rows, D) of feature inputs u (rows, d)."""
        return self.features(u, dtype=_FEATURE_DTYPE)

    def block(self, rows: np.ndarray, cols: np.ndarray):
        """Features and standardised costs of a block of pairs (minibatch mode)."""
        fx = self.phi_x[rows] if self.phi_x is not None else self.phi(self.ux[rows])
        fy = self.phi_y[cols] if self.phi_y is not None else self.phi(self.uy[cols])
        return fx, fy, _raw_cost(self.zx[rows], self.zy[cols], self.cost) / self.kappa


def _sample(rng: np.random.Generator, size: int, k: int) -> np.ndarray:
    """Sorted indices of min(size, max(k, 1)) distinct items out of ``size``."""
    k = min(size, max(1, int(k)))
    if k == size:
        return np.arange(size)
    return np.sort(rng.choice(size, size=k, replace=False))


def _ascend(
    prob: _Problem,
    params: np.ndarray,
    adam: Adam,
    steps: int,
    lr: float,
    batch_size: int,
    rng: np.random.Generator,
) -> None:
    """``steps`` Adam ascent steps on L(p) (Alg. 1 with the Lemma C.2 softmax gradient).

    Step rule (standardised units, mean cost 1): ``lr_k = lr · cos_k · sqrt(min(1, γ_k/γ_ref))``
    with a cosine decay cos_k from 1 to 0 within the call and γ_ref = 0.05, because the dual is
    only 1/γ-smooth while Adam moves every coordinate by ~lr whatever the gradient's size.
    The ascent uses γ_opt = max(γ_std, 1e-3): below that the dual is nearly the non-smooth
    unregularised one, on which Adam crawls; the value is still evaluated at γ_std afterwards
    (any p gives a lower bound). γ_k decays geometrically from max(γ_opt, γ_ref) to γ_opt
    over the first half of the steps (ε-scaling; a no-op when γ_std ≥ γ_ref). Features are
    float32 here; :func:`_evaluate` recomputes the value in float64.
    """
    num_features = params.size // 2
    p32 = np.empty(params.size, dtype=_FEATURE_DTYPE)
    grad = np.empty(params.size)
    fx, fy, costs = prob.phi_x, prob.phi_y, prob.costs
    gamma_opt = max(prob.gamma_std, _GAMMA_OPT_MIN)
    gamma_hi = max(gamma_opt, _GAMMA_REF)
    anneal_steps = max(1, steps // 2)
    for k in range(steps):
        if not prob.full:
            rows = _sample(rng, prob.n, batch_size)
            cols = _sample(rng, prob.m, batch_size)
            fx, fy, costs = prob.block(rows, cols)
        gamma_k = gamma_hi * (gamma_opt / gamma_hi) ** min(1.0, k / anneal_steps)
        n, m = costs.shape
        p32[:] = params
        l1 = (fx @ p32[:num_features]).astype(np.float64)
        l2 = (fy @ p32[num_features:]).astype(np.float64)
        _, rows_w, cols_w = _log_partition(l1, l2, costs, gamma_k, want_plan=True)
        # ∇_{p_μ} L = φ_xᵀ(1/n − π1),  ∇_{p_ν} L = φ_yᵀ(πᵀ1 − 1/m)
        grad[:num_features] = fx.T @ (1.0 / n - rows_w).astype(_FEATURE_DTYPE)
        grad[num_features:] = fy.T @ (cols_w - 1.0 / m).astype(_FEATURE_DTYPE)
        cos_k = 0.5 * (1.0 + math.cos(math.pi * k / steps))
        step = lr * cos_k * math.sqrt(min(1.0, gamma_k / _GAMMA_REF))
        params[:] = adam.step(params, grad, step)


def _lambda(
    cached: np.ndarray | None,
    u: np.ndarray,
    idx: np.ndarray,
    p: np.ndarray,
    features: RandomFeatures,
) -> np.ndarray:
    """λ = φ(u[idx]) p, (len(idx),) float64, from cached float32 features or in row chunks."""
    if cached is not None:
        return cached[idx].astype(np.float64) @ p
    out = np.empty(idx.size)
    chunk = max(1, _CHUNK_ELEMENTS // p.size)
    for s in range(0, idx.size, chunk):
        f = features(u[idx[s : s + chunk]], dtype=_FEATURE_DTYPE)
        out[s : s + chunk] = f.astype(np.float64) @ p
    return out


def _candidates(final: np.ndarray, start: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """Distinct named parameter vectors to evaluate after an ascent: end point, start, zero."""
    out = [("ascent", final)]
    if not np.array_equal(start, final):
        out.append(("start", start))
    if start.any() and final.any():
        out.append(("zero", np.zeros_like(final)))
    return out


def _evaluation_pairs(
    prob: _Problem, max_eval_pairs: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of μ⊗ν used for the final value: all, or a random block if too big."""
    if prob.n * prob.m <= max_eval_pairs:
        return np.arange(prob.n), np.arange(prob.m)
    rows = _sample(rng, prob.n, int(math.sqrt(max_eval_pairs)))
    return rows, _sample(rng, prob.m, max_eval_pairs // rows.size)


def _evaluate(prob: _Problem, params: np.ndarray, rows: np.ndarray, cols: np.ndarray):
    """Final value in standardised units, in float64, on the pairs rows × cols.

    λ1 = φ p_μ is kept; on ν's support λ2 is replaced by the exact maximiser given λ1, the
    soft c-transform ``λ2ᶜ(y_j) = γ log E_μ exp((λ1(x) − C(x, y_j))/γ)`` (a last half Sinkhorn
    step). The log-partition term then vanishes and ``value = E_μ λ1 − E_ν λ2ᶜ`` ≥ L(p):
    still a lower bound on WD_γ, and much tighter when γ_std ≪ 1e-3, where the
    random-feature λ2 alone leaves constraint violations that the γ log E exp term punishes.
    At p = 0 the value is ``−E_ν γ log E_μ exp(−C/γ) ≥ 0``.

    Returns ``(value, offset, lambda1)`` with offset = E_ν λ2ᶜ, so value = mean(lambda1) −
    offset; lambda1 (n,) is None when μ had to be subsampled.
    """
    p_mu = params[: params.size // 2]
    if p_mu.any():
        l1 = _lambda(prob.phi_x, prob.ux, rows, p_mu, prob.features)
    else:
        l1 = np.zeros(rows.size)
    gamma = prob.gamma_std
    # column-wise log-mean-exp of (λ1_i − C_ij)/γ over row chunks, merged exactly:
    # log mean_i = T + log1p((Σ_c n_c expm1(t_c − T) + Σ_c e^{t_c − T} e_c) / n),
    # t_c = chunk maxima, e_c = Σ_i expm1(logit − t_c) (accurate also for huge γ).
    chunk = max(1, _CHUNK_ELEMENTS // (cols.size * max(1, prob.zx.shape[1] // 64)))
    tops, excess, counts = [], [], []
    for s in range(0, rows.size, chunk):
        if prob.full and rows.size == prob.n and cols.size == prob.m:
            costs = prob.costs[s : s + chunk]
        else:
            sel = rows[s : s + chunk]
            costs = _raw_cost(prob.zx[sel], prob.zy[cols], prob.cost) / prob.kappa
        logits = l1[s : s + chunk, None] - costs
        logits *= 1.0 / gamma
        top = logits.max(0)
        logits -= top
        np.expm1(logits, out=logits)
        tops.append(top)
        excess.append(logits.sum(0))
        counts.append(logits.shape[0])
    tops_arr, excess_arr = np.array(tops), np.array(excess)
    counts_arr = np.array(counts, dtype=np.float64)[:, None]
    top_all = tops_arr.max(0)
    shift = tops_arr - top_all
    rel = (counts_arr * np.expm1(shift)).sum(0) + (np.exp(shift) * excess_arr).sum(0)
    lambda2_c = gamma * (top_all + np.log1p(rel / rows.size))  # (m,) soft c-transform
    offset = float(lambda2_c.mean())
    value = float(l1.mean() - offset)
    return value, offset, (l1 if rows.size == prob.n else None)


class WassersteinRegularizer:
    """Behavioural test functions λ1 = p_μᵀφ, λ2 = p_νᵀφ kept by the BGES master (Alg. 7).

    ``update(x, y)`` runs ``steps`` warm-started ascent steps of Algorithm 1 on the
    log-partition dual with μ = x (perturbed policies' embeddings) and ν = y (reference
    embeddings), and returns the WD_γ estimate in cost units. ``scores(x)`` gives each
    perturbed policy's WD score with the current λ's (Eq. 5, Alg. 7 step 5).

    Args:
        input_dim: d, embedding dimension.
        gamma: γ > 0 of WD_γ, in cost units (the paper uses γ = 1); see ``relative_gamma``.
        cost: ground cost, one of :data:`COSTS`.
        num_features: D random features (paper: 1000).
        steps: ascent steps per :meth:`update` (paper: 100 warm-start steps).
        seed: seed of the feature map and of minibatch sampling.
        bandwidth: RBF length scale relative to the pooled RMS radius, before Scott's factor
            N^(−1/(d+4)) (see module docstring).
        lr: Adam step, cosine-decayed to 0 within each update.
        beta1, beta2, eps: Adam constants.
        max_pairs: largest n·m optimised on the full product; beyond it, minibatches.
        batch_size: rows and columns of a minibatch block.
        warm_start: start each update from the previous (p_μ, p_ν) (default, Alg. 7) or from 0.
        relative_gamma: if True, ``gamma`` is in standardised units, i.e. a fraction of each
            update's mean pairwise cost a (WD_{γ·a} is estimated); scale-free, e.g. for
            reward-to-go embeddings in the hundreds, where γ = 1 in cost units is ≈ 1e-6 a.

    State (see :meth:`state_dict`): p_mu (D,), p_nu (D,) (coefficients of λ/a, i.e. in
    standardised units), the update count (it seeds the minibatch sampler), the
    standardisation of the last update (center (d,), input_scale, cost_scale a) and the score
    offset E_ν λ2ᶜ. Adam's moments are reset at every update, so they are not state.
    """

    def __init__(
        self,
        input_dim: int,
        gamma: float = 1.0,
        cost: str = "sqeuclidean",
        num_features: int = 1000,
        steps: int = 100,
        seed: int = 0,
        *,
        bandwidth: float = 0.5,
        lr: float = 0.01,
        beta1: float = 0.9,
        beta2: float = 0.999,
        eps: float = 1e-8,
        max_pairs: int = 1_000_000,
        batch_size: int = 256,
        warm_start: bool = True,
        relative_gamma: bool = False,
    ) -> None:
        if int(input_dim) != input_dim or input_dim < 1:
            raise ValueError(f"input_dim must be a positive integer, got {input_dim!r}")
        if int(num_features) != num_features or num_features < 1:
            raise ValueError(f"num_features must be a positive integer, got {num_features!r}")
        if int(steps) != steps or steps < 0:
            raise ValueError(f"steps must be a non-negative integer, got {steps!r}")
        for name, val in (("bandwidth", bandwidth), ("lr", lr)):
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be a finite positive number, got {val!r}")
        if not (0.0 <= beta1 < 1.0 and 0.0 <= beta2 < 1.0 and eps > 0):
            raise ValueError("Adam constants need 0 <= beta1, beta2 < 1 and eps > 0")
        if max_pairs < 1 or batch_size < 1:
            raise ValueError("max_pairs and batch_size must be positive")
        self.input_dim = int(input_dim)
        self.gamma = _check_gamma(gamma)
        self.cost = _check_cost(cost)
        self.num_features = int(num_features)
        self.steps = int(steps)
        self.seed = int(seed)
        self.bandwidth = float(bandwidth)
        self.lr = float(lr)
        self.max_pairs = int(max_pairs)
        self.batch_size = int(batch_size)
        self.warm_start = bool(warm_start)
        self.relative_gamma = bool(relative_gamma)
        self._features = _unit_features(self.input_dim, self.num_features, self.seed)
        self._params = np.zeros(2 * self.num_features)  # (p_μ, p_ν)
        self._adam = Adam(2 * self.num_features, lr, float(beta1), float(beta2), float(eps))
        self.num_updates = 0
        self.frame: Frame | None = None
        self.cost_scale = 1.0
        self.offset = 0.0
        self.last_value = 0.0
        self.kept = "none"  # which candidate the last update kept: ascent, start or zero
        self._last_x: np.ndarray | None = None
        self._last_lambda1: np.ndarray | None = None

    # -- parameters ------------------------------------------------------------------------
    @property
    def p_mu(self) -> np.ndarray:
        """(D,) coefficients of λ1 (standardised units), a view."""
        return self._params[: self.num_features]

    @property
    def p_nu(self) -> np.ndarray:
        """(D,) coefficients of λ2 (standardised units), a view."""
        return self._params[self.num_features :]

    # -- Algorithm 1 -----------------------------------------------------------------------
    def update(self, x: ArrayLike, y: ArrayLike) -> float:
        """Warm-started Algorithm 1 on μ = x, ν = y; returns the WD_γ estimate (cost units).

        Args:
            x: (n, d) embeddings of the perturbed policies (μ).
            y: (m, d) reference embeddings (ν), e.g. of the previous policies.

        Returns:
            ``a · (E_μ λ1 − E_ν λ2ᶜ)`` at the final p (see the module docstring): a lower
            bound on WD_γ(μ, ν) in cost units, tight up to the optimisation's progress.
        """
        x, y = validate_point_sets(x, y)
        if x.shape[1] != self.input_dim:
            raise ValueError(f"expected embeddings of dimension {self.input_dim}, got {x.shape[1]}")
        rng = np.random.default_rng([self.seed, self.num_updates])
        center, scale = pooled_standardization(x, y)
        frame = self.frame
        if frame is None or not frame.holds(center, scale):
            frame = Frame.fit(center, scale, x.shape[0] + y.shape[0], self.bandwidth)
        prob = _Problem(
            x,
            y,
            frame=frame,
            features=self._features,
            cost=self.cost,
            gamma=self.gamma,
            max_pairs=self.max_pairs,
            rng=rng,
            relative_gamma=self.relative_gamma,
        )
        if not self.warm_start:
            self._params[:] = 0.0
        elif self.num_updates > 0 and self._params.any():
            self._carry_over(frame, prob.cost_scale, np.concatenate([x, y]), rng)
        self.frame = frame
        self._adam.reset()  # the data changed: old moments would mis-scale the first steps
        start = self._params.copy()
        _ascend(prob, self._params, self._adam, self.steps, self.lr, self.batch_size, rng)
        max_eval_pairs = max(self.max_pairs, min(_EVAL_PAIRS, int(_EVAL_BUDGET // self.input_dim)))
        rows, cols = _evaluation_pairs(prob, max_eval_pairs, rng)
        # keep the best of the ascent's end point, its start and p = 0: every candidate is a
        # lower bound, so the update never reports (or keeps) a worse one than it began with
        best = max(
            (
                (_evaluate(prob, p, rows, cols), name, p)
                for name, p in _candidates(self._params, start)
            ),
            key=lambda item: item[0][0],
        )
        (value, offset, lambda1), self.kept, winner = best
        if winner is not self._params:
            self._params[:] = winner
        self.cost_scale = prob.cost_scale
        self.offset = offset
        self.num_updates += 1
        self.last_value = float(prob.cost_scale * value)
        self._last_x = x.copy() if lambda1 is not None else None
        self._last_lambda1 = lambda1
        return self.last_value

    def _carry_over(
        self, frame: Frame, cost_scale: float, points: np.ndarray, rng: np.random.Generator
    ) -> None:
        """Keep λ1, λ2 the same functions (in cost units) for the warm start of an update.

        λ = a·pᵀφ(u): when only the cost scale a moves, p·a_old/a_new is exact. When the data
        has left the old frame, p is re-fitted in the new one by least squares (the minimum-
        norm solution when there are fewer points than features), so that λ1 and λ2 keep their
        values at ``points`` (this update's x ∪ y, at most ``_TRANSFER_POINTS`` of them).
        """
        ratio = self.cost_scale / cost_scale if cost_scale > 0 and self.cost_scale > 0 else 1.0
        if frame is self.frame:
            self._params *= ratio
            return
        if points.shape[0] > _TRANSFER_POINTS:
            points = points[_sample(rng, points.shape[0], _TRANSFER_POINTS)]
        size = self.num_features
        old = self._features(self.frame.feature_inputs(points))
        targets = ratio * (old @ self._params.reshape(2, size).T)  # (N, 2): λ1, λ2
        new = self._features(frame.feature_inputs(points))
        solution = np.linalg.lstsq(new, targets, rcond=None)[0]  # (D, 2)
        self._params[:size] = solution[:, 0]
        self._params[size:] = solution[:, 1]

    @property
    def flat(self) -> bool:
        """True when λ1 ≡ 0 (p_μ = 0 was kept): every WD score ties, β has no effect."""
        return not self.p_mu.any()

    def lambda1(self, x: ArrayLike) -> np.ndarray:
        """λ1(x) = a·p_μᵀφ(u), the test function on μ's side, (n,) in cost units."""
        return self._test_function(x, self.p_mu)

    def lambda2(self, y: ArrayLike) -> np.ndarray:
        """λ2(y) = a·p_νᵀφ(u), the random-feature test function on ν's side, (m,) in cost units.

        (Scores use its soft c-transform on ν's support instead; see the module docstring.)
        """
        return self._test_function(y, self.p_nu)

    def _test_function(self, z: ArrayLike, p: np.ndarray) -> np.ndarray:
        z = validate_points(z, "z")
        if z.shape[1] != self.input_dim:
            raise ValueError(f"expected embeddings of dimension {self.input_dim}, got {z.shape[1]}")
        if self.frame is None:
            return np.zeros(z.shape[0])
        return self.cost_scale * (self._features(self.frame.feature_inputs(z)) @ p)

    def scores(self, x: ArrayLike) -> np.ndarray:
        """Per-perturbed-policy WD scores (Eq. 5 with the current λ1, λ2; Alg. 7 step 5).

        ``score_k = a · (λ1(x_k) − E_ν λ2ᶜ)``: the dual's μ-integrand at x_k, with λ1 = p_μᵀφ
        and the reference term E_ν λ2ᶜ of the last :meth:`update` (for which the
        log-partition term is 0, see the module docstring). For that update's x the scores
        average exactly to the returned estimate. Larger = farther from the reference set
        (λ1 is the potential that charges μ's mass for its transport to ν).

        Args:
            x: (n, d) embeddings.

        Returns:
            (n,) float64 scores in cost units.
        """
        if self.num_updates == 0:
            raise RuntimeError("call update(x, y) before scores(x)")
        x = validate_points(x, "x")
        if x.shape[1] != self.input_dim:
            raise ValueError(f"expected embeddings of dimension {self.input_dim}, got {x.shape[1]}")
        if (
            self._last_x is not None
            and x.shape == self._last_x.shape
            and np.array_equal(x, self._last_x)
        ):
            lambda1 = self._last_lambda1
        else:
            u = self.frame.feature_inputs(x)
            lambda1 = _lambda(None, u, np.arange(x.shape[0]), self.p_mu, self._features)
        return self.cost_scale * (lambda1 - self.offset)

    # -- checkpoints -----------------------------------------------------------------------
    _FEATURE_KEYS = ("input_dim", "num_features", "seed")

    def state_dict(self) -> dict[str, np.ndarray | float | int | str]:
        """Everything needed to continue bit-for-bit: arrays and JSON-able scalars only.

        The feature map is not stored; it is rebuilt from (seed, input_dim, num_features).
        """
        frame = self.frame
        return {
            "kind": "wd",
            "input_dim": self.input_dim,
            "num_features": self.num_features,
            "seed": self.seed,
            "gamma": self.gamma,
            "cost": self.cost,
            "steps": self.steps,
            "bandwidth": self.bandwidth,
            "lr": self.lr,
            "beta1": self._adam.beta1,
            "beta2": self._adam.beta2,
            "eps": self._adam.eps,
            "max_pairs": self.max_pairs,
            "batch_size": self.batch_size,
            "warm_start": int(self.warm_start),
            "relative_gamma": int(self.relative_gamma),
            "p_mu": self.p_mu.copy(),
            "p_nu": self.p_nu.copy(),
            "num_updates": self.num_updates,
            # the feature frame; frame_scale 0 = none yet
            "center": np.zeros(self.input_dim) if frame is None else frame.center.copy(),
            "frame_scale": 0.0 if frame is None else frame.scale,
            "input_scale": 1.0 if frame is None else frame.input_scale,
            "cost_scale": self.cost_scale,
            "kept": self.kept,
            "offset": self.offset,
            "last_value": self.last_value,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict`; the feature-defining keys must match this instance."""
        missing = [k for k in self.state_dict() if k not in state]
        if missing:
            raise ValueError(f"state dict lacks keys {missing}")
        if state["kind"] != "wd":
            raise ValueError(f"state dict is for a {state['kind']!r} regularizer, not 'wd'")
        for key in self._FEATURE_KEYS:
            if int(state[key]) != getattr(self, key):
                raise ValueError(
                    f"state dict has {key}={state[key]!r}, this regularizer {getattr(self, key)!r}"
                )
        size = self.num_features
        arrays = {}
        for key, shape in (
            ("p_mu", (size,)),
            ("p_nu", (size,)),
            ("center", (self.input_dim,)),
        ):
            arr = np.asarray(state[key], dtype=np.float64)
            if arr.shape != shape:
                raise ValueError(
                    f"state dict entry {key!r} has shape {arr.shape}, expected {shape}"
                )
            arrays[key] = arr
        self.gamma = _check_gamma(float(state["gamma"]))
        self.cost = _check_cost(str(state["cost"]))
        self.steps = int(state["steps"])
        self.bandwidth = float(state["bandwidth"])
        self.lr = float(state["lr"])
        self.max_pairs = int(state["max_pairs"])
        self.batch_size = int(state["batch_size"])
        self._adam = Adam(
            2 * size, self.lr, float(state["beta1"]), float(state["beta2"]), float(state["eps"])
        )
        self.warm_start = bool(state["warm_start"])
        self.relative_gamma = bool(state["relative_gamma"])
        self._params[:size] = arrays["p_mu"]
        self._params[size:] = arrays["p_nu"]
        self.num_updates = int(state["num_updates"])
        frame_scale = float(state["frame_scale"])
        self.frame = None
        if frame_scale > 0:
            self.frame = Frame(arrays["center"].copy(), frame_scale, float(state["input_scale"]))
        self.kept = str(state["kept"])
        self.cost_scale = float(state["cost_scale"])
        self.offset = float(state["offset"])
        self.last_value = float(state["last_value"])
        self._last_x = None
        self._last_lambda1 = None


def estimate_wd(
    x: ArrayLike,
    y: ArrayLike,
    *,
    gamma: float,
    cost: str = "sqeuclidean",
    num_features: int = 1000,
    steps: int = 300,
    seed: int = 0,
) -> float:
    """Random-feature estimate of WD_γ(μ, ν) between two point clouds (Algorithm 1).

    Runs ``steps`` Adam steps from p = 0 on the log-partition dual in standardised units
    (see the module docstring) and maps the value back: the result is in the inputs' cost
    units and, up to float rounding, never exceeds the exact WD_γ (weak duality).

    Args:
        x: (n, d) support of μ (uniform weights).
        y: (m, d) support of ν (uniform weights).
        gamma: γ > 0, entropic regularisation in cost units.
        cost: ``"sqeuclidean"`` (default), ``"l1"`` or ``"l2"``.
        num_features: D random features.
        steps: ascent steps; with the default 300 the estimate was within 0.1% of the exact
            value on every cloud we measured with γ ≥ 0.01 × mean cost (≤ 200 points,
            d ≤ 10, and 80 × 160 reward-to-go vectors of length 1000).
        seed: feature / minibatch seed.

    Returns:
        The WD_γ estimate, a float in cost units.

    Raises:
        ValueError: wrong ndim, mismatched dimensions, γ ≤ 0, unknown cost, NaN/inf input.
    """
    x, y = validate_point_sets(x, y)
    reg = WassersteinRegularizer(
        x.shape[1], gamma=gamma, cost=cost, num_features=num_features, steps=steps, seed=seed
    )
    return reg.update(x, y)
