"""The worker pool: chunked dispatch with ``ray.wait`` and re-dispatch on worker failure.

:meth:`WorkerPool.rollout` is the whole distributed part of an iteration. It puts the
iteration's :class:`~bges.strategy.Ask` in the object store once, keeps ``INFLIGHT`` small
tasks queued on every worker so none waits for the slowest (no static split), and when a
worker process dies (Ray restarts it, ``max_restarts=-1``) puts that worker's unfinished
chunks back in the queue. Results are assembled by pair index, so the outcome does not
depend on which worker ran what or in which order results arrived.
"""

from __future__ import annotations

import logging
import math
import pickle
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import ray
from ray.exceptions import ActorUnavailableError, RayActorError, WorkerCrashedError

from bges.config import Config
from bges.strategy import Ask, Results
from workers.rollout_worker import RolloutWorker

log = logging.getLogger("bges.pool")

INFLIGHT = 2  # tasks queued per worker: hides the ~1 ms round trip behind compute
MAX_ATTEMPTS = 20  # a chunk failing this often means the cluster is broken, not a worker
FAILURES = (RayActorError, ActorUnavailableError, WorkerCrashedError)
CENTER = -1  # chunk id of the unperturbed rollout of θ_t


@dataclass
class PoolStats:
    """Per-iteration dispatch statistics."""

    wall_s: float = 0.0
    busy_s: list[float] = field(default_factory=list)  # per worker, measured on the worker
    failures: int = 0
    bytes_returned: int = 0
    rollouts: int = 0
    rollouts_per_node: dict[str, int] = field(default_factory=dict)


def _nbytes(out: dict) -> int:
    """Bytes of a worker's result as pickled for transport (protocol 5, as Ray does)."""
    return len(pickle.dumps(out, protocol=5))


class WorkerPool:
    """``cfg.num_workers`` rollout actors spread over the cluster's nodes."""

    def __init__(self, cfg: Config, noise_ref: ray.ObjectRef):
        self.cfg = cfg
        self.workers = [
            RolloutWorker.options(
                num_cpus=cfg.cpus_per_worker, scheduling_strategy="SPREAD"
            ).remote(cfg, noise_ref, i)
            for i in range(cfg.num_workers)
        ]
        self.failures_total = 0
        self.locations = ray.get([w.where.remote() for w in self.workers])

    def chunks(self, num_pairs: int) -> list[np.ndarray]:
        size = self.cfg.chunk_pairs or math.ceil(num_pairs / (len(self.workers) * 16))
        return [np.arange(s, min(s + size, num_pairs)) for s in range(0, num_pairs, size)]

    def rollout(self, ask: Ask) -> tuple[Results, PoolStats]:
        """Roll out θ_t ± σε_k for every pair and θ_t itself; blocks until all are done."""
        start = time.perf_counter()
        stats = PoolStats(busy_s=[0.0] * len(self.workers))
        ask_ref = ray.put(ask)  # θ and the noise indices: one object per iteration
        chunks = self.chunks(ask.num_pairs)
        queue = deque([(CENTER, None), *enumerate(chunks)])
        attempts = dict.fromkeys(range(-1, len(chunks)), 0)
        pending: dict[ray.ObjectRef, tuple[int, int, np.ndarray | None]] = {}
        done: dict[int, dict] = {}

        def submit(w: int) -> None:
            cid, ids = queue.popleft()
            worker = self.workers[w]
            ref = (
                worker.run_center.remote(ask_ref)
                if cid == CENTER
                else (worker.run_pairs.remote(ask_ref, ids))
            )
            pending[ref] = (w, cid, ids)

        for _ in range(INFLIGHT):
            for w in range(len(self.workers)):
                if queue:
                    submit(w)
        while pending:
            [ref], _ = ray.wait(list(pending), num_returns=1)
            w, cid, ids = pending.pop(ref)
            try:
                out = ray.get(ref)
            except FAILURES as err:
                attempts[cid] += 1
                stats.failures += 1
                log.warning(
                    "worker %d failed on chunk %d (%s); re-dispatching", w, cid, type(err).__name__
                )
                if attempts[cid] >= MAX_ATTEMPTS:
                    raise RuntimeError(f"chunk {cid} failed {MAX_ATTEMPTS} times") from err
                queue.appendleft((cid, ids))
                submit(w)  # the restarted actor takes it (calls wait for the restart)
                continue
            done[cid] = out
            stats.busy_s[w] += out.pop("busy_s")
            stats.bytes_returned += _nbytes(out)
            n = 1 if cid == CENTER else 2 * len(ids)
            stats.rollouts += n
            node = self.locations[w]["node_id"]
            stats.rollouts_per_node[node] = stats.rollouts_per_node.get(node, 0) + n
            if queue:
                submit(w)
        if stats.failures:
            self.failures_total += stats.failures
            self.locations = ray.get([w.where.remote() for w in self.workers])
        center = done.pop(CENTER)
        parts = [done[c] for c in range(len(chunks))]
        results = Results(
            **{k: np.concatenate([p[k] for p in parts]) for k in parts[0]},
            **center,
        )
        stats.wall_s = time.perf_counter() - start
        return results, stats
