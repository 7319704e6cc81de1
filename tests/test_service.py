"""The Ray service: master actor, rollout workers, driver outputs, faults and resume."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pyarrow.parquet as pq
import pytest
from processes import proc_state

from bges.common.checkpoint import latest_checkpoint, load_checkpoint
from bges.common.metrics import METRIC_COLUMNS
from bges.config import make_config

SWIMMER = dict(
    env="Swimmer-v5",
    embedding="reward_to_go",
    beta_schedule="constant",
    save_embeddings=True,
    horizon=40,
    num_perturbations=8,
    iterations=3,
    num_features=100,
    dual_steps=20,
    noise_size=100_000,
    checkpoint_every=2,
    seed=1,
    num_workers=2,
)


def _columns(path) -> dict[str, np.ndarray]:
    table = pq.read_table(path)
    return {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}


def _train(ray_session, run_dir, **kw):
    from workers.driver import train

    return train(make_config(**{**SWIMMER, **kw}), run_dir, progress=False)


def test_train_writes_metrics_embeddings_tensorboard_and_checkpoints(ray_session, tmp_path):
    run = tmp_path / "run"
    summary = _train(ray_session, run)
    assert summary["iteration"] == 3
    metrics = _columns(run / "metrics.parquet")
    assert list(metrics) == list(METRIC_COLUMNS)
    assert metrics["iteration"].tolist() == [1, 2, 3]
    assert (np.diff(metrics["timesteps_total"]) > 0).all()
    assert (metrics["steps_per_s"] > 0).all() and np.isfinite(metrics["eval_return"]).all()
    assert np.abs(metrics["wd_estimate"]).sum() > 0  # BGES computed WD scores
    emb = _columns(run / "embeddings.parquet")
    assert len(emb["iteration"]) == 3 * (8 + 1)  # 8 perturbed + 1 centre rollout per iteration
    assert len(emb["embedding"][0]) == 40  # reward-to-go, horizon 40
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "tb"))
    acc.Reload()
    assert "eval_return" in acc.Tags()["tensors"]
    assert [e.step for e in acc.Tensors("wd_estimate")] == metrics["timesteps_total"].tolist()
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == [
        "best",
        "ckpt-000002",
        "ckpt-000003",
    ]
    best, state, _ = load_checkpoint(run / "checkpoints" / "best")
    assert state["eval_return"] == metrics["eval_return"].max() == summary["best_eval_return"]
    assert best == metrics["iteration"][np.argmax(metrics["eval_return"])]
    assert (run / "config.toml").is_file()
    # the two workers are separate processes
    pids = {loc["pid"] for loc in summary["worker_locations"]}
    assert len(pids) == 2
    # each reads the noise table from the object store, not from a copy of its own
    assert all(loc["noise_shared"] for loc in summary["worker_locations"])


@pytest.mark.parametrize("algo", ["bges", "es"])
def test_resumed_run_reproduces_an_uninterrupted_run_bit_for_bit(ray_session, tmp_path, algo):
    full, part = tmp_path / "full", tmp_path / "part"
    _train(ray_session, full, iterations=4, algo=algo)
    _train(ray_session, part, iterations=2, algo=algo)
    iteration, state, meta = load_checkpoint(latest_checkpoint(part))
    assert iteration == 2
    from workers.driver import train

    cfg = make_config(**{**SWIMMER, "iterations": 4, "algo": algo})
    train(cfg, part, state=state, start_iteration=iteration, progress=False)
    a = _columns(full / "metrics.parquet")
    b = _columns(part / "metrics.parquet")
    assert b["iteration"].tolist() == [1, 2, 3, 4]
    np.testing.assert_array_equal(a["eval_return"], b["eval_return"])
    np.testing.assert_array_equal(a["reward_mean"], b["reward_mean"])
    np.testing.assert_array_equal(a["wd_estimate"], b["wd_estimate"])
    assert (np.abs(a["wd_estimate"]).sum() > 0) == (algo == "bges")  # ES has no dual
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(part / "tb"))
    acc.Reload()  # each step once, though iterations 1–2 were logged before the resume
    assert [e.step for e in acc.Tensors("eval_return")] == b["timesteps_total"].tolist()
    _, sa, _ = load_checkpoint(latest_checkpoint(full))
    _, sb, _ = load_checkpoint(latest_checkpoint(part))
    np.testing.assert_array_equal(sa["theta"], sb["theta"])
    np.testing.assert_array_equal(sa["optimizer"]["m"], sb["optimizer"]["m"])


def test_killed_worker_is_restarted_and_its_work_redispatched(ray_session):
    import ray

    from workers.master import Master

    cfg = make_config(**{**SWIMMER, "horizon": 1000, "num_perturbations": 40, "chunk_pairs": 1})
    reference = Master.remote(cfg)
    try:
        first = ray.get(reference.run_iteration.remote())
        expected = first.result
        expected_theta = ray.get(reference.theta.remote())
        # the pool counts episodes: both rollouts of every pair and θ_t's eval episodes
        total = 2 * cfg.num_pairs + cfg.eval_episodes  # 40 perturbations: 20 pairs
        assert first.episodes == total == sum(first.episodes_per_node.values())
    finally:
        ray.kill(reference)

    master = Master.remote(cfg)
    try:
        victim = ray.get(master.worker_locations.remote())[0]["pid"]
        ref = master.run_iteration.remote()
        # mid-iteration: the victim is on a CPU (40 rollouts of 1000 steps take seconds), a
        # state to wait for rather than a time a loaded machine can stretch
        deadline = time.monotonic() + 60
        while proc_state(victim) != "R" and time.monotonic() < deadline:
            time.sleep(0.01)
        os.kill(victim, signal.SIGKILL)
        out = ray.get(ref, timeout=120)
        assert out.worker_failures >= 1 and out.episodes == first.episodes  # counted once
        assert ray.get(master.failures_total.remote()) == out.worker_failures
        new_pids = {loc["pid"] for loc in ray.get(master.worker_locations.remote())}
        assert victim not in new_pids and len(new_pids) == 2  # Ray restarted the process
        # re-dispatched rollouts are the same rollouts: the iteration is unchanged
        assert out.result.eval_return == expected.eval_return
        assert out.result.reward_mean == expected.reward_mean
        np.testing.assert_array_equal(ray.get(master.theta.remote()), expected_theta)
        # the next iteration runs on the restarted worker
        assert ray.get(master.run_iteration.remote(), timeout=60).result.iteration == 2
    finally:
        ray.kill(master)


def test_the_pool_asks_for_fewer_larger_tasks_and_the_run_does_not_change(ray_session):
    """After the first iteration the pool sizes the tasks from what it measured
    (``tasks_per_worker``): short Swimmer episodes cost less than a task's dispatch, so it asks
    for fewer tasks than the default 16 a worker (at most one a pair) — and θ is the one a run
    with one pair per task reaches, bit for bit."""
    import ray

    from workers.master import Master

    cfg = make_config(**{**SWIMMER, "num_perturbations": 40})
    thetas, tasks = [], []
    for chunk in (0, 1):
        master = Master.remote(
            make_config(**{**SWIMMER, "num_perturbations": 40, "chunk_pairs": chunk})
        )
        try:
            outs = [ray.get(master.run_iteration.remote()) for _ in range(cfg.iterations)]
            thetas.append(ray.get(master.theta.remote()))
            tasks.append([o.tasks for o in outs])
        finally:
            ray.kill(master)
    default = cfg.num_pairs + 1  # 20 pairs on 2 workers: one pair a task, and the eval task
    assert tasks[1] == [default] * cfg.iterations  # chunk_pairs = 1 is fixed
    assert tasks[0][0] == default and max(tasks[0][1:]) < default, tasks
    np.testing.assert_array_equal(thetas[0], thetas[1])


def test_nan_returns_drop_pairs_and_training_goes_on(ray_session, tmp_path):
    summary = _train(
        ray_session,
        tmp_path / "nan",
        env="nan_env:nan_env/NaNPoint-v0",
        horizon=10,
        embedding="final_state",
        num_perturbations=16,
    )
    metrics = _columns(tmp_path / "nan" / "metrics.parquet")
    assert summary["dropped_pairs"] == metrics["dropped_pairs"].sum() > 0
    assert (metrics["dropped_pairs"] < 8).all()  # only odd-seeded pairs are dropped
    assert metrics["iteration"].tolist() == [1, 2, 3]
    assert "dropped" in (tmp_path / "nan" / "train.log").read_text()


@pytest.mark.parametrize(
    "embedding", ["final_state", "states", "actions", "positions", "x_displacement"]
)
def test_every_embedding_runs_through_the_service(ray_session, tmp_path, embedding):
    summary = _train(ray_session, tmp_path / embedding, embedding=embedding, iterations=1)
    assert summary["iteration"] == 1
