"""The master actor: θ, optimizer, observation statistics, test functions, reference set.

It owns the run's algorithm (:func:`bges.algorithms.make_algorithm`: BGES / ES in NumPy, or a
JAX policy-gradient learner) and a :class:`workers.pool.WorkerPool`; one
:meth:`Master.run_iteration` call is one iteration and returns an
:class:`IterationOutput`. The driver only logs, checkpoints and shows progress.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field

import numpy as np
import ray

from bges.algorithms import make_algorithm
from bges.behavior.wasserstein import SCORE_BLOCK, ScoreJob, score_blocks
from bges.common.config import Config
from bges.common.records import IterationResult
from bges.common.tasks import iterate
from bges.es.scoring import ScoreAsk
from workers.fitter import FitHandle
from workers.pool import WorkerPool


@dataclass
class IterationOutput:
    """What :meth:`Master.run_iteration` returns for one iteration."""

    result: IterationResult  # the algorithm's record (tell)
    iteration_s: float  # rollouts + update, measured on the master
    rollout_s: float
    update_s: float
    worker_failures: int
    bytes_returned: int
    episodes: int  # episodes the workers finished (training and eval)
    tasks: int = 0  # tasks the iteration's asks split into
    dispatch_cpu_s: float = 0.0  # the master's CPU seconds while its tasks ran
    busy_s: list[float] = field(default_factory=list)  # per worker
    episodes_per_node: dict[str, int] = field(default_factory=dict)
    # the policy whose eval return ``result`` reports: θ_t and the observation statistics
    # it was normalised with (what a "best" checkpoint keeps)
    policy: dict = field(default_factory=dict)
    embeddings: dict | None = None  # Φ(τ)'s for embeddings.parquet, if saved
    # dual_pipeline: the last fit's time on the fitter, and how long the master waited for it
    fit_s: float = 0.0
    fit_wait_s: float = 0.0


@ray.remote(num_cpus=0, max_restarts=0)
class Master:
    def __init__(
        self,
        cfg: Config,
        state: dict | None = None,
        expert: np.ndarray | None = None,
        init: dict | None = None,
    ):
        self.cfg = cfg
        self.algorithm, noise = make_algorithm(cfg, expert, init)
        if state is not None:
            self.algorithm.load_state_dict(state)
        # ES: one copy of the noise table per node, read zero-copy by the workers
        self.noise_ref = None if noise is None else ray.put(noise)
        self.pool = WorkerPool(cfg, self.noise_ref)
        # dual_pipeline: λ_t is fitted on a fitter actor while iteration t + 1's rollouts run
        self.fits = FitHandle() if getattr(self.algorithm, "pipeline", False) else None
        self.remote_scorings = 0  # pipelined iterations whose scores the workers computed
        if self.fits is not None:  # the pipelined scores: on the workers, block by block
            self.algorithm.score = self._score
        self._submit_fit()  # a resumed state may hold a fit in progress

    def _score(self, job: ScoreJob, x: np.ndarray) -> np.ndarray:
        """Scores of x (n, d) by ``job``: on the workers from two blocks on, else here (the
        same blocks either way, so the same scores)."""
        if x.shape[0] < 2 * SCORE_BLOCK:
            return score_blocks(job, x)
        self.remote_scorings += 1
        return self.pool.rollout(ScoreAsk(job, x), measure=False)[0]

    def _submit_fit(self) -> None:
        job = getattr(self.algorithm, "pending_fit", None)
        if self.fits is not None and job is not None:
            self.fits.submit(job)

    def run_iteration(self) -> IterationOutput:
        """One iteration of the run's algorithm (Alg. 7 for BGES): ask, roll out on the
        pool, tell — again while tell asks for more rollouts (:func:`bges.common.tasks.iterate`)."""
        t0 = time.perf_counter()
        stats, obs_stats = [], []

        def collect(ask):
            obs_stats.append(self.algorithm.obs_stat.to_array())  # ask's normalisation
            results, round_stats = self.pool.rollout(ask)
            stats.append(round_stats)
            if self.fits is not None and self.fits.ref is not None:  # λ_{t−1}, before tell
                self.algorithm.finish_fit(self.fits.outcome())
            return results

        fit_s = fit_wait_s = 0.0
        result, rounds = iterate(self.algorithm, collect)
        if self.fits is not None:
            fit_s, fit_wait_s = self.fits.fit_s, self.fits.wait_s
            self.fits.fit_s = self.fits.wait_s = 0.0
        self._submit_fit()
        merged = functools.reduce(lambda a, b: a.merged(b), stats)
        update_s = sum(r.tell_s for r in rounds)
        ask, results, obs_stat, stats = rounds[0].ask, rounds[0].results, obs_stats[0], merged
        t2 = time.perf_counter()
        save = getattr(self.cfg, "save_embeddings", False)  # an ES key
        embeddings = results.embeddings_to_save() if save else None
        return IterationOutput(
            result=result,
            iteration_s=t2 - t0,
            rollout_s=stats.wall_s,
            update_s=update_s,
            worker_failures=stats.failures,
            bytes_returned=stats.bytes_returned,
            episodes=stats.episodes,
            tasks=stats.tasks,
            dispatch_cpu_s=stats.dispatch_cpu_s,
            busy_s=stats.busy_s,
            episodes_per_node=stats.episodes_per_node,
            policy={**ask.policy_snapshot(), "obs_stat": obs_stat},
            embeddings=embeddings,
            fit_s=fit_s,
            fit_wait_s=fit_wait_s,
        )

    def state_dict(self) -> dict:
        return self.algorithm.state_dict()

    def theta(self) -> np.ndarray:
        return self.algorithm.theta.copy()

    def obs_normalization(self) -> tuple[np.ndarray, np.ndarray]:
        return self.algorithm.normalization()

    def worker_locations(self) -> list[dict]:
        return self.pool.locations

    def failures_total(self) -> int:
        return self.pool.failures_total

    def fitter_pid(self) -> int | None:
        """The fitter actor's process (``dual_pipeline``), else None."""
        return None if self.fits is None else ray.get(self.fits.actor.pid.remote())

    def scorings_on_workers(self) -> int:
        return self.remote_scorings

    def fit_failures(self) -> int:
        return 0 if self.fits is None else self.fits.failures

    def pid(self) -> int:
        import os

        return os.getpid()
