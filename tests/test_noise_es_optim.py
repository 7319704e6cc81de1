import numpy as np
import pytest

from bges.common.optim import SGD, Adam, make_optimizer
from bges.es.estimator import antithetic_gradient, bges_fitness, centered_ranks, zscore
from bges.es.noise import NoiseTable, make_noise


def test_noise_table_is_deterministic_and_index_addressed():
    a = NoiseTable.from_seed(dim=7, size=10_000, seed=5)
    b = NoiseTable.from_seed(dim=7, size=10_000, seed=5)
    c = NoiseTable.from_seed(dim=7, size=10_000, seed=6)
    assert a.noise.dtype == np.float32
    np.testing.assert_array_equal(a.slice(123), b.slice(123))
    np.testing.assert_array_equal(a.slice(123), a.noise[123:130])
    assert not np.array_equal(a.slice(123), c.slice(123))
    rows = a.rows(np.array([0, 123, 9_993]))
    assert rows.shape == (3, 7)
    np.testing.assert_array_equal(rows[1], a.slice(123))


def test_noise_indices_fit_and_are_seeded():
    table = NoiseTable(make_noise(1000, seed=0), dim=990)
    idx = table.sample_indices(np.random.default_rng(1), 500)
    assert idx.min() >= 0 and idx.max() <= 10
    assert all(table.slice(int(i)).shape == (990,) for i in idx)
    again = table.sample_indices(np.random.default_rng(1), 500)
    np.testing.assert_array_equal(idx, again)


def test_noise_table_rejects_bad_dimension():
    with pytest.raises(ValueError, match="does not fit"):
        NoiseTable(make_noise(100), dim=101)


def test_centered_ranks():
    x = np.array([[10.0, -3.0], [7.0, 1000.0]])
    r = centered_ranks(x)
    np.testing.assert_allclose(r, [[1 / 6, -0.5], [-1 / 6, 0.5]])
    assert r.sum() == pytest.approx(0.0)
    # invariant to monotone transforms
    np.testing.assert_allclose(centered_ranks(np.exp(x / 100)), r)


def test_tied_ranks_are_averaged_so_constant_scores_carry_no_signal():
    np.testing.assert_array_equal(centered_ranks(np.full((4, 2), 3.0)), np.zeros((4, 2)))
    np.testing.assert_allclose(centered_ranks(np.array([1.0, 5.0, 5.0, 9.0])), [-0.5, 0, 0, 0.5])
    eps = np.random.default_rng(0).normal(size=(4, 3))
    grad = antithetic_gradient(bges_fitness(np.zeros((4, 2)), np.ones((4, 2)), 1.0), eps, 0.1)
    np.testing.assert_array_equal(grad, np.zeros(3))


def test_zscore_constant_is_zero():
    np.testing.assert_array_equal(zscore(np.full((3, 2), 4.0)), np.zeros((3, 2)))


def test_antithetic_gradient_matches_formula():
    rng = np.random.default_rng(0)
    fit = rng.normal(size=(5, 2))
    eps = rng.normal(size=(5, 4)).astype(np.float32)
    sigma = 0.1
    full_eps = np.concatenate([eps, -eps]).astype(np.float64)
    full_fit = np.concatenate([fit[:, 0], fit[:, 1]])
    expected = (full_fit @ full_eps) / (10 * sigma)
    np.testing.assert_allclose(antithetic_gradient(fit, eps, sigma), expected)


def test_bges_fitness_mixes_shaped_terms():
    rewards = np.array([[1.0, 2.0], [3.0, 4.0]])
    wd = np.array([[400.0, 100.0], [300.0, 200.0]])
    es_only = bges_fitness(rewards, wd, beta=0.0)
    np.testing.assert_allclose(es_only, centered_ranks(rewards))
    wd_only = bges_fitness(rewards, wd, beta=1.0)
    np.testing.assert_allclose(wd_only, centered_ranks(wd))
    attract = bges_fitness(rewards, wd, beta=-1.0)
    assert attract[0, 1] > attract[0, 0]  # smaller WD is better when β < 0
    raw = bges_fitness(rewards, None, beta=0.0, method="none", center_reward=2.5)
    np.testing.assert_allclose(raw, rewards - 2.5)


@pytest.mark.parametrize("name", ["adam", "sgd"])
def test_optimizers_ascend_a_concave_quadratic(name):
    target = np.array([1.0, -2.0, 3.0])
    theta = np.zeros(3)
    opt = make_optimizer(name, 3, lr=0.05)
    for _ in range(500):
        theta = opt.step(theta, -(theta - target))
    np.testing.assert_allclose(theta, target, atol=1e-2)


def test_weight_decay_shrinks_parameters():
    opt = SGD(2, lr=0.1, momentum=0.0, l2=0.5)
    theta = opt.step(np.array([2.0, -2.0]), np.zeros(2))
    np.testing.assert_allclose(theta, [1.9, -1.9])


def test_adam_state_round_trip_continues_identically():
    rng = np.random.default_rng(0)
    grads = rng.normal(size=(6, 4))
    a = Adam(4, lr=0.01)
    theta = np.zeros(4)
    for g in grads[:3]:
        theta = a.step(theta, g)
    b = Adam(4, lr=0.01)
    b.load_state_dict(a.state_dict())
    ta, tb = theta.copy(), theta.copy()
    for g in grads[3:]:
        ta, tb = a.step(ta, g), b.step(tb, g)
    np.testing.assert_array_equal(ta, tb)
