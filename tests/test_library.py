"""bges as a library: env registration on import, bges.train, bges.load_policy, and the
ask/tell loop without Ray reproducing a service run."""

from __future__ import annotations

import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import bges
from bges.app.cli import eval_main
from bges.behavior.embeddings import get_embedding
from bges.common.checkpoint import latest_checkpoint, load_checkpoint
from bges.config import ConfigError, build_config
from bges.envs.make import run_env
from bges.es.noise import NoiseTable
from bges.es.rollout import build_policy, initial_theta, rollout_ask
from bges.es.strategy import BGES

POINT = ["iterations=3", "num_perturbations=10", "checkpoint_every=1", "noise_size=100000"]


def test_import_bges_registers_its_environments():
    code = (
        "import gymnasium, bges; "
        "print(sorted(i for i in gymnasium.registry if i.startswith('bges/')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    expected = "['bges/Multigoal-v0', 'bges/Point-v0', 'bges/Quadruped-v0', 'bges/Sleep-v0']"
    assert out.stdout.strip() == expected, out.stderr


def test_the_top_level_names_load_the_command_layer_only_when_used():
    """``import bges`` (as a worker's ``import bges.common.tasks`` does) registers the envs
    but does not import ``bges.app``; ``bges.train`` and ``from bges import load_policy``
    still work, and ``dir(bges)`` lists them (PEP 562)."""
    code = (
        "import sys, bges.common.tasks, gymnasium; "
        "print(any(m.startswith('bges.app') for m in sys.modules), "
        "'bges/Point-v0' in gymnasium.registry); "
        "import bges; from bges import load_policy; "
        "print(bges.train.__module__, load_policy.__module__, "
        "{'train', 'sweep', 'load_policy', 'TrainedPolicy'} <= set(dir(bges)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.split() == ["False", "True", "bges.app.training", "bges.app.trained", "True"]


def test_train_and_load_policy(ray_session, tmp_path, capsys):
    run = tmp_path / "run"
    summary = bges.train("point", run, overrides=POINT)
    assert summary["iteration"] == 3 and summary["best_eval_return"] is not None
    policy = bges.load_policy(run)
    assert isinstance(policy, bges.TrainedPolicy) and policy.iteration == 3
    env = gym.make("bges/Point-v0")
    obs, _ = env.reset(seed=0)
    action = policy(obs)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
    batch = policy.predict(np.stack([obs, obs + 1.0]))
    assert batch.shape == (2, 2) and np.array_equal(batch[0], action)
    # the policy is the checkpoint's θ with its normalisation: act = clip(W (obs − μ)/σ + b)
    w = policy.theta[:12].reshape(2, 6)
    expected = np.clip(w @ ((obs - policy.obs_mean) / policy.obs_std) + policy.theta[12:], -1, 1)
    np.testing.assert_allclose(action, expected, rtol=1e-12)
    best = bges.load_policy(run, best=True)
    assert best.config == policy.config
    assert eval_main([str(run), "--best", "--episodes", "1"]) == 0
    assert '"mean_return"' in capsys.readouterr().out
    with pytest.raises(ConfigError, match="exists and is not empty"):
        bges.train("point", run, overrides=POINT)


def test_the_ask_tell_loop_without_ray_reproduces_a_service_run(ray_session, tmp_path):
    """The README's library example: same noise table, θ_0 and seeds as the service."""
    run = tmp_path / "run"
    bges.train("point", run, overrides=POINT)
    _, state, _ = load_checkpoint(latest_checkpoint(run))
    cfg = build_config("point", POINT)
    policy = build_policy(cfg)
    noise = NoiseTable.from_seed(policy.num_params, cfg.noise_size, cfg.seed)
    strategy = BGES(cfg, policy.num_params, policy.obs_dim, noise, initial_theta(policy, cfg.seed))
    env, embedding = run_env(cfg), get_embedding(cfg.embedding)
    for _ in range(cfg.iterations):
        ask = strategy.ask()
        strategy.tell(ask, rollout_ask(env, policy, noise, ask, cfg.horizon, embedding))
    np.testing.assert_array_equal(strategy.theta, state["theta"])
    np.testing.assert_array_equal(strategy.obs_stat.to_array(), state["obs_stat"])


README_LOOP = """
import hashlib, sys
from bges.config import build_config
from bges.behavior.embeddings import get_embedding
from bges.es.noise import NoiseTable
from bges.es.rollout import build_policy, initial_theta, rollout_ask, run_env
from bges.es.strategy import BGES

cfg = build_config("point", ["iterations=20"])
policy = build_policy(cfg)
noise = NoiseTable.from_seed(policy.num_params, cfg.noise_size, cfg.seed)
strategy = BGES(cfg, policy.num_params, policy.obs_dim, noise, initial_theta(policy, cfg.seed))
env, embedding = run_env(cfg), get_embedding(cfg.embedding)
for _ in range(cfg.iterations):
    ask = strategy.ask()
    strategy.tell(ask, rollout_ask(env, policy, noise, ask, cfg.horizon, embedding))
    print(hashlib.sha256(strategy.theta.tobytes()).hexdigest())
"""


@pytest.mark.service
def test_the_ask_tell_loop_gives_the_same_theta_at_one_and_two_blas_threads():
    """The README's loop (Point's shipped config, 20 iterations: a 2-thread BLAS changed θ
    from iteration 18 on before tell pinned it) in two processes whose BLAS may use 1 and 2
    threads: θ is bit for bit the same at every iteration."""
    hashes = []
    for threads in ("1", "2"):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads,
               "MKL_NUM_THREADS": threads}  # fmt: skip
        out = subprocess.run([sys.executable, "-c", README_LOOP], capture_output=True,
                             text=True, timeout=300, env=env, check=True)  # fmt: skip
        hashes.append(out.stdout.split())
    assert len(hashes[0]) == 20 and hashes[0] == hashes[1]
