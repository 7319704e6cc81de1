"""Algorithm 1 on one pair of point sets: the standardised problem, the ascent, the value.

:class:`DualProblem` puts x (n, d) and y (m, d) in standardised units with their features and
costs; :func:`ascend` runs Adam on the log-partition dual of :mod:`bges.behavior.dual`
(Lemma C.2's softmax gradient); :func:`final_value` and :func:`solve` give the estimate;
:func:`estimate_wd` is the one-shot estimator. The state kept across BGES iterations is
:mod:`bges.behavior.wasserstein`'s.

Step rule (:func:`ascend`): full-batch Adam ascent on (p_μ, p_ν) (minibatches of pairs only
beyond ``max_pairs``), moments reset at every update, step ``lr · cos_k · sqrt(min(1,
γ_k / 0.05))`` in standardised units (cos_k: cosine decay from 1 to 0 within the call), with
γ_k decaying geometrically from max(γ_opt, 0.05) to γ_opt = max(γ_std, 1e-3) over the first
half of the steps (ε-scaling). This is safe for every γ: L and its gradient are computed
with a max-shifted log-sum-exp; the gradient is bounded by 2·max‖φ‖ ≤ 2√2; Adam moves each
coordinate by at most ~lr per step; and the step shrinks with γ, where the dual is only
1/γ-smooth. Below γ_std = 1e-3 the ascent smooths at 1e-3 (the unregularised limit is
non-smooth and Adam crawls on it); the returned value is always evaluated at the true γ.

Final value (:func:`final_value`). After the ascent, λ2 is replaced on ν's support by its
exact maximiser given λ1, the soft c-transform ``λ2ᶜ(y) = γ log E_μ exp((λ1(x) − C(x, y))/γ)``
(one half Sinkhorn step), for which the log-partition term is 0: ``WD ≈ E_μ λ1 − E_ν λ2ᶜ``.
This can only raise the value above L(p), keeps it a lower bound on WD_γ, and λ1 (which
scores new points) stays the random-feature test function. :func:`solve` keeps the best of
the ascent's end point, its start and p = 0 (all lower bounds; p = 0 gives
``−E_ν γ log E_μ exp(−C/γ) ≥ 0``), so the estimate is never negative and never worse than
where the update began. Accuracy against an exact solver: ``tests/test_wasserstein.py``.

Standardisation (inputs of any scale and dimension)
---------------------------------------------------
All work happens in standardised units of a :class:`~bges.behavior.geometry.Frame`: with the pooled
mean ``c`` of x ∪ y and the pooled RMS distance to it, ``s = sqrt(mean_i ‖z_i − c‖²)``, the
test functions see ``u = (x − c) / (s h)``, where the RBF length scale ``h = bandwidth ·
N^(−1/(d+4))`` (Scott's factor, N = n + m) is relative to the RMS radius. Because that radius
is measured in the full norm, squared distances of standardised points are O(1) whatever d
is, so the bandwidth needs no extra √d factor. Costs are divided by their mean ``a`` over
μ⊗ν, so standardised costs average 1 for every cost function and dimension (if every cost
is 0, WD_γ = 0 and any ``a`` is exact). Since WD is homogeneous,

    WD_γ(μ, ν; C) = a · WD_{γ/a}(μ, ν; C / a)        (exact, any a > 0),

the optimisation runs with γ_std = γ / a (floored at 1e-12, which changes the value by at
most a·1e-12·log(nm)) and every value and score is mapped back to cost units by the factor a.

Minibatches. When n·m ≤ ``max_pairs`` (default 10⁶) every step uses the full product μ⊗ν;
otherwise each step uses a random block of ``batch_size`` × ``batch_size`` pairs. The final
value is evaluated on the full product (in row chunks) when n·m ≤ 10⁸ and n·m·d ≤ 2·10⁹,
otherwise on a random block of that many pairs.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from bges.behavior.dual import check_gamma, log_partition, unit_features
from bges.behavior.features import RandomFeatures
from bges.behavior.geometry import (
    COST_DEGREE,
    Frame,
    check_cost,
    pooled_standardization,
    raw_cost,
    validate_point_sets,
)
from bges.common.optim import Adam

__all__ = [
    "BANDWIDTH",
    "BATCH_SIZE",
    "LR",
    "MAX_PAIRS",
    "DualProblem",
    "ascend",
    "estimate_wd",
    "eval_pair_budget",
    "evaluation_costs",
    "final_value",
    "lambda_in_frame",
    "lambda_values",
    "sample_indices",
    "solve",
]

BANDWIDTH = 0.5  # default RBF length scale, relative to the RMS radius (before Scott's factor)
LR = 0.01  # default Adam step of the dual ascent
MAX_PAIRS = 1_000_000  # largest n·m optimised on the full product
BATCH_SIZE = 256  # rows and columns of a minibatch block beyond MAX_PAIRS
_GAMMA_STD_MIN = 1e-12
_GAMMA_OPT_MIN = 1e-3  # smallest γ_std the ascent itself uses (see ascend)
_GAMMA_REF = 0.05  # γ_std below which the Adam step shrinks like sqrt(γ_std / γ_REF)
_CHUNK_ELEMENTS = 1 << 22  # bound on temporaries of chunked computations (elements)
_COST_CACHE_PAIRS = 10**7  # minibatch mode keeps the whole cost matrix up to this n·m (80 MB)
_EVAL_PAIRS = 10**8  # the final value uses the full product when n·m ≤ this ...
_EVAL_BUDGET = 2e9  # ... and n·m·d ≤ this; otherwise a random block of pairs
_FEATURE_DTYPE = np.float32  # hot loop precision; values are re-evaluated in float64
_FEATURE_CACHE_ELEMENTS = 1 << 26  # keep all features when (n + m)·D is at most this (256 MB)


class DualProblem:
    """One (x, y) pair in standardised units, with features and costs computed once.

    Attributes: ``zx`` (n, d), ``zy`` (m, d) centred points with RMS radius 1 (cost inputs);
    ``ux``, ``uy`` feature inputs; ``phi_x`` (n, D), ``phi_y`` (m, D) float32 features (or
    None when too large to keep); ``costs`` (n, m) standardised costs (full mode, and minibatch mode
    up to n·m = 10⁷: the blocks are read from it);
    ``cost_scale`` a and ``gamma_std`` = γ / a; ``dim`` d and ``max_pairs``.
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
        self.dim, self.max_pairs = x.shape[1], max_pairs
        center, scale = frame.center, frame.scale
        self.zx, self.zy = (x - center) / scale, (y - center) / scale
        self.ux = frame.feature_inputs(x)
        self.uy = frame.feature_inputs(y)
        keep_features = (n + m) * features.num_features <= _FEATURE_CACHE_ELEMENTS
        self.full = n * m <= max_pairs and keep_features
        if self.full:
            c_std = raw_cost(self.zx, self.zy, cost)
            kappa = float(c_std.mean())
        else:  # mean cost from a random block of about max_pairs pairs
            rows = sample_indices(rng, n, int(math.sqrt(max_pairs)))
            cols = sample_indices(rng, m, max_pairs // rows.size)
            c_std = None
            kappa = float(raw_cost(self.zx[rows], self.zy[cols], cost).mean())
        if not kappa > 0.0:
            kappa = 1.0  # every cost is 0: WD_γ = 0 and any positive scale is exact
        self.kappa = kappa
        with np.errstate(over="ignore", under="ignore", divide="ignore"):
            self.cost_scale = float(np.float64(scale) ** COST_DEGREE[cost] * kappa)  # a
            gamma_std = np.float64(gamma) / (1.0 if relative_gamma else np.float64(self.cost_scale))
        self.gamma_std = float(np.clip(gamma_std, _GAMMA_STD_MIN, 1.0 / _GAMMA_STD_MIN))
        if c_std is None and n * m <= _COST_CACHE_PAIRS:
            # minibatch steps and the final value read blocks of one cost matrix, computed
            # once, instead of recomputing each block (d-dimensional distances dominate)
            c_std = raw_cost(self.zx, self.zy, cost)
        self.costs = None if c_std is None else c_std / kappa
        self._fast = None
        if self.costs is None and cost in ("sqeuclidean", "l2"):
            # minibatch blocks without the cost matrix: ‖z‖² once, the cross term in float32
            # (the ascent's precision; the final value recomputes its costs in float64)
            self._fast = (
                np.einsum("ij,ij->i", self.zx, self.zx),
                np.einsum("ij,ij->i", self.zy, self.zy),
                self.zx.astype(_FEATURE_DTYPE),
                self.zy.astype(_FEATURE_DTYPE),
            )
        self.phi_x = self.phi(self.ux) if keep_features else None
        self.phi_y = self.phi(self.uy) if keep_features else None

    def phi(self, u: np.ndarray) -> np.ndarray:
        """float32 features (rows, D) of feature inputs u (rows, d)."""
        return self.features(u, dtype=_FEATURE_DTYPE)

    def block(self, rows: np.ndarray, cols: np.ndarray):
        """Features and standardised costs of a block of pairs (minibatch mode)."""
        fx = self.phi_x[rows] if self.phi_x is not None else self.phi(self.ux[rows])
        fy = self.phi_y[cols] if self.phi_y is not None else self.phi(self.uy[cols])
        if self.costs is not None:
            return fx, fy, self.costs[np.ix_(rows, cols)]
        if self._fast is not None:
            sq_x, sq_y, zx, zy = self._fast
            sq = sq_x[rows, None] + sq_y[None, cols]
            sq -= 2.0 * (zx[rows] @ zy[cols].T)
            np.maximum(sq, 0.0, out=sq)
            return fx, fy, (sq if self.cost == "sqeuclidean" else np.sqrt(sq)) / self.kappa
        return fx, fy, raw_cost(self.zx[rows], self.zy[cols], self.cost) / self.kappa


def sample_indices(rng: np.random.Generator, size: int, k: int) -> np.ndarray:
    """Sorted indices of min(size, max(k, 1)) distinct items out of ``size``."""
    k = min(size, max(1, int(k)))
    if k == size:
        return np.arange(size)
    return np.sort(rng.choice(size, size=k, replace=False))


def ascend(
    prob: DualProblem,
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
    float32 here; :func:`final_value` recomputes the value in float64.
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
            rows = sample_indices(rng, prob.n, batch_size)
            cols = sample_indices(rng, prob.m, batch_size)
            fx, fy, costs = prob.block(rows, cols)
        gamma_k = gamma_hi * (gamma_opt / gamma_hi) ** min(1.0, k / anneal_steps)
        n, m = costs.shape
        p32[:] = params
        l1 = (fx @ p32[:num_features]).astype(np.float64)
        l2 = (fy @ p32[num_features:]).astype(np.float64)
        _, rows_w, cols_w = log_partition(l1, l2, costs, gamma_k, want_plan=True)
        # ∇_{p_μ} L = φ_xᵀ(1/n − π1),  ∇_{p_ν} L = φ_yᵀ(πᵀ1 − 1/m)
        grad[:num_features] = fx.T @ (1.0 / n - rows_w).astype(_FEATURE_DTYPE)
        grad[num_features:] = fy.T @ (cols_w - 1.0 / m).astype(_FEATURE_DTYPE)
        cos_k = 0.5 * (1.0 + math.cos(math.pi * k / steps))
        step = lr * cos_k * math.sqrt(min(1.0, gamma_k / _GAMMA_REF))
        params[:] = adam.step(params, grad, step)


def lambda_values(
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


def lambda_in_frame(x: np.ndarray, frame, p: np.ndarray, features: RandomFeatures) -> np.ndarray:
    """λ = φ(u(x)) p, (n,) float64, for raw points x (n, d) in ``frame``: what
    :func:`lambda_values` gives for ``frame.feature_inputs(x)`` and every row, bit for bit (the
    same row chunks), without the (n, d) array of feature inputs."""
    out = np.empty(x.shape[0])
    chunk = max(1, _CHUNK_ELEMENTS // p.size)
    for s in range(0, x.shape[0], chunk):
        f = features(frame.feature_inputs(x[s : s + chunk]), dtype=_FEATURE_DTYPE)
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
    prob: DualProblem, max_eval_pairs: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of μ⊗ν used for the final value: all, or a random block if too big."""
    if prob.n * prob.m <= max_eval_pairs:
        return np.arange(prob.n), np.arange(prob.m)
    rows = sample_indices(rng, prob.n, int(math.sqrt(max_eval_pairs)))
    return rows, sample_indices(rng, prob.m, max_eval_pairs // rows.size)


def evaluation_costs(prob: DualProblem, rows: np.ndarray, cols: np.ndarray) -> np.ndarray | None:
    """float64 standardised costs of the evaluation block rows × cols, computed once for
    every candidate of :func:`solve` (None when the problem keeps its cost matrix, or when
    the block is larger than the cost cache)."""
    if prob.costs is not None or rows.size * cols.size > _COST_CACHE_PAIRS:
        return None
    return raw_cost(prob.zx[rows], prob.zy[cols], prob.cost) / prob.kappa


def final_value(
    prob: DualProblem,
    params: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    block_costs: np.ndarray | None = None,
):
    """Final value in standardised units, in float64, on the pairs rows × cols.

    λ1 = φ p_μ is kept; on ν's support λ2 is replaced by the exact maximiser given λ1, the
    soft c-transform ``λ2ᶜ(y_j) = γ log E_μ exp((λ1(x) − C(x, y_j))/γ)`` (a last half Sinkhorn
    step). The log-partition term then vanishes and ``value = E_μ λ1 − E_ν λ2ᶜ`` ≥ L(p):
    still a lower bound on WD_γ, and much tighter when γ_std ≪ 1e-3, where the
    random-feature λ2 alone leaves constraint violations that the γ log E exp term punishes.
    At p = 0 the value is ``−E_ν γ log E_μ exp(−C/γ) ≥ 0``.

    Returns ``(value, offset, lambda1)`` with offset = E_ν λ2ᶜ, so value = mean(lambda1) −
    offset; lambda1 (n,) is None when μ had to be subsampled. ``block_costs``: the costs of
    rows × cols (:func:`evaluation_costs`), else they are read or computed here.
    """
    p_mu = params[: params.size // 2]
    if p_mu.any():
        l1 = lambda_values(prob.phi_x, prob.ux, rows, p_mu, prob.features)
    else:
        l1 = np.zeros(rows.size)
    gamma = prob.gamma_std
    # column-wise log-mean-exp of (λ1_i − C_ij)/γ over row chunks, merged exactly:
    # log mean_i = T + log1p((Σ_c n_c expm1(t_c − T) + Σ_c e^{t_c − T} e_c) / n),
    # t_c = chunk maxima, e_c = Σ_i expm1(logit − t_c) (accurate also for huge γ).
    chunk = max(1, _CHUNK_ELEMENTS // (cols.size * max(1, prob.zx.shape[1] // 64)))
    tops, excess, counts = [], [], []
    for s in range(0, rows.size, chunk):
        if block_costs is not None:
            costs = block_costs[s : s + chunk]
        elif prob.costs is not None and rows.size == prob.n and cols.size == prob.m:
            costs = prob.costs[s : s + chunk]
        elif prob.costs is not None:
            costs = prob.costs[np.ix_(rows[s : s + chunk], cols)]
        else:
            sel = rows[s : s + chunk]
            costs = raw_cost(prob.zx[sel], prob.zy[cols], prob.cost) / prob.kappa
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


def eval_pair_budget(max_pairs: int, dim: int) -> int:
    """Largest n·m whose final value is computed on the full product (see Minibatches)."""
    return max(max_pairs, min(_EVAL_PAIRS, int(_EVAL_BUDGET // dim)))


def solve(
    prob: DualProblem,
    params: np.ndarray,
    adam: Adam,
    steps: int,
    batch_size: int,
    rng: np.random.Generator,
    lr: float = LR,
) -> tuple[float, float, np.ndarray | None, str]:
    """Algorithm 1 from ``params`` (2D,), updated in place: ascent, then the best candidate.

    Returns ``(value, offset, lambda1, kept)`` in standardised units (see
    :func:`final_value`), with ``kept`` the candidate whose value won: ``"ascent"`` (the end
    point), ``"start"`` or ``"zero"`` (p = 0: λ1 ≡ 0, every score ties).
    """
    adam.reset()  # the data changed: old moments would mis-scale the first steps
    start = params.copy()
    ascend(prob, params, adam, steps, lr, batch_size, rng)
    rows, cols = _evaluation_pairs(prob, eval_pair_budget(prob.max_pairs, prob.dim), rng)
    candidates = _candidates(params, start)
    block = evaluation_costs(prob, rows, cols) if len(candidates) > 1 else None
    # every candidate is a lower bound, so the update never reports (or keeps) a worse one
    # than it began with
    best = max(
        ((final_value(prob, p, rows, cols, block), name, p) for name, p in candidates),
        key=lambda item: item[0][0],
    )
    (value, offset, lambda1), kept, winner = best
    if winner is not params:
        params[:] = winner
    return value, offset, lambda1, kept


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
    units and, up to float rounding, never exceeds the exact WD_γ (weak duality). It is the
    value of a fresh :class:`~bges.behavior.wasserstein.WassersteinRegularizer`'s first update.

    Args:
        x: (n, d) support of μ (uniform weights).
        y: (m, d) support of ν (uniform weights).
        gamma: γ > 0, entropic regularisation in cost units.
        cost: ``"sqeuclidean"`` (default), ``"l1"`` or ``"l2"``.
        num_features: D random features.
        steps: ascent steps (300 by default; the tests check the accuracy this reaches).
        seed: feature / minibatch seed.

    Returns:
        The WD_γ estimate, a float in cost units.

    Raises:
        ValueError: wrong ndim, mismatched dimensions, γ ≤ 0, unknown cost, NaN/inf input.
    """
    x, y = validate_point_sets(x, y)
    check_cost(cost)
    gamma = check_gamma(gamma)
    rng = np.random.default_rng([seed, 0])
    center, scale = pooled_standardization(x, y)
    prob = DualProblem(
        x,
        y,
        frame=Frame.fit(center, scale, x.shape[0] + y.shape[0], BANDWIDTH),
        features=unit_features(x.shape[1], num_features, seed),
        cost=cost,
        gamma=gamma,
        max_pairs=MAX_PAIRS,
        rng=rng,
    )
    params = np.zeros(2 * num_features)
    value, *_ = solve(prob, params, Adam(params.size, LR), steps, BATCH_SIZE, rng)
    return float(prob.cost_scale * value)
