"""Roll out a checkpointed policy in one process (``bges-eval``)."""

from __future__ import annotations

import numpy as np

from bges.config import Config
from bges.embeddings import get_embedding
from bges.policies import RunningStat
from bges.rollout import build_policy, make_env, rollout


def policy_from_state(state: dict, cfg: Config) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(θ, obs mean, obs std) from a strategy state dict, as the master would use them."""
    stat = RunningStat.from_array(np.asarray(state["obs_stat"]))
    theta = np.asarray(state["theta"], dtype=np.float64)
    if cfg.obs_norm and stat.count > 1:
        return theta, stat.mean, stat.std
    return theta, np.zeros_like(stat.mean), np.ones_like(stat.mean)


def evaluate_state(cfg: Config, state: dict, episodes: int, seed: int) -> list[float]:
    """Returns of ``episodes`` rollouts of the state's θ with env seeds seed, seed+1, …"""
    env = make_env(cfg.env, cfg.horizon)
    policy = build_policy(cfg)
    theta, mean, std = policy_from_state(state, cfg)
    emb = get_embedding(cfg.embedding)
    try:
        return [
            rollout(env, policy, theta, mean, std, cfg.horizon, seed + i, emb).reward
            for i in range(episodes)
        ]
    finally:
        env.close()
