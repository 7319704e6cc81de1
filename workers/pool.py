"""The worker pool: chunked dispatch with ``ray.wait`` and re-dispatch on worker failure.

:meth:`WorkerPool.rollout` is the whole distributed part of an iteration. It puts the
iteration's :class:`~bges.es.strategy.Ask` in the object store once, keeps ``INFLIGHT`` small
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

from bges.common.config import Config
from bges.es.strategy import Ask, Results
from bges.pg.streams import PairAsk, PairResults, PGAsk, PGResults
from workers.rollout_worker import RolloutWorker

log = logging.getLogger("bges.pool")

INFLIGHT = 2  # tasks queued per worker: hides the ~1 ms round trip behind compute
# an ask up to this size (pickled) travels inside every task, as Ray inlines small
# arguments (its max_direct_call_object_size); a larger one goes to the object store once
INLINE_ASK_BYTES = 100 * 1024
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

    def __init__(self, cfg: Config, noise_ref: ray.ObjectRef | None):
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

    def stream_groups(self, num_streams: int) -> list[tuple[int, ...]]:
        """The streams of a policy-gradient iteration split into consecutive worker tasks:
        ``chunk_streams`` each, or by default as many as gives every worker ``INFLIGHT``
        tasks (fewer, larger tasks: each costs a round trip of a few ms)."""
        tasks = len(self.workers) * INFLIGHT
        size = self.cfg.chunk_streams or math.ceil(num_streams / tasks)
        return [tuple(range(s, min(s + size, num_streams))) for s in range(0, num_streams, size)]

    def _tasks(self, ask: Ask | PGAsk | PairAsk) -> list[tuple[int, str, tuple]]:
        """(chunk id, worker method, arguments) of every task of an iteration; the eval
        rollout first (id CENTER; for policy gradients only in iterations that evaluate),
        then the chunks in order. A policy-gradient task runs a group of streams and has the
        id of its first; for two policies (Alg. 8), member k's eval has id CENTER − k and its
        stream j id k·num_streams + j."""
        if isinstance(ask, PGAsk | PairAsk):
            pair = isinstance(ask, PairAsk)
            members = ask.members if pair else (ask,)

            def member(k: int) -> tuple:  # a PairAsk's tasks name their member
                return (k,) if pair else ()

            n = members[0].num_streams
            evals = [
                (CENTER - k, "run_eval", member(k))
                for k, m in enumerate(members)
                if len(m.eval_seeds)
            ]
            streams = [
                (k * n + group[0], "run_streams", (group, *member(k)))
                for k in range(len(members))
                for group in self.stream_groups(n)
            ]
            return [*evals, *streams]
        pairs = [(c, "run_pairs", (ids,)) for c, ids in enumerate(self.chunks(ask.num_pairs))]
        return [(CENTER, "run_center", ()), *pairs]

    @staticmethod
    def _assemble(ask: Ask | PGAsk | PairAsk, done: dict[int, dict]) -> Results | PGResults:
        if isinstance(ask, PGAsk | PairAsk):
            members = ask.members if isinstance(ask, PairAsk) else (ask,)
            n = members[0].num_streams
            no_eval = {"eval_returns": np.zeros(0), "eval_lengths": np.zeros(0, np.int64)}
            results = [
                PGResults(
                    chunks=[done[k * n + j] for j in range(n)], **done.get(CENTER - k, no_eval)
                )
                for k in range(len(members))
            ]
            return PairResults(results) if isinstance(ask, PairAsk) else results[0]
        center = done.pop(CENTER)
        parts = [done[c] for c in range(len(done))]
        return Results(**{k: np.concatenate([p[k] for p in parts]) for k in parts[0]}, **center)

    def rollout(self, ask: Ask | PGAsk) -> tuple[Results | PGResults, PoolStats]:
        """Run every task of an iteration (ES: θ_t ± σε_k for every pair and θ_t itself;
        policy gradients: every stream's chunk and the eval episodes); blocks until done."""
        start = time.perf_counter()
        stats = PoolStats(busy_s=[0.0] * len(self.workers))
        # the policy and the seeds, once per iteration: fetching an object-store argument
        # costs a task ≈ 5 ms on a local node, deserialising an inlined one ≈ 50 µs
        small = len(pickle.dumps(ask, protocol=5)) <= INLINE_ASK_BYTES
        ask_ref = ask if small else ray.put(ask)
        tasks = self._tasks(ask)
        queue = deque(tasks)
        attempts = {cid: 0 for cid, _, _ in tasks}
        pending: dict[ray.ObjectRef, tuple[int, tuple[int, str, tuple]]] = {}
        done: dict[int, dict] = {}

        def submit(w: int) -> None:
            task = queue.popleft()
            _, method, args = task
            pending[getattr(self.workers[w], method).remote(ask_ref, *args)] = (w, task)

        for _ in range(INFLIGHT):
            for w in range(len(self.workers)):
                if queue:
                    submit(w)
        while pending:
            [ref], _ = ray.wait(list(pending), num_returns=1)
            w, task = pending.pop(ref)
            cid = task[0]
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
                queue.appendleft(task)
                submit(w)  # the restarted actor takes it (calls wait for the restart)
                continue
            stats.busy_s[w] += out.pop("busy_s")
            n = out.pop("rollouts")
            stats.bytes_returned += _nbytes(out)
            if "chunks" in out:  # a group of streams: each chunk under its stream's id
                done.update(zip(range(cid, cid + n), out["chunks"], strict=True))
            else:
                done[cid] = out
            stats.rollouts += n
            node = self.locations[w]["node_id"]
            stats.rollouts_per_node[node] = stats.rollouts_per_node.get(node, 0) + n
            if queue:
                submit(w)
        if stats.failures:
            self.failures_total += stats.failures
            self.locations = ray.get([w.where.remote() for w in self.workers])
        results = self._assemble(ask, done)
        stats.wall_s = time.perf_counter() - start
        return results, stats
