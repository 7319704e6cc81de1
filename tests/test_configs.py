"""Every shipped experiment config validates and runs a tiny iteration (not to convergence)."""

import dataclasses

import numpy as np
import pytest

from bges.algorithms import ES_ALGOS, make_algorithm
from bges.app.training import embedding_dim, load_expert
from bges.behavior.embeddings import get_embedding
from bges.common.tasks import iterate
from bges.config import PACKAGE_DIR, build_config, from_mapping, shipped_configs
from bges.envs.make import run_env
from bges.es.noise import NoiseTable, make_noise
from bges.es.rollout import build_policy, rollout, rollout_ask
from bges.es.strategy import BGES
from bges.pg.streams import collect_ask

TINY = ["num_perturbations=4", "horizon=20", "num_features=50", "dual_steps=5"]
ES_CONFIGS = [n for n in shipped_configs() if build_config(n).algo in ES_ALGOS]
PG_CONFIGS = [n for n in shipped_configs() if n not in ES_CONFIGS]
# one or two tiny iterations of each policy-gradient config (whole episodes for repulsion)
PG_TINY = {
    "repulsion": ["steps_per_iteration=120", "num_streams=2", "dual_steps=5"],
    "trpo": ["steps_per_iteration=256", "num_streams=4", "horizon=64", "wd_states=32",
             "policy_steps=5"],
    "bgpg": ["steps_per_iteration=256", "num_streams=4", "horizon=64", "wd_states=32",
             "dual_steps=5"],
    "ppo": ["steps_per_iteration=256", "num_streams=4", "horizon=64", "ppo_minibatches=4"],
}  # fmt: skip


def test_the_paper_experiments_are_shipped():
    assert {"swimmer", "point", "quadruped", "imitation"} <= set(shipped_configs())


@pytest.mark.service
@pytest.mark.parametrize("name", PG_CONFIGS)
def test_shipped_policy_gradient_config_runs_two_iterations(name):
    algo = build_config(name).algo
    cfg = build_config(name, [*PG_TINY[algo], "eval_every=1"])
    learner, _ = make_algorithm(cfg)
    env = run_env(cfg)
    theta0 = learner.theta.copy()
    for it in range(2):
        info, _ = iterate(learner, lambda ask: collect_ask(env, ask, cfg.horizon))
        assert info.iteration == it + 1 and np.isfinite(info.eval_return)
    assert not np.array_equal(learner.theta, theta0)


@pytest.mark.parametrize("name", ES_CONFIGS)
@pytest.mark.parametrize("algo", ["bges", "es"])
def test_shipped_config_runs_two_iterations(name, algo):
    cfg = build_config(name, [f"algo={algo}"])
    expert = load_expert(cfg.expert)  # its embeddings fix the horizon (reward-to-go length)
    tiny = TINY if expert is None else [t for t in TINY if not t.startswith("horizon")]
    cfg = build_config(name, [*tiny, f"algo={algo}"])
    if expert is not None:
        assert expert.shape[1] == embedding_dim(cfg)
    strategy, infos = _run(cfg, expert, iterations=2)
    for it, info in enumerate(infos):
        assert info.iteration == it + 1 and np.isfinite(info.eval_return)
        assert (info.wd_estimate != 0.0) == (algo == "bges" and cfg.beta != 0.0)
    assert not np.array_equal(strategy.theta, np.zeros_like(strategy.theta))


def _run(cfg, expert, iterations: int):
    """``iterations`` ask/tell steps of ``cfg`` in this process; the strategy and its infos."""
    policy = build_policy(cfg)
    env = run_env(cfg)
    noise = NoiseTable(make_noise(100_000, seed=0), policy.num_params)
    strategy = BGES(cfg, policy.num_params, policy.obs_dim, noise, expert_embeddings=expert)
    embedding = get_embedding(cfg.embedding)
    infos = []
    try:
        for _ in range(iterations):
            ask = strategy.ask()
            res = rollout_ask(env, policy, noise, ask, cfg.horizon, embedding)
            infos.append(strategy.tell(ask, res))
    finally:
        env.close()
    return strategy, infos


def test_point_config_uses_the_paper_hyper_parameters():
    cfg = build_config("point")
    assert (cfg.env, cfg.sigma, cfg.num_prev, cfg.horizon, cfg.num_features) == (
        "bges/Point-v0",
        0.01,
        2,
        50,
        1000,
    )
    # the measured departures from B.2 (see the config's comments)
    assert (cfg.embedding, cfg.beta_schedule, cfg.optimizer) == ("states", "linear", "sgd")
    assert from_mapping({"algo": "es"}, cfg).effective_beta == 0.0


def test_shipped_expert_reproduces_its_returns_above_360():
    """The imitation expert's θ, rolled out again, gives the returns stored with it (> 360)."""
    path = PACKAGE_DIR / "experts" / "swimmer.npz"
    with np.load(path) as npz:
        theta, mean, std = npz["theta"], npz["obs_mean"], npz["obs_std"]
        returns, embeddings = npz["returns"], npz["embeddings"]
    cfg = build_config("imitation")
    env, policy = run_env(cfg), build_policy(cfg)
    emb = get_embedding("reward_to_go")
    seeds = (10_000, 10_007)  # bges-eval's env seeds are 10000, 10001, …: episodes 0 and 7
    try:
        runs = [rollout(env, policy, theta, mean, std, cfg.horizon, s, emb) for s in seeds]
    finally:
        env.close()
    np.testing.assert_allclose([r.episode_return for r in runs], returns[[0, 7]], rtol=1e-6)
    np.testing.assert_allclose(runs[1].embedding, embeddings[7], rtol=1e-5)
    assert returns.shape == (20,) and returns.mean() > 360.0


def test_states_expert_is_the_same_expert_embedded_as_states():
    """swimmer-states.npz: the shipped expert's θ and episodes, embedded as state sequences."""
    with np.load(PACKAGE_DIR / "experts" / "swimmer.npz") as rtg:
        theta, mean, std, returns = rtg["theta"], rtg["obs_mean"], rtg["obs_std"], rtg["returns"]
    with np.load(PACKAGE_DIR / "experts" / "swimmer-states.npz") as npz:
        np.testing.assert_array_equal(npz["theta"], theta)
        np.testing.assert_array_equal(npz["returns"], returns)
        embeddings = npz["embeddings"]
    cfg = build_config("imitation-states")
    assert embeddings.shape == (20, embedding_dim(cfg)) == (20, 8 * cfg.horizon)
    env, policy = run_env(cfg), build_policy(cfg)
    try:  # episode 7 (env seed 10007, as above), rolled out again
        run = rollout(env, policy, theta, mean, std, cfg.horizon, 10_007, get_embedding("states"))
    finally:
        env.close()
    np.testing.assert_allclose(run.embedding, embeddings[7], rtol=1e-5, atol=1e-6)


def test_positions_embedding_is_the_simulated_path_of_the_body():
    """On Point the observation starts with qpos (x, y, rot): ``positions`` is that (x, y)."""
    cfg = build_config("point")
    env, policy = run_env(cfg), build_policy(cfg)
    theta = np.random.default_rng(0).normal(0, 0.5, policy.num_params)
    mean, std = np.zeros(policy.obs_dim), np.ones(policy.obs_dim)
    try:
        runs = [
            rollout(env, policy, theta, mean, std, cfg.horizon, 3, get_embedding(name))
            for name in ("positions", "states")
        ]
    finally:
        env.close()
    path = runs[0].embedding.reshape(cfg.horizon, 2)
    np.testing.assert_allclose(path, runs[1].embedding.reshape(cfg.horizon, -1)[:, :2], atol=1e-6)
    assert np.ptp(path[:, 0]) > 0.1  # the body moved, so recorded positions are not zeros


def test_imitation_states_differs_from_imitation_only_in_the_embedding():
    states, paper = build_config("imitation-states"), build_config("imitation")
    assert (states.embedding, states.expert) == ("states", "swimmer-states")
    assert not states.save_embeddings  # 8 000 floats per rollout
    same = dataclasses.replace(states, embedding=paper.embedding, expert=paper.expert)
    assert dataclasses.replace(same, save_embeddings=True) == paper


def _theta(name: str, sets: list[str]) -> np.ndarray:
    """θ after two ask/tell steps of shipped config ``name`` with ``sets`` (and its expert)."""
    cfg = build_config(name, sets)
    return _run(cfg, load_expert(cfg.expert), iterations=2)[0].theta


def test_es_baselines_of_imitation_and_imitation_states_are_the_same_run():
    """ES never reads the embedding or the expert, so one ES run serves both configs."""
    thetas = [_theta(name, [*TINY, "algo=es"]) for name in ("imitation", "imitation-states")]
    np.testing.assert_array_equal(thetas[0], thetas[1])


def test_es_of_swimmer_at_the_imitation_step_sizes_is_the_imitation_es_run():
    """swimmer.sh's es-b3steps (σ = 0.01, η = 0.1, B.3) is imitation.sh's es run."""
    es = _theta("swimmer", [*TINY, "sigma=0.01", "lr=0.1", "algo=es"])
    np.testing.assert_array_equal(es, _theta("imitation", [*TINY, "algo=es"]))


def test_es_of_imitation_at_the_swimmer_step_sizes_is_the_swimmer_es_run():
    """imitation.sh's steps02-es (σ = η = 0.02) is experiments/swimmer.sh's es run."""
    steps = ["sigma=0.02", "lr=0.02"]
    es = _theta("imitation", [*TINY, *steps, "algo=es"])
    np.testing.assert_array_equal(es, _theta("swimmer", [*TINY, "algo=es"]))
    # the attraction does change the run (its expert fixes the horizon at 1000)
    tiny = [t for t in TINY if not t.startswith("horizon")]
    thetas = [_theta("imitation", [*tiny, *steps, f"algo={a}"]) for a in ("bges", "es")]
    assert not np.array_equal(*thetas)


def test_swimmer_config_departures_and_baselines_share_them():
    cfg = build_config("swimmer")
    assert (cfg.env, cfg.num_perturbations, cfg.iterations) == ("Swimmer-v5", 80, 100)
    # the measured departures (see the config's comments and README, Results)
    assert (cfg.embedding, cfg.beta_schedule, cfg.beta_decay_iters) == ("states", "linear", 100)
    assert cfg.dual_steps == 1000
    assert not cfg.save_embeddings
    for name in ("hellinger", "js", "kl", "tv"):  # a baseline changes only the regulariser
        other = build_config("swimmer", [f"regularizer={name}"])
        assert dataclasses.replace(other, regularizer="wd") == cfg
    assert from_mapping({"algo": "es"}, cfg).effective_beta == 0.0


def test_swimmer_divergence_baselines_do_not_read_the_dual_steps():
    """The Hellinger/JS/KL/TV runs made before the config's dual_steps changed stay valid."""
    thetas = {}
    for regularizer in ("kl", "wd"):
        for steps in (1, 1000):
            sets = [*TINY, "num_perturbations=16", f"regularizer={regularizer}"]
            sets.append(f"dual_steps={steps}")
            strategy, _ = _run(build_config("swimmer", sets), None, iterations=3)
            thetas[regularizer, steps] = strategy.theta
    np.testing.assert_array_equal(thetas["kl", 1], thetas["kl", 1000])
    assert not np.array_equal(thetas["wd", 1], thetas["wd", 1000])  # the WD does read them


def test_imitation_with_expert_standardisation_runs_and_changes_the_update():
    """`--set embedding_norm=expert` on the reward-to-go imitation config (a README variant)."""
    tiny = [t for t in TINY if not t.startswith("horizon")]
    thetas = []
    for norm in ("none", "expert"):
        cfg = build_config("imitation", [*tiny, f"embedding_norm={norm}"])
        strategy, infos = _run(cfg, load_expert(cfg.expert), iterations=2)
        assert all(np.isfinite(i.wd_estimate) and i.wd_estimate != 0.0 for i in infos)
        thetas.append(strategy.theta)
    assert not np.array_equal(thetas[0], thetas[1])


def test_swimmer_with_observation_standardisation_runs_and_changes_the_update():
    """`--set embedding_norm=obs` on the Swimmer config (swimmer.sh's obsnorm variant)."""
    thetas = []
    for norm in ("none", "obs"):
        sets = [*TINY, "num_perturbations=16", f"embedding_norm={norm}"]
        strategy, infos = _run(build_config("swimmer", sets), None, iterations=3)
        assert all(np.isfinite(i.wd_estimate) and i.wd_estimate != 0.0 for i in infos)
        thetas.append(strategy.theta)
    assert not np.array_equal(thetas[0], thetas[1])
