"""The WD estimators of the policy-gradient half against exact entropic OT (POT), at the shipped
settings (issue 30): the log-partition dual solved by warm-started Sinkhorn
(:func:`bges.behavior.jax_dual.sinkhorn_potential`, :func:`~bges.behavior.jax_dual.semi_dual`),
the debiased Sinkhorn divergence, the whitened cost, the closed-form Gaussian W2 and the
adaptive β."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import ot
import pytest

from bges.behavior.jax_dual import gaussian_w2, semi_dual, sinkhorn_potential, sqeuclidean_cost
from bges.common.schedules import TargetBeta
from bges.config import build_config
from bges.pg.learner import to_jax
from bges.pg.settings import BGPGConfig, TRPOConfig
from bges.pg.trpo import TRPO
from bges.pg.trust_regions import Sample

# POT's ε-scaling warns when an inner loop stops at its cap; _exact checks the marginals itself
pytestmark = [pytest.mark.unit, pytest.mark.filterwarnings("ignore:Sinkhorn did not converge")]

GAMMA = 0.1  # the shipped γ of the TRPO and BGPG configs


def _setting(config, key):
    return getattr(config(), key)  # the algorithm's recipe


SINKHORN_ITERS = _setting(TRPOConfig, "sinkhorn_iters")


def _exact(x: np.ndarray, y: np.ndarray, wx: np.ndarray, wy: np.ndarray, gamma: float):
    """WD_γ = ⟨π, C⟩ + γ KL(π ‖ μ⊗ν) and its gradient in y (envelope: Σ_i π_ij 2(y_j − x_i))
    by POT's entropic OT run to convergence."""
    cost = ((x[:, None] - y[None]) ** 2).sum(-1)
    # ε-scaling: the log-domain iterations at decreasing regularisation down to γ, converged
    # (marginals within 1e-6) in a fraction of a second where plain Sinkhorn needs 10⁵ steps
    plan = ot.sinkhorn(wx, wy, cost, gamma, method="sinkhorn_epsilon_scaling", numItermax=2000,
                       numInnerItermax=200, stopThr=1e-10)  # fmt: skip
    assert np.abs(plan.sum(0) - wy).max() < 1e-6 and np.abs(plan.sum(1) - wx).max() < 1e-6
    kl = np.sum(plan * np.log(np.maximum(plan, 1e-300) / np.outer(wx, wy)))
    grad = 2.0 * (y * plan.sum(0)[:, None] - plan.T @ x)
    return float(np.sum(plan * cost) + gamma * kl), grad


def _estimate(x, y, wx, wy, iters, gamma=GAMMA):
    """The log-partition estimate from λ1 = 0 after ``iters`` Sinkhorn iterations, and its
    gradient in y at those potentials (what the policy step uses)."""
    x, y = jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32)
    lwx, lwy = jnp.log(jnp.asarray(wx, jnp.float32)), jnp.log(jnp.asarray(wy, jnp.float32))
    f = sinkhorn_potential(jnp.zeros(x.shape[:-1]), sqeuclidean_cost(x, y), lwx, lwy, gamma,
                           iters)  # fmt: skip

    def value(yv):
        return jnp.sum(semi_dual(f, sqeuclidean_cost(x, yv), lwx, jnp.exp(lwx), jnp.exp(lwy),
                                 gamma))  # fmt: skip

    v, g = jax.value_and_grad(value)(y)
    return float(v), np.asarray(g, np.float64)


def _policy_gradient(grad_y: np.ndarray, eps: np.ndarray, std: float) -> np.ndarray:
    """d/d(mean shift, log σ) of a policy whose samples are y = m + σ ε, from dWD/dy."""
    axes = tuple(range(grad_y.ndim - 1))
    return np.concatenate([grad_y.sum(axis=axes), (grad_y * std * eps).sum(axis=axes)])


@pytest.mark.parametrize("std", [1.0, 0.3, 0.1])
def test_the_per_state_dual_is_the_exact_wd_and_its_policy_gradient(std):
    """TRPO's case: 10 actions per state of a 3-D Gaussian against the same ε under π_θ whose
    mean moved by 0.3 σ in one coordinate and whose σ grew by 10 %. After the shipped
    ``sinkhorn_iters`` from λ1 = 0: the value within 2 % of POT's, the gradient in the
    policy's (mean, log σ) within 5 %."""
    rng = np.random.default_rng(0)
    states, m, a = 6, _setting(TRPOConfig, "wd_action_samples"), 3
    eps = rng.standard_normal((states, m, a))
    x = std * eps
    y = 1.1 * std * eps + np.array([0.3 * std, 0.0, 0.0])
    w = np.full(m, 1.0 / m)
    got_v, got_g = _estimate(x, y, np.broadcast_to(w, (states, m)), np.broadcast_to(w, (states, m)),
                             SINKHORN_ITERS)  # fmt: skip
    exact = [_exact(x[s], y[s], w, w, GAMMA) for s in range(states)]
    want_v = sum(v for v, _ in exact)
    want_g = _policy_gradient(np.stack([g for _, g in exact]), eps, 1.1 * std)
    got_g = _policy_gradient(got_g, eps, 1.1 * std)
    assert got_v <= want_v * (1 + 1e-4)  # a lower bound
    assert got_v == pytest.approx(want_v, rel=0.02)
    assert np.linalg.norm(got_g - want_g) <= 0.05 * np.linalg.norm(want_g)


def test_the_pair_dual_is_the_exact_wd_and_its_policy_gradient():
    """BGPG's off-policy case: 128 (s, a) pairs, s ∈ ℝ¹¹, a ∈ ℝ³, one action coordinate
    shifted by 0.3, γ = 0.1: within 2 % (value) and 5 % (gradient in the policy's
    (mean, log σ)) after BGPG's shipped ``sinkhorn_iters``; the exp-form random-feature fit
    of 0.2 reached 78 % and 79 % here."""
    rng = np.random.default_rng(1)
    n, s_dim, a_dim = _setting(BGPGConfig, "wd_states"), 11, 3
    obs = rng.standard_normal((n, s_dim))
    eps = rng.standard_normal((n, a_dim))
    mean = 0.5 * np.tanh(obs[:, :a_dim])
    x = np.concatenate([obs, mean + eps], 1)
    y = np.concatenate([obs, mean + eps + np.array([0.3, 0.0, 0.0])], 1)
    w = np.full(n, 1.0 / n)
    want_v, want_gy = _exact(x, y, w, w, GAMMA)
    got_v, got_gy = _estimate(x, y, w, w, _setting(BGPGConfig, "sinkhorn_iters"))
    want_g = _policy_gradient(want_gy[:, s_dim:], eps, 1.0)
    got_g = _policy_gradient(got_gy[:, s_dim:], eps, 1.0)
    # the state block: each y is coupled to the x of its own state (the states are far apart
    # at γ), so POT's ∂WD/∂y_state ≈ 0; the estimate's must be as small
    scale = np.linalg.norm(want_gy[:, s_dim:])
    assert np.linalg.norm(want_gy[:, :s_dim]) <= 1e-3 * scale
    assert np.linalg.norm(got_gy[:, :s_dim] - want_gy[:, :s_dim]) <= 1e-3 * scale
    assert got_v <= want_v * (1 + 1e-4)
    assert got_v == pytest.approx(want_v, rel=0.02)
    assert np.linalg.norm(got_g - want_g) <= 0.05 * np.linalg.norm(want_g)


def _learner(*sets: str) -> TRPO:
    cfg = build_config(
        "hopper-trpo",
        ["trust_region=wd", "wd_dual=log_partition", "steps_per_iteration=256", "num_streams=4",
         "policy_steps=20", "wd_states=64", *sets],
    )  # fmt: skip
    return TRPO(cfg, 11, 3)


def _batch(learner: TRPO, std: float, n: int = 256, seed: int = 0) -> tuple[dict, dict]:
    """A fixed batch of π_old with σ = ``std``: the same states, noise and advantages at
    every σ (the actions are mean + σ·noise)."""
    rng = np.random.default_rng(seed)
    old = dict(to_jax(learner.policy))
    old["log_std"] = jnp.full_like(old["log_std"], np.log(std))
    obs = jnp.asarray(rng.standard_normal((n, 11)), jnp.float32)
    logp, mean = learner._old_policy(old, obs, jnp.zeros((n, 3), jnp.float32))
    act = mean + std * jnp.asarray(rng.standard_normal((n, 3)), jnp.float32)
    logp, mean = learner._old_policy(old, obs, act)
    adv = jnp.asarray(rng.standard_normal(n), jnp.float32)
    return old, {"obs": obs, "act": act, "adv": adv, "logp_old": logp, "mean_old": mean}


def _divergence(learner: TRPO, old: dict, batch: dict, new: dict) -> float:
    """The learner's estimate D(π_old, π_new) on 64 states (its own ε and solve)."""
    batch = {**batch, "log_std_old": old["log_std"]}
    states = jnp.arange(64)
    eps = jnp.asarray(np.random.default_rng(5).standard_normal((64, 10, 3)), jnp.float32)
    duals, f_xx = jax.jit(lambda: (
        (jnp.zeros((64, 10)), jnp.zeros((64, 10))), jnp.zeros((64, 10))))()  # fmt: skip
    x = batch["mean_old"][states][:, None, :] + jnp.exp(old["log_std"]) * eps
    scale = jnp.exp(old["log_std"]) if learner.cfg.wd_whiten else 1.0
    lw = jnp.full((10,), -np.log(10.0))
    f_xx = sinkhorn_potential(f_xx, sqeuclidean_cost(x / scale, x / scale), lw, lw, GAMMA, 200)
    return float(learner._estimate(new, Sample(batch, states, eps), (duals, f_xx)))


@pytest.mark.parametrize("change", ["mean", "log_std"])
def test_the_debiased_penalty_is_smallest_at_the_old_policy(change):
    """S_γ(π_old, π_new) under a mean shift, and under a log-std scaling in either
    direction, is smallest at π_new = π_old (and ≈ 0 there); the biased WD_γ is not smallest
    there under the log-std scaling (the entropic bias of results/trpo)."""
    debiased = _learner("wd_debias=true", "wd_whiten=true")
    biased = _learner("wd_debias=false", "wd_whiten=false")
    old, batch = _batch(debiased, 0.3)
    steps = [-0.6, -0.3, -0.1, 0.0, 0.1, 0.3, 0.6]

    def moved(t):
        new = dict(old)
        if change == "mean":
            new["b2"] = old["b2"].at[0].add(t * 0.3)
        else:
            new["log_std"] = old["log_std"] + t
        return new

    s = [_divergence(debiased, old, batch, moved(t)) for t in steps]
    assert abs(s[3]) < 1e-3
    assert all(v > s[3] for i, v in enumerate(s) if i != 3), s
    if change == "log_std":
        wd = [_divergence(biased, old, batch, moved(t)) for t in steps]
        assert min(wd) < wd[3], wd  # the bias the debiasing removes


def _shifted_divergence(std: float, whiten: bool) -> float:
    """D(π_old, π_new) for π_old of width σ = ``std`` and π_new its mean moved by 0.3 σ in one
    coordinate and its σ by 20 %, on the same states and noise."""
    learner = _learner("wd_debias=true", f"wd_whiten={str(whiten).lower()}")
    old, batch = _batch(learner, std)
    new = dict(old)
    new["b2"] = old["b2"].at[0].add(0.3 * std)
    new["log_std"] = old["log_std"] + np.log(1.2)
    return _divergence(learner, old, batch, new)


def test_the_whitened_cost_is_the_same_at_every_policy_width():
    """The same move in units of the policy's width costs the same at σ = 1 and σ = 0.1 with
    the whitened cost (so one β means the same), 100 × less at σ = 0.1 in raw units."""
    white = _shifted_divergence(1.0, True), _shifted_divergence(0.1, True)
    raw = _shifted_divergence(1.0, False), _shifted_divergence(0.1, False)
    assert white[1] == pytest.approx(white[0], rel=0.05), white
    assert raw[1] < 0.05 * raw[0], raw


def test_the_gaussian_w2_is_the_closed_form_and_whitens():
    """W2² of diagonal Gaussians = ‖Δm‖² + ‖Δσ‖², against POT's exact W2 between large
    samples in 1-D (quantile coupling), and in σ_old units when whitened."""
    rng = np.random.default_rng(0)
    z = np.sort(rng.standard_normal(20000))
    exact = ot.emd2_1d(0.5 + 0.2 * z, -0.1 + 0.7 * z)
    got = float(gaussian_w2(jnp.array([0.5]), jnp.log(jnp.array([0.2])), jnp.array([-0.1]),
                            jnp.log(jnp.array([0.7]))))  # fmt: skip
    assert got == pytest.approx(0.6**2 + 0.5**2, rel=1e-5)
    assert got == pytest.approx(exact, rel=0.01)
    white = gaussian_w2(jnp.array([0.5]), jnp.log(jnp.array([0.2])), jnp.array([-0.1]),
                        jnp.log(jnp.array([0.7])), jnp.array([0.2]))  # fmt: skip
    assert float(white) == pytest.approx(got / 0.04, rel=1e-5)


def test_beta_follows_its_target_as_ppo_s_adaptive_penalty():
    beta = TargetBeta(1.0, target=0.01)
    assert beta.update(0.02) == 2.0  # above 1.5 × target: doubles
    assert beta.update(0.01) == 2.0  # within the band: stays
    assert beta.update(0.001) == 1.0  # below target / 1.5: halves
    assert TargetBeta(1.0).update(10.0) == 1.0  # no target: fixed
    assert beta.update(float("nan")) == 1.0 and beta.update(float("inf")) == 1.0  # unread
    for _ in range(20):
        beta.update(1.0)
    assert beta.beta == 1e4  # clamped at 10⁴ β₀
    for _ in range(40):
        beta.update(0.0)
    assert beta.beta == 1e-4  # and at 10⁻⁴ β₀


def test_the_adaptive_beta_is_in_the_metrics_and_the_learner_state():
    learner = _learner("wd_debias=true", "wd_whiten=true", "beta_target=1e-6",
                       "beta_target_on=wd")  # fmt: skip
    old, batch = _batch(learner, 0.3)
    learner.policy = {k: np.asarray(v, np.float64) for k, v in old.items()}
    _, info = learner.update_policy(old, batch)
    assert info["beta"] == 1.0 and info["wd"] > 1.5e-6
    assert learner.penalty.beta == 2.0  # the next update's β
    state = learner.state_dict()
    other = _learner("wd_debias=true", "wd_whiten=true", "beta_target=1e-6")
    other.load_state_dict(state)
    assert other.penalty.beta == 2.0


def test_the_on_policy_term_is_smallest_at_the_old_policy_under_a_log_std_shift():
    """BGPG on-policy (Alg. 5): ν = π_old's pieces, μ_θ = the same pieces weighted by their
    self-normalised importance weights under π_θ; the debiased S_γ between them (each term's
    λ1 by Sinkhorn from 0, BGPG's shipped iterations) is smallest, ≈ 0, at θ = θ_old, for a
    narrower or a wider π_θ."""
    rng = np.random.default_rng(3)
    pieces, steps, a, std = 64, 16, 3, 0.5
    acts = std * rng.standard_normal((pieces, steps, a))
    emb = np.concatenate([acts.mean(1), (acts**2).mean(1)], 1) / std  # (M, 6)
    x = jnp.asarray(emb, jnp.float32)
    uniform = jnp.full(pieces, 1.0 / pieces)
    iters = 4 * _setting(BGPGConfig, "sinkhorn_iters")

    def s_gamma(shift: float) -> float:
        new_std = std * np.exp(shift)  # log N(a; 0, σ') − log N(a; 0, σ), summed per piece
        log_ratio = (-np.log(new_std / std) * a * steps
                     - 0.5 * (acts**2).sum((1, 2)) * (1 / new_std**2 - 1 / std**2))  # fmt: skip
        w = jax.nn.softmax(jnp.asarray(log_ratio, jnp.float32))
        w = jnp.maximum(w, 1e-30)

        def wd(p, q, wp, wq):
            cost = sqeuclidean_cost(p, q)
            f = sinkhorn_potential(jnp.zeros(p.shape[0]), cost, jnp.log(wp), jnp.log(wq), GAMMA,
                                   iters)  # fmt: skip
            return float(semi_dual(f, cost, jnp.log(wp), wp, wq, GAMMA))

        return wd(x, x, uniform, w) - 0.5 * wd(x, x, uniform, uniform) - 0.5 * wd(x, x, w, w)

    values = [s_gamma(t) for t in (-0.3, -0.1, 0.0, 0.1, 0.3)]
    assert abs(values[2]) < 1e-4, values
    assert all(v > values[2] for i, v in enumerate(values) if i != 2), values


def test_fresh_trajectories_see_a_wider_policy_that_reweighted_ones_do_not():
    """Alg. 5's μ_θ from fresh trajectories of π_θ (``bgpg_fresh``) against π_old's pieces
    reweighted: S_γ to ν = π_old's pieces is smallest at θ_old for fresh ones too (a
    finite-sample floor there, not 0), and grows under a wider policy as under a narrower
    one; the reweighted estimate, which only sees π_old's samples, misses most of the
    widening (measured: S_γ at log-std +0.3 is 0.10 reweighted against 0.69 fresh, −0.3 0.18
    against 0.22), which is what paid the reweighted term for a wider policy."""
    rng = np.random.default_rng(3)
    pieces, steps, a, std = 64, 16, 3, 0.5

    def embed(acts):
        return jnp.asarray(np.concatenate([acts.mean(1), (acts**2).mean(1)], 1) / std,
                           jnp.float32)  # fmt: skip

    acts = std * rng.standard_normal((pieces, steps, a))
    x, uniform = embed(acts), jnp.full(pieces, 1.0 / pieces)
    iters = 4 * _setting(BGPGConfig, "sinkhorn_iters")

    def wd(p, q, wp, wq):
        cost = sqeuclidean_cost(p, q)
        f = sinkhorn_potential(jnp.zeros(p.shape[0]), cost, jnp.log(wp), jnp.log(wq), GAMMA,
                               iters)  # fmt: skip
        return float(semi_dual(f, cost, jnp.log(wp), wp, wq, GAMMA))

    def s_gamma(y, wy):
        return wd(x, y, uniform, wy) - 0.5 * wd(x, x, uniform, uniform) - 0.5 * wd(y, y, wy, wy)

    def fresh(shift):  # five fresh batches of π_θ's pieces
        new_std = std * np.exp(shift)
        draws = [embed(new_std * np.random.default_rng(100 + k).standard_normal(acts.shape))
                 for k in range(5)]  # fmt: skip
        return float(np.mean([s_gamma(y, uniform) for y in draws]))

    def reweighted(shift):
        new_std = std * np.exp(shift)
        log_ratio = (-np.log(new_std / std) * a * steps
                     - 0.5 * (acts**2).sum((1, 2)) * (1 / new_std**2 - 1 / std**2))  # fmt: skip
        w = jnp.maximum(jax.nn.softmax(jnp.asarray(log_ratio, jnp.float32)), 1e-30)
        return s_gamma(x, w)

    shifts = (-0.3, -0.1, 0.1, 0.3)
    at_old = fresh(0.0)
    assert all(fresh(t) > at_old for t in shifts), (at_old, [fresh(t) for t in shifts])
    assert reweighted(0.3) < 0.5 * fresh(0.3), (reweighted(0.3), fresh(0.3))
    assert reweighted(0.3) < reweighted(-0.3)  # and it pays less for widening than narrowing
