"""The ES rollout loop without gymnasium's per-step wrappers and allocations
(:func:`bges.envs.make.lean_step`, ``act_into``) returns bit for bit what the plain loop
``env.step(policy.act((obs - mean) / std))`` returns."""

from __future__ import annotations

import gymnasium as gym
import nan_env  # noqa: F401  (registers nan_env/NaNPoint-v0)
import numpy as np
import pytest

from bges.behavior.embeddings import Trajectory, embed, get_embedding
from bges.envs import POINT_ID
from bges.envs.make import lean_step, make_env
from bges.es.policies import LinearPolicy, MLPPolicy, RunningStat, make_policy
from bges.es.rollout import rollout

pytestmark = pytest.mark.unit


def _plain_rollout(env, policy, theta, mean, std, horizon, seed, embedding):
    """The loop as it was: gymnasium's wrapped step, an action allocated every step."""
    policy.set_params(theta)
    obs, _ = env.reset(seed=seed)
    observations, actions, rewards = [obs], [], []
    data = getattr(env.unwrapped, "data", None)

    def position():
        return np.zeros(2) if data is None else data.qpos[:2].copy()

    positions = [position()]
    for _ in range(horizon):
        action = policy.act((obs - mean) * (1.0 / std))
        obs, reward, terminated, truncated, _ = env.step(action)
        observations.append(obs), actions.append(action), rewards.append(reward)
        positions.append(position())
        if not np.isfinite(reward) or terminated or truncated:
            break
    traj = Trajectory(np.array(observations), np.array(actions), np.array(rewards),
                      np.array(positions))  # fmt: skip
    finite = bool(np.isfinite(traj.observations).all() and np.isfinite(rewards).all())
    stat = RunningStat.from_batch(traj.observations[:-1] if finite else traj.observations[:0])
    total = float(np.sum(rewards)) if finite else float("nan")
    return total, len(rewards), embed(embedding, traj, horizon), stat.to_array()


@pytest.mark.parametrize(
    ("env_id", "horizon", "policy", "embedding"),
    [
        ("Swimmer-v5", 300, "linear", "reward_to_go"),
        ("Hopper-v5", 300, "mlp", "actions"),  # episodes end early (terminated)
        (POINT_ID, 50, "linear", "positions"),
        ("nan_env/NaNPoint-v0", 20, "linear", "reward_to_go"),  # a NaN return
    ],
)
def test_the_lean_loop_returns_what_the_plain_loop_returns_bit_for_bit(
    env_id, horizon, policy, embedding
):
    env = make_env(env_id, horizon)
    obs_dim = env.observation_space.shape[0]
    space = env.action_space
    pol = make_policy(policy, obs_dim, space.shape[0], space.low, space.high, (16, 16))
    rng = np.random.default_rng(0)
    mean, std = rng.standard_normal(obs_dim), 0.5 + rng.random(obs_dim)
    emb = get_embedding(embedding)
    for seed in range(3):
        theta = 0.5 * rng.standard_normal(pol.num_params)
        lean = rollout(env, pol, theta, mean, std, horizon, seed, emb)
        total, length, embedding_, stat = _plain_rollout(
            env, pol, theta, mean, std, horizon, seed, emb
        )
        assert lean.length == length
        assert np.array_equal(lean.episode_return, total, equal_nan=True)
        assert np.array_equal(lean.embedding, embedding_, equal_nan=True)
        assert np.array_equal(lean.obs_stat, stat)


def test_the_lean_step_is_the_unwrapped_one_only_under_gymnasium_s_own_wrappers():
    env = make_env("Swimmer-v5", 10)
    step, copies = lean_step(env)
    assert step == env.unwrapped.step and copies
    other = gym.wrappers.ClipAction(make_env("Swimmer-v5", 10))
    step, copies = lean_step(other)
    assert step == other.step and not copies


@pytest.mark.parametrize("policy", ["linear", "mlp"])
def test_act_into_is_act_bit_for_bit(policy):
    rng = np.random.default_rng(1)
    low, high = -np.ones(3), np.ones(3)
    pol = make_policy(policy, 7, 3, low, high, (8, 8))
    assert isinstance(pol, LinearPolicy | MLPPolicy)
    out = np.empty(3)
    for _ in range(20):
        pol.set_params(rng.standard_normal(pol.num_params))
        obs = 3 * rng.standard_normal(7)
        assert np.array_equal(pol.act_into(obs, out), pol.act(obs))


def test_the_raw_mujoco_rate_is_measured_for_mujoco_envs_only():
    from bges.config import build_config
    from workers.bench import raw_mujoco_steps_per_s

    assert raw_mujoco_steps_per_s(build_config("swimmer", ["horizon=100"]), seconds=0.2) > 0
    nan = build_config("swimmer", ["env=nan_env/NaNPoint-v0", "horizon=20"])
    assert raw_mujoco_steps_per_s(nan, seconds=0.2) is None
