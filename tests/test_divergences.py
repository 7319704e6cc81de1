"""Baseline divergence regularisers (Fig. 6) and the regulariser registry
(bges.behavior.divergences)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bges.behavior.divergences import (
    DIVERGENCES,
    HellingerRegularizer,
    JensenShannonRegularizer,
    KDEDivergenceRegularizer,
    KLRegularizer,
    TVRegularizer,
    divergence_integrand,
)
from bges.behavior.regularizers import (
    REGULARIZERS,
    Regularizer,
    make_regularizer,
    regularizer_for,
)
from bges.behavior.wasserstein import WassersteinRegularizer
from bges.es.estimator import centered_ranks

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

UPPER_BOUND = {"hellinger": 1.0, "js": math.log(2.0), "tv": 1.0, "kl": math.inf}


def reward_to_go(rng: np.random.Generator, num: int, drift: float, horizon: int = 1000):
    rewards = (
        drift + 0.05 * rng.standard_normal((num, 1)) + 0.3 * rng.standard_normal((num, horizon))
    )
    return np.cumsum(rewards[:, ::-1], axis=1)[:, ::-1]


def _normal_cdf(t: float) -> float:
    return 0.5 * (1.0 + math.erf(t / math.sqrt(2.0)))


def _closed_form_shift(t: float) -> dict[str, float]:
    """Divergences between N(0, 1) and N(t, 1) (JS by quadrature)."""
    z = np.linspace(-12.0, 12.0 + t, 200_001)
    p = np.exp(-0.5 * z**2) / math.sqrt(2 * math.pi)
    q = np.exp(-0.5 * (z - t) ** 2) / math.sqrt(2 * math.pi)
    m = 0.5 * (p + q)
    dz = z[1] - z[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        js = 0.5 * float(np.nansum(p * np.log(p / m)) * dz + np.nansum(q * np.log(q / m)) * dz)
    return {
        "kl": 0.5 * t * t,
        "hellinger": 1.0 - math.exp(-t * t / 8.0),
        "tv": 2.0 * _normal_cdf(0.5 * t) - 1.0,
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
def test_a_policy_on_a_one_point_reference_scores_zero(name):
    """P_k = Q exactly when the reference is one point at x_k (or every point is equal)."""
    x = np.random.default_rng(0).standard_normal((50, 3))
    reg = make_regularizer(name, 3)
    reg.update(x, x[7:8])
    assert reg.scores(x)[7] == 0.0
    assert (np.delete(reg.scores(x), 7) > 0).all()
    same = np.full((4, 3), 2.5)
    assert reg.update(same, same[:3]) == 0.0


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
def test_scores_on_a_one_point_reference_match_closed_forms(name):
    """With one reference point, score_k = D_f(N(x_k, h²) ‖ N(y, h²)), known in closed form."""
    shifts = np.array([0.5, 1.0, 2.0, 4.0])
    x = np.stack([shifts, np.zeros(4)], axis=1)
    reg = make_regularizer(name, 2, num_samples=8192)
    reg.update(x, np.zeros((1, 2)))
    for shift, score in zip(shifts / reg.kernel_width, reg.scores(x), strict=True):
        assert score == pytest.approx(_closed_form_shift(shift)[name], rel=0.03, abs=2e-3)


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


def test_registry_builds_every_regularizer_from_one_run_config():
    """regularizer_for reads the keys each regulariser uses from one config; the registry's
    names are the ones config validation accepts."""
    from bges.config import make_config
    from bges.validation import REGULARIZERS as CONFIG_NAMES

    expected = {
        "wd": WassersteinRegularizer,
        "hellinger": HellingerRegularizer,
        "js": JensenShannonRegularizer,
        "kl": KLRegularizer,
        "tv": TVRegularizer,
    }
    assert tuple(expected) == REGULARIZERS == CONFIG_NAMES
    x = np.random.default_rng(7).standard_normal((20, 2))
    for name, cls in expected.items():
        cfg = make_config(regularizer=name, gamma=0.5, num_features=64, dual_steps=5, seed=3)
        reg = regularizer_for(cfg, 2)
        assert type(reg) is cls and isinstance(reg, Regularizer)
        assert reg.seed == 3
        assert np.isfinite(reg.update(x, x + 1.0))
    wd = regularizer_for(make_config(num_features=64, dual_steps=5), 2)
    assert (wd.num_features, wd.steps) == (64, 5)
    assert isinstance(make_regularizer("tv", 2), KDEDivergenceRegularizer)


def test_registry_rejects_unknown_names_and_keywords():
    with pytest.raises(ValueError, match="'wd'.*'hellinger'.*'js'.*'kl'.*'tv'"):
        make_regularizer("mmd", 3)
    with pytest.raises(TypeError):
        make_regularizer("kl", 3, bandwith=1.0)  # typo: not silently dropped
    with pytest.raises(TypeError):
        make_regularizer("kl", 3, gamma=1.0)  # a WD keyword: not silently dropped either
    with pytest.raises(ValueError, match="unknown divergence"):
        KDEDivergenceRegularizer(3, divergence="chi2")
    with pytest.raises(ValueError, match="dimension"):
        make_regularizer("js", 3).update(np.zeros((4, 2)), np.zeros((4, 2)))


# ---------------------------------------------------------------------------------------------
# what a per-policy score depends on (Alg. 7 step 5)
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", DIVERGENCES)
def test_a_score_depends_on_the_policy_and_the_reference_alone(name):
    rng = np.random.default_rng(8)
    ref = rng.standard_normal((60, 3))
    x = rng.standard_normal((30, 3)) + 1.0
    crowd = np.concatenate([x[:1], rng.standard_normal((29, 3)) + 4.0])  # others elsewhere
    a, b = make_regularizer(name, 3), make_regularizer(name, 3)
    a.update(x, ref)
    b.update(crowd, ref)
    assert a.scores(x)[0] == b.scores(crowd)[0]


@pytest.mark.parametrize("name", DIVERGENCES)
def test_mirror_image_members_score_alike_and_farther_ones_more(name):
    """A reference symmetric about x = 0 and a population drifted to the right: a member and
    its mirror image score alike (up to the Monte Carlo error), members farther out more."""
    rng = np.random.default_rng(0)
    half = rng.normal([2.0, 0.0], 0.5, (40, 2))
    ref = np.concatenate([half, half * [-1.0, 1.0]])
    members = np.array([[2.5, 1.0], [-2.5, 1.0], [4.5, 1.0], [-4.5, 1.0]])
    x = np.concatenate([members, rng.normal([2.5, 0.0], 0.5, (36, 2))])
    reg = make_regularizer(name, 2)
    reg.update(x, ref)
    near, near_mirror, far, far_mirror = reg.scores(x)[:4]
    assert near_mirror == pytest.approx(near, rel=0.05)
    assert far_mirror == pytest.approx(far, rel=0.05)
    assert min(far, far_mirror) > 1.2 * max(near, near_mirror)


@pytest.mark.parametrize("name", (*DIVERGENCES, "wd"))
def test_going_back_to_the_reference_scores_less_than_staying_or_going_further(name):
    """The population (200 policies) sits 2 units from the reference: a member back at the
    reference's centre scores least, one that went 1 unit further out scores most."""
    rng = np.random.default_rng(1)
    ref = rng.normal(0.0, 1.0, (80, 2))
    population = rng.normal([2.0, 0.0], 0.5, (197, 2))
    x = np.concatenate([[[0.0, 0.0], [2.0, 0.0], [3.0, 0.0]], population])
    reg = make_regularizer(name, 2, **({"gamma": 0.1, "steps": 300} if name == "wd" else {}))
    reg.update(x, ref)
    back, stayed, further = reg.scores(x)[:3]
    assert back < stayed < further


@pytest.mark.parametrize("name", (*DIVERGENCES, "wd"))
def test_far_apart_supports_in_high_dimension_saturate_all_but_kl_and_wd(name):
    """d = 400, a population 30 kernel widths from the reference: Hellinger, JS and TV sit at
    their maxima and no longer tell a far policy from a farther one (their scores tie, so
    they give ES no signal); KL keeps growing with the squared distance and the WD with the
    transport cost, which is the paper's argument for the WD (App. A.1)."""
    d = 400
    rng = np.random.default_rng(2)
    ref = rng.standard_normal((100, d))
    direction = np.ones(d) / math.sqrt(d)
    offsets = np.array([900.0, 1000.0, 1200.0, 1500.0])
    x = np.concatenate(
        [offsets[:, None] * direction, 1000.0 * direction + rng.standard_normal((36, d))]
    )
    reg = make_regularizer(name, d, **({"steps": 300} if name == "wd" else {}))
    reg.update(x, ref)
    scores = reg.scores(x)[:4]
    if name in UPPER_BOUND and math.isfinite(UPPER_BOUND[name]):
        np.testing.assert_allclose(scores, UPPER_BOUND[name], rtol=1e-12)
    else:
        assert (np.diff(scores) > 0).all(), scores


def test_hellinger_js_and_tv_rank_alike_only_on_a_one_point_reference():
    """Against one reference point every f-divergence between P_k and Q is an increasing
    function of ‖x_k − y‖ / h, so under rank shaping Hellinger, JS, TV (and KL) give the same
    ES update. Against a spread-out reference they weigh the two sides of the mixture
    differently and their rankings part (so their runs differ)."""
    rng = np.random.default_rng(3)
    x = rng.permutation(np.linspace(0.1, 3.0, 30))[:, None]
    refs = {
        "point": np.zeros((1, 1)),
        "clouds": np.concatenate([rng.normal(-2, 0.3, (30, 1)), rng.normal(2, 1.0, (30, 1))]),
    }
    ranks = {}
    for reference, ref in refs.items():
        for name in DIVERGENCES:
            reg = make_regularizer(name, 1, num_samples=4096)
            reg.update(x, ref)
            ranks[reference, name] = centered_ranks(reg.scores(x))
    for name in ("js", "tv", "kl"):
        np.testing.assert_array_equal(ranks["point", name], ranks["point", "hellinger"])
    assert not np.array_equal(ranks["clouds", "tv"], ranks["clouds", "hellinger"])
    assert not np.array_equal(ranks["clouds", "js"], ranks["clouds", "tv"])
