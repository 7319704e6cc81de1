"""The rollout worker actor: gymnasium envs + a zero-copy view of the shared noise table.

Per task it receives the iteration's :class:`bges.strategy.Ask` (θ, σ, noise indices, env
seeds — put in the object store once per iteration by the master) and a list of pair ids,
and returns only rewards, lengths, embeddings and partial observation statistics.
"""

from __future__ import annotations

import os
import time

import numpy as np
import ray

from bges.config import Config
from bges.embeddings import get_embedding
from bges.noise import NoiseTable
from bges.rollout import build_policy, rollout_center, rollout_pairs, run_env
from bges.strategy import Ask


@ray.remote(max_restarts=-1, max_task_retries=0)
class RolloutWorker:
    """One env and one policy object; restarted by Ray if its process dies."""

    def __init__(self, cfg: Config, noise: np.ndarray, worker_index: int):
        # ``noise`` arrives as a read-only array backed by this node's object store.
        self.cfg = cfg
        self.index = worker_index
        self.env = run_env(cfg)
        self.policy = build_policy(cfg)
        self.noise = NoiseTable(noise, self.policy.num_params)
        self.embedding = get_embedding(cfg.embedding)

    def where(self) -> dict:
        """Node id and pid of this worker process (for placement checks and fault tests).

        ``noise_shared`` is True when the noise table is the object store's read-only
        buffer (zero-copy, one copy per node) rather than a private copy.
        """
        return {
            "node_id": ray.get_runtime_context().get_node_id(),
            "pid": os.getpid(),
            "noise_shared": not self.noise.noise.flags.writeable,
        }

    def run_pairs(self, ask: Ask, pair_ids: np.ndarray) -> dict:
        """Antithetic rollouts for ``pair_ids``; arrays in that order plus the busy time."""
        start = time.perf_counter()
        out = rollout_pairs(
            self.env, self.policy, self.noise, ask, pair_ids, self.cfg.horizon, self.embedding
        )
        out["busy_s"] = time.perf_counter() - start
        return out

    def run_center(self, ask: Ask) -> dict:
        """Roll out the unperturbed θ_t (eval return and its embedding)."""
        start = time.perf_counter()
        out = rollout_center(self.env, self.policy, ask, self.cfg.horizon, self.embedding)
        out["busy_s"] = time.perf_counter() - start
        return out
