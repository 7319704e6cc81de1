"""The master actor: θ, optimizer, observation statistics, test functions, reference set.

It owns a :class:`bges.strategy.BGES` (the algorithm, plain NumPy) and a
:class:`workers.pool.WorkerPool`; one :meth:`Master.run_iteration` call is one iteration
of Alg. 7. The driver only logs, checkpoints and shows progress.
"""

from __future__ import annotations

import time

import numpy as np
import ray

from bges.config import Config
from bges.noise import NoiseTable, make_noise
from bges.policies import RunningStat
from bges.rollout import build_policy
from bges.strategy import BGES
from workers.pool import WorkerPool


def noise_seed(cfg: Config) -> list[int]:
    """The noise table's seed: its own stream of the run seed."""
    return [cfg.seed, 0xB6E5]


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
        noise = make_noise(cfg.noise_size, noise_seed(cfg))
        table = NoiseTable(noise, policy.num_params)
        if init is not None:
            theta0 = np.asarray(init["theta"], dtype=np.float64)
            if theta0.shape != (policy.num_params,):
                raise ValueError(f"init θ has shape {theta0.shape}, not ({policy.num_params},)")
        else:
            theta0 = policy.initial_params(np.random.default_rng([cfg.seed, 0x7E7A]))
        self.strategy = BGES(cfg, policy.num_params, policy.obs_dim, table, theta0, expert)
        if init is not None:
            self.strategy.obs_stat = RunningStat.from_array(np.asarray(init["obs_stat"]))
        if state is not None:
            self.strategy.load_state_dict(state)
        self.noise_ref = ray.put(noise)  # one copy per node, read zero-copy by the workers
        self.pool = WorkerPool(cfg, self.noise_ref)

    def run_iteration(self) -> dict:
        """One iteration of Alg. 7; returns its metrics and the embeddings for logging."""
        t0 = time.perf_counter()
        ask = self.strategy.ask()
        results, stats = self.pool.evaluate(ask)
        t1 = time.perf_counter()
        info = self.strategy.tell(ask, results)
        t2 = time.perf_counter()
        return {
            "info": info,
            "iteration_s": t2 - t0,
            "rollout_s": stats.wall_s,
            "update_s": t2 - t1,
            "busy_s": stats.busy_s,
            "worker_failures": stats.failures,
            "bytes_returned": stats.bytes_returned,
            "rollouts": stats.rollouts,
            "rollouts_per_node": stats.rollouts_per_node,
            "timesteps_total": self.strategy.timesteps_total,
            "embeddings": {
                "embeddings": results.embeddings,
                "rewards": results.rewards,
                "eval_embeddings": results.eval_embeddings,
                "eval_rewards": results.eval_rewards,
            }
            if self.cfg.save_embeddings
            else None,
        }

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
