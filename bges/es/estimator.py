"""ES estimator pieces: fitness shaping and the BGES gradient of Algorithm 7.

Antithetic sampling: perturbation pair k uses ε_k and −ε_k (Salimans et al. 2017), so the
n = 2 · num_pairs perturbed policies are θ ± σε_k.
"""

from __future__ import annotations

import numpy as np

SHAPINGS = ("centered_rank", "zscore", "none")


def centered_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks of all entries of ``x`` mapped linearly onto [−0.5, 0.5]; same shape as ``x``.

    Tied entries share their average rank, so a term with no information (e.g. equal
    scores for every perturbation) contributes exactly zero; a single entry maps to 0.
    """
    flat = np.asarray(x, dtype=np.float64).ravel()
    if flat.size == 1:
        return np.zeros_like(x, dtype=np.float64)
    ranks = np.empty(flat.size)
    ranks[np.argsort(flat, kind="stable")] = np.arange(flat.size)
    _, group, counts = np.unique(flat, return_inverse=True, return_counts=True)
    ranks = (np.bincount(group, weights=ranks) / counts)[group]
    return (ranks / (flat.size - 1) - 0.5).reshape(np.shape(x))


def zscore(x: np.ndarray) -> np.ndarray:
    """(x − mean) / std over all entries; zeros when all entries are equal."""
    x = np.asarray(x, dtype=np.float64)
    std = x.std()
    return np.zeros_like(x) if std == 0 else (x - x.mean()) / std


def shape_fitness(x: np.ndarray, method: str, baseline: float = 0.0) -> np.ndarray:
    """Put a fitness array on a fixed scale.

    ``centered_rank`` (default; robust, invariant to the units of rewards and WD),
    ``zscore``, or ``none`` (raw ``x − baseline``, the literal R_k − R_t of Alg. 7).
    """
    if method == "centered_rank":
        return centered_ranks(x)
    if method == "zscore":
        return zscore(x)
    if method == "none":
        return np.asarray(x, dtype=np.float64) - baseline
    raise ValueError(f"unknown fitness shaping {method!r}; expected one of {SHAPINGS}")


def antithetic_gradient(fitness: np.ndarray, eps: np.ndarray, sigma: float) -> np.ndarray:
    """(1/(nσ)) Σ_k F_k ε_k over the n = 2·pairs antithetic perturbations.

    ``fitness``: ``(pairs, 2)`` — column 0 for θ + σε_k, column 1 for θ − σε_k.
    ``eps``: ``(pairs, P)``. Returns the ascent direction, shape ``(P,)``, float64.
    The 1/n average (instead of Alg. 7's plain sum) keeps the step size independent of n.
    """
    diff = fitness[:, 0] - fitness[:, 1]
    return (diff @ eps.astype(np.float64)) / (fitness.size * sigma)


def bges_fitness(
    rewards: np.ndarray,
    wd_scores: np.ndarray | None,
    beta: float,
    method: str = "centered_rank",
    center_reward: float = 0.0,
) -> np.ndarray:
    """The bracket of Alg. 7, step 6: (1 − β)(R_k − R_t) + β·WD_k, each term shaped.

    Rewards and WD scores are shaped separately with the same ``method`` so that β weighs
    two terms of the same scale (with centered ranks both lie in [−0.5, 0.5]). With
    ``method="none"`` the reward term is R_k − R_t and the WD term is used raw.
    ``rewards``, ``wd_scores``: ``(pairs, 2)``. β = 0 or ``wd_scores=None`` is vanilla ES.
    """
    f = (1.0 - beta) * shape_fitness(rewards, method, baseline=center_reward)
    if wd_scores is not None and beta != 0.0:
        f = f + beta * shape_fitness(wd_scores, method)
    return f
