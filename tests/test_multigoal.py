"""Alg. 8 on bges/Multigoal-v0: the env, the test functions of two policies, the service."""

from __future__ import annotations

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pyarrow.parquet as pq
import pytest

import bges
from bges.algorithms import make_algorithm
from bges.app.cli import eval_main, plot_main, train_main
from bges.behavior.wasserstein import WassersteinRegularizer
from bges.common.checkpoint import load_checkpoint
from bges.config import build_config
from bges.envs import MULTIGOAL_ID
from bges.envs.multigoal import goal_index, multigoal_reward
from bges.pg.repulsion import episodes, pair_scores
from bges.pg.streams import Chunk, PGResults, StreamState, collect_ask

TINY = ["steps_per_iteration=600", "num_streams=4", "iterations=3", "checkpoint_every=1"]


def _metrics(run) -> dict:
    table = pq.read_table(run / "metrics.parquet")
    return {name: table.column(name).to_pylist() for name in table.column_names}


# -- the environment -----------------------------------------------------------------------


def test_the_reward_at_known_states():
    assert multigoal_reward([5.0, 0.0], [0.0, 0.0]) == 0.0  # at a goal, standing still
    assert multigoal_reward([-5.0, 0.0], [0.0, 0.0]) == 0.0
    assert multigoal_reward([0.0, 0.0], [1.0, 0.0]) == pytest.approx(-30.0 - 25.0)
    assert multigoal_reward([4.0, 2.0], [0.5, -0.5]) == pytest.approx(-30 * 0.5 - (1 + 4))
    assert multigoal_reward([-3.0, 0.0], [0.0, 0.0]) == pytest.approx(-4.0)  # nearer g₂
    assert list(goal_index(np.array([[4.0, 1.0], [-0.1, 3.0]]))) == [0, 1]


def test_the_dynamics_clip_the_velocity_and_never_terminate():
    env = gym.make(MULTIGOAL_ID)
    assert env.spec.max_episode_steps == 30
    obs, _ = env.reset(seed=3)
    s = obs.copy()
    nxt, reward, terminated, truncated, _ = env.step(np.array([2.0, -0.25]))
    np.testing.assert_allclose(nxt, s + np.array([1.0, -0.25]))  # the x velocity is clipped
    assert reward == pytest.approx(multigoal_reward(s, [1.0, -0.25]))
    assert not terminated and not truncated
    for _ in range(28):
        *_, terminated, truncated, _ = env.step(np.zeros(2))
        assert not terminated and not truncated
    *_, terminated, truncated, _ = env.step(np.zeros(2))
    assert truncated and not terminated


def test_the_initial_state_has_variance_0_1():
    env = gym.make(MULTIGOAL_ID)
    starts = np.array([env.reset(seed=s)[0] for s in range(4000)])
    assert np.all(np.abs(starts.mean(0)) < 0.03)
    np.testing.assert_allclose(starts.var(0), 0.1, rtol=0.1)


# -- embeddings and test functions ---------------------------------------------------------


def test_the_embedding_is_the_mean_x_displacement():
    horizon, steps = 3, 6  # two episodes of 3 steps
    obs = np.array([[1.0, 0], [2, 0], [4, 0], [0, 0], [-1, 0], [-1, 0]])
    nxt = np.array([[2.0, 0], [4, 0], [7, 0], [-1, 0], [-1, 0], [-3, 0]])
    chunk = Chunk(
        obs=obs,
        next_obs=nxt,
        actions=nxt - obs,
        rewards=np.arange(steps, dtype=float),
        terminated=np.zeros(steps, bool),
        truncated=np.array([False, False, True, False, False, True]),
        episode_returns=np.array([3.0, 12.0]),
        episode_lengths=np.array([3, 3]),
        obs_stat=np.zeros(5),
        state=StreamState(np.zeros(0), np.zeros(2), 0, 2, 0.0),
    )
    ep = episodes(PGResults([chunk], np.zeros(0), np.zeros(0)), horizon)
    np.testing.assert_allclose(ep["embedding"], [(1 + 3 + 6) / 3, (-1 - 1 - 3) / 3])
    np.testing.assert_allclose(ep["returns"], [3.0, 12.0])
    np.testing.assert_allclose(ep["final"], [[7, 0], [-3, 0]])
    chunk = dataclasses.replace(chunk, episode_lengths=np.array([2, 4]))
    with pytest.raises(ValueError, match="exactly horizon"):
        episodes(PGResults([chunk], np.zeros(0), np.zeros(0)), horizon)


def test_the_test_functions_separate_two_behaviours_and_push_them_apart():
    rng = np.random.default_rng(0)
    x, y = rng.normal(-3.0, 0.3, 100), rng.normal(3.0, 0.3, 100)  # π^a left, π^b right
    reg = WassersteinRegularizer(1, gamma=1.0, num_features=200, steps=300, seed=0)
    wd = reg.update(x[:, None], y[:, None])
    shift = y.mean() - x.mean()  # ≈ 6: the optimal map is T(x) = x + shift
    assert wd == pytest.approx(shift**2 + (x.var() + y.var() - 2 * x.std() * y.std()), rel=0.05)
    # the exact Kantorovich potentials have slope 2·(x − T(x)) = −2·shift on both sides:
    # λ1 falls towards π^b on π^a's support, λ2 falls away from π^a on π^b's support
    for z, lam in ((x, reg.lambda1), (y, reg.lambda2)):
        slope = np.polyfit(z, lam(z[:, None]), 1)[0]
        assert slope == pytest.approx(-2 * shift, rel=0.1), slope
    sa, sb = pair_scores(reg, x, y)
    # so π^a's score λ1 rises to the left and π^b's score −λ2 to the right: farther from
    # the other policy scores more
    assert np.corrcoef(-x, sa)[0, 1] > 0.99 and np.corrcoef(y, sb)[0, 1] > 0.99
    # the same behaviours score alike: no push either way
    reg0 = WassersteinRegularizer(1, gamma=1.0, num_features=200, steps=300, seed=0)
    z = rng.normal(0.0, 0.3, 200)
    reg0.update(z[:100, None], z[100:, None])
    sa0, _ = pair_scores(reg0, z[:100], z[100:])
    assert np.ptp(sa0) < 0.1 * np.ptp(sa), (np.ptp(sa0), np.ptp(sa))


# -- the learner and the service -----------------------------------------------------------


def _loop(cfg, n: int) -> list:
    learner, _ = make_algorithm(cfg)
    env = gym.make(cfg.env)
    out = []
    for _ in range(n):
        ask = learner.ask()
        out.append(learner.tell(ask, collect_ask(env, ask, cfg.horizon)))
    return out


def test_the_learner_state_keeps_its_layout_and_resumes_the_loop_bit_for_bit():
    """PairLearner's checkpoint state is the layout of 0.2 (one list of stream dicts per
    policy), and a learner loaded from it goes on as the one that wrote it."""
    cfg = build_config("multigoal", TINY)
    env = gym.make(cfg.env)
    a, _ = make_algorithm(cfg)
    ask = a.ask()
    a.tell(ask, collect_ask(env, ask, cfg.horizon))
    state = a.state_dict()
    assert set(state) == {
        "policies", "pi_opts", "regularizer", "beta", "best_return", "stagnation", "obs_stat",
        "streams", "rng", "iteration", "timesteps_total",
    }  # fmt: skip
    assert [len(m) for m in state["streams"]] == [cfg.num_streams] * 2
    assert all(
        set(s) >= {"physics", "obs", "elapsed", "episode"} for m in state["streams"] for s in m
    )
    b, _ = make_algorithm(cfg)
    b.load_state_dict(state)
    next_a, next_b = a.ask(), b.ask()
    ra = a.tell(next_a, collect_ask(env, next_a, cfg.horizon))
    rb = b.tell(next_b, collect_ask(env, next_b, cfg.horizon))
    assert ra == rb


def test_a_service_run_repeats_the_one_process_loop_and_resumes_bit_for_bit(ray_session, tmp_path):
    from workers.driver import train

    cfg = build_config("multigoal", TINY)
    full, part = tmp_path / "full", tmp_path / "part"
    train(cfg, full, progress=False)
    local = _loop(cfg, 3)
    a = _metrics(full)
    assert a["embedding_a"] == [r.embedding_a for r in local]
    assert a["wd_estimate"] == [r.wd_estimate for r in local]
    assert a["eval_return"] == [r.eval_return for r in local]
    iteration, state, _ = load_checkpoint(full / "checkpoints" / "ckpt-000002")
    train(cfg, part, state=state, start_iteration=iteration, progress=False)
    b = _metrics(part)
    assert b["iteration"] == [3]
    assert b["embedding_b"][0] == a["embedding_b"][2] and b["policy_loss"][0] == a["policy_loss"][2]


def test_repulsion_sends_the_two_policies_to_different_goals(ray_session, tmp_path, capsys):
    """A real run of the shipped config (β = 5, seed 0), its first 40 of 100 iterations: the
    policies are apart by iteration 10 (fractions right 0.01 / 0.97 there, 0 / 1 from 21 on)."""
    run = tmp_path / "run"
    sets = ["--set", "iterations=40"]
    assert train_main(["--config", "multigoal", *sets, "--out", str(run), "--no-progress"]) == 0
    m = _metrics(run)
    right_a, right_b = m["right_a"][-1], m["right_b"][-1]
    assert {round(right_a), round(right_b)} == {0, 1}, (right_a, right_b)
    assert min(right_a, right_b) <= 0.05 and max(right_a, right_b) >= 0.95
    assert m["eval_return"][-1] > -350  # both reached their goal (standing still: −750)
    assert m["wd_estimate"][-1] > 50  # the behaviours are apart: Φ's ≈ ±5, W2² ≈ 100
    capsys.readouterr()
    # the two policies: bges-eval, load_policy, bges-plot
    assert eval_main([str(run), "--episodes", "2"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc["members"]) == {"a", "b"}
    finals = []
    for member in ("a", "b"):
        policy = bges.load_policy(run, member=member)
        env = gym.make(MULTIGOAL_ID)
        obs, _ = env.reset(seed=0)
        for _ in range(30):
            obs, *_ = env.step(policy(obs))
        finals.append(obs)
    assert sorted(goal_index(np.array(finals))) == [0, 1]
    with pytest.raises(ValueError, match="two policies"):
        bges.load_policy(run)
    png = tmp_path / "mg.png"
    assert plot_main([str(run), "-o", str(png), "--multigoal", "--at", "0,20,40"]) == 0
    assert png.stat().st_size > 20_000


def test_bad_repulsion_settings_are_one_line(capsys, tmp_path):
    cases = [
        ("multigoal", ["steps_per_iteration=3200", "num_streams=4"], "multiple of horizon"),
        ("multigoal", ["action_noise=0"], "action_noise must be > 0"),
        ("multigoal", ["activation=sigmoid"], "activation must be one of"),
        ("hopper-trpo", ["activation=relu"], "'activation' is not read by algo = 'trpo'"),
    ]
    for config, sets, needle in cases:
        out = tmp_path / "run"
        args = [a for s in sets for a in ("--set", s)]
        code = train_main(["--config", config, *args, "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and needle in err, err
        assert not out.exists()
    code = plot_main([str(tmp_path), "-o", str(tmp_path / "x.png"), "--multigoal"])
    assert code == 2 and "no config.toml" in capsys.readouterr().err
