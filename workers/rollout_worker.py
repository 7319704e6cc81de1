"""The rollout worker actor: a gymnasium env, and for ES a zero-copy view of the noise table.

Per task it receives the iteration's ask (put in the object store once per iteration by the
master) and the part of it to run: for ES (:class:`bges.es.strategy.Ask`: θ, σ, noise indices,
env seeds) a list of pair ids or the unperturbed θ_t; for the policy-gradient learners
(:class:`bges.pg.streams.PGAsk`: the Gaussian policy, stream states, seeds) a few streams' chunks or
the eval episodes, and for two policies (:class:`bges.pg.streams.PairAsk`, Alg. 8) the same for
the member the task names. It returns only arrays — never noise vectors — plus its busy time and the
number of rollouts (episodes, or one per chunk) it made. No JAX here.
"""

from __future__ import annotations

import os
import time

import numpy as np
import ray

from bges.behavior.embeddings import get_embedding
from bges.common.config import Config
from bges.envs.make import run_env
from bges.es.noise import NoiseTable
from bges.es.rollout import build_policy, rollout_center, rollout_pairs
from bges.es.strategy import Ask
from bges.pg.streams import PairAsk, PGAsk, collect_stream, run_eval


@ray.remote(max_restarts=-1, max_task_retries=0)
class RolloutWorker:
    """One env (and for ES one policy object); restarted by Ray if its process dies."""

    def __init__(self, cfg: Config, noise: np.ndarray | None, worker_index: int):
        # ``noise`` arrives as a read-only array backed by this node's object store.
        self.cfg = cfg
        self.index = worker_index
        self.env = run_env(cfg)
        self.noise = None
        if noise is not None:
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
            "noise_shared": self.noise is not None and not self.noise.noise.flags.writeable,
        }

    def _timed(self, fn, *args) -> dict:
        start = time.perf_counter()
        out = fn(*args)
        out["busy_s"] = time.perf_counter() - start
        return out

    def run_pairs(self, ask: Ask, pair_ids: np.ndarray) -> dict:
        """Antithetic rollouts for ``pair_ids``; arrays in that order."""
        out = self._timed(
            rollout_pairs,
            self.env,
            self.policy,
            self.noise,
            ask,
            pair_ids,
            self.cfg.horizon,
            self.embedding,
        )
        out["rollouts"] = 2 * len(pair_ids)
        return out

    def run_center(self, ask: Ask) -> dict:
        """Roll out the unperturbed θ_t (eval return and its embedding)."""
        out = self._timed(
            rollout_center, self.env, self.policy, ask, self.cfg.horizon, self.embedding
        )
        out["rollouts"] = len(ask.eval_seeds)
        return out

    def run_streams(
        self, ask: PGAsk | PairAsk, streams: tuple[int, ...], member: int | None = None
    ) -> dict:
        """The chunks of ``streams`` of a policy-gradient iteration, in that order
        (:func:`bges.pg.streams.collect`, one after another on this worker's env); of policy
        ``member`` of a :class:`PairAsk`."""
        if member is not None:
            ask = ask.members[member]

        def collect_all() -> dict:
            return {"chunks": [collect_stream(self.env, ask, j, self.cfg.horizon) for j in streams]}

        out = self._timed(collect_all)
        out["rollouts"] = len(streams)
        return out

    def run_eval(self, ask: PGAsk | PairAsk, member: int | None = None) -> dict:
        """The mean-action eval episodes of a policy-gradient iteration (of ``member``)."""
        if member is not None:
            ask = ask.members[member]
        out = self._timed(run_eval, self.env, ask, self.cfg.horizon)
        out["rollouts"] = len(ask.eval_seeds)
        return out
