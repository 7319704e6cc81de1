"""BGPG (bges.pg.bgpg, Algorithms 5 and 6): the behaviour term's gradients, both signs of β, the
estimators' variance, and a resumed run through the service."""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pyarrow.parquet as pq
import pytest

from bges.algorithms import make_algorithm
from bges.app.cli import train_main
from bges.behavior.jax_dual import phi, wd_features
from bges.common.checkpoint import load_checkpoint
from bges.common.tasks import NEEDS_ROLLOUTS
from bges.config import build_config
from bges.pg.bgpg import weighted_dual
from bges.pg.gaussian import init_params
from bges.pg.learner import log_prob, mlp, to_jax
from bges.pg.streams import collect_ask

TINY = ["steps_per_iteration=256", "num_streams=4", "wd_states=32", "dual_steps=10"]


def _learner(*sets: str):
    cfg = build_config("hopper-bgpg", [*TINY, *sets])
    learner, _ = make_algorithm(cfg)
    return learner, gym.make(cfg.env)


def _tiny_policy(seed: int = 0, act_dim: int = 1) -> dict:
    params = init_params(np.random.default_rng(seed), 3, act_dim, (4,), out_scale=0.5,
                         log_std=-0.5)  # fmt: skip
    return to_jax(params)


def _pendulum_learner(*sets: str):
    """A BGPG learner on Pendulum-v1 (obs 3, action 1) with a tiny policy network."""
    return _learner("env=Pendulum-v1", "hidden_sizes=[4]", "horizon=200", *sets)[0]


def _directional_check(f, params, rng, h=1e-3):
    """d/dt f(params + t v) at 0 by JAX against a central difference, for 3 directions v."""
    grad = jax.jit(jax.grad(f))(params)
    f = jax.jit(f)  # compiled once: seven calls eager would dispatch op by op
    for _ in range(3):
        v = {k: jnp.asarray(rng.standard_normal(p.shape), jnp.float32) for k, p in params.items()}
        exact = sum(float(jnp.sum(grad[k] * v[k])) for k in params)
        plus = {k: params[k] + h * v[k] for k in params}
        minus = {k: params[k] - h * v[k] for k in params}
        numeric = (float(f(plus)) - float(f(minus))) / (2 * h)
        assert numeric == pytest.approx(exact, rel=0.03, abs=1e-3), (numeric, exact)


def test_the_off_policy_behaviour_term_gradient_matches_finite_differences():
    learner = _pendulum_learner("num_features=20", "gamma=1.0")
    rng = np.random.default_rng(1)
    obs = jnp.asarray(rng.standard_normal((16, 3)), jnp.float32)
    eps = jnp.asarray(rng.standard_normal((16, 1)), jnp.float32)
    refs = [_tiny_policy(1), _tiny_policy(2)]  # two reference policies
    duals = jnp.asarray(rng.standard_normal((2, 20)) * 0.3, jnp.float32)

    def term(theta):
        return learner.off_policy_wd(theta, duals, obs, eps, refs)

    assert float(term(refs[0])) != float(term(_tiny_policy(0)))
    _directional_check(term, _tiny_policy(0), rng)


def test_the_on_policy_behaviour_term_gradient_matches_finite_differences():
    learner = _pendulum_learner("bgpg_embedding=on_policy")
    rng = np.random.default_rng(3)
    n, pieces = 40, 5
    old = _tiny_policy(0)
    obs = jnp.asarray(rng.standard_normal((n, 3)), jnp.float32)
    act = mlp(old, obs) + jnp.exp(old["log_std"]) * jnp.asarray(rng.standard_normal((n, 1)))
    batch = {
        "obs": obs,
        "act": act,
        "logp_old": log_prob(old, obs, act),
        "piece": jnp.asarray(np.repeat(np.arange(pieces), n // pieces)),
    }
    y_mask = jnp.asarray(np.arange(8) < pieces)  # 3 padding pieces
    x = jnp.asarray(rng.standard_normal((6, 4)), jnp.float32)
    y = jnp.asarray(rng.standard_normal((8, 4)), jnp.float32)
    w, b = wd_features(np.random.default_rng(4), 4, 20, 1.0)
    w, b = jnp.asarray(w, jnp.float32), jnp.asarray(b, jnp.float32)
    duals = jnp.asarray(rng.standard_normal((2, 20)) * 0.3, jnp.float32)
    wx = jnp.full(6, 1 / 6)

    def term(theta):
        wy = learner.piece_weights(theta, batch, y_mask)
        return weighted_dual(duals[0], duals[1], phi(x, w, b), phi(y, w, b), x, y, wx, wy, 1.0)

    weights = learner.piece_weights(old, batch, y_mask)
    np.testing.assert_allclose(weights, [0.2] * 5 + [0.0] * 3, atol=1e-6)  # at θ_old: uniform
    _directional_check(term, old, rng)


def test_the_reparameterised_gradient_has_lower_variance_than_the_score_function_one():
    """The off-policy estimator (Alg. 6's reparameterised actions) against the score-function
    estimator of the same expectation E_{a ~ π_θ(s)} λ(s, a), on the same states."""
    policy = _tiny_policy(0, act_dim=2)
    rng = np.random.default_rng(5)
    obs = jnp.asarray(rng.standard_normal((64, 3)), jnp.float32)
    w, b = wd_features(np.random.default_rng(6), 5, 50, 1.0)
    w, b = jnp.asarray(w, jnp.float32), jnp.asarray(b, jnp.float32)
    p = jnp.asarray(rng.standard_normal(50), jnp.float32)

    def lam(a):
        return phi(jnp.concatenate([obs, a], 1), w, b) @ p

    def reparam(theta, eps):
        return jnp.mean(lam(mlp(theta, obs) + jnp.exp(theta["log_std"]) * eps))

    def score(theta, eps):
        a = jax.lax.stop_gradient(mlp(policy, obs) + jnp.exp(policy["log_std"]) * eps)
        return jnp.mean(jax.lax.stop_gradient(lam(a)) * log_prob(theta, obs, a))

    def flat(g):
        return np.concatenate([np.ravel(g[k]) for k in sorted(g)])

    draws = {"reparam": [], "score": []}
    grad_reparam, grad_score = jax.jit(jax.grad(reparam)), jax.jit(jax.grad(score))
    for _ in range(200):
        eps = jnp.asarray(rng.standard_normal((64, 2)), jnp.float32)
        draws["reparam"].append(flat(grad_reparam(policy, eps)))
        draws["score"].append(flat(grad_score(policy, eps)))
    mean = {k: np.mean(v, 0) for k, v in draws.items()}
    var = {k: float(np.sum(np.var(v, 0))) for k, v in draws.items()}
    # both estimate the same gradient ...
    gap = np.linalg.norm(mean["reparam"] - mean["score"])
    assert gap < 4 * np.sqrt(var["score"] / 200), gap
    # ... and the reparameterised one with a fraction of the variance
    assert var["reparam"] < 0.6 * var["score"], var  # measured: 0.16 against 0.35


@pytest.mark.service
@pytest.mark.parametrize("embedding", ["off_policy", "on_policy"])
def test_beta_below_zero_keeps_the_policy_close_and_above_zero_pushes_it_away(embedding):
    """One update of the same batch with β = −1, 0, 1: the WD between the old and the new
    policy's behaviour orders with β, and β < 0 moves the policy least (KL); on-policy
    without fresh rollouts, so that every β sees the same trajectories."""
    base, env = _learner(f"bgpg_embedding={embedding}", "dual_steps=40", "bgpg_fresh=0")
    ask = base.ask()
    res = collect_ask(env, ask, 1000)
    out = {}
    for beta in (-1.0, 0.0, 1.0):
        learner, _ = _learner(f"bgpg_embedding={embedding}", "dual_steps=40", "bgpg_fresh=0",
                              f"beta={beta}")  # fmt: skip
        learner.load_state_dict(base.state_dict())
        learner.rng.bit_generator.state = base.rng.bit_generator.state
        out[beta] = learner.tell(ask, res)
    assert out[-1.0].wd < out[0.0].wd < out[1.0].wd, {b: r.wd for b, r in out.items()}
    assert out[-1.0].kl < 0.5 * out[0.0].kl, {b: r.kl for b, r in out.items()}


@pytest.mark.service
def test_fresh_rollouts_ask_for_the_updated_policy_within_the_iteration():
    """``bgpg_fresh = 1`` (Alg. 5 step a; the shipped on-policy setting, which the resumed run
    below takes through the master's loop): the batch's tell returns None and the next ask is
    the same iteration's, of the policy halfway through the update, with the iteration's
    normalisation and no eval episodes; the second tell ends the iteration with both
    rollouts' timesteps, and its update differs from the one reweighting the batch alone."""
    sets = ["bgpg_embedding=on_policy", "eval_every=1"]
    learner, env = _learner(*sets, "bgpg_fresh=1")
    reweighting, _ = _learner(*sets, "bgpg_fresh=0")
    ask = learner.ask()
    res = collect_ask(env, ask, 1000)
    assert ask.eval_seeds.size > 0
    assert learner.tell(ask, res) is NEEDS_ROLLOUTS
    more = learner.ask()
    assert more.iteration == ask.iteration == 0 and more.eval_seeds.size == 0
    assert np.array_equal(more.obs_mean, ask.obs_mean) and np.array_equal(more.obs_std, ask.obs_std)
    moved = max(float(np.max(np.abs(more.policy[k] - ask.policy[k]))) for k in ask.policy)
    assert moved > 0  # the policy as the first block left it
    result = learner.tell(more, collect_ask(env, more, 1000))
    # both rollouts' steps: the batch (with its eval episodes) and the fresh one
    assert result.iteration == 1 and result.timesteps == res.timesteps + 256
    assert result.eval_return is not None and np.isfinite(result.wd)
    assert learner.ask().iteration == 1
    other = reweighting.tell(ask, res)
    assert other.iteration == 1 and other.kl != result.kl


def _metrics(run) -> dict:
    table = pq.read_table(run / "metrics.parquet")
    return {name: table.column(name).to_pylist() for name in table.column_names}


def test_a_resumed_bgpg_run_is_bit_for_bit(ray_session, tmp_path):
    from workers.driver import train

    sets = [*TINY, "bgpg_embedding=on_policy", "num_prev=2", "beta=0.5", "iterations=3",
            "checkpoint_every=1", "eval_every=1"]  # fmt: skip
    cfg = build_config("hopper-bgpg", sets)
    full, part = tmp_path / "full", tmp_path / "part"
    train(cfg, full, progress=False)
    iteration, state, _ = load_checkpoint(full / "checkpoints" / "ckpt-000002")
    assert len(state["previous"]) == 1  # the reference set travels with the checkpoint
    train(cfg, part, state=state, start_iteration=iteration, progress=False)
    a, b = _metrics(full), _metrics(part)
    assert b["iteration"] == [3] and a["wd"][2] == b["wd"][0] and a["kl"][2] == b["kl"][0]
    assert a["eval_return"][2] == b["eval_return"][0]


def test_bad_bgpg_settings_are_one_line(capsys, tmp_path):
    cases = [
        (["bgpg_embedding=trajectories"], "bgpg_embedding must be one of"),
        (["bgpg_embedding=on_policy", "embedding=positions"], "reads positions"),
        (["embedding=nope"], "unknown embedding"),
    ]
    for sets, needle in cases:
        out = tmp_path / "run"
        args = [a for s in sets for a in ("--set", s)]
        code = train_main(["--config", "hopper-bgpg", *args, "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and needle in err, err
        assert not out.exists()
