"""Rollouts of (perturbed) policies in gymnasium environments, without Ray.

An ES iteration's tasks (:class:`PairsTask`: the antithetic pairs θ_t ± σε_k of a range of
pairs; :class:`CenterTask`: θ_t itself, the eval episodes) run these functions, on a Ray
worker or in this process (:func:`rollout_ask`). A rollout returns only what the master
needs — return, length, the embedded trajectory Φ(τ) and the partial observation statistics
— never the raw trajectory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np

from bges.behavior.embeddings import EmbeddingFn, Trajectory, embed, fields_used
from bges.common.tasks import EVAL, WorkerKit, run_in_process
from bges.envs.make import (  # noqa: F401  (documented here too)
    env_spaces,
    headless,
    log_mujoco_warnings,
    make_env,
    run_env,
)
from bges.es.noise import NoiseTable
from bges.es.policies import LinearPolicy, MLPPolicy, RunningStat, make_policy

if TYPE_CHECKING:  # the ask and results live with the strategy, which imports this module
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
    """One episode of a deterministic policy, as the master sees it."""

    episode_return: float  # the return; NaN when the env produced a non-finite reward or obs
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


@dataclass(frozen=True)
class PairRollouts:
    """The antithetic rollouts of c pairs, in pair order (column 0: θ + σε_k, 1: θ − σε_k)."""

    returns: np.ndarray  # (c, 2)
    lengths: np.ndarray  # (c, 2) int64
    embeddings: np.ndarray  # (c, 2, k) float32 Φ(τ)
    obs_stats: np.ndarray  # (c, 2, 2·obs_dim + 1) packed RunningStat per rollout

    @property
    def episodes(self) -> int:
        return int(self.returns.size)


@dataclass(frozen=True)
class EvalRollouts:
    """The rollouts of θ_t itself, one per eval seed: R_t and the current policy's Φ."""

    returns: np.ndarray  # (eval_episodes,)
    lengths: np.ndarray  # (eval_episodes,) int64
    embeddings: np.ndarray  # (eval_episodes, k) float32

    @property
    def episodes(self) -> int:
        return int(self.returns.size)


def rollout_pairs(
    env: gym.Env,
    policy: Policy,
    noise: NoiseTable,
    ask: Ask,
    pair_ids,
    horizon: int,
    embedding: EmbeddingFn,
) -> PairRollouts:
    """Antithetic rollouts θ ± σε for the pairs ``pair_ids`` (ints), in that order."""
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
    return PairRollouts(
        returns=np.array([[r.episode_return for r in pair] for pair in out]),
        lengths=np.array([[r.length for r in pair] for pair in out], dtype=np.int64),
        embeddings=np.array([[r.embedding for r in pair] for pair in out], np.float32),
        obs_stats=np.array([[r.obs_stat for r in pair] for pair in out]),
    )


def rollout_center(
    env: gym.Env, policy: Policy, ask: Ask, horizon: int, embedding: EmbeddingFn
) -> EvalRollouts:
    """Roll out θ_t itself once per eval seed: R_t and the embedding of the current policy."""
    runs = [
        rollout(env, policy, ask.theta, ask.obs_mean, ask.obs_std, horizon, int(s), embedding)
        for s in ask.eval_seeds
    ]
    return EvalRollouts(
        returns=np.array([r.episode_return for r in runs]),
        lengths=np.array([r.length for r in runs], dtype=np.int64),
        embeddings=np.array([r.embedding for r in runs], dtype=np.float32),
    )


@dataclass(frozen=True)
class PairsTask:
    """The pairs ``start`` … ``stop − 1`` of an ES iteration (task id = ``start``)."""

    id: int
    start: int
    stop: int

    def run(self, ask: Ask, kit: WorkerKit) -> PairRollouts:
        pairs = range(self.start, self.stop)
        return rollout_pairs(kit.env, kit.policy, kit.noise, ask, pairs, kit.horizon, kit.embedding)


@dataclass(frozen=True)
class CenterTask:
    """The eval episodes of θ_t."""

    id: int = EVAL

    def run(self, ask: Ask, kit: WorkerKit) -> EvalRollouts:
        return rollout_center(kit.env, kit.policy, ask, kit.horizon, kit.embedding)


def rollout_ask(
    env: gym.Env,
    policy: Policy,
    noise: NoiseTable,
    ask: Ask,
    horizon: int,
    embedding: EmbeddingFn,
) -> Results:
    """A whole iteration's rollouts in this process (the no-Ray path of ask/tell): the same
    tasks and assembly as on the service's workers."""
    return run_in_process(ask, WorkerKit(env, horizon, policy, noise, embedding))
