"""``bges-bench service``: parallel efficiency, master overhead and bytes per rollout.

- ``parallel_efficiency``: env steps/s of whole BGES iterations with W workers divided by
  W × the steps/s of a bare single-process loop of the same policy and env (plain
  ``env.step(policy.act(obs))``, no recording), both measured in this run.
- ``raw_efficiency``: the same steps/s against W × MuJoCo's own rate, the loop
  ``data.ctrl[:] = policy.act(obs); mujoco.mj_step(model, data, frame_skip)`` with the env's
  observation and nothing else (no reward, no termination, no gymnasium): the limit a
  rollout of a gymnasium MuJoCo env can approach (``None`` for other envs).
- ``master_overhead_frac``: share of iteration wall time in which the workers were not
  rolling out: 1 − (mean worker busy time) / (iteration wall time). It includes the
  master's test-function update and gradient step, dispatch latency and the tail of the
  last tasks; ``update_frac`` and ``dispatch_frac`` split it.
- ``bytes_per_rollout``: pickled bytes of the tasks' outputs per episode (an ES rollout),
  next to the embedding's own bytes.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import ray

from bges.config import Config
from bges.envs.make import run_env
from bges.es.rollout import build_policy
from bges.pg.settings import SAMPLED_REGIONS, TRUST_REGIONS
from workers.connect import connect
from workers.master import Master


def bare_steps_per_s(cfg: Config, seconds: float = 2.0) -> float:
    """Steps/s of a plain gymnasium loop with the run's policy (random small θ)."""
    env = run_env(cfg)
    policy = build_policy(cfg)
    policy.set_params(0.1 * np.random.default_rng(0).standard_normal(policy.num_params))
    mean, std = np.zeros(policy.obs_dim), np.ones(policy.obs_dim)
    steps, episode = 0, 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        obs, _ = env.reset(seed=episode)
        for _ in range(cfg.horizon):
            obs, _, terminated, truncated, _ = env.step(policy.act((obs - mean) / std))
            steps += 1
            if terminated or truncated:
                break
        episode += 1
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def raw_mujoco_steps_per_s(cfg: Config, seconds: float = 2.0) -> float | None:
    """Steps/s of MuJoCo itself under the run's policy (random small θ): per step the env's
    observation, the policy, ``frame_skip`` ``mj_step``s; episodes of ``horizon`` steps from
    the env's reset. None when the env is not a gymnasium ``MujocoEnv``."""
    import mujoco
    from gymnasium.envs.mujoco import MujocoEnv

    env = run_env(cfg)
    inner = env.unwrapped
    if not isinstance(inner, MujocoEnv):
        env.close()
        return None
    policy = build_policy(cfg)
    policy.set_params(0.1 * np.random.default_rng(0).standard_normal(policy.num_params))
    model, data, skip = inner.model, inner.data, inner.frame_skip
    steps, episode = 0, 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        env.reset(seed=episode)
        for _ in range(cfg.horizon):
            data.ctrl[:] = policy.act(inner._get_obs())
            mujoco.mj_step(model, data, nstep=skip)
        steps += cfg.horizon
        episode += 1
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


# The setting the published figures were measured at (README, Performance): Swimmer-v5,
# 80 perturbations, horizon 1000, 2 workers, reward-to-go embedding, 100 dual steps.
# ``bges-bench --set`` overrides apply on top.
SERVICE_SETTINGS = (
    "embedding=reward_to_go",
    "dual_steps=100",
    "beta_schedule=constant",
    "save_embeddings=true",
    "num_workers=2",
)


def bench_service(cfg: Config, iterations: int = 4) -> dict:
    """Run ``iterations`` timed BGES iterations (after one warm-up) on ``cfg``'s env."""
    cfg = dataclasses.replace(
        cfg, iterations=iterations + 1, num_workers=cfg.worker_count(), save_embeddings=True
    )
    bare, raw = [bare_steps_per_s(cfg)], [raw_mujoco_steps_per_s(cfg)]
    started = connect(None, cfg)
    master = Master.remote(cfg)
    try:
        ray.get(master.run_iteration.remote())  # warm-up: imports, first WD fit
        outs, t0 = [], time.perf_counter()
        for _ in range(iterations):
            outs.append(ray.get(master.run_iteration.remote()))
        wall = time.perf_counter() - t0
    finally:
        ray.kill(master)
        if started:
            ray.shutdown()
    bare.append(bare_steps_per_s(cfg))
    raw.append(raw_mujoco_steps_per_s(cfg))
    raw_sps = None if raw[0] is None else float(np.mean(raw))
    steps = sum(o.result.timesteps for o in outs)
    it_s = np.array([o.iteration_s for o in outs])
    busy = np.array([np.mean(o.busy_s) for o in outs])
    update = np.array([o.update_s for o in outs])
    episodes = sum(o.episodes for o in outs)
    embed_bytes = int(outs[0].embeddings["embeddings"].shape[-1]) * 4
    bare_sps = float(np.mean(bare))
    sps = steps / wall
    return {
        "env": cfg.env,
        "num_workers": cfg.num_workers,
        "num_perturbations": cfg.num_perturbations,
        "horizon": cfg.horizon,
        "embedding": cfg.embedding,
        "iterations_timed": iterations,
        "bare_steps_per_s": bare_sps,
        "bare_steps_per_s_before_after": [float(b) for b in bare],
        "bges_steps_per_s": sps,
        "parallel_efficiency": sps / (cfg.num_workers * bare_sps),
        "raw_steps_per_s": raw_sps,
        "raw_steps_per_s_before_after": raw if raw_sps is not None else None,
        "raw_efficiency": None if raw_sps is None else sps / (cfg.num_workers * raw_sps),
        "raw_efficiency_target": 0.85,
        "iteration_s_mean": float(it_s.mean()),
        "master_overhead_frac": float(np.mean(1.0 - busy / it_s)),
        "update_frac": float(np.mean(update / it_s)),
        "dispatch_frac": float(np.mean(1.0 - busy / it_s - update / it_s)),
        "bytes_per_rollout": sum(o.bytes_returned for o in outs) / episodes,
        "embedding_bytes": embed_bytes,
        "bytes_target": 2 * embed_bytes + 256,
    }


def bare_pg_steps_per_s(cfg: Config, seconds: float = 2.0) -> float:
    """Steps/s of one process collecting with the run's stochastic Gaussian policy
    (:func:`bges.pg.streams.collect`, the workers' own loop) on one env."""
    from bges.envs.make import env_spaces
    from bges.pg.gaussian import init_params
    from bges.pg.streams import collect

    obs_dim, act_dim, _, _ = env_spaces(cfg.env, cfg.env_kwargs)
    params = init_params(np.random.default_rng(0), obs_dim, act_dim, cfg.hidden_sizes)
    env, rng = run_env(cfg), np.random.default_rng(0)
    mean, std = np.zeros(obs_dim), np.ones(obs_dim)
    steps, state = 0, None
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        state = collect(env, params, mean, std, 256, cfg.horizon, 0, 0, state, rng).state
        steps += 256
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def bench_pg(cfg: Config, iterations: int = 4, trust_regions: tuple = TRUST_REGIONS) -> dict:
    """Timed TRPO iterations on Ray (after one warm-up, which compiles the JAX learner) for
    each trust region (every one by default): steps/s against 2 × the bare loop, the
    learner's share of the iteration and its update's time against KL-TRPO's."""
    workers = cfg.worker_count()
    bare = [bare_pg_steps_per_s(cfg)]
    started = connect(None, cfg)
    out: dict = {
        "env": cfg.env,
        "num_workers": workers,
        "steps_per_iteration": cfg.steps_per_iteration,
    }
    try:
        for trust_region in trust_regions:
            run_cfg = dataclasses.replace(
                cfg,
                trust_region=trust_region,
                num_workers=workers,
                iterations=iterations + 1,
                eval_every=10**6,  # no eval episodes: training steps only
            )
            master = Master.remote(run_cfg)
            try:
                ray.get(master.run_iteration.remote())
                t0 = time.perf_counter()
                outs = [ray.get(master.run_iteration.remote()) for _ in range(iterations)]
                wall = time.perf_counter() - t0
            finally:
                ray.kill(master)
            steps = sum(o.result.timesteps for o in outs)
            update = np.array([o.update_s for o in outs])
            rollout = np.array([o.rollout_s for o in outs])
            out[trust_region] = {
                "steps_per_s": steps / wall,
                "rollout_s_mean": float(rollout.mean()),
                "update_s_mean": float(update.mean()),
                "learner_frac": float(np.mean(update / np.array([o.iteration_s for o in outs]))),
                "wd_states": run_cfg.wd_states if trust_region in SAMPLED_REGIONS else None,
            }
    finally:
        if started:
            ray.shutdown()
    bare.append(bare_pg_steps_per_s(cfg))
    bare_sps = float(np.mean(bare))
    out["bare_steps_per_s"] = bare_sps
    for trust_region in trust_regions:
        if "kl" in out:
            out[trust_region]["update_over_kl"] = (
                out[trust_region]["update_s_mean"] / out["kl"]["update_s_mean"]
            )
        out[trust_region]["efficiency"] = out[trust_region]["steps_per_s"] / (workers * bare_sps)
        # rollouts alone against the bare loop: the service's own efficiency
        per_iteration = cfg.steps_per_iteration / out[trust_region]["rollout_s_mean"]
        out[trust_region]["rollout_efficiency"] = per_iteration / (workers * bare_sps)
    return out
