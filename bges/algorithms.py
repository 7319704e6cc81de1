"""One registry of algorithms: ``cfg.algo`` → the ask/tell object the master runs.

Every algorithm has ``ask()``, ``tell(ask, results) -> IterationResult``, ``state_dict()`` /
``load_state_dict()``, ``normalization()`` and an ``obs_stat``; its asks follow the task
protocol of :mod:`bges.common.tasks`. ES (``bges``, ``es``) also needs the shared noise
table, which :func:`make_algorithm` returns for the service to put in the object store, and
:func:`worker_kit` gives a rollout worker what it runs tasks with. The policy-gradient
learners import JAX only here, on the master.
"""

from __future__ import annotations

import numpy as np

from bges.behavior.embeddings import get_embedding
from bges.common.config import Config
from bges.common.running_stat import RunningStat
from bges.common.tasks import WorkerKit
from bges.config import PG_ALGOS
from bges.envs.make import env_spaces, run_env
from bges.es.noise import NoiseTable, make_noise, noise_seed
from bges.es.rollout import build_policy, initial_theta
from bges.es.strategy import BGES

__all__ = ["ES_ALGOS", "PG_ALGOS", "make_algorithm", "worker_kit"]

ES_ALGOS = ("bges", "es")


def make_algorithm(
    cfg: Config, expert: np.ndarray | None = None, init: dict | None = None
) -> tuple[object, np.ndarray | None]:
    """(algorithm, noise block or None) of a run config.

    ``init`` (θ and packed observation statistics of another run) warm-starts ES runs.
    """
    if cfg.algo in PG_ALGOS:
        from bges.pg.jax_runtime import setup_jax

        setup_jax(cfg)  # CPU threads and the compilation cache, before the first compile
        obs_dim, act_dim, _, _ = env_spaces(cfg.env, cfg.env_kwargs)
        return _pg_learner(cfg.algo)(cfg, obs_dim, act_dim), None
    policy = build_policy(cfg)
    noise = make_noise(cfg.noise_size, noise_seed(cfg.seed))
    table = NoiseTable(noise, policy.num_params)
    if init is not None:
        theta0 = np.asarray(init["theta"], dtype=np.float64)
        if theta0.shape != (policy.num_params,):
            raise ValueError(f"init θ has shape {theta0.shape}, not ({policy.num_params},)")
    else:
        theta0 = initial_theta(policy, cfg.seed)
    strategy = BGES(cfg, policy.num_params, policy.obs_dim, table, theta0, expert)
    if init is not None:
        strategy.obs_stat = RunningStat.from_array(np.asarray(init["obs_stat"]))
    return strategy, noise


def _pg_learner(algo: str) -> type:
    """The JAX learner class of a policy-gradient ``algo`` (imports JAX)."""
    if algo == "ppo":
        from bges.pg.ppo import PPO

        return PPO
    if algo == "bgpg":
        from bges.pg.bgpg import BGPG

        return BGPG
    if algo == "repulsion":
        from bges.pg.repulsion import PairLearner

        return PairLearner
    from bges.pg.trpo import TRPO

    return TRPO


def worker_kit(cfg: Config, noise: np.ndarray | None = None) -> WorkerKit:
    """What a rollout worker of a run holds: the run's env and horizon, and with the ES noise
    block ``noise`` the deterministic policy, the noise table and the embedding map."""
    kit = WorkerKit(run_env(cfg), cfg.horizon)
    if noise is not None:
        kit.policy = build_policy(cfg)
        kit.noise = NoiseTable(noise, kit.policy.num_params)
        kit.embedding = get_embedding(cfg.embedding)
    return kit
