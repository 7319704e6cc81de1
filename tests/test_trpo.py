"""The policy-gradient learner (bges.pg.trpo) and its rollout streams (bges.pg.streams), in one
process on real MuJoCo envs; the service side is tests/test_pg_service.py."""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import optax
import ot
import pytest

from bges.behavior.jax_dual import dual_per_state, fast_cos, wd_features
from bges.config import build_config
from bges.envs.make import make_env
from bges.pg.gaussian import init_params, mean_action
from bges.pg.learner import gae as _gae
from bges.pg.streams import StreamState, collect, collect_ask
from bges.pg.trpo import TRPO

TINY = ["steps_per_iteration=512", "num_streams=4", "eval_every=1", "iterations=5"]


def _learner(*sets: str) -> tuple[TRPO, gym.Env]:
    cfg = build_config("hopper-trpo", [*TINY, *sets])
    return TRPO(cfg, 11, 3), gym.make(cfg.env)


def test_a_stream_continues_its_episode_bit_for_bit_in_another_env_instance():
    """A chunk is a function of (policy, stream state, seeds): cutting 600 steps into two
    chunks run in two env instances gives the 600 steps of one run."""
    params = init_params(np.random.default_rng(0), 11, 3, (32, 32), log_std=-0.5)
    mean, std = np.zeros(11), np.ones(11)
    whole = collect(gym.make("Hopper-v5"), params, mean, std, 600, 1000, 0, 3, None,
                    np.random.default_rng(5))  # fmt: skip
    rng = np.random.default_rng(5)
    a = collect(gym.make("Hopper-v5"), params, mean, std, 300, 1000, 0, 3, None, rng)
    state = StreamState.from_dict(a.state.to_dict())  # as a checkpoint keeps it
    b = collect(gym.make("Hopper-v5"), params, mean, std, 300, 1000, 0, 3, state, rng)
    for key in ("obs", "actions", "rewards", "terminated", "next_obs"):
        np.testing.assert_array_equal(
            getattr(whole, key), np.concatenate([getattr(a, key), getattr(b, key)])
        )
    assert whole.terminated.sum() >= 2  # episodes ended inside the chunks and restarted
    lengths = np.concatenate([a.episode_lengths, b.episode_lengths])
    assert lengths.sum() <= 600 and (lengths > 0).all()
    # the actions are the policy's samples μ(s) + σ·ε with the chunk's noise
    eps = np.random.default_rng(5).standard_normal(3)
    np.testing.assert_allclose(
        whole.actions[0], mean_action(params, whole.obs[0]) + np.exp(params["log_std"]) * eps
    )


def test_a_deepmind_control_stream_continues_bit_for_bit_with_flat_observations():
    """The same for a DeepMind Control task through shimmy: its Dict observations arrive
    flattened, its episodes are ``horizon`` long (its own time limit lifted), and a chunk
    continued in a fresh env instance gives the steps of one uninterrupted chunk."""
    env_id, horizon = "shimmy:dm_control/cheetah-run-v0", 250
    env = make_env(env_id, horizon)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    assert (obs_dim, act_dim) == (17, 6)  # position 8 + velocity 9, flattened
    params = init_params(np.random.default_rng(0), obs_dim, act_dim, (16,), log_std=-0.5)
    mean, std = np.zeros(obs_dim), np.ones(obs_dim)
    whole = collect(env, params, mean, std, 600, horizon, 0, 3, None, np.random.default_rng(5))
    rng = np.random.default_rng(5)
    a = collect(make_env(env_id, horizon), params, mean, std, 300, horizon, 0, 3, None, rng)
    b = collect(make_env(env_id, horizon), params, mean, std, 300, horizon, 0, 3, a.state, rng)
    for key in ("obs", "actions", "rewards", "truncated", "next_obs"):
        np.testing.assert_array_equal(
            getattr(whole, key), np.concatenate([getattr(a, key), getattr(b, key)])
        )
    # episodes of exactly `horizon` steps, cut by the stream, not by dm_control
    assert np.flatnonzero(whole.truncated).tolist() == [249, 499]
    np.testing.assert_array_equal(whole.episode_lengths, [horizon, horizon])
    assert not whole.terminated.any() and (whole.rewards >= 0).all()
    assert np.ptp(whole.obs[:, 8:], axis=0).min() > 0  # the velocities move


def test_gae_bootstraps_at_truncation_and_chunk_end_and_not_after_termination():
    rewards = np.array([1.0, 1.0, 1.0, 1.0])
    terminated = np.array([False, True, False, False])
    truncated = np.array([False, False, True, False])
    v = np.array([0.5, 0.5, 0.5, 0.5])
    v_next = np.array([2.0, 9.0, 3.0, 4.0])
    g, lam = 0.9, 0.8
    adv = _gae(rewards, terminated, truncated, v, v_next, g, lam)
    d = np.array([1 + g * 2 - 0.5, 1 - 0.5, 1 + g * 3 - 0.5, 1 + g * 4 - 0.5])
    expected = np.array([d[0] + g * lam * d[1], d[1], d[2], d[3]])
    np.testing.assert_allclose(adv, expected)


@pytest.mark.service
def test_the_kl_step_stays_in_its_trust_region_and_improves_the_surrogate():
    learner, env = _learner("trust_region=kl", "max_kl=0.01")
    for _ in range(3):
        ask = learner.ask()
        result = learner.tell(ask, collect_ask(env, ask, 1000))
        assert 0 < result.kl <= 1.5 * 0.01 and result.line_search_step >= 0
        assert result.policy_loss < 0  # −surrogate < 0: the step improved it (0 at θ_old)
        assert result.wd is None and np.isfinite(result.value_loss)


# B.1's estimator as 0.2 shipped it, and the exact one without β adaptation or line search
EXP_DUAL = ["wd_dual=exp", "wd_debias=false", "wd_whiten=false", "beta_target=0", "max_wd=0"]
EXACT = ["wd_dual=log_partition", "beta_target=0", "max_wd=0"]


@pytest.mark.service
@pytest.mark.parametrize("estimator", [EXP_DUAL, EXACT], ids=["exp", "exact"])
def test_a_larger_beta_makes_the_wasserstein_trust_region_tighter(estimator):
    """Same batch, same seed: β 0.1 / 1 / 10 move the policy less and less."""
    kls = []
    for beta in (0.1, 1.0, 10.0):
        learner, env = _learner("trust_region=wd", f"beta={beta}", "wd_states=128", *estimator)
        ask = learner.ask()
        kls.append(learner.tell(ask, collect_ask(env, ask, 1000)).kl)
    assert kls[0] > 3 * kls[1] > 9 * kls[2] > 0, kls
    none, env = _learner("trust_region=none")
    ask = none.ask()
    free = none.tell(ask, collect_ask(env, ask, 1000)).kl
    if estimator is EXP_DUAL:  # B.1's bound is loose: at β = 0.1 about no trust region
        assert free == pytest.approx(kls[0], rel=0.5)
    else:  # the exact (debiased) one still holds at β = 0.1
        assert free > kls[0]


def _exact_entropic_wd(x: np.ndarray, y: np.ndarray, gamma: float) -> float:
    cost = ((x[:, None, :] - y[None, :, :]) ** 2).sum(-1)
    a, b = np.full(len(x), 1 / len(x)), np.full(len(y), 1 / len(y))
    plan = ot.sinkhorn(a, b, cost, gamma, method="sinkhorn_log", numItermax=20000, stopThr=1e-12)
    kl = np.sum(plan * np.log(plan / np.outer(a, b) + 1e-300))
    return float(np.sum(plan * cost) + gamma * kl)


def test_the_per_state_dual_reaches_the_exact_entropic_wd():
    """Enough ascent steps on Eq. 12 with the per-state random-feature test functions give
    each state's WD_γ (a lower bound, within 3 % of POT's value), and the aggregate is their
    mean."""
    rng = np.random.default_rng(0)
    states, m, a, gamma = 3, 10, 2, 0.5
    x = rng.standard_normal((states, m, a))
    y = rng.standard_normal((states, m, a)) * 0.7 + np.array([[[1.0, 0.0]], [[0.0, 0.5]], [[2, 2]]])
    w, b = wd_features(np.random.default_rng(1), a, 2000, width=1.0)
    w, b, xj, yj = (jnp.asarray(v, jnp.float32) for v in (w, b, x, y))
    duals = (jnp.zeros((states, 2000)), jnp.zeros((states, 2000)))
    opt = optax.adam(0.01)
    state = opt.init(duals)

    @jax.jit
    def step(duals, state):
        grads = jax.grad(lambda d: -jnp.sum(dual_per_state(d[0], d[1], xj, yj, w, b, gamma)))(duals)
        updates, state = opt.update(grads, state, duals)
        return optax.apply_updates(duals, updates), state

    for _ in range(3000):
        duals, state = step(duals, state)
    values = np.asarray(dual_per_state(duals[0], duals[1], xj, yj, w, b, gamma))
    exact = np.array([_exact_entropic_wd(x[s], y[s], gamma) for s in range(states)])
    assert (values <= exact * (1 + 1e-3)).all()
    np.testing.assert_allclose(values, exact, rtol=0.03)


def test_the_features_fast_cosine_and_its_derivative_match_numpy():
    """fast_cos replaces XLA's cosine in φ: within 1e-6 of cos and of −sin (float64 NumPy)
    over the range of zW + b (|W| ~ 14 at σ = 0.1), reduction included; a wrong reduction
    or coefficient breaks it by orders of magnitude."""
    z = np.random.default_rng(0).uniform(-2000.0, 2000.0, 200_000).astype(np.float32)
    z = np.concatenate([z, np.float32([0.0, np.pi, -np.pi, 1e4, -1e4])])
    exact = np.asarray(z, np.float64)
    value = np.asarray(fast_cos(jnp.asarray(z)), np.float64)
    slope = np.asarray(jax.vmap(jax.grad(fast_cos))(jnp.asarray(z)), np.float64)
    assert np.max(np.abs(value - np.cos(exact))) < 1e-6
    assert np.max(np.abs(slope + np.sin(exact))) < 1e-6


def test_the_learner_starts_jax_with_the_thread_pool_it_is_given():
    """``learner_threads`` sizes XLA's CPU pool through the affinity at backend start-up:
    in a fresh process the limit applies once, the process keeps all its cores, and a
    pool of one thread has fewer threads than the default pool."""
    import os
    import subprocess
    import sys

    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("needs two cores")
    probe = (
        "import os, sys, jax; from bges.pg.jax_runtime import limit_cpu_threads as f; "
        "cores = os.sched_getaffinity(0); applied = f(int(sys.argv[1])); jax.devices(); "
        "print(applied, f(1), os.sched_getaffinity(0) == cores, len(os.listdir('/proc/self/task')))"
    )

    def run(threads: int) -> list[str]:
        out = subprocess.run([sys.executable, "-c", probe, str(threads)], capture_output=True,
                             text=True, timeout=120, check=True)  # fmt: skip
        return out.stdout.split()

    one, default = run(1), run(0)
    assert one[:3] == ["True", "False", "True"], one  # applied once, affinity restored
    assert default[:3] == ["False", "False", "True"], default
    assert int(one[3]) < int(default[3]), (one, default)


@pytest.mark.service
def test_the_learner_state_round_trips_bit_for_bit():
    a, env = _learner("trust_region=wd", "wd_states=64")
    for _ in range(2):
        ask = a.ask()
        a.tell(ask, collect_ask(env, ask, 1000))
    b, _ = _learner("trust_region=wd", "wd_states=64")
    b.load_state_dict(a.state_dict())
    for learner in (a, b):
        ask = learner.ask()
        learner.result = learner.tell(ask, collect_ask(gym.make("Hopper-v5"), ask, 1000))
    assert a.result == b.result
    for key in a.policy:
        np.testing.assert_array_equal(a.policy[key], b.policy[key])


def test_sinkhorn_on_the_particles_matches_the_exact_entropic_wd():
    from bges.pg.trpo import sinkhorn

    rng = np.random.default_rng(2)
    states, m, a, gamma = 4, 16, 3, 0.1
    x = rng.standard_normal((states, m, a)) * 0.3
    y = x + rng.standard_normal((states, m, a)) * 0.1 + np.array([0.2, 0.0, -0.1])
    plan, values = sinkhorn(jnp.asarray(x), jnp.asarray(y), gamma, 200)
    exact = np.array([_exact_entropic_wd(x[s], y[s], gamma) for s in range(states)])
    np.testing.assert_allclose(values, exact, rtol=1e-3)
    np.testing.assert_allclose(np.asarray(plan).sum(2), 1 / m, atol=1e-5)  # marginals


def test_the_particle_gradient_points_where_the_exact_one_does():
    """The envelope gradient 2 Σ_i π_ij (y_j − x_i), before smoothing, is ∂WD_γ/∂y (checked
    against JAX's derivative of the converged Sinkhorn value); after the RKHS smoothing it
    still descends (positive inner product)."""
    from bges.pg.trpo import rkhs_smooth, sinkhorn

    rng = np.random.default_rng(3)
    x = jnp.asarray(rng.standard_normal((2, 16, 2)) * 0.3)
    y = jnp.asarray(rng.standard_normal((2, 16, 2)) * 0.3 + 0.5)
    plan, _ = sinkhorn(x, y, 0.1, 300)
    force = 2.0 * (y * plan.sum(1)[..., None] - jnp.einsum("kij,kia->kja", plan, x))
    exact = jax.grad(lambda yy: jnp.sum(sinkhorn(x, yy, 0.1, 300)[1]))(y)
    np.testing.assert_allclose(force, exact, rtol=1e-2, atol=1e-4)
    assert float(jnp.sum(rkhs_smooth(y, force) * exact)) > 0


@pytest.mark.service
@pytest.mark.parametrize("trust_region", ["wd", "wd_particles"])
def test_the_wd_line_search_keeps_the_step_inside_max_wd(trust_region):
    """With max_wd > 0 the accepted step's WD excess over WD_γ(π_old, π_old) is at most
    max_wd (by the update's own estimator), the loose bound accepts a step that the tight
    one halves more often or rejects, and the penalised update overshot the tight bound."""
    steps, excess, update = {}, {}, {}
    for bound in (0.05, 0.002):
        learner, env = _learner(
            f"trust_region={trust_region}", "beta=0.1", "wd_states=64", "policy_steps=20",
            "wd_action_samples=16", f"max_wd={bound}", "ao_steps=5", "beta_target=0",
        )  # fmt: skip
        floors = []
        search = learner._line_search

        def spy(old, new, s, divergence_at, search=search, floors=floors):
            floors.append(divergence_at(old))  # D(π_old, π_old): the estimator's floor
            return search(old, new, s, divergence_at)

        learner._line_search = spy
        ask = learner.ask()
        r = learner.tell(ask, collect_ask(env, ask, 1000))
        steps[bound], excess[bound], update[bound] = (
            r.line_search_step,
            r.wd - floors[0],
            r.update_divergence,
        )
    assert steps[0.05] >= 0 and excess[0.05] <= 0.05 + 1e-6, (steps, excess)
    assert steps[0.002] == -1 or steps[0.002] > steps[0.05], steps
    assert steps[0.002] == -1 or excess[0.002] <= 0.002 + 1e-6, (steps, excess)
    assert update[0.002] - floors[0] > 0.002, update


@pytest.mark.service
def test_more_test_function_steps_per_policy_step_tighten_the_estimate():
    """AO with T = 5 test-function steps per policy step ends with a larger (tighter) WD
    lower bound than T = 1 on the same batch, and the particle method's Sinkhorn value is
    of the same size."""
    wds = {}
    for tr, t in (("wd", 1), ("wd", 5), ("wd_particles", 1)):
        learner, env = _learner(f"trust_region={tr}", f"ao_steps={t}", "beta=1", "wd_states=64",
                                "policy_steps=30", "wd_action_samples=16", *EXP_DUAL)  # fmt: skip
        ask = learner.ask()
        wds[(tr, t)] = learner.tell(ask, collect_ask(env, ask, 1000)).wd
    assert wds[("wd", 5)] > wds[("wd", 1)], wds
    assert 0.2 < wds[("wd", 5)] / wds[("wd_particles", 1)] < 5, wds


@pytest.mark.service
def test_the_wd_trust_benchmark_reports_both_methods_at_each_size():
    from workers.bench.wd_trust import bench_wd_trust

    # each size and setting compiles anew: one size, one T
    out = bench_wd_trust(states=(64,), policy_steps=1, repeats=1, ao_steps=(5,))
    for s in ("64",):
        row = out[s]
        assert {"ao_5_s", "exact_5_s", "w2_s", "particles_s"} <= set(row)
        assert all(v > 0 for v in row.values())
        assert row["particles_over_ao_5"] == pytest.approx(row["particles_s"] / row["ao_5_s"])
        assert row["exact_over_ao_5"] == pytest.approx(row["exact_5_s"] / row["ao_5_s"])
