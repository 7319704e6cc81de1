"""Toy problems for the ask/tell strategy: roll out an Ask without any environment."""

from __future__ import annotations

import numpy as np

from bges.es.strategy import Ask, Results


def rollout_toy(ask: Ask, noise, reward_fn, embed_fn) -> Results:
    """Roll out θ ± σε_k with ``reward_fn(θ) -> float`` and ``embed_fn(θ) -> (k,)``."""
    eps = noise.rows(ask.indices).astype(np.float64)
    thetas = np.stack([ask.theta + ask.sigma * eps, ask.theta - ask.sigma * eps], axis=1)
    returns = np.array([[reward_fn(t) for t in pair] for pair in thetas])
    embeddings = np.array([[embed_fn(t) for t in pair] for pair in thetas], dtype=np.float32)
    pairs = ask.num_pairs
    stats = np.zeros((pairs, 2, 2 * ask.obs_mean.shape[0] + 1))
    return Results(
        returns=returns,
        lengths=np.ones((pairs, 2), dtype=np.int64),
        embeddings=embeddings,
        obs_stats=stats,
        eval_returns=np.array([reward_fn(ask.theta)]),
        eval_lengths=np.ones(1, dtype=np.int64),
        eval_embeddings=np.array([embed_fn(ask.theta)], dtype=np.float32),
    )
