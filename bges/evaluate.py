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
    return np.asarray(state["theta"], dtype=np.float64), *stat.normalization(cfg.obs_norm)


def evaluate_state(
    cfg: Config, state: dict, episodes: int, seed: int, embedding: str | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Rollouts of the state's θ with env seeds seed, seed+1, …

    Returns (returns ``(episodes,)``, embeddings ``(episodes, k)`` float32) where the
    embedding is ``embedding`` or the run's own.
    """
    env = make_env(cfg.env, cfg.horizon)
    policy = build_policy(cfg)
    theta, mean, std = policy_from_state(state, cfg)
    emb = get_embedding(embedding or cfg.embedding)
    try:
        runs = [
            rollout(env, policy, theta, mean, std, cfg.horizon, seed + i, emb)
            for i in range(episodes)
        ]
    finally:
        env.close()
    return np.array([r.reward for r in runs]), np.array([r.embedding for r in runs])


def save_expert(path, cfg: Config, state: dict, returns, embeddings, embedding: str) -> None:
    """An expert file for imitation: its embedded trajectories plus the policy that made them.

    Only ``embeddings`` is read by training (``expert = PATH``); θ and the normalisation
    are kept so the expert can be rolled out again.
    """
    theta, mean, std = policy_from_state(state, cfg)
    np.savez_compressed(
        path,
        embeddings=np.asarray(embeddings, dtype=np.float32),
        returns=np.asarray(returns),
        theta=theta,
        obs_mean=mean,
        obs_std=std,
        env=np.array(cfg.env),
        embedding=np.array(embedding),
        horizon=np.array(cfg.horizon),
    )
