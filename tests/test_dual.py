"""One dual per backend: the two forms of the NumPy dual (bges.behavior.dual) agree where they
must, and the JAX dual (bges.behavior.jax_dual) is the NumPy one on the same data."""

from __future__ import annotations

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bges.behavior.dual import (
    DUAL_FORMS,
    dual_gradient,
    dual_objective,
    log_partition_dual,
)
from bges.behavior.geometry import cost_matrix
from bges.behavior.jax_dual import dual_per_state, phi, wd_features, weighted_dual

pytestmark = [pytest.mark.unit, pytest.mark.filterwarnings("error::RuntimeWarning")]


def _problem(seed: int = 0, n: int = 7, m: int = 5, num_features: int = 6):
    """(p_mu, p_nu, phi_x, phi_y, costs): small random data, exponents far from overflow."""
    rng = np.random.default_rng(seed)
    phi_x = rng.standard_normal((n, num_features)) / np.sqrt(num_features)
    phi_y = rng.standard_normal((m, num_features)) / np.sqrt(num_features)
    costs = rng.random((n, m)) * 2.0
    return 0.5 * rng.standard_normal(num_features), 0.5 * rng.standard_normal(num_features), \
        phi_x, phi_y, costs  # fmt: skip


def _finite_difference(fun, p_mu, p_nu, h=1e-6):
    grads = []
    for which in (0, 1):
        g = np.empty(p_mu.size)
        for i in range(p_mu.size):
            e = np.zeros(p_mu.size)
            e[i] = h
            plus = (p_mu + e, p_nu) if which == 0 else (p_mu, p_nu + e)
            minus = (p_mu - e, p_nu) if which == 0 else (p_mu, p_nu - e)
            g[i] = (fun(*plus) - fun(*minus)) / (2 * h)
        grads.append(g)
    return grads


@pytest.mark.parametrize("form", DUAL_FORMS)
@pytest.mark.parametrize("gamma", [0.3, 2.0])
def test_each_forms_gradient_matches_finite_differences(form, gamma):
    p_mu, p_nu, phi_x, phi_y, costs = _problem(1)
    g_mu, g_nu = dual_gradient(p_mu, p_nu, phi_x, phi_y, costs, gamma, form=form)
    fd_mu, fd_nu = _finite_difference(
        lambda a, b: dual_objective(a, b, phi_x, phi_y, costs, gamma, form=form), p_mu, p_nu
    )
    np.testing.assert_allclose(g_mu, fd_mu, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(g_nu, fd_nu, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("gamma", [0.1, 0.5, 3.0])
def test_the_two_forms_agree_at_the_closed_form_optimal_constant_of_lambda1(gamma):
    """The log-partition form is the exp form maximised over a constant c added to λ1: with a
    constant feature (1 on μ's side, 0 on ν's) carrying c, the exp form at c* = −γ log E exp(Z)
    has the log-partition value and gradient, and its gradient in c is 0; any other c gives
    less (Eq. 12; the choice explained in bges.behavior.dual)."""
    p_mu, p_nu, phi_x, phi_y, costs = _problem(2)
    value, g_mu, g_nu = log_partition_dual(p_mu, p_nu, phi_x, phi_y, costs, gamma)
    z = ((phi_x @ p_mu)[:, None] - (phi_y @ p_nu)[None, :] - costs) / gamma
    c_star = -gamma * np.log(np.mean(np.exp(z)))
    fx = np.hstack([phi_x, np.ones((phi_x.shape[0], 1))])
    fy = np.hstack([phi_y, np.zeros((phi_y.shape[0], 1))])

    def exp_form(c: float):
        a, b = np.append(p_mu, c), np.append(p_nu, 0.0)
        return (
            dual_objective(a, b, fx, fy, costs, gamma, form="exp"),
            *dual_gradient(a, b, fx, fy, costs, gamma, form="exp"),
        )

    at_star, e_mu, e_nu = exp_form(c_star)
    assert at_star == pytest.approx(value, rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(e_mu[:-1], g_mu, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(e_nu[:-1], g_nu, rtol=1e-10, atol=1e-13)
    assert abs(e_mu[-1]) < 1e-12 and e_nu[-1] == 0.0
    # the log-partition form ignores the constant; the exp form is below it elsewhere
    shifted = log_partition_dual(np.append(p_mu, c_star + 1.0), np.append(p_nu, 0.0), fx, fy,
                                 costs, gamma)[0]  # fmt: skip
    assert shifted == pytest.approx(value, rel=1e-12, abs=1e-12)
    for c in (c_star - 0.5 * gamma, c_star + 0.5 * gamma):
        assert exp_form(c)[0] < value
    assert dual_objective(p_mu, p_nu, phi_x, phi_y, costs, gamma, form="exp") <= value


def test_the_log_partition_form_is_one_path_with_two_views():
    """log_partition_dual is dual_objective and dual_gradient with form='log_partition'."""
    args = _problem(3)
    value, g_mu, g_nu = log_partition_dual(*args, 0.7)
    assert dual_objective(*args, 0.7, form="log_partition") == value
    lp_mu, lp_nu = dual_gradient(*args, 0.7, form="log_partition")
    np.testing.assert_array_equal(lp_mu, g_mu)
    np.testing.assert_array_equal(lp_nu, g_nu)


def test_an_unknown_form_names_the_argument_and_the_choices():
    with pytest.raises(ValueError, match="form must be one of 'log_partition', 'exp', got 'kl'"):
        dual_objective(*_problem(), 1.0, form="kl")


# ---------------------------------------------------------------------------------------------
# the JAX dual against the NumPy one, in float64
# ---------------------------------------------------------------------------------------------


def test_the_jax_per_state_dual_is_the_numpy_exp_form_at_every_state():
    """dual_per_state (the WD trust region) on S states = dual_objective(form='exp') of each
    state's samples with the same features and ‖x − y‖² costs; its autodiff gradient =
    Lemma C.2's (dual_gradient)."""
    rng = np.random.default_rng(4)
    states, m, a, num_features, gamma = 3, 6, 2, 40, 0.8
    w, b = wd_features(np.random.default_rng(5), a, num_features, width=1.0)
    x = rng.standard_normal((states, m, a))
    y = rng.standard_normal((states, m, a)) * 0.7 + 0.5
    p1, p2 = rng.standard_normal((2, states, num_features)) * 0.3
    with jax.enable_x64(True):
        args = [jnp.asarray(v, jnp.float64) for v in (p1, p2, x, y, w, b)]
        values = np.asarray(dual_per_state(*args, gamma))
        grads = jax.grad(lambda q1, q2: jnp.sum(dual_per_state(q1, q2, *args[2:], gamma)), (0, 1))
        g1, g2 = (np.asarray(g) for g in grads(*args[:2]))
        phi_x, phi_y = np.asarray(phi(args[2], *args[4:])), np.asarray(phi(args[3], *args[4:]))
    assert values.dtype == np.float64
    for s in range(states):
        data = (phi_x[s], phi_y[s], cost_matrix(x[s], y[s], "sqeuclidean"), gamma)
        assert values[s] == pytest.approx(dual_objective(p1[s], p2[s], *data), rel=1e-12)
        n_mu, n_nu = dual_gradient(p1[s], p2[s], *data)
        np.testing.assert_allclose(g1[s], n_mu, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(g2[s], n_nu, rtol=1e-10, atol=1e-14)


def test_the_jax_weighted_dual_is_the_numpy_exp_form_on_repeated_points():
    """weighted_dual (BGPG) with weights k_i / Σk = the NumPy dual on the points repeated k_i
    times (value and gradient)."""
    rng = np.random.default_rng(6)
    d, num_features, gamma = 3, 30, 0.5
    w, b = wd_features(np.random.default_rng(7), d, num_features, width=1.5)
    x, y = rng.standard_normal((4, d)), rng.standard_normal((5, d)) + 0.3
    kx, ky = np.array([1, 3, 2, 1]), np.array([2, 1, 1, 1, 3])
    p1, p2 = rng.standard_normal((2, num_features)) * 0.3
    with jax.enable_x64(True):
        wb = [jnp.asarray(v, jnp.float64) for v in (w, b)]
        xj, yj = jnp.asarray(x), jnp.asarray(y)
        phi_x, phi_y = phi(xj, *wb), phi(yj, *wb)
        wx, wy = jnp.asarray(kx / kx.sum()), jnp.asarray(ky / ky.sum())

        def term(q1, q2):
            return weighted_dual(q1, q2, phi_x, phi_y, xj, yj, wx, wy, gamma)

        value = float(term(jnp.asarray(p1), jnp.asarray(p2)))
        g1, g2 = (np.asarray(g) for g in jax.grad(term, (0, 1))(jnp.asarray(p1), jnp.asarray(p2)))
        phi_x, phi_y = np.asarray(phi_x), np.asarray(phi_y)
    rx, ry = np.repeat(np.arange(4), kx), np.repeat(np.arange(5), ky)
    data = (phi_x[rx], phi_y[ry], cost_matrix(x[rx], y[ry], "sqeuclidean"), gamma)
    assert value == pytest.approx(dual_objective(p1, p2, *data), rel=1e-12)
    n_mu, n_nu = dual_gradient(p1, p2, *data)
    np.testing.assert_allclose(g1, n_mu, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(g2, n_nu, rtol=1e-10, atol=1e-14)


# ---------------------------------------------------------------------------------------------
# the documented paths
# ---------------------------------------------------------------------------------------------

CANONICAL = {
    "bges.behavior.dual": ["dual_objective", "dual_gradient", "log_partition_dual"],
    "bges.behavior.jax_dual": ["dual_per_state", "weighted_dual", "wd_features", "sinkhorn"],
}
DOCUMENTED = [  # (path in docs/api.md or of bges 0.2, its home)
    ("bges.behavior.wasserstein.dual_objective", "bges.behavior.dual"),
    ("bges.behavior.wasserstein.dual_gradient", "bges.behavior.dual"),
    ("bges.behavior.wasserstein.log_partition_dual", "bges.behavior.dual"),
    ("bges.wasserstein.log_partition_dual", "bges.behavior.dual"),
    ("bges.exp_dual.dual_objective", "bges.behavior.dual"),
    ("bges.exp_dual.dual_gradient", "bges.behavior.dual"),
    ("bges.dual.log_partition_dual", "bges.behavior.dual"),
    ("bges.pg.bgpg.weighted_dual", "bges.behavior.jax_dual"),
    ("bges.bgpg.weighted_dual", "bges.behavior.jax_dual"),
    ("bges.pg.trpo.dual_per_state", "bges.behavior.jax_dual"),
    ("bges.pg.trpo.wd_features", "bges.behavior.jax_dual"),
    ("bges.pg.trpo.sinkhorn", "bges.behavior.jax_dual"),
    ("bges.trpo.dual_per_state", "bges.behavior.jax_dual"),
    ("bges.jax_dual.dual_per_state", "bges.behavior.jax_dual"),
]


@pytest.mark.parametrize(("path", "home"), DOCUMENTED)
def test_the_duals_documented_paths_name_the_one_implementation(path, home):
    """bges.pg.trpo.dual_per_state was documented but not importable before the gathering."""
    module, name = path.rsplit(".", 1)
    assert name in CANONICAL[home]
    assert getattr(importlib.import_module(module), name) is getattr(
        importlib.import_module(home), name
    )


def test_minibatch_steps_read_one_cost_matrix_and_give_the_same_fit(monkeypatch):
    """Above max_pairs the ascent takes blocks of pairs; up to 10⁷ pairs they are read from
    one cost matrix computed once (3.3 × faster at 1 000 × 2 000 points of dimension 1 000 on
    one core) — the same fit as recomputing every block (beyond the cache: the cross term in
    float32, the ascent's precision), to float32 rounding."""
    import bges.behavior.ascent as ascent
    from bges.behavior.wasserstein import WassersteinRegularizer

    rng = np.random.default_rng(0)
    x = np.cumsum(0.3 * rng.standard_normal((300, 50)), 1)
    y = np.cumsum(0.3 * rng.standard_normal((400, 50)) + 0.02, 1)

    def fit():
        reg = WassersteinRegularizer(50, gamma=1.0, num_features=200, steps=30, seed=0,
                                     max_pairs=10_000)  # fmt: skip
        values = [reg.update(x, y) for _ in range(2)]
        return values, reg.scores(x)

    cached = fit()
    monkeypatch.setattr(ascent, "_COST_CACHE_PAIRS", 0)
    recomputed = fit()
    np.testing.assert_allclose(cached[0], recomputed[0], rtol=1e-6)
    # the second update starts where the first ended: its scores carry both fits' rounding
    np.testing.assert_allclose(cached[1], recomputed[1], rtol=1e-4, atol=1e-4)
