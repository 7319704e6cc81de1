"""PPO-clip (bges.pg.ppo) in one process on a real MuJoCo env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from bges.algorithms import make_algorithm
from bges.config import build_config
from bges.pg.streams import collect_ask

TINY = ["steps_per_iteration=512", "num_streams=4", "ppo_minibatches=8", "eval_every=1"]


def _ppo(*sets: str):
    cfg = build_config("hopper-ppo", [*TINY, *sets])
    learner, _ = make_algorithm(cfg)
    return learner, gym.make(cfg.env)


@pytest.mark.service
def test_the_clip_range_bounds_how_far_an_update_moves_the_policy():
    kls = {}
    for clip in (0.01, 0.2):
        learner, env = _ppo(f"clip_coef={clip}", "ppo_epochs=10")
        ask = learner.ask()
        kls[clip] = learner.tell(ask, collect_ask(env, ask, 1000)).kl
    assert 0 < kls[0.01] < 0.25 * kls[0.2], kls


def test_rewards_are_scaled_by_the_running_std_of_the_discounted_return():
    learner, env = _ppo("reward_scaling=true")
    ask = learner.ask()
    assert ask.return_discount == pytest.approx(0.99)
    res = collect_ask(env, ask, 1000)
    scaled = learner.scaled_rewards(res)
    returns = np.concatenate([c.disc_returns for c in res.chunks])
    for c, r in zip(res.chunks, scaled, strict=True):
        np.testing.assert_allclose(r, np.clip(c.rewards / (returns.std() + 1e-8), -10, 10))
    # a second batch is scaled by the std of both batches' returns, not its own alone
    learner, env = _ppo("reward_scaling=true")
    first_ask = learner.ask()
    first = collect_ask(env, first_ask, 1000)
    learner.tell(first_ask, first)
    second_ask = learner.ask()
    second = collect_ask(env, second_ask, 1000)
    both = np.concatenate([c.disc_returns for r in (first, second) for c in r.chunks])
    alone = np.concatenate([c.disc_returns for c in second.chunks])
    assert abs(both.std() - alone.std()) > 0.01 * both.std()  # the two differ here
    for c, r in zip(second.chunks, learner.scaled_rewards(second), strict=True):
        np.testing.assert_allclose(r, np.clip(c.rewards / (both.std() + 1e-8), -10, 10), rtol=1e-6)
    # G_t = 0.99 G_{t−1} + r_t within an episode
    c = res.chunks[0]
    t = int(np.argmax(~c.terminated[:-1] & ~c.terminated[1:]))
    assert c.disc_returns[t + 1] == pytest.approx(0.99 * c.disc_returns[t] + c.rewards[t + 1])


@pytest.mark.service
def test_ppo_state_round_trips_bit_for_bit():
    a, env = _ppo()
    for _ in range(2):
        ask = a.ask()
        a.tell(ask, collect_ask(env, ask, 1000))
    b, _ = _ppo()
    b.load_state_dict(a.state_dict())
    results = []
    for learner in (a, b):
        ask = learner.ask()
        results.append(learner.tell(ask, collect_ask(gym.make("Hopper-v5"), ask, 1000)))
    assert results[0] == results[1]
