"""The pipelined master (``dual_pipeline``): the fit of λ_t split off the update, in one
process and on a fitter actor, deterministic whoever runs it and whenever it ends."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
from scipy.stats import spearmanr

from bges.behavior.embeddings import get_embedding
from bges.behavior.wasserstein import (
    SCORE_BLOCK,
    WassersteinRegularizer,
    run_fit,
    score_blocks,
    spearman,
)
from bges.common.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint
from bges.config import ConfigError, build_config
from bges.envs.make import run_env
from bges.es.noise import NoiseTable
from bges.es.rollout import build_policy, initial_theta, rollout_ask
from bges.es.strategy import BGES

POINT = ["iterations=6", "num_perturbations=10", "noise_size=100000", "dual_steps=30"]


def _clouds(t: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    return rng.normal(size=(40, 5)) + 0.4 * t, rng.normal(size=(55, 5)) * (1 + 0.1 * t)


@pytest.mark.unit
@pytest.mark.parametrize("warm_start", ["relative", "function"])
@pytest.mark.parametrize("fit_points", [0, 30])
def test_an_update_in_two_halves_is_the_update_bit_for_bit(warm_start, fit_points):
    """begin_update → run_fit (on a copy of the job, as another process gets it) →
    finish_update leaves the regulariser as update() does, and the scores it gives first are
    λ1 at the ascent's start, not at its end."""
    kw = dict(steps=25, seed=4, warm_start=warm_start, fit_points=fit_points, num_features=200)
    whole, halves = WassersteinRegularizer(5, **kw), WassersteinRegularizer(5, **kw)
    rng = np.random.default_rng(1)
    moved = 0
    for t in range(4):
        x, y = _clouds(t, rng)
        before = halves.state_dict()
        value = whole.update(x, y)
        job, scorer = halves.begin_update(x, y)
        stale = score_blocks(scorer, x)
        assert halves.state_dict().keys() == before.keys()
        assert all(np.array_equal(before[k], v) for k, v in halves.state_dict().items())
        outcome = run_fit(job)
        assert halves.finish_update(outcome) == value
        np.testing.assert_array_equal(halves.scores(x), whole.scores(x))
        for key, val in whole.state_dict().items():
            np.testing.assert_array_equal(halves.state_dict()[key], val, err_msg=key)
        if t > 0:  # the start is p_{t−1} carried into this frame: other scores than the fit's
            assert stale.shape == (40,) and np.isfinite(stale).all()
            moved += not np.allclose(stale - stale.mean(), whole.scores(x) - whole.scores(x).mean())
        with pytest.raises(ValueError, match="the fit is of update"):
            halves.finish_update(outcome)  # taken twice
    assert moved == 3


@pytest.mark.unit
def test_refined_scores_are_a_short_fit_and_the_job_is_the_same():
    """The hybrid (``dual_pipeline_refine``): k ascent steps on this update's points before
    scoring. The job is the unrefined one's (the whole fit is unchanged); with k = the fit's
    own steps the scores are the fit's own (but for the constant offset) when it keeps its
    end point."""
    kw = dict(steps=25, seed=4, num_features=200)
    reg, fresh = WassersteinRegularizer(5, **kw), WassersteinRegularizer(5, **kw)
    rng = np.random.default_rng(2)
    for t in range(3):
        x, y = _clouds(t, rng)
        job, scorer = reg.begin_update(x, y)
        job_k, refiner = reg.begin_update(x, y, refine_steps=25)
        stale, refined = score_blocks(scorer, x), score_blocks(refiner, x)
        assert job_k.state.keys() == job.state.keys() and job_k.rng == job.rng
        fresh.update(x, y)
        if t > 0:
            assert fresh.kept == "ascent"
            exact = fresh.scores(x)
            np.testing.assert_allclose(refined - refined.mean(), exact - exact.mean(), rtol=1e-9,
                                       atol=1e-9 * np.abs(exact).max())  # fmt: skip
            assert not np.allclose(stale - stale.mean(), exact - exact.mean())
        reg.finish_update(run_fit(job))


@pytest.mark.unit
def test_lambda_in_frame_is_lambda_values_of_the_feature_inputs_bit_for_bit():
    from bges.behavior.ascent import lambda_in_frame, lambda_values

    reg = WassersteinRegularizer(7, num_features=300, steps=5)
    rng = np.random.default_rng(5)
    reg.update(rng.normal(size=(30, 7)), rng.normal(size=(20, 7)))
    x = rng.normal(size=(20_000, 7)) * 3  # more rows than one chunk of 2²² / 300 elements
    want = lambda_values(None, reg.frame.feature_inputs(x), np.arange(x.shape[0]), reg.p_mu,
                         reg._features)  # fmt: skip
    np.testing.assert_array_equal(lambda_in_frame(x, reg.frame, reg.p_mu, reg._features), want)


@pytest.mark.unit
@pytest.mark.parametrize("workers", [1, 3, 64])
def test_a_score_ask_gives_the_blocks_scores_at_any_worker_count(workers):
    """The workers' scoring (bges.es.scoring): tasks of whole blocks, assembled in row
    order, equal to scoring the blocks in one process, bit for bit."""
    from bges.common.tasks import WorkerKit, run_task
    from bges.es.scoring import ScoreAsk

    reg = WassersteinRegularizer(5, num_features=200, steps=10)
    rng = np.random.default_rng(3)
    reg.update(*_clouds(0, rng))
    x = rng.normal(size=(5 * SCORE_BLOCK + 17, 5))
    _, scorer = reg.begin_update(x, _clouds(1, rng)[1])
    ask = ScoreAsk(scorer, x)
    tasks = ask.tasks(workers)
    assert all(t.id % SCORE_BLOCK == 0 for t in tasks) and tasks[-1].stop == x.shape[0]
    kit = WorkerKit(env=None, horizon=0)
    got = ask.assemble({t.id: run_task(ask, t, kit) for t in reversed(tasks)})
    np.testing.assert_array_equal(got, score_blocks(scorer, x))


@pytest.mark.unit
def test_spearman_matches_scipy_with_ties_and_is_nan_for_a_constant():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=60), rng.normal(size=60)
    a[:10] = a[0]
    b = 0.5 * a + b
    b[20:25] = b[20]
    assert spearman(a, b) == pytest.approx(spearmanr(a, b).statistic, rel=1e-12)
    assert np.isnan(spearman(a, np.ones(60)))


def _loop(sets, iterations, swap_at=None, tmp_path=None):
    """The README's ask/tell loop; at ``swap_at`` the strategy goes through a checkpoint."""
    cfg = build_config("point", [*POINT, *sets])
    policy = build_policy(cfg)
    noise = NoiseTable.from_seed(policy.num_params, cfg.noise_size, cfg.seed)

    def fresh():
        return BGES(cfg, policy.num_params, policy.obs_dim, noise, initial_theta(policy, cfg.seed))

    strategy, records, pending = fresh(), [], []
    env, embedding = run_env(cfg), get_embedding(cfg.embedding)
    for i in range(iterations):
        if i == swap_at:
            pending.append(strategy.pending_fit is not None)
            save_checkpoint(tmp_path, i, strategy.state_dict(), {})
            strategy = fresh()
            strategy.load_state_dict(load_checkpoint(latest_checkpoint(tmp_path))[1])
        ask = strategy.ask()
        records.append(strategy.tell(ask, rollout_ask(env, policy, noise, ask, cfg.horizon,
                                                      embedding)))  # fmt: skip
    return strategy, records, pending


@pytest.mark.unit
def test_a_pipelined_run_resumes_mid_fit_bit_for_bit_and_scores_with_the_stale_fit(tmp_path):
    """The checkpoint between two tells holds λ_t's fit as a job (the first phase): a
    strategy loaded from it re-runs the fit and goes on as the uninterrupted one, bit for bit.
    The pipeline acts: θ leaves the synchronous run's, the estimate lags one iteration, and
    the logged Spearman is of a real fit."""
    piped, records, _ = _loop(["dual_pipeline=true"], 6)
    resumed, again, pending = _loop(["dual_pipeline=true"], 6, swap_at=3, tmp_path=tmp_path)
    sync, sync_records, _ = _loop([], 6)
    assert pending == [True]
    np.testing.assert_array_equal(resumed.theta, piped.theta)
    assert [r.wd_estimate for r in again] == [r.wd_estimate for r in records]
    np.testing.assert_array_equal(
        [r.score_spearman for r in again], [r.score_spearman for r in records]
    )
    # iteration 1 fits first (nothing to pipeline from); then the scores are p_{t−1}'s
    assert records[0].wd_estimate == sync_records[0].wd_estimate
    assert records[1].wd_estimate == records[0].wd_estimate  # iteration 2 reports 1's fit
    assert np.isnan(records[0].score_spearman) and np.isnan(records[1].score_spearman)
    assert np.isfinite([r.score_spearman for r in records[2:]]).sum() >= 2
    assert all(r.score_spearman is None for r in sync_records)
    assert not np.array_equal(piped.theta, sync.theta)


@pytest.mark.unit
def test_the_pipeline_refuses_a_warm_start_it_cannot_score_with():
    with pytest.raises(ConfigError, match="dual_pipeline scores with the fit's warm start"):
        build_config("point", ["dual_pipeline=true", "dual_warm_start=none"])
    build_config("point", ["dual_pipeline=true", "regularizer=hellinger", "dual_warm_start=none"])


@pytest.mark.service
def test_the_pipelined_service_gives_the_loops_theta_at_one_and_two_workers(ray_session):
    """The master with its fitter actor, at 1 and 2 workers: θ and every record equal the
    in-process loop's (where each fit ran at the start of the next tell)."""
    import ray

    from workers.master import Master

    expected, records, _ = _loop(["dual_pipeline=true"], 6)
    for workers in (1, 2):
        cfg = build_config("point", [*POINT, "dual_pipeline=true", f"num_workers={workers}"])
        master = Master.remote(cfg)
        try:
            outs = [ray.get(master.run_iteration.remote(), timeout=120) for _ in range(6)]
            np.testing.assert_array_equal(ray.get(master.theta.remote()), expected.theta)
            assert [o.result.wd_estimate for o in outs] == [r.wd_estimate for r in records]
            got = [o.result.score_spearman for o in outs]
            np.testing.assert_array_equal(got, [r.score_spearman for r in records])
            assert all(o.fit_s > 0 for o in outs[2:])  # the fitter ran every fit after the first
            assert ray.get(master.fit_failures.remote()) == 0
        finally:
            ray.kill(master)


@pytest.mark.service
def test_a_fitter_killed_mid_fit_leaves_theta_as_it_was(ray_session):
    """SIGKILL of the fitter while it fits (its process on a CPU; fits of ≈ 1 s): the
    master runs the same job itself and θ is the loop's, bit for bit."""
    import ray
    from processes import proc_state

    from workers.master import Master

    sets = ["dual_pipeline=true", "num_perturbations=100", "dual_steps=5000"]
    expected, _, _ = _loop(sets, 4)
    master = Master.remote(build_config("point", [*POINT, *sets, "num_workers=2"]))
    try:
        ray.get(master.run_iteration.remote(), timeout=120)
        ray.get(master.run_iteration.remote(), timeout=120)  # λ_2's fit is now in flight
        pid = ray.get(master.fitter_pid.remote())
        deadline = time.monotonic() + 60
        while proc_state(pid) != "R" and time.monotonic() < deadline:
            time.sleep(0.005)
        os.kill(pid, signal.SIGKILL)
        for _ in range(2):
            ray.get(master.run_iteration.remote(), timeout=120)
        assert ray.get(master.fit_failures.remote()) == 1
        np.testing.assert_array_equal(ray.get(master.theta.remote()), expected.theta)
    finally:
        ray.kill(master)


@pytest.mark.service
def test_a_pipelined_run_resumed_from_its_checkpoint_is_the_uninterrupted_run(
    ray_session, tmp_path
):
    """bges-train's driver: the checkpoint after iteration 3 holds λ_3's fit as a job, and
    the resumed run (a new master and fitter) writes the uninterrupted run's metrics."""
    import pyarrow.parquet as pq

    from workers.driver import train

    cfg = build_config("point", [*POINT, "dual_pipeline=true", "checkpoint_every=1"])
    full, part = tmp_path / "full", tmp_path / "part"
    train(cfg, full, progress=False)
    train(build_config("point", [*POINT, "dual_pipeline=true", "iterations=3"]), part,
          progress=False)  # fmt: skip
    iteration, state, _ = load_checkpoint(latest_checkpoint(part))
    assert iteration == 3 and state["pending_fit"] is not None
    train(cfg, part, state=state, start_iteration=iteration, progress=False)
    a, b = (pq.read_table(r / "metrics.parquet").to_pydict() for r in (full, part))
    for key in ("eval_return", "reward_mean", "wd_estimate", "score_spearman"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    _, sa, _ = load_checkpoint(latest_checkpoint(full))
    _, sb, _ = load_checkpoint(latest_checkpoint(part))
    np.testing.assert_array_equal(sa["theta"], sb["theta"])


@pytest.mark.service
def test_the_workers_score_a_large_pipelined_iteration_as_the_loop_does(ray_session):
    """300 pairs (600 embeddings, three blocks): the master hands the pipelined scoring to
    its two workers, and θ is the in-process loop's, bit for bit."""
    import ray

    from workers.master import Master

    sets = ["dual_pipeline=true", "num_perturbations=600"]
    expected, _, _ = _loop(sets, 4)
    master = Master.remote(build_config("point", [*POINT, *sets, "num_workers=2"]))
    try:
        for _ in range(4):
            ray.get(master.run_iteration.remote(), timeout=120)
        assert ray.get(master.scorings_on_workers.remote()) == 3  # every iteration but the 1st
        np.testing.assert_array_equal(ray.get(master.theta.remote()), expected.theta)
    finally:
        ray.kill(master)


@pytest.mark.unit
@pytest.mark.parametrize("fit_points", [0, 50, 500])
def test_a_reference_set_in_parts_fits_as_its_concatenation(fit_points):
    """BGES hands the WD its reference set as one array per previous iteration (never
    concatenated whole): the same draw of the subsample and the same update, bit for bit."""
    rng = np.random.default_rng(0)
    parts = [rng.normal(size=(70, 6)).astype(np.float32) for _ in range(3)]
    x = rng.normal(size=(80, 6)).astype(np.float32)
    kw = dict(steps=20, fit_points=fit_points, num_features=100)
    a, b = WassersteinRegularizer(6, **kw), WassersteinRegularizer(6, **kw)
    for _ in range(2):
        assert a.update(x, parts) == b.update(x, np.concatenate(parts))
        np.testing.assert_array_equal(a.scores(x), b.scores(x))


PIPELINED_LOOP = """
import hashlib
from bges.config import build_config
from bges.behavior.embeddings import get_embedding
from bges.es.noise import NoiseTable
from bges.es.rollout import build_policy, initial_theta, rollout_ask, run_env
from bges.es.strategy import BGES

cfg = build_config("point", ["iterations=8", "dual_pipeline=true", "dual_pipeline_refine=20",
                             "num_perturbations=600", "dual_fit_points=300"])
policy = build_policy(cfg)
noise = NoiseTable.from_seed(policy.num_params, cfg.noise_size, cfg.seed)
st = BGES(cfg, policy.num_params, policy.obs_dim, noise, initial_theta(policy, cfg.seed))
env, emb = run_env(cfg), get_embedding(cfg.embedding)
for _ in range(cfg.iterations):
    ask = st.ask()
    st.tell(ask, rollout_ask(env, policy, noise, ask, cfg.horizon, emb))
    print(hashlib.sha256(st.theta.tobytes()).hexdigest())
"""


@pytest.mark.service
def test_a_pipelined_loop_gives_the_same_theta_at_one_and_two_blas_threads():
    """The pipelined paths (refined scores, blocks of scores, the fit's subsample drawn from
    the reference set's parts, the fit run at the next tell) in processes whose BLAS may use 1
    and 2 threads: θ is bit for bit the same at every iteration."""
    import subprocess
    import sys

    hashes = []
    for threads in ("1", "2"):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads,
               "MKL_NUM_THREADS": threads}  # fmt: skip
        out = subprocess.run([sys.executable, "-c", PIPELINED_LOOP], capture_output=True,
                             text=True, timeout=300, env=env, check=True)  # fmt: skip
        hashes.append(out.stdout.split())
    assert len(hashes[0]) == 8 and hashes[0] == hashes[1]
