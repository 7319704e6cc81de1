"""The ask/tell strategy (Alg. 7) in one process, on toy problems without environments."""

import numpy as np
import pytest
from toy import rollout_toy

from bges.common.running_stat import RunningStat
from bges.config import from_mapping, make_config
from bges.es.noise import NoiseTable
from bges.es.strategy import BGES


def _cfg(**kw):
    base = dict(
        sigma=0.1,
        lr=0.05,
        l2=0.0,
        num_perturbations=40,
        num_features=200,
        dual_steps=50,
        noise_size=200_000,
        seed=3,
        embedding="final_state",
        obs_norm=False,
        beta_schedule="constant",
    )
    base.update(kw)
    return make_config(**base)


def _run(strategy, noise, reward_fn, embed_fn, iterations):
    infos = []
    for _ in range(iterations):
        ask = strategy.ask()
        infos.append(strategy.tell(ask, rollout_toy(ask, noise, reward_fn, embed_fn)))
    return infos


def test_es_solves_a_20d_quadratic():
    target = np.linspace(-1.0, 1.0, 20)
    noise = NoiseTable.from_seed(20, size=200_000, seed=0)
    s = BGES(_cfg(algo="es"), 20, obs_dim=1, noise=noise)

    def reward(t):
        return -float(np.sum((t - target) ** 2))

    start = reward(s.theta)
    _run(s, noise, reward, lambda t: t[:2], 300)
    assert reward(s.theta) > 0.01 * start  # 99 % of the initial gap closed
    np.testing.assert_allclose(s.theta, target, atol=0.15)


def test_ask_tell_is_deterministic_for_a_seed():
    noise = NoiseTable.from_seed(5, size=100_000, seed=0)
    thetas = []
    for _ in range(2):
        s = BGES(_cfg(beta=0.5), 5, obs_dim=1, noise=noise)
        _run(s, noise, lambda t: -float(np.sum(t**2 - t)), lambda t: t[:2], 5)
        thetas.append(s.theta)
    np.testing.assert_array_equal(thetas[0], thetas[1])
    s = BGES(_cfg(beta=0.5, seed=4), 5, obs_dim=1, noise=noise)
    _run(s, noise, lambda t: -float(np.sum(t**2 - t)), lambda t: t[:2], 5)
    assert not np.array_equal(s.theta, thetas[0])


def test_repulsion_pushes_the_embedding_away_from_the_reference():
    """β > 0 with a flat reward: the policy's embedding moves away from where it was."""
    noise = NoiseTable.from_seed(4, size=100_000, seed=0)
    s = BGES(_cfg(beta=1.0, lr=0.05), 4, obs_dim=1, noise=noise)
    _run(s, noise, lambda t: 0.0, lambda t: t[:2], 30)
    assert np.linalg.norm(s.theta[:2]) > 0.5


def test_beta_zero_ignores_the_behaviour_and_beta_positive_does_not():
    """β = 0 is vanilla ES: the run does not depend on the embedding (nor builds a
    regulariser); with β = 0.5 the same two embeddings give two different runs."""
    noise = NoiseTable.from_seed(4, size=100_000, seed=0)

    def reward(t):
        return -float(np.sum((t - 0.3) ** 2))

    thetas = {}
    for beta in (0.0, 0.5):
        for name, embed in (("head", lambda t: t[:2]), ("tail", lambda t: 5.0 * t[2:] ** 2)):
            s = BGES(_cfg(beta=beta), 4, obs_dim=1, noise=noise)
            infos = _run(s, noise, reward, embed, 10)
            thetas[beta, name] = s.theta
            assert (s.regularizer is None) == (beta == 0.0)
            assert beta != 0.0 or all(info.wd_flat == 0 for info in infos)
    assert np.linalg.norm(thetas[0.0, "head"]) > 0.1  # ES moved θ toward the optimum
    np.testing.assert_array_equal(thetas[0.0, "head"], thetas[0.0, "tail"])
    assert not np.allclose(thetas[0.5, "head"], thetas[0.5, "tail"], atol=1e-6)


def test_an_iteration_whose_behaviour_scores_all_tie_is_counted():
    """With no dual steps λ1 stays 0: every WD score ties, β does nothing, and each
    iteration's wd_flat says so; with dual steps (γ small against the costs) the scores
    carry signal."""
    noise = NoiseTable.from_seed(4, size=100_000, seed=0)
    for steps, flat in ((0, 1), (50, 0)):
        cfg = _cfg(beta=0.5, dual_steps=steps, gamma=0.05, relative_gamma=True)
        s = BGES(cfg, 4, obs_dim=1, noise=noise)
        infos = _run(s, noise, lambda t: -float(np.sum(t**2)), lambda t: t[:2], 4)
        assert [info.wd_flat for info in infos] == [flat] * 4
        assert all(info.wd_estimate > 0 for info in infos[1:])


def test_attraction_pulls_the_embedding_toward_a_target_set():
    """β < 0 against expert embeddings (imitation): the embedding moves to the targets."""
    rng = np.random.default_rng(0)
    target = np.array([1.5, -1.0])
    expert = (target + 0.05 * rng.standard_normal((30, 2))).astype(np.float32)
    noise = NoiseTable.from_seed(4, size=100_000, seed=0)
    s = BGES(_cfg(beta=-1.0, lr=0.05), 4, obs_dim=1, noise=noise, expert_embeddings=expert)
    start = np.linalg.norm(s.theta[:2] - target)
    _run(s, noise, lambda t: 0.0, lambda t: t[:2], 80)
    assert np.linalg.norm(s.theta[:2] - target) < 0.25 * start


def test_expert_standardisation_makes_imitation_blind_to_embedding_units():
    """embedding_norm = "expert": rescaling one coordinate of Φ (and of the expert's Φ) by
    1000 leaves the run unchanged; without it the large coordinate dominates the WD."""
    rng = np.random.default_rng(1)
    target = np.array([1.5, -1.0])
    expert = target + 0.05 * rng.standard_normal((30, 2))
    units = np.array([1.0, 1000.0])
    noise = NoiseTable.from_seed(4, size=100_000, seed=0)
    thetas = {}
    for norm in ("expert", "none"):
        for scale in (np.ones(2), units):
            cfg = _cfg(beta=-1.0, lr=0.05, embedding_norm=norm, expert="given")
            s = BGES(cfg, 4, obs_dim=1, noise=noise, expert_embeddings=expert * scale)
            _run(s, noise, lambda t: 0.0, lambda t, scale=scale: t[:2] * scale, 20)
            thetas[norm, scale[1]] = s.theta
    np.testing.assert_allclose(thetas["expert", 1000.0], thetas["expert", 1.0], atol=1e-9)
    assert not np.allclose(thetas["none", 1000.0], thetas["none", 1.0], atol=1e-3)
    start = np.linalg.norm(target)
    assert np.linalg.norm(thetas["expert", 1000.0][:2] - target) < 0.6 * start


def test_observation_standardisation_makes_repulsion_blind_to_state_units():
    """embedding_norm = "obs": measuring one state variable in units 1000 times smaller (in
    Φ and in the running observation statistics alike) leaves a repelled run unchanged;
    without it that variable dominates the WD."""
    noise = NoiseTable.from_seed(4, size=100_000, seed=0)
    thetas = {}
    for norm in ("obs", "none"):
        for scale in (np.ones(2), np.array([1.0, 1000.0])):
            s = BGES(_cfg(beta=0.5, embedding_norm=norm), 4, obs_dim=2, noise=noise)
            s.obs_stat = RunningStat(100.0, np.array([0.2, -0.1]) * scale, 50.0 * scale**2)
            embed = lambda t, scale=scale: (np.tanh(t[:2] + t[2:]) - [0.2, -0.1]) * scale  # noqa: E731
            infos = _run(s, noise, lambda t: -float(np.sum(t**2)), embed, 5)
            assert all(i.wd_estimate != 0.0 for i in infos)
            thetas[norm, scale[1]] = s.theta
    np.testing.assert_allclose(thetas["obs", 1000.0], thetas["obs", 1.0], atol=1e-9)
    assert not np.allclose(thetas["none", 1000.0], thetas["none", 1.0], atol=1e-3)


def test_non_finite_pairs_are_dropped_and_counted():
    noise = NoiseTable.from_seed(3, size=10_000, seed=0)
    s = BGES(_cfg(algo="es", num_perturbations=10), 3, obs_dim=1, noise=noise)
    ask = s.ask()
    res = rollout_toy(ask, noise, lambda t: float(np.sum(t)), lambda t: t[:2])
    res.rewards[1, 0] = np.nan
    res.rewards[3, 1] = np.inf
    info = s.tell(ask, res)
    assert info.dropped_pairs == 2 and s.dropped_pairs_total == 2
    assert np.isfinite(s.theta).all() and info.grad_norm > 0


def test_state_dict_round_trip_continues_bit_for_bit():
    noise = NoiseTable.from_seed(4, size=100_000, seed=0)
    cfg = _cfg(beta=0.5)

    def reward(t):
        return -float(np.sum((t - 1) ** 2))

    a = BGES(cfg, 4, obs_dim=1, noise=noise)
    _run(a, noise, reward, lambda t: t[:2], 3)
    b = BGES(cfg, 4, obs_dim=1, noise=noise)
    b.load_state_dict(a.state_dict())
    _run(a, noise, reward, lambda t: t[:2], 3)
    _run(b, noise, reward, lambda t: t[:2], 3)
    np.testing.assert_array_equal(a.theta, b.theta)


def test_tell_rejects_results_of_another_iteration():
    noise = NoiseTable.from_seed(3, size=10_000, seed=0)
    s = BGES(from_mapping({"algo": "es"}, _cfg()), 3, obs_dim=1, noise=noise)
    ask = s.ask()
    s.tell(ask, rollout_toy(ask, noise, lambda t: 0.0, lambda t: t[:2]))
    with pytest.raises(ValueError, match="iteration 0"):
        s.tell(ask, rollout_toy(ask, noise, lambda t: 0.0, lambda t: t[:2]))


def test_adaptive_beta_rises_when_stuck_and_falls_on_progress():
    noise = NoiseTable.from_seed(4, size=100_000, seed=0)
    cfg = _cfg(beta=0.3, beta_schedule="adaptive", beta_patience=2, beta_step=0.1)
    s = BGES(cfg, 4, obs_dim=1, noise=noise)
    infos = _run(s, noise, lambda t: 0.0, lambda t: t[:2], 9)  # flat: never a new best
    betas = [round(i.beta, 9) for i in infos]
    assert betas[0] == 0.0  # starts as plain ES
    assert betas == sorted(betas) and betas[-1] == 0.3  # rises to its bound, no further
    assert all(i.wd_estimate != 0.0 for i in infos)  # test functions kept warm at β = 0
    # progress (a new best return every iteration) brings β back down
    s.schedule.best_return = -np.inf
    down = _run(s, noise, lambda t: float(np.sum(t)) + 100.0 * s.iteration, lambda t: t[:2], 4)
    assert [round(i.beta, 9) for i in down] == [0.2, 0.1, 0.0, 0.0]


def test_linear_beta_schedule_anneals_to_plain_es():
    noise = NoiseTable.from_seed(4, size=100_000, seed=0)
    cfg = _cfg(beta=0.4, beta_schedule="linear", beta_decay_iters=4)
    s = BGES(cfg, 4, obs_dim=1, noise=noise)
    infos = _run(s, noise, lambda t: float(np.sum(t)), lambda t: t[:2], 6)
    assert [round(i.beta, 9) for i in infos] == [0.4, 0.3, 0.2, 0.1, 0.0, 0.0]
    # at β = 0 the update is exactly vanilla ES's for the same noise and returns
    es = BGES(from_mapping({"algo": "es"}, cfg), 4, obs_dim=1, noise=noise)
    es.load_state_dict(s.state_dict())
    a = _run(s, noise, lambda t: float(np.sum(t)), lambda t: t[:2], 1)[0]
    b = _run(es, noise, lambda t: float(np.sum(t)), lambda t: t[:2], 1)[0]
    assert a.beta == 0.0 and a.wd_estimate != 0.0  # test functions still updated
    np.testing.assert_array_equal(s.theta, es.theta)
    assert a.grad_norm == b.grad_norm


def test_adaptive_beta_state_survives_a_checkpoint():
    noise = NoiseTable.from_seed(4, size=100_000, seed=0)
    cfg = _cfg(beta=0.5, beta_schedule="adaptive", beta_patience=1, beta_step=0.2)
    a = BGES(cfg, 4, obs_dim=1, noise=noise)
    _run(a, noise, lambda t: 0.0, lambda t: t[:2], 3)
    b = BGES(cfg, 4, obs_dim=1, noise=noise)
    b.load_state_dict(a.state_dict())
    assert b.schedule.state_dict() == a.schedule.state_dict()
    ia = _run(a, noise, lambda t: 0.0, lambda t: t[:2], 2)
    ib = _run(b, noise, lambda t: 0.0, lambda t: t[:2], 2)
    assert [i.beta for i in ia] == [i.beta for i in ib]
    np.testing.assert_array_equal(a.theta, b.theta)
