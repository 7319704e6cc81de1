"""Rollouts of (perturbed) policies in gymnasium environments, without Ray.

An ES iteration's tasks (:class:`PairsTask`: the antithetic pairs θ_t ± σε_k of a range of
pairs; :class:`CenterTask`: θ_t itself, the eval episodes) run these functions, on a Ray
worker or in this process (:func:`rollout_ask`). A rollout returns only what the master
needs — return, length, the embedded trajectory Φ(τ) and the partial observation statistics
— never the raw trajectory. An iteration's :class:`Ask` (made by
:meth:`bges.es.strategy.BGES.ask`) splits into those tasks and assembles their outputs into
its :class:`Results`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from bges.behavior.embeddings import EmbeddingFn, Trajectory, embed, fields_used
from bges.common.tasks import EVAL, TaskResult, WorkerKit, run_in_process
from bges.envs.make import (  # noqa: F401  (documented here too)
    env_spaces,
    headless,
    lean_step,
    log_mujoco_warnings,
    make_env,
    run_env,
)
from bges.es.noise import NoiseTable
from bges.es.policies import LinearPolicy, MLPPolicy, RunningStat, make_policy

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
    step, copies_action = lean_step(env)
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
    z, buffer = np.empty(policy.obs_dim), np.empty(policy.act_dim)
    act_into = getattr(policy, "act_into", None)  # a policy without it (PG eval) allocates
    t, finite = 0, True
    while t < horizon:
        np.subtract(obs, obs_mean, out=z)
        np.multiply(z, inv_std, out=z)
        if act_into is None:
            action = policy.act(z)
        else:
            action = act_into(z, buffer if copies_action else np.empty(policy.act_dim))
        obs, reward, terminated, truncated, _ = step(action)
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


TASKS_PER_WORKER = 16  # pair tasks per worker by default: small, so none waits for the slowest


@dataclass(frozen=True)
class Ask:
    """What the rollout workers need for one iteration; no noise vectors, only indices.

    Its tasks (:mod:`bges.common.tasks`): the eval episodes of θ_t (:class:`CenterTask`, id
    −1) and the pairs in consecutive ranges of ``chunk_pairs`` (:class:`PairsTask`, id = the
    first pair).
    """

    iteration: int
    theta: np.ndarray  # (P,) float64, θ_t
    sigma: float
    indices: np.ndarray  # (pairs,) int64 noise-table start indices of ε_k
    env_seeds: np.ndarray  # (pairs,) int64, one env seed per ± pair (common random numbers)
    eval_seeds: np.ndarray  # (eval_episodes,) int64 env seeds for rolling out θ_t itself
    obs_mean: np.ndarray  # (obs_dim,) normalisation frozen for this iteration
    obs_std: np.ndarray  # (obs_dim,)
    chunk_pairs: int = 0  # pairs per task; 0: enough for 16 (or per_worker) tasks per worker

    @property
    def num_pairs(self) -> int:
        return int(self.indices.shape[0])

    def tasks(
        self, num_workers: int, per_worker: int | None = None
    ) -> list[CenterTask | PairsTask]:
        """The eval task first, then the pair tasks in pair order: ``chunk_pairs`` pairs a
        task, or (0) enough for ``min(per_worker, 16)`` tasks per worker."""
        n = self.num_pairs
        k = min(per_worker or TASKS_PER_WORKER, TASKS_PER_WORKER)
        size = self.chunk_pairs or math.ceil(n / (num_workers * k))
        pairs = [PairsTask(s, s, min(s + size, n)) for s in range(0, n, size)]
        return [CenterTask(), *pairs]

    def assemble(self, done: Mapping[int, TaskResult]) -> Results:
        """The :class:`Results` of every task's output, in pair order."""
        center: EvalRollouts = done[EVAL].output
        parts: list[PairRollouts] = []
        start = 0
        while start < self.num_pairs:  # a pair task's id is its first pair
            parts.append(done[start].output)
            start += parts[-1].returns.shape[0]
        return Results(
            returns=np.concatenate([p.returns for p in parts]),
            lengths=np.concatenate([p.lengths for p in parts]),
            embeddings=np.concatenate([p.embeddings for p in parts]),
            obs_stats=np.concatenate([p.obs_stats for p in parts]),
            eval_returns=center.returns,
            eval_lengths=center.lengths,
            eval_embeddings=center.embeddings,
        )

    def policy_snapshot(self) -> dict:
        """What a checkpoint of the policy rolled out keeps: ``theta`` (P,)."""
        return {"theta": np.asarray(self.theta)}


@dataclass
class Results:
    """What the rollouts return for one :class:`Ask`, in pair order.

    ``obs_stats`` holds one packed :class:`RunningStat` per rollout (``(pairs, 2, 2d+1)``);
    they are merged in pair order so the result does not depend on arrival order.
    """

    returns: np.ndarray  # (pairs, 2) returns of θ + σε_k (col 0) and θ − σε_k (col 1)
    lengths: np.ndarray  # (pairs, 2) episode lengths
    embeddings: np.ndarray  # (pairs, 2, k) float32 Φ(τ)
    obs_stats: np.ndarray  # (pairs, 2, 2·obs_dim + 1)
    eval_returns: np.ndarray  # (eval_episodes,) returns of θ_t
    eval_lengths: np.ndarray  # (eval_episodes,)
    eval_embeddings: np.ndarray  # (eval_episodes, k)

    @property
    def rewards(self) -> np.ndarray:
        """``returns`` under its 0.2 name."""
        return self.returns

    @property
    def eval_rewards(self) -> np.ndarray:
        """``eval_returns`` under its 0.2 name."""
        return self.eval_returns

    def embeddings_to_save(self) -> dict[str, np.ndarray]:
        """Φ(τ) of every rollout and its return, for ``embeddings.parquet``
        (:meth:`bges.common.metrics.RunLog.log`)."""
        return {
            "embeddings": self.embeddings,
            "returns": self.returns,
            "eval_embeddings": self.eval_embeddings,
            "eval_returns": self.eval_returns,
        }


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
