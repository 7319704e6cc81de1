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
from bges.envs.mujoco_steps import direct_step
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
        ("Walker2d-v5", 200, "linear", "reward_to_go"),
        ("HalfCheetah-v5", 100, "mlp", "actions"),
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


def test_the_lean_step_is_direct_or_unwrapped_only_under_gymnasium_s_own_wrappers():
    env = make_env("Swimmer-v5", 10)
    step, copies = lean_step(env)
    assert step.__module__ == "bges.envs.mujoco_steps" and copies  # the direct step
    ant = make_env("Ant-v5", 10)  # observes contact forces: gymnasium's own step
    step, copies = lean_step(ant)
    assert step == ant.unwrapped.step and copies
    other = gym.wrappers.ClipAction(make_env("Swimmer-v5", 10))
    step, copies = lean_step(other)
    assert step == other.step and not copies
    assert direct_step(gym.make("Hopper-v5", render_mode="rgb_array").unwrapped) is None


NO_EXCLUDE = "exclude_current_positions_from_observation"


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [
        ("Swimmer-v5", {}),
        ("Swimmer-v5", {NO_EXCLUDE: False, "ctrl_cost_weight": 0.3}),
        ("HalfCheetah-v5", {}),
        ("HalfCheetah-v5", {"forward_reward_weight": 2.0, NO_EXCLUDE: False}),
        ("Hopper-v5", {}),
        ("Hopper-v5", {"terminate_when_unhealthy": False, "healthy_state_range": (-2.0, 2.0)}),
        ("Walker2d-v5", {}),
        ("Walker2d-v5", {"healthy_reward": 0.5, "terminate_when_unhealthy": False}),
    ],
)  # fmt: skip
def test_the_direct_mujoco_step_is_gymnasium_s_step_bit_for_bit(env_id, kwargs):
    """Observation, reward, termination and the whole MuJoCo state after every step, with
    actions up to 3× the action bound (MuJoCo clamps them; Hopper and Walker2d fall, and
    when they do not terminate their velocities pass ±10), over episodes reset with the same
    seeds."""
    reference, direct = (gym.make(env_id, **kwargs).unwrapped for _ in range(2))
    step = direct_step(direct)
    assert step is not None
    rng = np.random.default_rng(2)
    high = reference.action_space.high
    terminations = clipped = 0
    for episode in range(4):
        obs_a, _ = reference.reset(seed=episode)
        obs_b, _ = direct.reset(seed=episode)
        assert np.array_equal(obs_a, obs_b)
        scale = 1.0 + episode * 0.7
        for _ in range(150):
            action = scale * high * rng.uniform(-1, 1, high.shape)
            obs_a, rew_a, term_a, trunc_a, _ = reference.step(action)
            obs_b, rew_b, term_b, trunc_b, info = step(action.copy())
            assert np.array_equal(obs_a, obs_b) and rew_a == rew_b, (env_id, episode)
            assert (term_a, trunc_a, info) == (term_b, trunc_b, {})
            assert np.array_equal(reference.data.qpos, direct.data.qpos)
            assert np.array_equal(reference.data.qvel, direct.data.qvel)
            clipped += bool(np.any(np.abs(reference.data.qvel) > 10))
            if term_a:
                terminations += 1
                break
    if env_id in ("Hopper-v5", "Walker2d-v5"):
        if kwargs.get("terminate_when_unhealthy", True):
            assert terminations > 0  # the health check was exercised
        else:
            assert clipped > 0  # so was the observation's velocity clip
    with pytest.raises(ValueError, match="Action dimension mismatch"):
        step(np.zeros(high.size + 1))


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
    from workers.bench.service import raw_mujoco_steps_per_s

    assert raw_mujoco_steps_per_s(build_config("swimmer", ["horizon=100"]), seconds=0.2) > 0
    nan = build_config("swimmer", ["env=nan_env/NaNPoint-v0", "horizon=20"])
    assert raw_mujoco_steps_per_s(nan, seconds=0.2) is None
