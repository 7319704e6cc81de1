"""The worker pool: task dispatch with ``ray.wait`` and re-dispatch on worker failure.

:meth:`WorkerPool.rollout` is the whole distributed part of an iteration, the same for every
algorithm: the ask splits itself into tasks (:mod:`bges.common.tasks`), the pool inlines the
ask in the object store once (each task carries its reference, each worker fetches it once
per iteration), keeps ``INFLIGHT`` tasks queued on
every worker so none waits for the slowest (no static split), asks for fewer, larger tasks
when its own cost per task outweighs the imbalance small ones save
(:func:`bges.common.tasks.tasks_per_worker`, measured each rollout), and when a worker process dies
(Ray restarts it, ``max_restarts=-1``) puts that worker's unfinished tasks back in the queue.
The ask assembles the results by task id, so the outcome does not depend on which worker ran
what or in which order results arrived.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import ray
from ray.exceptions import ActorUnavailableError, RayActorError, WorkerCrashedError
from ray.util.placement_group import get_current_placement_group
from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy

from bges.common.config import Config
from bges.common.tasks import AskProtocol, Task, TaskResult, tasks_per_worker
from workers.rollout_worker import RolloutWorker

log = logging.getLogger("bges.pool")

INFLIGHT = 2  # tasks queued per worker: hides the ~1 ms round trip behind compute
MAX_ATTEMPTS = 20  # a task failing this often means the cluster is broken, not a worker
FAILURES = (RayActorError, ActorUnavailableError, WorkerCrashedError)


@dataclass
class PoolStats:
    """Per-iteration dispatch statistics."""

    wall_s: float = 0.0
    busy_s: list[float] = field(default_factory=list)  # per worker, measured on the worker
    failures: int = 0
    bytes_returned: int = 0  # the arrays of the tasks' outputs (what dominates their transport)
    episodes: int = 0  # episodes the tasks finished (training and eval)
    episodes_per_node: dict[str, int] = field(default_factory=dict)
    tasks: int = 0  # tasks the ask split into (re-dispatches not counted)
    dispatch_cpu_s: float = 0.0  # this process's CPU seconds while the tasks ran

    def merged(self, other: PoolStats) -> PoolStats:
        """Both dispatches of one iteration together (an ask and the asks that followed it)."""
        nodes = dict(self.episodes_per_node)
        for node, n in other.episodes_per_node.items():
            nodes[node] = nodes.get(node, 0) + n
        busy = [a + b for a, b in zip(self.busy_s, other.busy_s, strict=False)]
        longer = self.busy_s if len(self.busy_s) > len(other.busy_s) else other.busy_s
        return PoolStats(
            wall_s=self.wall_s + other.wall_s,
            busy_s=busy + longer[len(busy) :],
            failures=self.failures + other.failures,
            bytes_returned=self.bytes_returned + other.bytes_returned,
            episodes=self.episodes + other.episodes,
            episodes_per_node=nodes,
            tasks=self.tasks + other.tasks,
            dispatch_cpu_s=self.dispatch_cpu_s + other.dispatch_cpu_s,
        )


def array_bytes(obj: Any) -> int:
    """Bytes of the NumPy arrays in ``obj`` (a task's output: dataclasses, sequences and
    dicts of arrays and scalars), counted without serialising it again."""
    if isinstance(obj, np.ndarray):
        return obj.nbytes
    if dataclasses.is_dataclass(obj):
        return sum(array_bytes(getattr(obj, f.name)) for f in dataclasses.fields(obj))
    if isinstance(obj, dict):
        return sum(array_bytes(v) for v in obj.values())
    if isinstance(obj, list | tuple):
        return sum(array_bytes(v) for v in obj)
    return 0


class WorkerPool:
    """``cfg.num_workers`` rollout actors spread over the cluster's nodes (or over the
    bundles of the master's placement group)."""

    def __init__(self, cfg: Config, noise_ref: ray.ObjectRef | None):
        self.cfg = cfg
        # a sweep's run: the placement group the master was put in (one bundle per worker)
        group = get_current_placement_group()
        strategy = "SPREAD" if group is None else PlacementGroupSchedulingStrategy(group)
        self.workers = [
            RolloutWorker.options(
                num_cpus=cfg.cpus_per_worker, scheduling_strategy=strategy
            ).remote(cfg, noise_ref, i)
            for i in range(cfg.num_workers)
        ]
        self.failures_total = 0
        self.locations = ray.get([w.where.remote() for w in self.workers])
        # tasks per worker for the next ask (tasks_per_worker: from the last rollout's busy
        # time and this process's CPU time per task); None until one is measured
        self.per_worker: int | None = None

    def rollout(self, ask: AskProtocol, measure: bool = True) -> tuple[Any, PoolStats]:
        """Run every task of an iteration's ask (ES: θ_t ± σε_k for every pair and θ_t itself;
        policy gradients: every stream's chunk and the eval episodes; a pipelined master's
        scoring); blocks until done and returns the ask's assembled results. ``measure``:
        size the next ask's tasks from this one's costs (not from a scoring's)."""
        start = time.perf_counter()
        stats = PoolStats(busy_s=[0.0] * len(self.workers))
        # the policy and the seeds go to the object store once per iteration; a task carries
        # the reference in a list, which Ray passes unresolved, and a worker fetches the ask
        # on its first task of the iteration only (RolloutWorker.run)
        ask_ref = [ray.put(ask)]
        tasks = ask.tasks(len(self.workers), self.per_worker)
        cpu_start = time.process_time()
        queue: deque[Task] = deque(tasks)
        attempts = {t.id: 0 for t in tasks}
        pending: dict[ray.ObjectRef, tuple[int, Task]] = {}
        done: dict[int, TaskResult] = {}

        def submit(w: int) -> None:
            task = queue.popleft()
            pending[self.workers[w].run.remote(ask_ref, task)] = (w, task)

        for _ in range(INFLIGHT):
            for w in range(len(self.workers)):
                if queue:
                    submit(w)
        stats.tasks = len(tasks)
        while pending:
            # every result that is in, in one call: one ray.wait costs O(len(pending)), so
            # one per result would make the dispatch grow like tasks × workers; a second,
            # blocking call only when nothing was in yet
            refs = list(pending)
            ready, _ = ray.wait(refs, num_returns=len(refs), timeout=0)
            if not ready:
                ready, _ = ray.wait(refs, num_returns=1)
            try:  # one ray.get for the batch; a failed task's is taken alone below
                values = dict(zip(ready, ray.get(ready), strict=True))
            except FAILURES:
                values = {}
            for ref in ready:
                self._take(ref, values, pending, attempts, queue, done, stats, submit)
        stats.dispatch_cpu_s = time.process_time() - cpu_start
        busy = sum(stats.busy_s) / len(self.workers)
        if measure:
            self.per_worker = tasks_per_worker(
                busy, len(self.workers), stats.dispatch_cpu_s, len(tasks)
            )
        if stats.failures:
            self.failures_total += stats.failures
            self.locations = ray.get([w.where.remote() for w in self.workers])
        results = ask.assemble(done)
        stats.wall_s = time.perf_counter() - start
        return results, stats

    def _take(self, ref, values, pending, attempts, queue, done, stats: PoolStats, submit) -> None:
        """One finished task: keep its result and give its worker the next task, or put it
        back in the queue when its worker died."""
        w, task = pending.pop(ref)
        try:
            result: TaskResult = values[ref] if ref in values else ray.get(ref)
        except FAILURES as err:
            attempts[task.id] += 1
            stats.failures += 1
            log.warning(
                "worker %d failed on task %d (%s); re-dispatching", w, task.id, type(err).__name__
            )
            if attempts[task.id] >= MAX_ATTEMPTS:
                raise RuntimeError(f"task {task.id} failed {MAX_ATTEMPTS} times") from err
            queue.appendleft(task)
            submit(w)  # the restarted actor takes it (calls wait for the restart)
            return
        done[task.id] = result
        stats.busy_s[w] += result.work.busy_s
        stats.bytes_returned += array_bytes(result.output)
        n = result.work.episodes
        stats.episodes += n
        node = self.locations[w]["node_id"]
        stats.episodes_per_node[node] = stats.episodes_per_node.get(node, 0) + n
        if queue:
            submit(w)
