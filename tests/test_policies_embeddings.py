import numpy as np
import pytest

from bges.behavior.embeddings import EMBEDDINGS, Standardizer, Trajectory, get_embedding
from bges.es.policies import LinearPolicy, MLPPolicy, RunningStat, make_policy


def test_merged_running_stats_equal_stats_of_concatenated_data():
    rng = np.random.default_rng(0)
    chunks = [rng.normal(loc=5.0, scale=s, size=(n, 3)) for n, s in [(7, 1), (1, 3), (50, 0.2)]]
    merged = RunningStat.zeros(3)
    for c in chunks:
        merged = merged.merge(RunningStat.from_batch(c))
    data = np.concatenate(chunks)
    assert merged.count == data.shape[0]
    np.testing.assert_allclose(merged.mean, data.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(merged.var, data.var(axis=0), rtol=1e-10)
    packed = RunningStat.from_array(merged.to_array())
    np.testing.assert_array_equal(packed.mean, merged.mean)


def test_std_is_floored_and_empty_stats_are_neutral():
    stat = RunningStat.from_batch(np.ones((10, 2)))
    np.testing.assert_array_equal(stat.std, [1e-2, 1e-2])
    assert RunningStat.zeros(2).merge(stat).count == 10


def test_linear_policy_clips_to_action_bounds():
    pol = LinearPolicy(3, 2, low=np.array([-1.0, -0.5]), high=np.array([1.0, 0.5]))
    pol.set_params(np.arange(6, dtype=float))
    a = pol.act(np.array([1.0, 1.0, 1.0]))
    np.testing.assert_array_equal(a, [1.0, 0.5])
    assert pol.num_params == 6


def test_linear_policy_bias_gives_a_constant_action():
    pol = LinearPolicy(2, 2, low=-np.ones(2), high=np.ones(2), bias=True)
    assert pol.num_params == 6
    pol.set_params(np.array([0, 0, 0, 0, 0.5, -0.25]))
    np.testing.assert_array_equal(pol.act(np.array([3.0, -7.0])), [0.5, -0.25])


def test_mlp_policy_shapes_and_parameter_packing():
    pol = MLPPolicy(4, 2, -np.ones(2), np.ones(2), hidden_sizes=(5, 3))
    assert pol.num_params == 5 * 4 + 5 + 3 * 5 + 3 + 2 * 3 + 2
    theta = pol.initial_params(np.random.default_rng(0))
    pol.set_params(theta)
    a = pol.act(np.ones(4))
    assert a.shape == (2,) and np.all(np.abs(a) <= 1)
    pol.set_params(np.zeros(pol.num_params))
    np.testing.assert_array_equal(pol.act(np.ones(4)), np.zeros(2))


def test_unknown_policy_is_rejected():
    with pytest.raises(ValueError, match="unknown policy"):
        make_policy("cnn", 2, 2, -np.ones(2), np.ones(2))


def _traj(steps: int, obs_dim: int = 3) -> Trajectory:
    obs = np.arange((steps + 1) * obs_dim, dtype=float).reshape(steps + 1, obs_dim)
    pos = np.stack([np.arange(steps + 1, dtype=float), np.zeros(steps + 1)], axis=1)
    return Trajectory(obs, np.ones((steps, 2)), np.arange(1.0, steps + 1), pos)


def test_embeddings_have_fixed_length_and_float32():
    horizon = 6
    for name, fn in EMBEDDINGS.items():
        full, short = fn(_traj(6), horizon), fn(_traj(2), horizon)
        assert full.dtype == np.float32, name
        assert full.shape == short.shape, name


def test_reward_to_go_values_and_zero_padding():
    rtg = get_embedding("reward_to_go")(_traj(3), 5)
    np.testing.assert_array_equal(rtg, [6, 5, 3, 0, 0])


def test_states_repeat_last_state_after_early_end():
    emb = get_embedding("states")(_traj(2, obs_dim=2), 4).reshape(4, 2)
    np.testing.assert_array_equal(emb, [[2, 3], [4, 5], [4, 5], [4, 5]])


def test_positions_are_the_path_in_the_plane_frozen_after_an_end():
    # x = 0, 1, 2 then frozen at 2 (y = 0); s_0's position is not part of the path
    emb = get_embedding("positions")(_traj(2), 4).reshape(4, 2)
    np.testing.assert_array_equal(emb, [[1, 0], [2, 0], [2, 0], [2, 0]])


def test_actions_final_state_and_x_displacement():
    t = _traj(2)
    np.testing.assert_array_equal(get_embedding("actions")(t, 3), [1, 1, 1, 1, 0, 0])
    np.testing.assert_array_equal(get_embedding("final_state")(t, 3), [6, 7, 8])
    # x = 0, 1, 2 then frozen at 2: mean over t=1..3 of x_t - x_0 = (1 + 2 + 2) / 3
    np.testing.assert_allclose(get_embedding("x_displacement")(t, 3), [5 / 3])


def test_embedding_by_callable_and_by_module_path():
    assert get_embedding(len) is len
    fn = get_embedding("bges.behavior.embeddings:final_state")
    assert fn is EMBEDDINGS["final_state"]
    with pytest.raises(ValueError, match="unknown embedding"):
        get_embedding("velocity")
    with pytest.raises(ValueError, match="cannot load"):
        get_embedding("no_such_module:f")


def test_standardizer_gives_the_reference_zero_mean_unit_std():
    rng = np.random.default_rng(0)
    ref = rng.normal([5.0, -300.0, 2.0], [0.1, 40.0, 0.0], size=(50, 3))  # last: constant
    z = Standardizer.fit(ref)(ref)
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=1e-9)
    np.testing.assert_allclose(z.std(axis=0)[:2], 1.0)
    # a coordinate the reference does not vary in is shifted, not divided by ~0
    point = Standardizer.fit(ref)(np.array([5.1, -260.0, 3.0]))
    expected = (np.array([5.1, -260.0]) - ref[:, :2].mean(axis=0)) / ref[:, :2].std(axis=0)
    np.testing.assert_allclose(point, [*expected, 1.0])
    with pytest.raises(ValueError, match=r"\(m, k\) array"):
        Standardizer.fit(np.ones(3))


def test_per_observation_standardizer_standardises_every_state_of_a_states_embedding():
    rng = np.random.default_rng(2)
    obs = rng.normal(size=(6, 3)) * [1.0, 10.0, 100.0]
    traj = Trajectory(obs, np.zeros((5, 1)), np.zeros(5), np.zeros((6, 2)))
    mean, std = np.array([0.5, -1.0, 20.0]), np.array([2.0, 10.0, 100.0])
    z = Standardizer.per_observation(mean, std, 15)(get_embedding("states")(traj, 5))
    np.testing.assert_allclose(z.reshape(5, 3), (obs[1:] - mean) / std, rtol=1e-6)
    with pytest.raises(ValueError, match="not a multiple of obs_dim 3"):
        Standardizer.per_observation(mean, std, 16)
