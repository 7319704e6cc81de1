"""bges/Point-v0 and bges/Quadruped-v0: spaces, reward, the trap's landscape, seeding."""

from __future__ import annotations

import importlib
import pickle
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import bges.envs
from bges.envs import POINT_ID, QUADRUPED_ID, asset_path

POINT_GOAL = np.array([25.0, 0.0])
QUADRUPED_GOAL = np.array([15.0, 0.0])


def rollout(env, policy, seed=0):
    """Run one episode of ``env`` (wrapped, TimeLimit) → (return, last obs, steps, xy path)."""
    obs, _ = env.reset(seed=seed)
    total, steps, path = 0.0, 0, []
    while True:
        obs, reward, terminated, truncated, _ = env.step(
            np.asarray(policy(steps, obs), dtype=np.float32)
        )
        total += reward
        steps += 1
        path.append(obs[0:2].copy())
        if terminated or truncated:
            return total, obs, steps, np.array(path)


def straight(t, obs):
    return (1.0, 0.0)


def go_around(t, obs):
    """Up and out of the U at full diagonal thrust, back down, brake near the goal."""
    ax = 1.0 if t < 43 else -1.0
    ay = 1.0 if t < 12 else (-1.0 if t < 32 else 0.0)
    return (ax, ay)


@pytest.fixture
def point():
    env = gym.make(POINT_ID)
    yield env
    env.close()


@pytest.fixture
def quadruped():
    env = gym.make(QUADRUPED_ID)
    yield env
    env.close()


# --------------------------------------------------------------------- registration


def test_registered_with_time_limits():
    assert gym.spec(POINT_ID).max_episode_steps == 50
    assert gym.spec(QUADRUPED_ID).max_episode_steps == 400
    for env_id, horizon in ((POINT_ID, 50), (QUADRUPED_ID, 400)):
        env = gym.make(env_id)
        assert env.spec.max_episode_steps == horizon
        assert isinstance(env, gym.wrappers.TimeLimit) or any(
            isinstance(w, gym.wrappers.TimeLimit) for w in _wrappers(env)
        )
        env.close()


def _wrappers(env):
    while isinstance(env, gym.Wrapper):
        yield env
        env = env.env


def test_import_twice_is_silent():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        importlib.reload(bges.envs)
        bges.envs.register_envs()
    assert not [w for w in caught if "bges" in str(w.message)]
    assert POINT_ID in gym.registry and QUADRUPED_ID in gym.registry


def test_assets_ship_inside_the_package():
    pkg_dir = Path(bges.envs.__file__).parent
    for name in ("point.xml", "quadruped.xml"):
        assert Path(asset_path(name)) == pkg_dir / "assets" / name
    with pytest.raises(FileNotFoundError):
        asset_path("missing.xml")


@pytest.mark.parametrize("env_id", [POINT_ID, QUADRUPED_ID])
def test_gymnasium_env_checker(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the usual "Box bound is infinite" notes
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", [POINT_ID, QUADRUPED_ID])
def test_seeded_reset_is_deterministic(env_id):
    a, b = gym.make(env_id), gym.make(env_id)
    obs_a, _ = a.reset(seed=123)
    obs_b, _ = b.reset(seed=123)
    np.testing.assert_array_equal(obs_a, obs_b)
    action = a.action_space.sample()
    np.testing.assert_array_equal(a.step(action)[0], b.step(action)[0])
    obs_c, _ = b.reset(seed=124)
    assert not np.array_equal(obs_a, obs_c)
    a.close()
    b.close()


@pytest.mark.parametrize("env_id", [POINT_ID, QUADRUPED_ID])
def test_pickles(env_id):
    """A pickled env is the same env: same spaces, and from the same seed the same
    observations and rewards under the same actions."""
    env = gym.make(env_id).unwrapped
    clone = pickle.loads(pickle.dumps(env))
    assert clone.observation_space == env.observation_space
    assert clone.action_space == env.action_space
    obs, _ = env.reset(seed=5)
    obs_c, _ = clone.reset(seed=5)
    np.testing.assert_array_equal(obs, obs_c)
    actions = np.random.default_rng(0).uniform(-1, 1, (20, *env.action_space.shape))
    for a in actions:
        step, step_c = env.step(a), clone.step(a)
        np.testing.assert_array_equal(step[0], step_c[0])
        assert step[1] == step_c[1] and step[2] == step_c[2]
    assert not np.array_equal(obs, step[0])  # the actions moved it
    env.close()
    clone.close()


# ---------------------------------------------------------------------------- point


def test_point_spaces(point):
    assert point.observation_space.shape == (6,)
    assert point.observation_space.dtype == np.float64
    assert point.action_space.shape == (2,)
    assert point.action_space.dtype == np.float32
    np.testing.assert_array_equal(point.action_space.low, [-1, -1])
    np.testing.assert_array_equal(point.action_space.high, [1, 1])
    obs, _ = point.reset(seed=0)
    assert obs.shape == (6,) and obs.dtype == np.float64
    assert np.all(np.abs(obs[0:2]) <= 0.1)  # reset noise U(±0.1) on x, y only
    assert obs[2] == 0.0 and obs[5] == 0.0
    obs, reward, terminated, truncated, _ = point.step(point.action_space.sample())
    assert obs.shape == (6,) and obs.dtype == np.float64
    assert isinstance(reward, float) and not terminated and not truncated


@pytest.mark.parametrize("xy", [(0.0, 0.0), (5.0, 1.5), (20.0, -3.0), (25.0, 0.0), (30.0, 6.0)])
def test_point_reward_is_minus_distance(point, xy):
    point.reset(seed=0)
    env = point.unwrapped
    env.set_state(np.array([xy[0], xy[1], 0.0]), np.zeros(3))
    obs, reward, *_ = point.step(np.zeros(2, dtype=np.float32))
    np.testing.assert_allclose(obs[0:3], env.data.qpos)
    np.testing.assert_allclose(reward, -np.linalg.norm(POINT_GOAL - env.data.qpos[0:2]))
    np.testing.assert_allclose(obs[0:2], xy, atol=1e-9)  # at rest with no force: stays


def test_point_straight_push_ends_in_the_trap(point):
    for seed in range(3):
        ret, obs, steps, _ = rollout(point, straight, seed=seed)
        assert steps == 50
        x, y = obs[0], obs[1]
        assert 12.5 < x < 14.0 - 0.3  # in front of the back wall's face (x = 13.7)
        assert abs(y) < 2.0
        assert -800.0 < ret < -750.0


def test_point_going_around_scores_clearly_higher(point):
    trapped, *_ = rollout(point, straight, seed=0)
    ret, obs, steps, path = rollout(point, go_around, seed=0)
    assert steps == 50
    assert ret > -650.0 and ret > trapped + 100.0
    assert obs[0] > 14.3  # got past the back wall
    assert np.max(np.abs(path[:, 1])) > 2.8  # by leaving the U sideways


def test_point_straight_push_is_a_local_maximum():
    env = gym.make(POINT_ID, reset_noise_scale=0.0)  # exact landscape, no start noise
    best, obs, *_ = rollout(env, straight)
    assert obs[0] < 14.0
    # constant lateral deviations: still trapped, never better
    for delta in (0.01, 0.02, 0.05, 0.1):
        for sign in (1.0, -1.0):
            ret, obs, *_ = rollout(env, lambda t, o, d=sign * delta: (1.0, d))
            assert obs[0] < 14.0 and abs(obs[1]) < 2.0
            assert ret < best
    # less thrust is worse
    ret, *_ = rollout(env, lambda t, o: (0.95, 0.0))
    assert ret < best
    # small random per-step perturbations of the action sequence: never better
    rng = np.random.default_rng(0)
    for _ in range(10):
        noise = 0.05 * rng.standard_normal((50, 2))
        ret, obs, *_ = rollout(env, lambda t, o, n=noise: np.clip((1.0, 0.0) + n[t], -1, 1))
        assert obs[0] < 14.0
        assert ret < best
    env.close()


def test_point_a_valley_separates_the_trap_from_the_way_around():
    """Constant sideways thrust either stays in the U or leaves it — and then scores worse."""
    env = gym.make(POINT_ID, reset_noise_scale=0.0)
    trapped, *_ = rollout(env, straight)
    left = 0
    for delta in np.linspace(0.15, 1.0, 18):
        ret, obs, _, path = rollout(env, lambda t, o, d=delta: (1.0, d))
        escaped = obs[0] > 14.3
        left += escaped
        assert ret < trapped, f"constant thrust (1, {delta:.2f}) beats the trap"
        if not escaped:
            assert np.max(np.abs(path[:, 1])) < 1.7  # stayed between the side walls
    assert left >= 10  # most of these do leave the U, only to score worse
    env.close()


def test_point_rotation_never_slows_the_body(point):
    """The MuJoCo-4 failure of the demo model: a spinning hinge must not matter here."""
    env = point.unwrapped
    paths = []
    for rot, spin in ((0.0, 0.0), (1.0, 5.0), (-2.5, -20.0)):
        point.reset(seed=0)
        env.set_state(np.array([0.0, 0.0, rot]), np.array([0.0, 0.0, spin]))
        xy = []
        for _ in range(50):
            obs, *_ = point.step(np.array([1.0, 0.3], dtype=np.float32))
            xy.append(obs[0:2])
        paths.append(np.array(xy))
    np.testing.assert_allclose(paths[1], paths[0], atol=1e-9)
    np.testing.assert_allclose(paths[2], paths[0], atol=1e-9)
    # and from a normal reset the hinge never moves, even against walls
    _, obs, _, _ = rollout(point, lambda t, o: (1.0, 0.05 if t < 30 else -0.05), seed=1)
    assert abs(obs[2]) < 1e-9 and abs(obs[5]) < 1e-9


# ------------------------------------------------------------------------ quadruped


def test_quadruped_model_facts(quadruped):
    env = quadruped.unwrapped
    assert env.model.nbody == 14 and env.model.nq == 15 and env.model.nv == 14
    assert env.model.opt.timestep == pytest.approx(0.01)
    assert env.frame_skip == 5 and env.dt == pytest.approx(0.05)
    np.testing.assert_allclose(env.model.actuator_gear[:, 0], 50.0)


def test_quadruped_spaces(quadruped):
    assert quadruped.observation_space.shape == (113,)
    assert quadruped.observation_space.dtype == np.float64
    assert quadruped.action_space.shape == (8,)
    assert quadruped.action_space.dtype == np.float32
    np.testing.assert_array_equal(quadruped.action_space.low, -np.ones(8))
    np.testing.assert_array_equal(quadruped.action_space.high, np.ones(8))
    obs, _ = quadruped.reset(seed=0)
    assert obs.shape == (113,) and obs.dtype == np.float64
    touched = False
    for _ in range(40):  # it drops onto the floor: contact forces appear, clipped
        obs, reward, terminated, truncated, _ = quadruped.step(np.zeros(8, dtype=np.float32))
        assert not terminated and not truncated
        contacts = obs[29:]
        assert np.all(np.abs(contacts) <= 1.0)
        touched |= bool(np.any(contacts != 0.0))
    assert touched
    assert np.all(contacts[:6] == 0.0)  # the world body's block
    env = quadruped.unwrapped
    np.testing.assert_array_equal(obs[:15], env.data.qpos)
    np.testing.assert_array_equal(obs[15:29], env.data.qvel)
    np.testing.assert_array_equal(contacts, np.clip(env.data.cfrc_ext, -1, 1).ravel())


@pytest.mark.parametrize("xy", [(0.0, 0.0), (2.0, -1.0), (10.0, 3.0), (15.0, 0.0)])
def test_quadruped_reward_is_minus_torso_distance(quadruped, xy):
    quadruped.reset(seed=0)
    env = quadruped.unwrapped
    qpos = env.init_qpos.copy()
    qpos[0:2] = xy
    env.set_state(qpos, np.zeros(env.model.nv))
    obs, reward, *_ = quadruped.step(np.zeros(8, dtype=np.float32))
    torso_xy = env.data.qpos[0:2]
    np.testing.assert_allclose(reward, -np.linalg.norm(QUADRUPED_GOAL - torso_xy))
    np.testing.assert_allclose(obs[0:2], torso_xy)
    np.testing.assert_allclose(torso_xy, xy, atol=0.05)  # dropped in place: barely moves


def _shove(quadruped, y, vx, steps=30):
    """Put the torso at (3, y), throw it towards +x at ``vx``, return the largest x."""
    quadruped.reset(seed=0)
    env = quadruped.unwrapped
    qpos, qvel = env.init_qpos.copy(), env.init_qvel.copy()
    qpos[0:2] = (3.0, y)
    qvel[0] = vx
    env.set_state(qpos, qvel)
    max_x = 3.0
    for _ in range(steps):
        quadruped.step(np.zeros(8, dtype=np.float32))
        max_x = max(max_x, env.data.qpos[0])
    return max_x


@pytest.mark.parametrize("y, vx", [(0.0, 10.0), (0.0, 20.0), (0.8, 20.0), (-0.8, 10.0)])
def test_quadruped_wall_blocks_the_straight_path(quadruped, y, vx):
    assert _shove(quadruped, y, vx) < 4.7  # the back wall's face


def test_quadruped_passes_outside_the_trap(quadruped):
    assert _shove(quadruped, 3.5, 10.0) > 6.0  # same throw beside the trap: no wall


def test_a_deepmind_control_id_validates_headless_without_display_warnings():
    """``shimmy:dm_control/...`` passes the config's env check and builds flat spaces in a
    fresh process without a display, and dm_control's renderer lookup stays silent."""
    import os
    import subprocess
    import sys

    code = (
        "from bges.config import build_config\n"
        "from bges.es.rollout import env_spaces\n"
        "from bges.app.training import check_env\n"
        "cfg = build_config('cheetah-run-trpo')\n"
        "check_env(cfg)\n"
        "print(env_spaces(cfg.env)[:2])\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "MUJOCO_GL")}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "(17, 6)"
    assert "GLFW" not in out.stderr and "DISPLAY" not in out.stderr, out.stderr


def test_mujoco_warnings_are_logged_once_and_leave_no_log_file(tmp_path):
    """gymnasium's HalfCheetah model warns at each compile (``settotalmass``); MuJoCo's own
    handler would print every copy and append it to ``MUJOCO_LOG.TXT`` in the working
    directory. bges logs each distinct warning once a process and writes no file."""
    import subprocess
    import sys

    code = (
        "from bges.es.rollout import make_env\n"
        "for seed in range(3):\n"
        "    make_env('HalfCheetah-v5', 10).reset(seed=seed)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert (out.stdout + out.stderr).count("settotalmass") == 1, out.stdout + out.stderr
    assert "MuJoCo: compiler attribute 'settotalmass'" in out.stderr
