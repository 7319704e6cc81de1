"""The trust regions of bges.pg.trust_regions (issue 36): the natural steps' Hessian-vector
products, the adaptive β that reads the penalised update, the KL penalty and a fresh Adam
state; in one process, on real Hopper batches where a batch matters."""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from bges.config import build_config
from bges.pg.learner import mlp, to_jax
from bges.pg.settings import CONSTRAINED_REGIONS, PENALTY_REGIONS, SAMPLED_REGIONS, TRUST_REGIONS
from bges.pg.streams import collect_ask
from bges.pg.trpo import TRPO
from bges.pg.trust_regions import REGIONS, Sample, W2Natural, WDNatural

TINY = ["steps_per_iteration=512", "num_streams=4", "eval_every=1000", "iterations=40"]


def _learner(*sets: str) -> TRPO:
    return TRPO(build_config("hopper-trpo", [*TINY, *sets]), 11, 3)


def test_every_trust_region_name_has_an_object_of_its_declared_kind():
    assert set(REGIONS) == set(TRUST_REGIONS)
    for name in TRUST_REGIONS:
        learner = _learner(f"trust_region={name}", "wd_dual=log_partition")
        kind = "constrained" if name in CONSTRAINED_REGIONS else "penalty"
        assert learner.region.kind == kind, name
        assert learner.region.samples == (name in SAMPLED_REGIONS), name
    assert not set(CONSTRAINED_REGIONS) & set(PENALTY_REGIONS)


def _problem(whiten: bool, states: int = 32, samples: int = 6):
    """θ_old of a small tanh policy (float64), a batch of its mean actions at random
    observations, and a random direction v — for the HVP checks."""
    rng = np.random.default_rng(7)
    sizes = [(5, 8), (8,), (8, 8), (8,), (8, 2), (2,)]
    names = ["w0", "b0", "w1", "b1", "w2", "b2"]
    old = {k: jnp.asarray(rng.standard_normal(s) * 0.5) for k, s in zip(names, sizes, strict=True)}
    old["log_std"] = jnp.asarray([-0.4, 0.3])
    obs = jnp.asarray(rng.standard_normal((states, 5)))
    batch = {"obs": obs, "mean_old": mlp(old, obs), "log_std_old": old["log_std"]}
    eps = jnp.asarray(rng.standard_normal((states, samples, 2)))
    s = Sample(batch, jnp.arange(states), eps)
    flat0, unravel = ravel_pytree(old)
    v = jnp.asarray(rng.standard_normal(flat0.shape))
    sets = [f"wd_whiten={str(whiten).lower()}", "gamma=0.1", f"wd_action_samples={samples}",
            "sinkhorn_iters=100"]  # fmt: skip
    cfg = build_config("hopper-trpo", sets)
    return cfg, s, flat0, unravel, v


def _fd_hvp(divergence, flat0, v, h=1e-5):
    """(∇D(θ0 + hv) − ∇D(θ0 − hv)) / 2h, central differences of the gradient."""
    grad = jax.grad(divergence)
    return (grad(flat0 + h * v) - grad(flat0 - h * v)) / (2 * h)


@pytest.mark.parametrize("whiten", [False, True], ids=["raw", "whitened"])
def test_the_w2_natural_hvp_is_the_gauss_newton_product_and_the_hessian(whiten):
    """At θ_old the Gauss–Newton product Jᵀ(Jv) of ``w2_natural`` equals 2(J_μᵀJ_μ +
    J_σᵀJ_σ)v/n from the explicit Jacobians and the finite-difference Hessian of the mean W2²
    (to 1e-4 relative)."""
    with jax.enable_x64(True):
        cfg, s, flat0, unravel, v = _problem(whiten)
        region = W2Natural(cfg)
        got = region.hvp(unravel, flat0, s, None)(v)

        scale = jnp.exp(s.batch["log_std_old"]) if whiten else 1.0
        n = s.batch["obs"].shape[0]
        j_mu = jax.jacfwd(lambda f: mlp(unravel(f), s.batch["obs"]) / scale)(flat0)  # (n, a, P)
        j_sigma = jax.jacfwd(lambda f: jnp.exp(unravel(f)["log_std"]) / scale)(flat0)  # (a, P)
        j_mu = j_mu.reshape(-1, flat0.size)
        direct = 2.0 * (j_mu.T @ (j_mu @ v) / n + j_sigma.T @ (j_sigma @ v))
        fd = _fd_hvp(lambda f: region.divergence(unravel(f), s, None), flat0, v)
        got, direct, fd, v = (np.asarray(a) for a in (got, direct, fd, v))
    np.testing.assert_allclose(got, direct, rtol=1e-4, atol=1e-10)
    np.testing.assert_allclose(got, fd, rtol=1e-4, atol=1e-6 * np.abs(got).max())
    assert v @ got > 0  # a metric: positive along any direction that moves π


def test_the_wd_natural_hvp_matches_finite_differences_through_the_sinkhorn_iterations():
    """``wd_natural``'s HVP (forward-over-reverse through the unrolled, warm-started Sinkhorn
    of S_γ) against central differences of its gradient, and S_γ ≈ 0 at θ_old."""
    with jax.enable_x64(True):
        cfg, s, flat0, unravel, v = _problem(True)
        region = WDNatural(cfg)
        aux = region.prepare(unravel(flat0), s)
        d = lambda f: region.divergence(unravel(f), s, aux)  # noqa: E731
        got = region.hvp(unravel, flat0, s, aux)(v)
        fd = _fd_hvp(d, flat0, v, h=1e-4)
        assert abs(float(d(flat0))) < 1e-6  # S_γ(π_old, π_old) = 0 up to Sinkhorn's tolerance
        got, fd, v = (np.asarray(a) for a in (got, fd, v))
    np.testing.assert_allclose(got, fd, rtol=1e-4, atol=1e-5 * np.abs(got).max())
    assert v @ got > 0


def _hopper_batch(learner: TRPO) -> dict:
    ask = learner.ask()
    res = collect_ask(gym.make("Hopper-v5"), ask, 1000)
    batch, _ = learner.batch(ask, res)
    return batch


@pytest.mark.service
def test_beta_doubles_when_the_penalised_update_overshoots_even_if_the_cap_cuts_it():
    """A small β lets the penalised update overshoot the target; the line search cuts it
    back under ``max_wd`` (below the doubling threshold). β's rule reading the update
    doubles β; reading the line-searched step (0.3's rule) it cannot, and halves it."""
    sets = ["trust_region=w2_gaussian", "beta=0.01", "beta_target=0.02", "max_wd=0.01"]
    betas, infos = {}, {}
    for measure in ("update", "line_searched"):
        learner = _learner(*sets, f"beta_measure={measure}")
        infos[measure] = learner.update_policy(to_jax(learner.policy), _hopper_batch(learner))[1]
        betas[measure] = learner.penalty.beta
    info = infos["update"]
    assert info["update_divergence"] > 1.5 * 0.02 and info["line_search_step"] > 0
    assert info["wd"] <= 0.01 + 1e-6 < info["update_divergence"]
    assert betas["update"] == 0.02 and betas["line_searched"] == 0.005, betas
    assert infos["line_searched"]["update_divergence"] == info["update_divergence"]


@pytest.mark.service
@pytest.mark.parametrize("region", ["w2_gaussian", "wd", "kl_penalty"])
def test_in_a_short_real_run_beta_rises_and_falls_and_leaves_its_floor(region):
    """40 iterations of Hopper at the shipped settings (``kl_penalty`` on KL 0.01): β
    doubles and halves, ends above its floor, and every record carries the update's
    divergence and, but for the KL penalty, the line-searched one."""
    sets = [f"trust_region={region}"]
    if region == "kl_penalty":
        sets += ["beta_target=0.01", "max_wd=0.02"]
    learner = _learner(*sets)
    env = gym.make("Hopper-v5")
    betas, rows = [], []
    for _ in range(40):
        ask = learner.ask()
        rows.append(learner.tell(ask, collect_ask(env, ask, 1000)))
        betas.append(learner.penalty.beta)
    moves = np.diff(np.log2([1.0, *betas]))
    assert (moves > 0).any() and (moves < 0).any(), betas
    assert betas[-1] > learner.penalty.low
    assert all(r.update_divergence is not None and r.update_divergence >= 0 for r in rows)
    if region == "kl_penalty":
        assert all(r.wd is None for r in rows)
    else:
        assert all(r.wd is not None and r.wd <= r.update_divergence + 1e-6 for r in rows)


@pytest.mark.service
def test_the_natural_wasserstein_steps_keep_their_bound_and_improve_the_surrogate():
    """One natural step of ``w2_natural`` and ``wd_natural`` on a real Hopper batch: D within
    1.5 · ``wd_step``, the surrogate improved, and a smaller ``wd_step`` a smaller move."""
    for region in ("w2_natural", "wd_natural"):
        kls = []
        for bound in (0.02, 0.002):
            learner = _learner(f"trust_region={region}", f"wd_step={bound}")
            old = to_jax(learner.policy)
            batch = _hopper_batch(learner)
            new, info = learner.update_policy(old, batch)
            assert info["line_search_step"] >= 0 and 0 < info["wd"] <= 1.5 * bound, info
            assert float(learner._surrogate(new, batch)) > float(learner._surrogate(old, batch))
            kls.append(float(learner._mean_kl(new, old["log_std"], batch)))
        assert kls[1] < 0.5 * kls[0], (region, kls)


@pytest.mark.service
def test_a_fresh_adam_state_ignores_the_one_carried_across_iterations():
    """``policy_opt_carry = false``: the update is the same whatever Adam state the learner
    holds; with ``true`` a different state changes it."""
    for carry, same in (("false", True), ("true", False)):
        updates = []
        for seed in (0, 1):
            learner = _learner("trust_region=w2_gaussian", f"policy_opt_carry={carry}")
            leaves, tree = jax.tree_util.tree_flatten(learner.pi_state)
            rng = np.random.default_rng(seed)
            moved = [jnp.abs(jnp.asarray(rng.standard_normal(x.shape), x.dtype)) if x.ndim
                     else x for x in leaves]  # fmt: skip
            learner.pi_state = jax.tree_util.tree_unflatten(tree, moved)
            new, _ = learner.update_policy(to_jax(learner.policy), _hopper_batch(learner))
            updates.append(ravel_pytree(new)[0])
        assert bool(jnp.array_equal(updates[0], updates[1])) is same, carry


#: a valid value other than the default for every key of REGION_KEYS
_OTHER = {
    "max_kl": 0.02, "cg_iters": 5, "cg_damping": 0.2, "wd_step": 0.05, "policy_steps": 7,
    "policy_lr": 1e-3, "max_wd": 0.07, "policy_opt_carry": "false", "beta": 2.0,
    "beta_target": 0.05, "beta_target_on": "kl", "beta_measure": "line_searched",
    "wd_dual": "exp", "dual_lr": 0.02, "num_features": 50, "wd_kernel_width": 0.3,
    "ao_steps": 3, "wd_debias": "false", "wd_whiten": "false", "wd_states": 16,
    "wd_action_samples": 6, "sinkhorn_iters": 20, "gamma": 0.3,
}  # fmt: skip


@pytest.mark.service
@pytest.mark.parametrize("region", ["kl", "w2_natural", "wd_natural", "wd", "kl_penalty"])
def test_a_key_only_other_trust_regions_read_does_not_change_an_update(region):
    """``REGION_KEYS`` (what bges-plot ignores when it labels runs) is true: every key that
    only other trust regions read, changed at once, leaves the update bit for bit."""
    from bges.pg.settings import REGION_KEYS

    assert set(_OTHER) == set(REGION_KEYS)
    others = {k: v for k, v in _OTHER.items() if region not in REGION_KEYS[k]}
    if region in REGION_KEYS["wd_debias"]:  # wd_dual = exp needs wd_debias = false
        others.pop("wd_dual", None)
    assert others, region
    updates = []
    for sets in ([], [f"{k}={v}" for k, v in others.items()]):
        learner = _learner(f"trust_region={region}", *sets)
        new, info = learner.update_policy(to_jax(learner.policy), _hopper_batch(learner))
        updates.append((ravel_pytree(new)[0], info))
    assert bool(jnp.array_equal(updates[0][0], updates[1][0])) and updates[0][1] == updates[1][1]
