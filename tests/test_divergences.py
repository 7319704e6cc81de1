"""Baseline divergence regularisers (Fig. 6) and the regulariser registry (bges.divergences)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bges.divergences import (
    DIVERGENCES,
    HellingerRegularizer,
    JensenShannonRegularizer,
    KDEDivergenceRegularizer,
    KLRegularizer,
    TVRegularizer,
    divergence_integrand,
    make_regularizer,
)
from bges.es import centered_ranks
from bges.wasserstein import WassersteinRegularizer

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

UPPER_BOUND = {"hellinger": 1.0, "js": math.log(2.0), "tv": 1.0, "kl": math.inf}


def reward_to_go(rng: np.random.Generator, num: int, drift: float, horizon: int = 1000):
    rewards = (
        drift + 0.05 * rng.standard_normal((num, 1)) + 0.3 * rng.standard_normal((num, horizon))
    )
    return np.cumsum(rewards[:, ::-1], axis=1)[:, ::-1]


def _normal_cdf(t: float) -> float:
    return 0.5 * (1.0 + math.erf(t / math.sqrt(2.0)))


def _closed_form_unit_shift() -> dict[str, float]:
    """Divergences between N(0, 1) and N(1, 1) (JS by quadrature)."""
    z = np.linspace(-12.0, 13.0, 200_001)
    p = np.exp(-0.5 * z**2) / math.sqrt(2 * math.pi)
    q = np.exp(-0.5 * (z - 1.0) ** 2) / math.sqrt(2 * math.pi)
    m = 0.5 * (p + q)
    dz = z[1] - z[0]
    js = 0.5 * float(np.sum(p * np.log(p / m)) * dz + np.sum(q * np.log(q / m)) * dz)
    return {
        "kl": 0.5,
        "hellinger": 1.0 - math.exp(-1.0 / 8.0),
        "tv": 2.0 * _normal_cdf(0.5) - 1.0,
        "js": js,
    }


# ---------------------------------------------------------------------------------------------
# the per-point integrand h(ℓ) = 2 f(r) / (1 + r)
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", DIVERGENCES)
def test_integrand_matches_its_generator_and_is_safe(name):
    ell = np.linspace(-8.0, 8.0, 161)
    r = np.exp(ell)
    generator = {
        "kl": r * np.log(r) - r + 1.0,
        "hellinger": 0.5 * (np.sqrt(r) - 1.0) ** 2,
        "tv": 0.5 * np.abs(r - 1.0),
        "js": 0.5 * (r * np.log(r) - (1.0 + r) * np.log(0.5 * (1.0 + r))),
    }[name]
    h = divergence_integrand(ell, name)
    np.testing.assert_allclose(h, 2.0 * generator / (1.0 + r), rtol=1e-9, atol=1e-12)
    assert divergence_integrand(0.0, name) == 0.0
    assert (h >= 0).all()
    extreme = divergence_integrand(np.array([-1e6, -50.0, 50.0, 1e6]), name)
    assert np.isfinite(extreme).all()
    if name != "kl":  # bounded, and a symmetric divergence has a symmetric integrand
        np.testing.assert_allclose(extreme, UPPER_BOUND[name], rtol=1e-9)
        np.testing.assert_allclose(h, h[::-1], rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="unknown divergence"):
        divergence_integrand(ell, "chi2")


# ---------------------------------------------------------------------------------------------
# the KDE regularisers
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", DIVERGENCES)
def test_identical_sets_give_zero(name):
    x = np.random.default_rng(0).standard_normal((50, 3))
    reg = make_regularizer(name, 3)
    assert reg.update(x, x) == 0.0
    np.testing.assert_array_equal(reg.scores(x), np.zeros(50))


@pytest.mark.parametrize("name", DIVERGENCES)
@pytest.mark.parametrize("d", [1, 3])
def test_divergence_grows_with_shift_and_respects_its_range(name, d):
    rng = np.random.default_rng(d)
    x = rng.standard_normal((80, d))
    y0 = rng.standard_normal((160, d))
    reg = make_regularizer(name, d)
    values = [reg.update(x, y0 + t * np.eye(d)[0]) for t in (0.5, 1.0, 2.0, 4.0, 8.0)]
    assert all(b > a for a, b in zip(values[:-1], values[1:], strict=True)), values
    assert all(0 <= v <= UPPER_BOUND[name] for v in values)
    far = reg.update(x, y0 + 100.0 * np.eye(d)[0])  # disjoint supports
    if name == "kl":
        assert far > values[-1]
    else:
        assert far == pytest.approx(UPPER_BOUND[name], rel=0.01)


@pytest.mark.parametrize("name", DIVERGENCES)
def test_one_dimensional_estimates_match_closed_forms(name):
    rng = np.random.default_rng(3)
    x, y = rng.standard_normal((500, 1)), rng.standard_normal((500, 1)) + 1.0
    estimate = make_regularizer(name, 1, bandwidth=0.5).update(x, y)
    assert estimate == pytest.approx(_closed_form_unit_shift()[name], rel=0.1)


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("name", DIVERGENCES)
def test_hard_inputs_are_finite_without_warnings(name):
    rng = np.random.default_rng(4)
    x = reward_to_go(rng, 80, 0.52)  # d = 1000, values in the hundreds
    y = reward_to_go(rng, 160, 0.50)
    reg = make_regularizer(name, 1000)
    cases = [
        (x, y),
        (x, x + 1e-9 * rng.standard_normal(x.shape)),
        (x[:1], y[:1]),
        (x[:1], y),
        (np.full((4, 1000), 437.0), np.full((3, 1000), 437.0)),
        (x, reward_to_go(rng, 160, 0.9)),
    ]
    for a, b in cases:
        value = reg.update(a, b)
        scores = reg.scores(a)
        assert np.isfinite(value) and 0 <= value <= UPPER_BOUND[name]
        assert np.isfinite(scores).all() and (scores >= 0).all()
    assert reg.update(*cases[4]) == 0.0  # all points equal
    assert reg.update(cases[5][0], cases[5][1]) > reg.update(*cases[0])


@pytest.mark.parametrize("name", DIVERGENCES)
def test_scores_average_to_the_estimate_and_flag_outliers(name):
    rng = np.random.default_rng(5)
    ref = rng.standard_normal((160, 2))
    x = rng.standard_normal((80, 2))
    x[11] = [9.0, 9.0]  # one perturbed policy far from the reference
    reg = make_regularizer(name, 2)
    value = reg.update(x, ref)
    scores = reg.scores(x)
    assert scores.shape == (80,)
    assert scores.mean() == pytest.approx(value, rel=1e-12)
    assert int(np.argmax(scores)) == 11
    with pytest.raises(RuntimeError):
        make_regularizer(name, 2).scores(x)


@pytest.mark.parametrize("name", DIVERGENCES)
def test_state_dict_round_trip_continues_identically(name):
    rng = np.random.default_rng(6)
    a = make_regularizer(name, 4, seed=2, max_samples=50)  # subsampling uses the seed
    a.update(rng.standard_normal((70, 4)), rng.standard_normal((60, 4)) + 0.5)
    state = a.state_dict()
    as_json = json.loads(
        json.dumps({k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in state.items()})
    )
    b = make_regularizer(name, 4)
    b.load_state_dict(as_json)
    probe = rng.standard_normal((9, 4))
    np.testing.assert_array_equal(b.scores(probe), a.scores(probe))
    x, y = rng.standard_normal((80, 4)), rng.standard_normal((90, 4))
    assert b.update(x, y) == a.update(x, y)
    np.testing.assert_array_equal(b.scores(x), a.scores(x))
    other = "kl" if name != "kl" else "tv"
    with pytest.raises(ValueError, match="regularizer"):
        make_regularizer(other, 4).load_state_dict(state)


# ---------------------------------------------------------------------------------------------
# registry
# ---------------------------------------------------------------------------------------------


def test_registry_builds_every_regularizer_with_one_configuration():
    config = {"gamma": 0.5, "cost": "sqeuclidean", "num_features": 64, "steps": 5, "seed": 3}
    expected = {
        "wd": WassersteinRegularizer,
        "hellinger": HellingerRegularizer,
        "js": JensenShannonRegularizer,
        "kl": KLRegularizer,
        "tv": TVRegularizer,
    }
    x = np.random.default_rng(7).standard_normal((20, 2))
    for name, cls in expected.items():
        reg = make_regularizer(name, 2, **config)
        assert type(reg) is cls
        assert reg.seed == 3
        assert np.isfinite(reg.update(x, x + 1.0))
    assert make_regularizer("wd", 2, **config).num_features == 64
    assert isinstance(make_regularizer("tv", 2), KDEDivergenceRegularizer)


def test_registry_rejects_unknown_names_and_keywords():
    with pytest.raises(ValueError, match="'wd'.*'hellinger'.*'js'.*'kl'.*'tv'"):
        make_regularizer("mmd", 3)
    with pytest.raises(TypeError):
        make_regularizer("kl", 3, bandwith=1.0)  # typo: not silently dropped
    with pytest.raises(ValueError, match="unknown divergence"):
        KDEDivergenceRegularizer(3, divergence="chi2")
    with pytest.raises(ValueError, match="dimension"):
        make_regularizer("js", 3).update(np.zeros((4, 2)), np.zeros((4, 2)))


def test_hellinger_js_and_tv_scores_rank_points_alike_kl_does_not():
    """Their integrands are increasing functions of |log p/q|, so under rank shaping the
    three give the same ES update (Swimmer runs with them are identical); KL is not even."""
    ell = np.random.default_rng(0).normal(scale=3.0, size=400)
    ell = ell[np.abs(ell) > 1e-3]
    ranks = {n: centered_ranks(divergence_integrand(ell, n)) for n in ("hellinger", "js", "tv")}
    np.testing.assert_array_equal(ranks["js"], ranks["hellinger"])
    np.testing.assert_array_equal(ranks["tv"], ranks["hellinger"])
    kl = centered_ranks(divergence_integrand(ell, "kl"))
    assert not np.array_equal(kl, ranks["hellinger"])
