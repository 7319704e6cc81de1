"""Rollouts of (perturbed) policies in gymnasium environments, without Ray.

The Ray rollout worker calls these same functions; a whole iteration can also be rolled out
in one process with :func:`rollout_ask`. A rollout returns only what the master needs —
return, length, the embedded trajectory Φ(τ) and the partial observation statistics —
never the raw trajectory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from bges.behavior.embeddings import EmbeddingFn, Trajectory, embed, fields_used
from bges.envs.make import (  # noqa: F401  (documented here too)
    env_spaces,
    headless,
    log_mujoco_warnings,
    make_env,
    run_env,
)
from bges.es.noise import NoiseTable
from bges.es.policies import LinearPolicy, MLPPolicy, RunningStat, make_policy
from bges.es.strategy import Ask, Results

Policy = LinearPolicy | MLPPolicy


def build_policy(cfg) -> Policy:
    """The policy of a run config (``cfg.policy``, ``cfg.hidden_sizes``) for its env."""
    obs_dim, act_dim, low, high = env_spaces(cfg.env, cfg.env_kwargs)
    return make_policy(cfg.policy, obs_dim, act_dim, low, high, cfg.hidden_sizes, cfg.policy_bias)


def initial_theta(policy: Policy, seed: int) -> np.ndarray:
    """θ_0 of a run with seed ``seed`` (its own stream of the seed, as the service uses)."""
    return policy.initial_params(np.random.default_rng([int(seed), 0x7E7A]))


@dataclass(frozen=True)
class Rollout:
    reward: float  # NaN when the env produced a non-finite reward or observation
    length: int
    embedding: np.ndarray  # (k,) float32
    obs_stat: np.ndarray  # packed RunningStat, (2·obs_dim + 1,)


def rollout(
    env: gym.Env,
    policy: Policy,
    theta: np.ndarray,
    obs_mean: np.ndarray,
    obs_std: np.ndarray,
    horizon: int,
    seed: int,
    embedding: EmbeddingFn,
) -> Rollout:
    """One episode of at most ``horizon`` steps of the deterministic policy θ."""
    policy.set_params(theta)
    obs, _ = env.reset(seed=int(seed))
    uses = fields_used(embedding)
    record_actions, record_positions = "actions" in uses, "positions" in uses
    observations = np.empty((horizon + 1, policy.obs_dim))  # always: observation statistics
    actions = np.zeros((horizon, policy.act_dim))
    rewards = np.empty(horizon)
    positions = np.zeros((horizon + 1, 2))
    data = getattr(env.unwrapped, "data", None)  # MuJoCo: (x, y) = qpos[:2]
    qpos = data.qpos if data is not None else np.zeros(2)
    observations[0] = obs
    positions[0] = qpos[:2]
    inv_std = 1.0 / obs_std
    t, finite = 0, True
    while t < horizon:
        action = policy.act((obs - obs_mean) * inv_std)
        obs, reward, terminated, truncated, _ = env.step(action)
        rewards[t] = reward
        if record_actions:
            actions[t] = action
        t += 1
        observations[t] = obs
        if record_positions:
            positions[t] = qpos[:2]
        if not math.isfinite(reward):
            finite = False
            break
        if terminated or truncated:
            break
    finite = finite and bool(np.isfinite(observations[: t + 1]).all())
    traj = Trajectory(observations[: t + 1], actions[:t], rewards[:t], positions[: t + 1])
    emb = embed(embedding, traj, horizon)
    stat = RunningStat.from_batch(observations[:t] if finite else observations[:0])
    total = float(rewards[:t].sum()) if finite else float("nan")
    return Rollout(total, t, emb, stat.to_array())


def rollout_pairs(
    env: gym.Env,
    policy: Policy,
    noise: NoiseTable,
    ask: Ask,
    pair_ids: np.ndarray,
    horizon: int,
    embedding: EmbeddingFn,
) -> dict[str, np.ndarray]:
    """Antithetic rollouts θ ± σε for the pairs ``pair_ids``; arrays in that order.

    Returns ``rewards`` (c, 2), ``lengths`` (c, 2), ``embeddings`` (c, 2, k) float32 and
    ``obs_stats`` (c, 2, 2·obs_dim + 1), where c = len(pair_ids).
    """
    out: list[list[Rollout]] = []
    for p in pair_ids:
        eps = noise.slice(int(ask.indices[p]))
        pair = []
        for sign in (1.0, -1.0):
            theta = ask.theta + sign * ask.sigma * eps
            pair.append(
                rollout(
                    env,
                    policy,
                    theta,
                    ask.obs_mean,
                    ask.obs_std,
                    horizon,
                    int(ask.env_seeds[p]),
                    embedding,
                )
            )
        out.append(pair)
    return {
        "rewards": np.array([[r.reward for r in pair] for pair in out]),
        "lengths": np.array([[r.length for r in pair] for pair in out], dtype=np.int64),
        "embeddings": np.array([[r.embedding for r in pair] for pair in out], np.float32),
        "obs_stats": np.array([[r.obs_stat for r in pair] for pair in out]),
    }


def rollout_center(
    env: gym.Env, policy: Policy, ask: Ask, horizon: int, embedding: EmbeddingFn
) -> dict[str, np.ndarray]:
    """Roll out θ_t itself once per eval seed: R_t and the embedding of the current policy."""
    runs = [
        rollout(env, policy, ask.theta, ask.obs_mean, ask.obs_std, horizon, int(s), embedding)
        for s in ask.eval_seeds
    ]
    return {
        "eval_rewards": np.array([r.reward for r in runs]),
        "eval_lengths": np.array([r.length for r in runs], dtype=np.int64),
        "eval_embeddings": np.array([r.embedding for r in runs], dtype=np.float32),
    }


def rollout_ask(
    env: gym.Env,
    policy: Policy,
    noise: NoiseTable,
    ask: Ask,
    horizon: int,
    embedding: EmbeddingFn,
) -> Results:
    """A whole iteration's rollouts in this process (the no-Ray path of ask/tell)."""
    pairs = rollout_pairs(env, policy, noise, ask, np.arange(ask.num_pairs), horizon, embedding)
    center = rollout_center(env, policy, ask, horizon, embedding)
    return Results(**pairs, **center)
