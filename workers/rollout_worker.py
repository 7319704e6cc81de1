"""The rollout worker actor: a gymnasium env, and for ES a zero-copy view of the noise table.

Per task it receives the iteration's ask — a reference into the object store, where the
pool put it once, fetched on the worker's first task of the iteration — and one of the
ask's tasks (:mod:`bges.common.tasks`), runs it with
the env, policy and noise it holds, and returns a :class:`~bges.common.tasks.TaskResult`:
the task's typed output — only arrays, never noise vectors — and what it cost (busy time,
episodes). It does not know the algorithm family. No JAX here.
"""

from __future__ import annotations

import os

import numpy as np
import ray

from bges.algorithms import worker_kit
from bges.common.config import Config
from bges.common.tasks import AskProtocol, Task, TaskResult, run_task


@ray.remote(max_restarts=-1, max_task_retries=0)
class RolloutWorker:
    """One env (and for ES one policy object); restarted by Ray if its process dies."""

    def __init__(self, cfg: Config, noise: np.ndarray | None, worker_index: int):
        # ``noise`` arrives as a read-only array backed by this node's object store.
        self.index = worker_index
        self.kit = worker_kit(cfg, noise)
        self._ask_ref: ray.ObjectRef | None = None  # the ask of the current iteration
        self._ask: AskProtocol | None = None

    def where(self) -> dict:
        """Node id and pid of this worker process (for placement checks and fault tests).

        ``noise_shared`` is True when the noise table is the object store's read-only
        buffer (zero-copy, one copy per node) rather than a private copy.
        """
        noise = self.kit.noise
        return {
            "node_id": ray.get_runtime_context().get_node_id(),
            "pid": os.getpid(),
            "noise_shared": noise is not None and not noise.noise.flags.writeable,
        }

    def run(self, ask: AskProtocol | list[ray.ObjectRef], task: Task) -> TaskResult:
        """Run one task of ``ask`` (:func:`bges.common.tasks.run_task`): the ask itself, or
        ``[ref]`` to it in the object store, fetched once for all the tasks that share it."""
        if isinstance(ask, list):
            if ask[0] != self._ask_ref:
                self._ask_ref, self._ask = ask[0], ray.get(ask[0])
            ask = self._ask
        return run_task(ask, task, self.kit)
