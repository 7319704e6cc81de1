"""The master actor: θ, optimizer, observation statistics, test functions, reference set.

It owns a :class:`bges.strategy.BGES` (the algorithm, plain NumPy) and a
:class:`workers.pool.WorkerPool`; one :meth:`Master.run_iteration` call is one iteration
of Alg. 7 and returns an :class:`IterationOutput`. The driver only logs, checkpoints and
shows progress.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import ray

from bges.config import Config
from bges.noise import NoiseTable, make_noise, noise_seed
from bges.policies import RunningStat
from bges.records import IterationResult
from bges.rollout import build_policy, initial_theta
from bges.strategy import BGES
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
    rollouts: int
    busy_s: list[float] = field(default_factory=list)  # per worker
    rollouts_per_node: dict[str, int] = field(default_factory=dict)
    # the policy whose eval return ``result`` reports: θ_t and the observation statistics
    # it was normalised with (what a "best" checkpoint keeps)
    policy: dict = field(default_factory=dict)
    embeddings: dict | None = None  # Φ(τ)'s for embeddings.parquet, if saved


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
        policy = build_policy(cfg)
        noise = make_noise(cfg.noise_size, noise_seed(cfg.seed))
        table = NoiseTable(noise, policy.num_params)
        if init is not None:
            theta0 = np.asarray(init["theta"], dtype=np.float64)
            if theta0.shape != (policy.num_params,):
                raise ValueError(f"init θ has shape {theta0.shape}, not ({policy.num_params},)")
        else:
            theta0 = initial_theta(policy, cfg.seed)
        self.strategy = BGES(cfg, policy.num_params, policy.obs_dim, table, theta0, expert)
        if init is not None:
            self.strategy.obs_stat = RunningStat.from_array(np.asarray(init["obs_stat"]))
        if state is not None:
            self.strategy.load_state_dict(state)
        self.noise_ref = ray.put(noise)  # one copy per node, read zero-copy by the workers
        self.pool = WorkerPool(cfg, self.noise_ref)

    def run_iteration(self) -> IterationOutput:
        """One iteration of Alg. 7."""
        t0 = time.perf_counter()
        ask = self.strategy.ask()
        obs_stat = self.strategy.obs_stat.to_array()  # what ask's normalisation came from
        results, stats = self.pool.rollout(ask)
        t1 = time.perf_counter()
        result = self.strategy.tell(ask, results)
        t2 = time.perf_counter()
        embeddings = None
        if self.cfg.save_embeddings:
            embeddings = {
                "embeddings": results.embeddings,
                "rewards": results.rewards,
                "eval_embeddings": results.eval_embeddings,
                "eval_rewards": results.eval_rewards,
            }
        return IterationOutput(
            result=result,
            iteration_s=t2 - t0,
            rollout_s=stats.wall_s,
            update_s=t2 - t1,
            worker_failures=stats.failures,
            bytes_returned=stats.bytes_returned,
            rollouts=stats.rollouts,
            busy_s=stats.busy_s,
            rollouts_per_node=stats.rollouts_per_node,
            policy={"theta": ask.theta, "obs_stat": obs_stat},
            embeddings=embeddings,
        )

    def state_dict(self) -> dict:
        return self.strategy.state_dict()

    def theta(self) -> np.ndarray:
        return self.strategy.theta.copy()

    def obs_normalization(self) -> tuple[np.ndarray, np.ndarray]:
        return self.strategy.normalization()

    def worker_locations(self) -> list[dict]:
        return self.pool.locations

    def failures_total(self) -> int:
        return self.pool.failures_total

    def pid(self) -> int:
        import os

        return os.getpid()
