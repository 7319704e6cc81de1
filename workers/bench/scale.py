"""``bges-bench scale``: the service at scale, by simulation on a few cores.

The real driver-side master, pool and worker actors on a local Ray, over ``bges/Sleep-v0``
(:mod:`bges.envs.sleep`): its step sleeps, so a worker holds no core while it "rolls out",
and 64 worker actors (each reserving ``cores / W`` CPUs) fit on 2 cores. The simulated
episode costs ``episode_s = W · worker_ms`` ms of wall time, so that the workers together
ask the same small share of the cores at every W and the ideal iteration — the simulated
rollout time ÷ W — is the same for every W at one batch size.

Per setting it reports the iteration's wall time against two ideals: ``ideal_s``, the
nominal rollout time ÷ W (episodes × episode_s ÷ W, or steps × step_s ÷ W), and
``busy_ideal_s``, the workers' measured busy time ÷ W (which counts what a sleep overshoots
and the workers' own Python); ``efficiency`` = ideal_s / iteration_s. Beside them: the
master's update (``update_s``, its share ``update_frac``), the master's serial time after
the barrier (``serial_s``: the iteration less its rollouts — waiting for a pipelined fit,
tell, the next ask), the fitter's time per iteration (``fit_s``, ``dual_pipeline`` rows;
every ES setting is run synchronous and pipelined unless ``--set dual_pipeline`` picks one),
the dispatch (``dispatch_s`` = rollout wall − busy_ideal_s) and the master's CPU per
task over it (``master_cpu_per_task_ms``), the bytes the tasks returned, and the
resident memory of the driver and of the master actor.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time

import numpy as np
import ray

from bges.config import Config, build_config
from workers.connect import LOOPBACK_NODE_IP
from workers.master import Master

ES_WORKERS = (2, 8, 32, 64)
ES_PERTURBATIONS = (80, 1000, 10000)
PG_WORKERS = (2, 8, 32, 64)
PG_STEPS = (1024, 16384, 65536)
HORIZON_ES = 10  # steps of a simulated ES episode; `states` of 100-d observations: Φ ∈ ℝ¹⁰⁰⁰
OBS_DIM_ES = 100


def rss_mb(pid: int | None = None) -> float:
    """Resident set size of process ``pid`` (default: this one) in MB, from /proc."""
    with open(f"/proc/{pid or os.getpid()}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _sleep_kwargs(step_s: float) -> str:
    every = max(1, math.ceil(1e-3 / step_s))  # one sleep of ≥ 1 ms at a time
    return f"env_kwargs={{obs_dim = {OBS_DIM_ES}, step_s = {step_s!r}, sleep_every = {every}}}"


def scale_grid(
    workers: list[int] | None = None,
    perturbations: list[int] | None = None,
    steps: list[int] | None = None,
) -> dict:
    """:func:`bench_scale`'s grid arguments for a part of the grid: ``workers`` W for both
    families, ``perturbations`` for ES, ``steps`` for PG (None: the default values). Naming
    only ``perturbations`` runs no PG setting, only ``steps`` no ES setting."""
    es_only, pg_only = perturbations and not steps, steps and not perturbations
    return {
        "es_workers": () if pg_only else tuple(workers or ES_WORKERS),
        "es_perturbations": tuple(perturbations or ES_PERTURBATIONS),
        "pg_workers": () if es_only else tuple(workers or PG_WORKERS),
        "pg_steps": tuple(steps or PG_STEPS),
    }


def split_overrides(overrides: list[str]) -> tuple[list[str], list[str]]:
    """``--set KEY=VALUE`` items for the ES settings and for the PG ones: each goes to the
    families whose algorithm (``bges``, ``trpo``) reads its key.

    Raises:
        ConfigError: an item that is not KEY=VALUE, or a key neither family reads.
    """
    from bges.common.config import parse_set
    from bges.config import ConfigError, settings_of

    es_keys, pg_keys = settings_of("bges").accepts, settings_of("trpo").accepts
    es, pg = [], []
    for item in overrides:
        (key,) = parse_set([item])
        if key not in es_keys and key not in pg_keys:
            raise ConfigError(f"--set {key}: neither the ES (bges) nor the PG (trpo) runs read it")
        if key in es_keys:
            es.append(item)
        if key in pg_keys:
            pg.append(item)
    return es, pg


def es_config(
    workers: int, perturbations: int, worker_ms: float, cores: float, overrides=()
) -> Config:
    """The BGES run of one ES setting: WD-guided (the master's fit included), 1 000-d
    behavioural embeddings, D = 1 000 features, 100 dual steps (the paper's App. B.2),
    then ``overrides`` (``--set`` items)."""
    step_s = workers * worker_ms * 1e-3 / HORIZON_ES
    return build_config(
        None,
        [
            "env=bges/Sleep-v0",
            _sleep_kwargs(step_s),
            f"horizon={HORIZON_ES}",
            "policy=linear",
            "embedding=states",
            "num_features=1000",
            "dual_steps=100",
            f"num_workers={workers}",
            f"cpus_per_worker={cores / workers}",
            f"num_perturbations={perturbations}",
            "eval_episodes=1",
            *overrides,
        ],
    )


def pg_config(workers: int, steps: int, worker_us: float, cores: float, overrides=()) -> Config:
    """The KL-TRPO run of one PG setting, ``max(workers, 8)`` streams, then ``overrides``."""
    step_s = workers * worker_us * 1e-6
    streams = max(workers, 8)
    return build_config(
        None,
        [
            "algo=trpo",
            "env=bges/Sleep-v0",
            _sleep_kwargs(step_s),
            "horizon=1000",
            "trust_region=kl",
            f"steps_per_iteration={steps}",
            f"num_streams={streams}",
            f"num_workers={workers}",
            f"cpus_per_worker={cores / workers}",
            "eval_every=1000000",
            "eval_episodes=1",
            *overrides,
        ],
    )


def _time_master(cfg: Config, iterations: int, nominal_s: float) -> dict:
    """``iterations`` timed iterations of ``cfg`` on the live Ray, after two warm-up ones
    (the first fits synchronously even with ``dual_pipeline``; the second starts the pipe)."""
    # one iteration more than run: the last one of a PG run would add its eval episodes
    cfg = dataclasses.replace(cfg, iterations=iterations + 3)
    master = Master.remote(cfg)
    try:
        for _ in range(2):
            ray.get(master.run_iteration.remote())
        outs = [ray.get(master.run_iteration.remote()) for _ in range(iterations)]
        master_mb = rss_mb(ray.get(master.pid.remote()))
    finally:
        ray.kill(master)
    it_s = float(np.median([o.iteration_s for o in outs]))
    busy = float(np.median([np.sum(o.busy_s) for o in outs])) / cfg.num_workers
    rollout = float(np.median([o.rollout_s for o in outs]))
    update = float(np.median([o.update_s for o in outs]))
    ideal = nominal_s / cfg.num_workers
    es = cfg.algo in ("bges", "es")
    return {
        "num_workers": cfg.num_workers,
        **({"dual_pipeline": cfg.dual_pipeline} if es else {}),
        "iteration_s": it_s,
        "ideal_s": ideal,
        "efficiency": ideal / it_s,
        "busy_ideal_s": busy,
        "busy_efficiency": busy / it_s,
        "update_s": update,
        "update_frac": update / it_s,
        "dispatch_s": rollout - busy,
        "serial_s": float(np.median([o.iteration_s - o.rollout_s for o in outs])),
        **({"fit_s": float(np.median([o.fit_s for o in outs]))} if es else {}),
        "tasks": int(np.median([o.tasks for o in outs])),
        "master_cpu_per_task_ms": float(
            np.median([1e3 * o.dispatch_cpu_s / max(o.tasks, 1) for o in outs])
        ),
        "bytes_per_iteration": float(np.median([o.bytes_returned for o in outs])),
        "driver_rss_mb": rss_mb(),
        "master_rss_mb": master_mb,
    }


def bench_scale(
    es_workers=ES_WORKERS,
    es_perturbations=ES_PERTURBATIONS,
    pg_workers=PG_WORKERS,
    pg_steps=PG_STEPS,
    iterations: int = 2,
    worker_ms: float = 1.0,
    worker_us: float = 200.0,
    cores: float | None = None,
    overrides: list[str] | None = None,
) -> dict:
    """Every ES (workers × perturbations) and PG (workers × steps per iteration) setting,
    each W on a fresh local Ray of ``cores`` CPUs (default: this machine's); ``overrides``
    (``--set`` items) go to the settings whose algorithm reads the key."""
    es_sets, pg_sets = split_overrides(list(overrides or []))
    joined = ray.is_initialized()  # a live session (a test's): its CPUs, kept running
    if joined:
        cores = float(ray.cluster_resources().get("CPU", 1.0))
    cores = float(cores or len(os.sched_getaffinity(0)))
    out: dict = {"cores": cores, "worker_ms": worker_ms, "worker_us": worker_us}
    chosen = any(item.split("=", 1)[0].strip() == "dual_pipeline" for item in es_sets)
    pipelines = [[]] if chosen else [["dual_pipeline=false"], ["dual_pipeline=true"]]
    out.update(overrides=list(overrides or []), es=[], pg=[])
    for w in sorted(set(es_workers) | set(pg_workers)):
        if not joined:
            ray.init(
                num_cpus=cores,
                include_dashboard=False,
                _node_ip_address=LOOPBACK_NODE_IP,
                log_to_driver=False,
                configure_logging=False,
            )
        try:
            for p in es_perturbations if w in es_workers else ():
                for pipe in pipelines:
                    cfg = es_config(w, p, worker_ms, cores, [*pipe, *es_sets])
                    episodes = p + cfg.eval_episodes  # p perturbations: p/2 antithetic pairs
                    row = _time_master(cfg, iterations, episodes * w * worker_ms * 1e-3)
                    out["es"].append({"num_perturbations": p, **row})
            for s in pg_steps if w in pg_workers else ():
                cfg = pg_config(w, s, worker_us, cores, pg_sets)
                row = _time_master(cfg, iterations, s * w * worker_us * 1e-6)
                out["pg"].append({"steps_per_iteration": s, **row})
        finally:
            if not joined:
                ray.shutdown()
                time.sleep(1.0)
    return out
