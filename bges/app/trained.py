"""A trained policy from a run directory: load it, roll it out, save an expert file.

:func:`load_policy` gives a callable policy (observation → action, with the observation
normalisation it was trained with; :class:`bges.policy.TrainedPolicy`), as ``bges-eval``
rolls out and as a user would deploy it; :func:`run_episodes` rolls a checkpoint's policy
out in one process.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bges.behavior.embeddings import get_embedding
from bges.common.checkpoint import best_checkpoint, latest_checkpoint, load_checkpoint
from bges.config import Config, stored_config
from bges.envs.make import run_env
from bges.es.rollout import rollout
from bges.policy import (  # re-exported: the library's names (docs/api.md)
    MEMBERS,
    MeanGaussianPolicy,
    TrainedPolicy,
    deterministic_policy,
    member_state,
    policy_from_state,
    policy_of,
)

__all__ = [
    "MEMBERS", "MeanGaussianPolicy", "TrainedPolicy", "deterministic_policy", "load_policy",
    "member_state", "policy_from_state", "policy_of", "run_embedding", "run_episodes",
    "save_expert",
]  # fmt: skip


def load_policy(
    run_dir: str | Path, best: bool = False, member: str | None = None
) -> TrainedPolicy:
    """The policy of a run's latest checkpoint, or with ``best`` the one with the best eval
    return (``checkpoints/best``); of a two-policy run (``algo = "repulsion"``) the policy
    ``member`` (``"a"`` or ``"b"``). Raises :class:`~bges.common.checkpoint.CheckpointError`, or
    ValueError for a bad ``member``."""
    ckpt = best_checkpoint(Path(run_dir)) if best else latest_checkpoint(Path(run_dir))
    iteration, state, meta = load_checkpoint(ckpt)
    cfg = stored_config(meta["config"])
    return policy_of(member_state(state, member), cfg, iteration, ckpt)


def run_embedding(cfg: Config) -> str:
    """The embedding a run's episodes are described by: its own, or for an algorithm with
    none (TRPO, PPO, repulsion) the states."""
    return getattr(cfg, "embedding", "states")


def run_episodes(
    cfg: Config, state: dict, episodes: int, seed: int, embedding: str | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Rollouts of the state's θ with env seeds seed, seed+1, …

    Returns (returns ``(episodes,)``, embeddings ``(episodes, k)`` float32) where the
    embedding is ``embedding`` or the run's own.
    """
    env = run_env(cfg)
    policy = deterministic_policy(state, cfg)
    theta, mean, std = policy_from_state(state, cfg)
    emb = get_embedding(embedding or run_embedding(cfg))
    try:
        runs = [
            rollout(env, policy, theta, mean, std, cfg.horizon, seed + i, emb)
            for i in range(episodes)
        ]
    finally:
        env.close()
    return np.array([r.episode_return for r in runs]), np.array([r.embedding for r in runs])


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
