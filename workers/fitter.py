"""The fitter actor of the pipelined master (``dual_pipeline``): Alg. 1 off the critical path.

The master scores iteration t with λ_{t−1}'s coefficients, updates θ and hands the fit of λ_t
(a :class:`~bges.behavior.wasserstein.FitJob`) to this actor, which runs it while iteration
t + 1's rollouts run; the master takes the outcome after t + 1's barrier. A job is pure
(:func:`~bges.behavior.wasserstein.run_fit`), so θ does not depend on when the fit ends, on
the fitter's thread count, or on which process ran it: when the fitter dies, the master runs
the same job itself.
"""

from __future__ import annotations

import logging
import time

import ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from bges.behavior.wasserstein import FitJob, FitOutcome, run_fit
from workers.pool import FAILURES

log = logging.getLogger("bges.fitter")


@ray.remote(num_cpus=0, max_restarts=-1)
class Fitter:
    """Runs fit jobs; 0 CPUs like the master, on the master's node (the head of a cluster,
    whose cores Ray does not lend to rollouts)."""

    def run(self, job: FitJob) -> tuple[FitOutcome, float]:
        start = time.perf_counter()
        outcome = run_fit(job)
        return outcome, time.perf_counter() - start

    def pid(self) -> int:
        import os

        return os.getpid()


class FitHandle:
    """The master's side: one job in flight at a time, its outcome and timings."""

    def __init__(self) -> None:
        node = ray.get_runtime_context().get_node_id()
        self.actor = Fitter.options(
            scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=True)
        ).remote()
        self.job: FitJob | None = None
        self.ref: ray.ObjectRef | None = None
        self.fit_s = 0.0  # the last job's time on the fitter
        self.wait_s = 0.0  # how long the master waited for it
        self.failures = 0

    def submit(self, job: FitJob) -> None:
        self.job, self.ref = job, self.actor.run.remote(job)

    def outcome(self) -> FitOutcome:
        """The outcome of the job in flight, waiting for it; run here if the fitter died."""
        start = time.perf_counter()
        try:
            outcome, self.fit_s = ray.get(self.ref)
        except FAILURES as err:
            self.failures += 1
            log.warning("the fitter failed (%s); running its fit on the master", type(err).__name__)
            t0 = time.perf_counter()
            outcome = run_fit(self.job)
            self.fit_s = time.perf_counter() - t0
        self.wait_s = time.perf_counter() - start
        self.job = self.ref = None
        return outcome
