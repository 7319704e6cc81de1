"""``bges-bench wd-trust``: seconds per policy step of the two WD trust-region estimators of
Fig. 9 (App. B.1), on one core, in one run.

Both run the WD trust region of :mod:`bges.pg.trpo` on the Hopper-v5 TRPO learner (tanh MLP
2 × 32, observations 11, actions 3) at S ∈ {1024, 4096, 16384} states (a synthetic batch of
S normalised observations; every state compared, ``wd_states = S``), with M = 16 actions
per state (the particles, and the concatenation-of-actions embedding), γ = 0.1:

- ``ao_T``: alternating optimisation with T ∈ {1, 5, 10} test-function steps (D = 100
  random features per state, B.1's exp form: ``wd_dual = "exp"``) per policy step — all
  states at once as batched matrix products;
- ``exact_T``: the log-partition dual on the samples (``wd_dual = "log_partition"``,
  debiased, whitened): T ∈ {1, 5, 10} warm-started Sinkhorn iterations per policy step,
  plus the ``sinkhorn_iters`` solves at θ_old and at the end of the call (in the time);
- ``w2``: the closed-form Gaussian W2² (``trust_region = "w2_gaussian"``), no estimator;
- ``particles``: the particle approximation (Sinkhorn with ``sinkhorn_iters`` = 50
  iterations on each state's 16 × 16 plan, batched over states, and the RKHS-smoothed
  transport gradient).

A "policy step" is one step of θ with everything it needs (T dual steps, or one Sinkhorn
solve); ``policy_steps`` of them are one call of the learner's update, timed after a
compiling warm-up call; the result is the median over ``repeats`` calls divided by
``policy_steps``. JAX is held to one thread by ``XLA_FLAGS`` set before it is imported (the
CLI runs this in a fresh process for that reason).
"""

from __future__ import annotations

import os
import time

import numpy as np

__all__ = ["ONE_CORE_XLA_FLAGS", "bench_wd_trust"]

ONE_CORE_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
STATES = (1024, 4096, 16384)


def _update_seconds(cfg, states: int, policy_steps: int, repeats: int) -> float:
    import jax.numpy as jnp

    from bges.algorithms import make_algorithm
    from bges.pg.learner import mlp, to_jax

    learner, _ = make_algorithm(cfg)
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((states, learner.obs_dim))
    old = to_jax(learner.policy)
    o = jnp.asarray(obs, jnp.float32)
    act = np.asarray(mlp(old, o)) + rng.standard_normal((states, learner.act_dim))
    a = jnp.asarray(act, jnp.float32)
    adv = rng.standard_normal(states)
    batch = {
        "obs": o,
        "act": a,
        "adv": jnp.asarray(adv, jnp.float32),
        "logp_old": learner._logp(old, o, a),
        "mean_old": mlp(old, o),
    }
    learner.update_policy(old, batch)  # compiles
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        params, _ = learner.update_policy(old, batch)
        params["w0"].block_until_ready()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) / policy_steps


def bench_wd_trust(
    states: tuple[int, ...] = STATES,
    policy_steps: int = 5,
    repeats: int = 3,
    ao_steps: tuple[int, ...] = (1, 5, 10),
) -> dict:
    """Seconds per policy step of AO (T = 1, 5, 10; exp form and exact), the Gaussian W2 and
    the particle approximation at each state count, and their ratios to AO's exp form."""
    from bges.config import build_config

    out: dict = {
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "policy_steps_per_call": policy_steps,
        "particles_per_state": 16,
    }
    base = [
        "wd_action_samples=16",
        f"policy_steps={policy_steps}",
        "gamma=0.1",
        "num_features=100",
        "beta=1",
        "beta_target=0",
        "max_wd=0",
    ]
    for s in states:
        common = [*base, f"wd_states={s}", f"steps_per_iteration={s}"]
        row = {}
        for t in ao_steps:
            exp = [*common, "trust_region=wd", f"ao_steps={t}", "wd_dual=exp", "wd_debias=false"]
            row[f"ao_{t}_s"] = _update_seconds(build_config("hopper-trpo", exp), s, policy_steps,
                                               repeats)  # fmt: skip
            exact = [*common, "trust_region=wd", f"ao_steps={t}", "wd_dual=log_partition"]
            row[f"exact_{t}_s"] = _update_seconds(build_config("hopper-trpo", exact), s,
                                                  policy_steps, repeats)  # fmt: skip
        cfg = build_config("hopper-trpo", [*common, "trust_region=w2_gaussian"])
        row["w2_s"] = _update_seconds(cfg, s, policy_steps, repeats)
        cfg = build_config("hopper-trpo", [*common, "trust_region=wd_particles"])
        row["particles_s"] = _update_seconds(cfg, s, policy_steps, repeats)
        for t in ao_steps:
            row[f"particles_over_ao_{t}"] = row["particles_s"] / row[f"ao_{t}_s"]
            row[f"exact_over_ao_{t}"] = row[f"exact_{t}_s"] / row[f"ao_{t}_s"]
        out[str(s)] = row
    return out
