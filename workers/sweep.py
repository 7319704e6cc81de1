"""A sweep on Ray: many runs at once, each its master and workers in one placement group.

:func:`run_sweep` takes the runs :func:`bges.app.sweep.plan_sweep` planned and runs them on a
local Ray (started here) or on the cluster at ``address`` (how ``ray job submit`` runs it).
Each run gets a placement group of one bundle per rollout worker (``cpus_per_worker`` CPUs
each, spread over the nodes like ``bges-train``'s workers) and a :class:`RunDriver` actor on
this process's node (so every run directory is written where the sweep runs, as
``bges-train`` writes its own), which runs :func:`workers.driver.train` with the master and
workers inside that group. A run's directory is therefore exactly a ``bges-train`` run's,
and so are its results: the rollouts do not depend on the worker count.

Runs start while their CPUs fit in the cluster's (at most ``max_concurrent`` at once), in the
planned order. What can happen to a run, and what the sweep does:

- a rollout worker dies: the run's pool re-dispatches its tasks (as in ``bges-train``);
- the run fails (its master died too often, its driver process died, an error): the run is
  reported failed in one line, its group released, and the other runs go on; the sweep
  exits 1 at the end; its latest checkpoint is kept, and the next sweep resumes it;
- SIGINT / SIGTERM: no new run starts, every running run ends its current iteration and
  checkpoints it (as a Ctrl-C of ``bges-train`` does), then the sweep ends with 128 + signal;
  a second signal stops everything at once (the latest checkpoints are kept).
"""

from __future__ import annotations

import dataclasses
import logging
import signal
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import ray
from ray.exceptions import RayActorError
from ray.util.placement_group import placement_group, remove_placement_group
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from workers.driver import (
    ConnectError,
    Interrupted,
    MasterFailed,
    Signals,
    check_fit,
    connect,
    main_thread,
    train_plan,
    write_json,
)

log = logging.getLogger("bges")

POLL_S = 0.2  # the sweep's loop wakes this often (a signal is seen within it)


class PlannedRun(Protocol):
    """A run of the sweep, checked (:class:`bges.app.sweep.PlannedRun`): ``action`` is
    ``"new"``, ``"resume"`` or ``"done"``; ``plan`` has ``cfg``, ``run_dir``, ``state``,
    ``start_iteration``, ``expert``, ``init`` (:class:`bges.app.training.RunPlan`)."""

    name: str
    values: dict[str, Any]
    run_dir: Path
    action: str
    plan: Any


@ray.remote(num_cpus=0, max_restarts=0, max_concurrency=2)
class RunDriver:
    """One run of a sweep: :func:`workers.driver.train` in this actor (a second thread takes
    :meth:`stop`)."""

    def __init__(self) -> None:
        self.signals = Signals()

    def run(self, planned: PlannedRun, group) -> dict:
        try:
            summary = train_plan(
                planned.plan, progress=False, placement_group=group, signals=self.signals
            )
        except Interrupted as err:
            return {"status": "interrupted", "iteration": err.iteration, "message": str(err)}
        except (ConnectError, MasterFailed) as err:
            return {"status": "failed", "message": str(err)}
        except Exception as err:  # noqa: BLE001 - one line per failed run; the others go on
            text = str(err).strip().splitlines()
            return {
                "status": "failed",
                "message": f"{type(err).__name__}: {text[0] if text else ''}",
            }
        return {"status": "finished", "summary": summary}

    def stop(self) -> None:
        self.signals.request(signal.SIGINT)


@dataclass
class _Active:
    planned: PlannedRun
    workers: int
    group: Any
    ready: ray.ObjectRef
    driver: Any = None
    result: ray.ObjectRef | None = None
    stopping: bool = False
    started_s: float = field(default_factory=time.monotonic)


@dataclass
class SweepOutcome:
    """What became of each run: ``finished`` / ``skipped`` / ``failed`` / ``interrupted`` /
    ``not started`` by name, and the signal that stopped the sweep (None if none)."""

    status: dict[str, str] = field(default_factory=dict)
    messages: dict[str, str] = field(default_factory=dict)
    signum: int | None = None

    def count(self, status: str) -> int:
        return sum(s == status for s in self.status.values())

    @property
    def exit_code(self) -> int:
        if self.signum is not None:
            return 128 + self.signum
        return 1 if self.count("failed") else 0


def run_workers(planned: PlannedRun, cpus: float, runs: int) -> int:
    """Rollout workers of one run: its ``num_workers``; ``"auto"`` shares the cluster's
    ``cpus`` among the sweep's ``runs`` (at least one worker each). The results do not
    depend on it."""
    cfg = planned.plan.cfg
    if cfg.num_workers != "auto":
        return int(cfg.num_workers)
    return max(1, min(int(cpus // cfg.cpus_per_worker), int(cpus // (cfg.cpus_per_worker * runs))))


class _SweepSignals:
    """SIGINT / SIGTERM: the first sets ``received``, the second raises KeyboardInterrupt."""

    def __init__(self) -> None:
        self.received: int | None = None

    def __call__(self, signum, frame) -> None:
        if self.received is not None:
            raise KeyboardInterrupt
        self.received = signum


def run_sweep(
    planned: list[PlannedRun],
    out: Path,
    *,
    address: str | None = None,
    max_concurrent: int | None = None,
    say: Callable[[str], None] = print,
) -> SweepOutcome:
    """Run every planned run that is not done; returns what became of each.

    ``say`` gets one line per event (a run started, finished, failed). ``OUT/sweep.json``
    keeps each run's latest status. Raises ConnectError (one line, nothing written) when
    the cluster cannot be joined or one run's workers cannot fit in it.
    """
    outcome = SweepOutcome()
    todo = [p for p in planned if p.action != "done"]
    for p in planned:
        if p.action == "done":
            outcome.status[p.name] = "skipped"
    if not todo:
        return outcome
    widest = max(todo, key=lambda p: p.plan.cfg.worker_count(1) * p.plan.cfg.cpus_per_worker)
    handler = _SweepSignals()
    started = False
    active: dict[str, _Active] = {}
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    main = sys.platform != "win32" and main_thread()
    try:
        started = connect(address, widest.plan.cfg)
        if main:
            for s in old:
                signal.signal(s, handler)
        cpus = ray.cluster_resources().get("CPU", 0.0)
        workers = {p.name: run_workers(p, cpus, len(todo)) for p in todo}
        for p in todo:
            check_fit(dataclasses.replace(p.plan.cfg, num_workers=workers[p.name]), cpus)
        here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
        queue = deque(todo)
        free = cpus
        limit = max_concurrent or len(todo)
        out.mkdir(parents=True, exist_ok=True)
        total = len(planned)
        record = _Recorder(out, planned, outcome)
        while queue or active:
            while queue and handler.received is None and len(active) < limit:
                p = queue[0]
                need = workers[p.name] * p.plan.cfg.cpus_per_worker
                if need > free + 1e-9:
                    break
                queue.popleft()
                free -= need
                group = placement_group(
                    [{"CPU": p.plan.cfg.cpus_per_worker}] * workers[p.name], strategy="SPREAD"
                )
                active[p.name] = _Active(p, workers[p.name], group, group.ready())
            if handler.received is not None:
                for a in list(active.values()):
                    if a.driver is None:  # not placed yet: nothing of it runs
                        remove_placement_group(a.group)
                        free += a.workers * a.planned.plan.cfg.cpus_per_worker
                        del active[a.planned.name]
                    elif not a.stopping:
                        a.driver.stop.remote()
                        a.stopping = True
                if not active:
                    break
            refs = {a.ready: a for a in active.values() if a.driver is None}
            refs.update({a.result: a for a in active.values() if a.result is not None})
            if not refs:
                continue
            ready, _ = ray.wait(list(refs), num_returns=1, timeout=POLL_S)
            for ref in ready:
                a = refs[ref]
                name = a.planned.name
                if a.driver is None:
                    a.driver = RunDriver.options(scheduling_strategy=here).remote()
                    a.result = a.driver.run.remote(a.planned, a.group)
                    record(name, "running")
                    verb = "resuming" if a.planned.action == "resume" else "starting"
                    say(
                        f"[{_done(outcome)}/{total}] {verb} {name} on {a.workers} "
                        f"worker{'' if a.workers == 1 else 's'}"
                    )
                    continue
                try:
                    result = ray.get(ref)
                except RayActorError as err:
                    first = str(err).strip().splitlines()
                    result = {
                        "status": "failed",
                        "message": f"its driver died ({first[0] if first else type(err).__name__})",
                    }
                remove_placement_group(a.group)
                free += a.workers * a.planned.plan.cfg.cpus_per_worker
                del active[name]
                status = result["status"]
                record(name, status, result.get("message"))
                wall = time.monotonic() - a.started_s
                n = _done(outcome)
                if status == "finished":
                    s = result["summary"]
                    say(
                        f"[{n}/{total}] finished {name}: iteration {s['iteration']}, "
                        f"eval_return {_num(s.get('eval_return'))} ({wall:.0f} s)"
                    )
                elif status == "interrupted":
                    say(f"[{n}/{total}] {name}: {result['message']}")
                else:
                    say(f"[{n}/{total}] FAILED {name}: {result['message']}")
        for p in queue:
            outcome.status[p.name] = "not started"
        outcome.signum = handler.received
        return outcome
    except KeyboardInterrupt:  # a second signal: everything stops now
        for a in active.values():
            if a.driver is not None:
                ray.kill(a.driver)
        outcome.signum = handler.received or signal.SIGINT
        raise
    finally:
        if main:
            for s, h in old.items():
                signal.signal(s, h)
        if started:
            ray.shutdown()


def _done(outcome: SweepOutcome) -> int:
    return sum(
        s in ("finished", "failed", "interrupted", "skipped") for s in outcome.status.values()
    )


def _num(x) -> str:
    return "-" if x is None else f"{x:.1f}"


class _Recorder:
    """Keeps ``outcome`` and ``OUT/sweep.json`` (each run's name, config keys, status)."""

    def __init__(self, out: Path, planned: list[PlannedRun], outcome: SweepOutcome):
        self.path, self.outcome = out / "sweep.json", outcome
        self.runs = {
            p.name: {"run_dir": str(p.run_dir), "values": p.values, "status": "pending"}
            for p in planned
        }
        for name, status in outcome.status.items():
            self.runs[name]["status"] = "finished" if status == "skipped" else status
        write_json(self.path, {"runs": self.runs})

    def __call__(self, name: str, status: str, message: str | None = None) -> None:
        if status != "running":
            self.outcome.status[name] = status
        if message:
            self.outcome.messages[name] = message
        self.runs[name]["status"] = status
        if message:
            self.runs[name]["message"] = message
        else:
            self.runs[name].pop("message", None)
        write_json(self.path, {"runs": self.runs})
