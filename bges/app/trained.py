"""A trained policy from a run directory: load it, roll it out, save an expert file.

:func:`load_policy` gives a callable policy (observation → action, with the observation
normalisation it was trained with), as ``bges-eval`` rolls out and as a user would deploy
it; :func:`run_episodes` rolls a checkpoint's policy out in one process.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bges.behavior.embeddings import get_embedding
from bges.common.checkpoint import best_checkpoint, latest_checkpoint, load_checkpoint
from bges.common.running_stat import RunningStat
from bges.config import Config, stored_config
from bges.envs.make import env_spaces, run_env
from bges.es.rollout import build_policy, rollout
from bges.pg.gaussian import mean_action


class MeanGaussianPolicy:
    """The mean action of a policy-gradient learner's Gaussian policy, clipped to the action
    bounds, behind the interface of :mod:`bges.es.policies` (``set_params``, ``act``) so that
    :func:`bges.es.rollout.rollout` can run it; θ is unused (the parameters are fixed)."""

    def __init__(self, params: dict, low: np.ndarray, high: np.ndarray, activation: str = "tanh"):
        self.params = {k: np.asarray(v, dtype=np.float64) for k, v in params.items()}
        self.activation = activation
        self.low, self.high = np.asarray(low, np.float64), np.asarray(high, np.float64)
        self.act_dim = self.params["log_std"].shape[0]
        self.obs_dim = self.params["w0"].shape[0]

    def set_params(self, theta: np.ndarray) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.clip(mean_action(self.params, obs, self.activation), self.low, self.high)


MEMBERS = ("a", "b")  # the two policies of an ``algo = "repulsion"`` run (Alg. 8)


def member_state(state: dict, member: str | None) -> dict:
    """The state of one policy of a checkpoint: for a two-policy run (``policies``, Alg. 8)
    member ``"a"`` or ``"b"`` as a one-policy state; any other state unchanged (``member``
    must then be None). Raises ValueError naming what is wrong."""
    if "policies" not in state:
        if member is not None:
            raise ValueError(f"member {member!r}: this run has one policy")
        return state
    if member not in MEMBERS:
        raise ValueError(f"this run has two policies: choose member 'a' or 'b', got {member!r}")
    rest = {k: v for k, v in state.items() if k != "policies"}
    return {**rest, "policy": state["policies"][MEMBERS.index(member)]}


def policy_from_state(state: dict, cfg: Config) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(θ, obs mean, obs std) from a state dict, as the master would use them (θ is empty
    for a policy-gradient learner's state, whose parameters :func:`deterministic_policy`
    holds)."""
    stat = RunningStat.from_array(np.asarray(state["obs_stat"]))
    theta = np.asarray(state["theta"], dtype=np.float64) if "theta" in state else np.zeros(0)
    return theta, *stat.normalization(cfg.obs_norm)


def deterministic_policy(state: dict, cfg: Config):
    """The deterministic policy object of a checkpoint state (``set_params`` / ``act``):
    the ES policy of ``cfg``, or the mean action of a learner's Gaussian ``policy``."""
    if "policy" in state:
        _, _, low, high = env_spaces(cfg.env, cfg.env_kwargs)
        return MeanGaussianPolicy(state["policy"], low, high, cfg.activation)
    return build_policy(cfg)


@dataclass
class TrainedPolicy:
    """A deterministic trained policy: ``policy(obs) -> action``.

    ``obs`` is a raw observation ``(obs_dim,)`` or a batch ``(n, obs_dim)``; it is
    normalised with ``obs_mean``, ``obs_std`` and the action clipped to the action space,
    exactly as in training (for the policy-gradient learners: their mean action).
    ``predict`` is the same call (Stable-Baselines3's name).
    """

    config: Config
    theta: np.ndarray  # (P,) ES parameters; empty for a policy-gradient learner
    obs_mean: np.ndarray  # (obs_dim,)
    obs_std: np.ndarray  # (obs_dim,)
    iteration: int  # the checkpoint's iteration
    checkpoint: Path
    state: dict | None = None  # the checkpoint state (a learner's ``policy`` lives there)

    def __post_init__(self) -> None:
        self._policy = deterministic_policy(self.state or {}, self.config)
        self._policy.set_params(self.theta)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        norm = (obs - self.obs_mean) / self.obs_std
        if norm.ndim == 1:
            return self._policy.act(norm)
        return np.stack([self._policy.act(o) for o in norm])

    predict = __call__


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
    state = member_state(state, member)
    theta, mean, std = policy_from_state(state, cfg)
    return TrainedPolicy(cfg, theta, mean, std, iteration, ckpt, state)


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
    emb = get_embedding(embedding or cfg.embedding)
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
