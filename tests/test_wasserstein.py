"""Random features, the Wasserstein dual (Lemma C.2) and Algorithm 1 (bges.behavior.wasserstein)."""

from __future__ import annotations

import json

import numpy as np
import ot
import pytest

from bges.behavior.ascent import sample_indices
from bges.behavior.features import RandomFeatures
from bges.behavior.wasserstein import (
    Frame,
    WassersteinRegularizer,
    cost_matrix,
    dual_gradient,
    dual_objective,
    estimate_wd,
    log_partition_dual,
    pooled_standardization,
)

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")


def exact_wd(x: np.ndarray, y: np.ndarray, gamma: float, cost: str = "sqeuclidean") -> float:
    """⟨π*, C⟩ + γ KL(π* ‖ μ⊗ν) with π* from POT's log-domain Sinkhorn (independent check)."""
    costs = cost_matrix(x, y, cost)
    a = np.full(len(x), 1.0 / len(x))
    b = np.full(len(y), 1.0 / len(y))
    plan = ot.sinkhorn(
        a, b, costs, reg=gamma, method="sinkhorn_log", numItermax=100_000, stopThr=1e-11
    )
    assert np.abs(plan.sum(1) - a).sum() < 1e-7 and np.abs(plan.sum(0) - b).sum() < 1e-7
    ratio = np.where(plan > 0, plan / np.outer(a, b), 1.0)
    return float((plan * costs).sum() + gamma * (plan * np.log(ratio)).sum())


def reward_to_go(rng: np.random.Generator, num: int, drift: float, horizon: int = 1000):
    rewards = (
        drift + 0.05 * rng.standard_normal((num, 1)) + 0.3 * rng.standard_normal((num, horizon))
    )
    return np.cumsum(rewards[:, ::-1], axis=1)[:, ::-1]


# ---------------------------------------------------------------------------------------------
# random features and costs
# ---------------------------------------------------------------------------------------------


def test_random_features_are_deterministic_and_approximate_the_rbf_kernel():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((20, 3))
    f = RandomFeatures(3, num_features=4000, bandwidth=1.5, seed=7)
    assert f.W.shape == (3, 4000) and f.b.shape == (4000,)
    phi = f(x)
    assert phi.shape == (20, 4000) and phi.dtype == np.float64
    np.testing.assert_array_equal(phi, RandomFeatures(3, 4000, 1.5, seed=7)(x))
    assert not np.allclose(phi, RandomFeatures(3, 4000, 1.5, seed=8)(x))
    assert np.abs(phi @ phi.T - f.kernel(x, x)).max() < 0.08
    np.testing.assert_allclose(f(x, dtype=np.float32), phi, atol=1e-5)


def test_cost_matrix_matches_brute_force_and_survives_large_offsets():
    rng = np.random.default_rng(1)
    x = rng.standard_normal((7, 4))
    y = rng.standard_normal((5, 4))
    diff = x[:, None, :] - y[None, :, :]
    np.testing.assert_allclose(cost_matrix(x, y), (diff**2).sum(-1), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cost_matrix(x, y, "l2"), np.sqrt((diff**2).sum(-1)), rtol=1e-12)
    np.testing.assert_allclose(cost_matrix(x, y, "l1"), np.abs(diff).sum(-1), rtol=1e-12)
    # values in the hundreds, differences of 1e-3: the centred ‖x‖²+‖y‖²−2xyᵀ trick keeps them
    far = cost_matrix(500.0 + 1e-3 * x, 500.0 + 1e-3 * y)
    np.testing.assert_allclose(far, 1e-6 * (diff**2).sum(-1), rtol=1e-6)
    assert (cost_matrix(x, x) >= 0).all()


def test_pooled_standardization_guards_identical_points():
    center, scale = pooled_standardization(np.full((3, 2), 7.0), np.full((1, 2), 7.0))
    np.testing.assert_array_equal(center, [7.0, 7.0])
    assert np.isfinite(scale) and scale > 0


# ---------------------------------------------------------------------------------------------
# the dual: Lemma C.2 and the log-partition form
# ---------------------------------------------------------------------------------------------


def _small_dual_problem(seed: int = 0):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((7, 2))
    y = rng.standard_normal((5, 2)) + 0.5
    f = RandomFeatures(2, num_features=16, seed=3)
    return (
        0.5 * rng.standard_normal(16),
        0.5 * rng.standard_normal(16),
        f(x),
        f(y),
        cost_matrix(x, y),
    )


def _finite_difference(fun, p_mu, p_nu, h=1e-6):
    grads = []
    for which in (0, 1):
        g = np.empty(p_mu.size)
        for i in range(p_mu.size):
            e = np.zeros(p_mu.size)
            e[i] = h
            args_plus = (p_mu + e, p_nu) if which == 0 else (p_mu, p_nu + e)
            args_minus = (p_mu - e, p_nu) if which == 0 else (p_mu, p_nu - e)
            g[i] = (fun(*args_plus) - fun(*args_minus)) / (2 * h)
        grads.append(g)
    return grads


@pytest.mark.parametrize("gamma", [0.3, 2.0])
def test_lemma_c2_gradient_matches_finite_differences(gamma):
    p_mu, p_nu, phi_x, phi_y, costs = _small_dual_problem()
    g_mu, g_nu = dual_gradient(p_mu, p_nu, phi_x, phi_y, costs, gamma)
    fd_mu, fd_nu = _finite_difference(
        lambda a, b: dual_objective(a, b, phi_x, phi_y, costs, gamma), p_mu, p_nu
    )
    np.testing.assert_allclose(g_mu, fd_mu, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(g_nu, fd_nu, rtol=1e-5, atol=1e-8)
    # the sign convention: λ2 enters with a minus, so its gradient is −E[(1 − e)φ(y)]
    assert not np.allclose(g_nu, -fd_nu, atol=1e-6)


def test_log_partition_gradient_matches_finite_differences_and_dominates_exp_form():
    p_mu, p_nu, phi_x, phi_y, costs = _small_dual_problem(1)
    gamma = 0.5
    value, g_mu, g_nu = log_partition_dual(p_mu, p_nu, phi_x, phi_y, costs, gamma)
    fd_mu, fd_nu = _finite_difference(
        lambda a, b: log_partition_dual(a, b, phi_x, phi_y, costs, gamma)[0], p_mu, p_nu
    )
    np.testing.assert_allclose(g_mu, fd_mu, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(g_nu, fd_nu, rtol=1e-5, atol=1e-8)
    # optimising the exp form over a constant shift can only raise it
    assert value >= dual_objective(p_mu, p_nu, phi_x, phi_y, costs, gamma) - 1e-12


def test_log_partition_form_is_finite_where_the_exp_form_overflows():
    p_mu, p_nu, phi_x, phi_y, costs = _small_dual_problem(2)
    p_mu = 1e4 * np.abs(p_mu)  # λ1 − λ2 − C ≫ 700 γ
    value, g_mu, g_nu = log_partition_dual(p_mu, p_nu, phi_x, phi_y, costs, 1e-3)
    assert np.isfinite(value) and np.isfinite(g_mu).all() and np.isfinite(g_nu).all()
    with pytest.raises(RuntimeWarning):
        dual_objective(p_mu, p_nu, phi_x, phi_y, costs, 1e-3)


# ---------------------------------------------------------------------------------------------
# estimate_wd: accuracy against POT, weak duality, scaling
# ---------------------------------------------------------------------------------------------

ACCURACY_CASES = [
    # (d, n, m, shift, scale, gamma as a fraction of the mean cost, cost)
    (1, 150, 120, 0.0, 1.0, 0.1, "sqeuclidean"),
    (1, 100, 100, 3.0, 1.0, 0.05, "sqeuclidean"),
    (2, 200, 150, 0.5, 1.0, 0.05, "sqeuclidean"),
    (2, 100, 100, 2.0, 100.0, 0.3, "sqeuclidean"),
    (2, 120, 80, 5.0, 1e-3, 1.0, "sqeuclidean"),
    (5, 100, 100, 1.0, 1.0, 0.05, "sqeuclidean"),
    (10, 200, 200, 0.5, 10.0, 0.1, "sqeuclidean"),
    (10, 100, 150, 2.0, 1.0, 2.0, "sqeuclidean"),
    (3, 100, 100, 1.0, 50.0, 0.1, "l2"),
    (3, 100, 100, 1.0, 1.0, 0.1, "l1"),
]


@pytest.mark.parametrize("d,n,m,shift,scale,gamma_rel,cost", ACCURACY_CASES)
def test_estimate_wd_matches_the_exact_value_and_stays_below_it(
    d, n, m, shift, scale, gamma_rel, cost
):
    rng = np.random.default_rng(d * 1000 + n)
    x = scale * rng.standard_normal((n, d))
    y = scale * (rng.standard_normal((m, d)) + shift * np.eye(d)[0])
    gamma = gamma_rel * float(cost_matrix(x, y, cost).mean())
    exact = exact_wd(x, y, gamma, cost)
    est = estimate_wd(x, y, gamma=gamma, cost=cost)
    assert abs(est - exact) <= 0.01 * exact  # the contract is 5%; measured ≤ 0.02%
    assert est <= exact * (1 + 1e-6)  # weak duality: a dual value never exceeds the primal


def test_estimate_wd_is_exactly_equivariant_to_scale_and_shift():
    rng = np.random.default_rng(3)
    x, y = rng.standard_normal((40, 3)), rng.standard_normal((30, 3)) + 1.0
    base = estimate_wd(x, y, gamma=0.2, steps=50)
    for s in (1024.0, 137.3):  # WD_γ(sC) = s · WD_{γ/s}(C)
        scaled = estimate_wd(s * x, s * y, gamma=0.2 * s * s, steps=50)
        assert scaled == pytest.approx(s * s * base, rel=1e-9)
        l1 = estimate_wd(s * x, s * y, gamma=0.2 * s, steps=50, cost="l1")
        assert l1 == pytest.approx(s * estimate_wd(x, y, gamma=0.2, steps=50, cost="l1"), rel=1e-9)
    assert estimate_wd(x + 500.0, y + 500.0, gamma=0.2, steps=50) == pytest.approx(base, rel=1e-9)


def test_wd_grows_monotonically_with_shift_and_is_near_zero_for_identical_clouds():
    rng = np.random.default_rng(4)
    x = rng.standard_normal((60, 3))
    e1 = np.eye(3)[0]
    values = [estimate_wd(x, x + t * e1, gamma=0.01, steps=200) for t in (0, 0.25, 0.5, 1, 2, 4)]
    assert all(b > a for a, b in zip(values[:-1], values[1:], strict=True))
    # identical sets: WD_γ ≤ γ log n (the diagonal plan); tiny against a unit shift (≈ 1)
    assert 0 <= values[0] <= 0.01 * np.log(60) + 1e-9
    assert values[0] < 0.05 * values[3]
    assert values[-1] == pytest.approx(16.0, rel=0.05)  # a pure translation costs ‖t‖²


def test_gamma_extremes_in_standardised_units_are_safe_and_sensible():
    rng = np.random.default_rng(5)
    x, y = rng.standard_normal((80, 2)), rng.standard_normal((70, 2)) + [1.0, 0.0]
    costs = cost_matrix(x, y)
    mean_cost = float(costs.mean())
    emd = float(ot.emd2(np.full(80, 1 / 80), np.full(70, 1 / 70), costs))
    small = estimate_wd(x, y, gamma=1e-3 * mean_cost)
    # WD_γ ∈ [OT, OT + γ log min(n, m)] and the estimate is a lower bound of WD_γ
    assert 0.95 * emd <= small <= emd + 1e-3 * mean_cost * np.log(70)
    large = estimate_wd(x, y, gamma=1e3 * mean_cost)
    assert large == pytest.approx(exact_wd(x, y, 1e3 * mean_cost), rel=1e-3)
    assert large <= mean_cost  # WD_∞ = E_{μ⊗ν} C
    tiny = estimate_wd(x, y, gamma=1e-9 * mean_cost, steps=50)
    assert np.isfinite(tiny) and tiny <= emd * (1 + 1e-9)


# ---------------------------------------------------------------------------------------------
# inputs of any scale and dimension
# ---------------------------------------------------------------------------------------------


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("cost", ["sqeuclidean", "l1", "l2"])
def test_hard_inputs_give_finite_values_without_warnings(cost):
    rng = np.random.default_rng(6)
    x = reward_to_go(rng, 80, 0.52)  # d = 1000, values in the hundreds
    y = reward_to_go(rng, 160, 0.50)
    assert x.max() > 300
    cases = {
        "rtg": (x, y),
        "identical": (x, x),
        "near_identical": (x, x + 1e-9 * rng.standard_normal(x.shape)),
        "single_points": (x[:1], y[:1]),
        "point_vs_set": (x[:1], y),
        "all_equal": (np.full((4, 1000), 437.0), np.full((3, 1000), 437.0)),
    }
    for name, (a, b) in cases.items():
        for gamma in (1e-3, 1.0, 1e3):
            value = estimate_wd(a, b, gamma=gamma, cost=cost, steps=30)
            assert np.isfinite(value), (name, gamma)
            assert value >= -1e-9 * float(cost_matrix(a, b, cost).mean() + 1), (name, gamma)
    assert estimate_wd(cases["all_equal"][0], cases["all_equal"][1], gamma=1.0, cost=cost) == 0.0


def test_minibatches_over_pairs_stay_accurate():
    rng = np.random.default_rng(7)
    x, y = rng.standard_normal((300, 2)), rng.standard_normal((300, 2)) + [1.0, 0.0]
    gamma = 0.1 * float(cost_matrix(x, y).mean())
    exact = exact_wd(x, y, gamma)
    reg = WassersteinRegularizer(2, gamma=gamma, steps=300, max_pairs=10_000, batch_size=128)
    value = reg.update(x, y)  # 9·10⁴ pairs > max_pairs: 128 × 128 blocks per step
    assert abs(value - exact) <= 0.02 * exact and value <= exact * (1 + 1e-6)


@pytest.mark.parametrize(
    "x,y,kwargs,match",
    [
        (np.zeros(3), np.zeros((2, 3)), {}, "2-D"),
        (np.zeros((2, 3)), np.zeros((2, 4)), {}, "same dimension"),
        (np.zeros((2, 3)), np.zeros((2, 3)), {"gamma": 0.0}, "gamma"),
        (np.zeros((2, 3)), np.zeros((2, 3)), {"gamma": -1.0}, "gamma"),
        (np.zeros((2, 3)), np.zeros((2, 3)), {"gamma": float("nan")}, "gamma"),
        (np.zeros((2, 3)), np.zeros((2, 3)), {"cost": "cosine"}, "unknown cost"),
        (np.array([[0.0, np.nan]]), np.zeros((2, 2)), {}, "NaN"),
        (np.zeros((2, 2)), np.array([[np.inf, 0.0]]), {}, "NaN or infinite"),
        (np.zeros((0, 2)), np.zeros((2, 2)), {}, "at least one point"),
    ],
)
def test_estimate_wd_rejects_bad_inputs(x, y, kwargs, match):
    kwargs = {"gamma": 1.0, **kwargs}
    with pytest.raises(ValueError, match=match):
        estimate_wd(x, y, **kwargs)


# ---------------------------------------------------------------------------------------------
# the stateful regulariser of the BGES master
# ---------------------------------------------------------------------------------------------


def test_warm_start_begins_closer_to_the_optimum():
    rng = np.random.default_rng(8)
    x, y = rng.standard_normal((60, 3)), rng.standard_normal((50, 3)) + [1.0, 0.0, 0.0]
    gamma = 0.02 * float(cost_matrix(x, y).mean())
    exact = exact_wd(x, y, gamma)
    cold_start = WassersteinRegularizer(3, gamma=gamma, steps=0).update(x, y)  # p = 0
    reg = WassersteinRegularizer(3, gamma=gamma, steps=20)
    first = reg.update(x, y)
    reg.steps = 0
    warm_start = reg.update(x, y)  # the value at the warm-started p, before any step
    reg.steps = 20
    second = reg.update(x, y)
    assert cold_start < first == pytest.approx(warm_start, rel=1e-12)
    assert exact - warm_start < 0.5 * (exact - cold_start)
    assert first < second <= exact * (1 + 1e-6)
    cold = WassersteinRegularizer(3, gamma=gamma, steps=20, warm_start=False)
    cold.update(x, y)
    assert cold.update(x, y) == pytest.approx(first, rel=1e-12)  # no memory without warm start


def test_a_warm_start_keeps_the_test_functions_the_same_functions():
    """An update with zero steps on new data in the same region leaves λ1, λ2 unchanged at
    fixed points (the feature frame is kept); after the data moves out of the frame they keep
    their values at the update's own points (p re-fitted in the new frame)."""
    rng = np.random.default_rng(12)
    x, y = rng.standard_normal((80, 5)), rng.standard_normal((160, 5)) + 0.5
    reg = WassersteinRegularizer(5, gamma=0.5, num_features=300, steps=200, warm_start="function")
    reg.update(x, y)
    probe = 1.5 * rng.standard_normal((30, 5))
    before = reg.lambda1(probe), reg.lambda2(probe)
    assert np.abs(before[0]).max() > 1.0
    reg.steps = 0
    for x_new in (x + 0.05, 1.1 * x):  # the pooled centre and radius move, within the frame
        frame = reg.frame
        reg.update(x_new, y + 0.05)
        assert reg.frame is frame and reg.kept == "ascent"
        np.testing.assert_allclose(reg.lambda1(probe), before[0], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(reg.lambda2(probe), before[1], rtol=1e-9, atol=1e-9)
    # data that left the frame: the carry-over into a new frame (the start of the ascent;
    # with zero steps the update itself then keeps p = 0, which beats it on these points)
    moved_x, moved_y = 1.7 * x, 1.7 * y
    points = np.concatenate([moved_x, moved_y])
    at_points = reg.lambda1(points), reg.lambda2(points)
    center, scale = pooled_standardization(moved_x, moved_y)
    assert not reg.frame.holds(center, scale)
    new_frame = Frame.fit(center, scale, points.shape[0], reg.bandwidth)
    reg._carry_over(new_frame, 2.0 * reg.cost_scale, points, np.random.default_rng(0))
    reg.frame, reg.cost_scale = new_frame, 2.0 * reg.cost_scale
    np.testing.assert_allclose(reg.lambda1(points), at_points[0], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(reg.lambda2(points), at_points[1], rtol=1e-6, atol=1e-6)


def test_a_relative_warm_start_moves_the_test_functions_with_the_data():
    """warm_start = "relative" (the default): after the data moves by an affine map z ↦ 2z + 3,
    an update with zero steps gives λ1, λ2 at the moved points the values they had at the
    original ones (the potentials follow the data's frame), not the same functions."""
    rng = np.random.default_rng(13)
    x, y = rng.standard_normal((80, 5)), rng.standard_normal((160, 5)) + 0.5
    reg = WassersteinRegularizer(5, gamma=0.5, num_features=300, steps=200)
    assert reg.warm_start == "relative"
    reg.update(x, y)
    probe = 1.5 * rng.standard_normal((30, 5))
    before = reg.lambda1(probe), reg.lambda2(probe)
    reg.steps = 0
    reg.update(2.0 * x + 3.0, 2.0 * y + 3.0)
    assert reg.kept == "ascent"
    np.testing.assert_allclose(reg.lambda1(2.0 * probe + 3.0), before[0], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(reg.lambda2(2.0 * probe + 3.0), before[1], rtol=1e-9, atol=1e-9)
    assert not np.allclose(reg.lambda1(probe), before[0], atol=1e-3)
    with pytest.raises(ValueError, match="warm_start"):
        WassersteinRegularizer(5, warm_start="hot")


def test_an_update_that_keeps_p_zero_is_flagged_flat():
    """Test functions fitted on one sample can score a fresh sample worse than p = 0; the
    update then keeps p = 0, every WD score ties and the regulariser says so."""
    rng = np.random.default_rng(0)
    reg = WassersteinRegularizer(5, gamma=0.5, num_features=300, steps=200, warm_start="function")
    reg.update(rng.normal(0, 1, (80, 5)), rng.normal(0.5, 1, (160, 5)))
    assert not reg.flat and reg.kept == "ascent"
    reg.steps = 0
    x = rng.normal(0.1, 1, (80, 5))
    value = reg.update(x, rng.normal(0.55, 1, (160, 5)))
    assert reg.kept == "zero" and reg.flat
    assert value > 0 and np.ptp(reg.scores(x)) == 0.0


def test_scores_average_to_the_estimate_and_rank_distance():
    rng = np.random.default_rng(9)
    ref = rng.standard_normal((160, 4))
    x = 0.3 * rng.standard_normal((80, 4))
    x[7] += [6.0, 0.0, 0.0, 0.0]  # one perturbed policy far from the reference
    reg = WassersteinRegularizer(4, gamma=0.5, steps=100)
    value = reg.update(x, ref)
    scores = reg.scores(x)
    assert scores.shape == (80,)
    assert scores.mean() == pytest.approx(value, rel=1e-12)
    assert int(np.argmax(scores)) == 7
    nearer, farther = x.copy(), x.copy()
    nearer[:, 1] += 0.5
    farther[:, 1] += 3.0
    assert reg.scores(farther).mean() > reg.scores(nearer).mean()
    with pytest.raises(RuntimeError):
        WassersteinRegularizer(4).scores(x)
    with pytest.raises(ValueError, match="dimension"):
        reg.scores(np.zeros((3, 5)))


def test_state_dict_round_trip_continues_bit_for_bit():
    rng = np.random.default_rng(10)
    data = [
        (rng.standard_normal((40, 5)), rng.standard_normal((60, 5)) + 0.3 * k) for k in range(3)
    ]
    data.append((data[2][0] + 6.0, data[2][1] + 6.0))  # leaves the feature frame
    a = WassersteinRegularizer(
        5, gamma=0.3, num_features=200, steps=30, seed=4, max_pairs=1000, warm_start="function"
    )
    a.update(*data[0])
    state = a.state_dict()
    for key, val in state.items():  # arrays and JSON-able scalars only
        assert isinstance(val, np.ndarray) or json.dumps(val), key
    restored_state = json.loads(
        json.dumps({k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in state.items()})
    )
    b = WassersteinRegularizer(5, num_features=200, seed=4)
    b.load_state_dict(restored_state)
    assert b.warm_start == "function"
    np.testing.assert_array_equal(b.scores(data[0][0]), a.scores(data[0][0]))
    for x, y in data[1:]:  # minibatch mode (n·m > max_pairs) uses the restored update count
        assert b.update(x, y) == a.update(x, y)
        np.testing.assert_array_equal(b.scores(x), a.scores(x))
    np.testing.assert_array_equal(b.p_mu, a.p_mu)
    np.testing.assert_array_equal(b.p_nu, a.p_nu)
    with pytest.raises(ValueError, match="seed"):
        WassersteinRegularizer(5, num_features=200, seed=5).load_state_dict(state)
    with pytest.raises(ValueError, match="lacks keys"):
        b.load_state_dict({"kind": "wd"})


def test_relative_gamma_is_gamma_in_units_of_the_mean_cost():
    rng = np.random.default_rng(11)
    x, y = 300.0 * rng.standard_normal((50, 6)), 300.0 * (rng.standard_normal((40, 6)) + 0.5)
    mean_cost = float(cost_matrix(x, y).mean())
    relative = WassersteinRegularizer(6, gamma=0.1, steps=100, relative_gamma=True)
    value = relative.update(x, y)
    assert value == pytest.approx(estimate_wd(x, y, gamma=0.1 * mean_cost, steps=100), rel=1e-9)
    again = WassersteinRegularizer(6, gamma=0.1, steps=100, relative_gamma=True)
    assert again.update(x / 300.0, y / 300.0) == pytest.approx(value / 9e4, rel=1e-9)


def test_fit_points_fits_the_dual_on_a_subsample_and_scores_every_point():
    """``fit_points`` = K: a side of more than K points is replaced by K of them drawn from
    the update's stream (so the update is the full fit on that subsample), a side of at most K
    is used whole without a draw (the full fit, bit for bit), and every x is scored."""
    rng = np.random.default_rng(11)
    updates = [
        (rng.standard_normal((120, 4)) + 0.4 * k, rng.standard_normal((200, 4))) for k in range(2)
    ]
    kw = {"gamma": 0.5, "num_features": 100, "steps": 40, "seed": 3}
    whole, capped = WassersteinRegularizer(4, **kw), WassersteinRegularizer(4, fit_points=200, **kw)
    for x, y in updates:
        assert capped.update(x, y) == whole.update(x, y)  # K = m = 200: nothing drawn
        np.testing.assert_array_equal(capped.scores(x), whole.scores(x))

    x, y = updates[0]
    sub = WassersteinRegularizer(4, fit_points=50, **kw)
    draws = np.random.default_rng([3, 0])  # the first update's stream
    rows, cols = sample_indices(draws, 120, 50), sample_indices(draws, 200, 50)
    on_subsample = WassersteinRegularizer(4, **kw)
    assert sub.update(x, y) == on_subsample.update(x[rows], y[cols])
    np.testing.assert_array_equal(sub.p_mu, on_subsample.p_mu)
    scores = sub.scores(x)
    assert scores.shape == (120,)
    np.testing.assert_allclose(scores[[0, 5]], sub.scores(x[[0, 5]]), rtol=1e-12)
    state = sub.state_dict()
    assert state["fit_points"] == 50
    del state["fit_points"]  # a state saved before the key existed: every point
    restored = WassersteinRegularizer(4, fit_points=50, **kw)
    restored.load_state_dict(state)
    assert restored.fit_points == 0
    with pytest.raises(ValueError, match="fit_points"):
        WassersteinRegularizer(4, fit_points=-1)
