"""The service protocol: an iteration's ask splits into tasks, a worker runs a task and returns
a typed result, the ask assembles the results (docs/vocabulary.md names the words).

Every ask (:class:`bges.es.strategy.Ask`, :class:`bges.pg.streams.PGAsk`,
:class:`bges.pg.streams.PairAsk`) has

- ``tasks(num_workers, per_worker=None) -> list[Task]``: small task dataclasses that cover
  the iteration's work exactly once, about ``per_worker`` per worker (None, or more than the
  family's default: the default; :func:`tasks_per_worker` chooses fewer when the dispatch
  would cost more than the imbalance it saves). A task's ``id`` is the index of its first pair
  or stream (member k's streams counted from k·num_streams); the eval task of member k has id
  ``−1 − k``;
- ``assemble(done: Mapping[int, TaskResult]) -> results``: the iteration's results, put
  together by task id, so they do not depend on which worker ran what or when;
- ``policy_snapshot() -> dict``: what a checkpoint of the policy it rolled out keeps.

A task has ``id`` and ``run(ask, kit) -> output``, where ``kit`` is the
:class:`WorkerKit` of the process that runs it and ``output`` says how many ``episodes`` it
finished. :func:`run_task` is what a worker runs (on Ray, or in this process:
:func:`run_in_process`); nothing here imports Ray.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

__all__ = [
    "EVAL", "NEEDS_ROLLOUTS", "AskProtocol", "NeedsRollouts", "Round", "Task", "TaskResult", "Work",
    "WorkerKit", "iterate", "run_in_process", "run_task", "tasks_per_worker",
]  # fmt: skip

EVAL = -1  # the id of the (first member's) eval task

T = TypeVar("T")


class Output(Protocol):
    @property
    def episodes(self) -> int:
        """Episodes (reset to end) the task finished."""
        ...


@dataclass
class WorkerKit:
    """What a worker process holds to run tasks: an env and the episode length limit, and for
    ES the deterministic policy object, the noise table and the embedding map Φ."""

    env: Any
    horizon: int
    policy: Any = None
    noise: Any = None
    embedding: Any = None


class Task(Protocol):
    id: int

    def run(self, ask: Any, kit: WorkerKit) -> Output: ...


class AskProtocol(Protocol):
    """What every ask is to the pool and the workers (the ES ``Ask``, ``PGAsk``, ``PairAsk``,
    ``ScoreAsk``): tasks out, results assembled; the name ``Ask`` is the ES one."""

    def tasks(self, num_workers: int, per_worker: int | None = None) -> list[Task]: ...

    def assemble(self, done: Mapping[int, TaskResult]) -> Any: ...

    def policy_snapshot(self) -> dict: ...


@dataclass(frozen=True)
class Work:
    """What running a task cost: seconds busy on the worker, episodes finished."""

    busy_s: float
    episodes: int


@dataclass(frozen=True)
class TaskResult(Generic[T]):
    """A task's output, whatever the family, with its cost."""

    task_id: int
    work: Work
    output: T


def tasks_per_worker(busy_s: float, num_workers: int, dispatch_s: float, tasks: int) -> int:
    """Tasks per worker for the next iteration, from what this one cost.

    With k tasks per worker an iteration pays the dispatcher's serial cost ``W·k·c`` (c: its
    seconds per task) and waits, at the end, about half a task for the slowest worker,
    ``T/(2k)`` (T: a worker's busy seconds). Their sum is least at ``k* = √(T / (2·W·c))``,
    returned rounded down, at least 1 (the ask caps it at its own default).

    Args:
        busy_s: a worker's busy seconds this iteration (their mean), T.
        num_workers: W.
        dispatch_s: the dispatcher's own seconds over the iteration's tasks (its CPU time).
        tasks: how many tasks the iteration had.
    """
    if busy_s <= 0 or dispatch_s <= 0 or tasks <= 0:
        return 1 << 30  # nothing measured: no cap (the ask's default)
    cost = dispatch_s / tasks
    return max(1, int(math.sqrt(busy_s / (2.0 * num_workers * cost))))


def run_task(ask: AskProtocol, task: Task, kit: WorkerKit) -> TaskResult:
    """Run ``task`` of ``ask`` with ``kit``, timed."""
    start = time.perf_counter()
    output = task.run(ask, kit)
    return TaskResult(task.id, Work(time.perf_counter() - start, output.episodes), output)


def run_in_process(ask: AskProtocol, kit: WorkerKit) -> Any:
    """A whole iteration's tasks, one after another in this process, assembled (the no-Ray
    path of ask/tell; the same tasks and assembly as the service's)."""
    return ask.assemble({t.id: run_task(ask, t, kit) for t in ask.tasks(1)})


class NeedsRollouts:
    """What ``tell`` returns when its iteration needs more rollouts before the update ends
    (BGPG on-policy with ``bgpg_fresh``: fresh trajectories of the policy its update reached,
    Alg. 5); the algorithm's next ``ask`` is for them. One value, :data:`NEEDS_ROLLOUTS`."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "NEEDS_ROLLOUTS"


NEEDS_ROLLOUTS = NeedsRollouts()


@dataclass
class Round:
    """One ask/collect/tell of an iteration: the ask, what ``collect`` returned for it and
    the seconds ``tell`` took."""

    ask: Any
    results: Any
    tell_s: float


def iterate(algorithm: Any, collect: Callable[[Any], Any]) -> tuple[Any, list[Round]]:
    """One whole iteration of an ask/tell ``algorithm``: ``collect(ask)`` rolls each ask out
    (in this process, or on the service's workers) until ``tell`` returns the iteration's
    record instead of :data:`NEEDS_ROLLOUTS`. Most algorithms ask once per iteration.
    Returns (the record, every :class:`Round` in order)."""
    rounds: list[Round] = []
    while True:
        ask = algorithm.ask()
        results = collect(ask)
        start = time.perf_counter()
        result = algorithm.tell(ask, results)
        rounds.append(Round(ask, results, time.perf_counter() - start))
        if not isinstance(result, NeedsRollouts):
            return result, rounds
