"""The policy-gradient learner on the Ray service: metrics, checkpoints, resume bit for bit,
results independent of the worker count, bad input, and the run-directory tools."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

import bges
from bges.app.cli import eval_main, plot_main, train_main
from bges.common.checkpoint import latest_checkpoint, load_checkpoint
from bges.config import build_config

TINY = [
    "steps_per_iteration=256", "num_streams=4", "eval_every=2", "checkpoint_every=2",
    "vf_batch_size=64", "wd_states=32", "policy_steps=20",
]  # fmt: skip


def _train(run, iterations: int, *sets: str, **kw):
    from workers.driver import train

    cfg = build_config("hopper-trpo", [*TINY, f"iterations={iterations}", *sets])
    return train(cfg, run, progress=False, **kw), cfg


def _metrics(run) -> dict:
    table = pq.read_table(run / "metrics.parquet")
    return {name: table.column(name).to_pylist() for name in table.column_names}


@pytest.mark.parametrize("trust_region", ["kl", "wd", "none"])
def test_a_trpo_run_writes_its_metrics_and_checkpoints(ray_session, tmp_path, trust_region):
    run = tmp_path / trust_region
    summary, _ = _train(run, 3, f"trust_region={trust_region}")
    m = _metrics(run)
    assert m["iteration"] == [1, 2, 3] and summary["iteration"] == 3
    assert all(k is not None and k > 0 for k in m["kl"])
    assert [e is not None for e in m["eval_return"]] == [False, True, True]  # every 2nd, last
    assert (m["wd"][0] is not None) == (trust_region == "wd")
    assert m["wd_estimate"] == [None] * 3 and m["grad_norm"] == [None] * 3  # ES columns
    assert all(np.isfinite(v) for v in m["value_loss"] + m["entropy"] + m["policy_loss"])
    steps = np.diff([0, *m["timesteps_total"]])
    assert (steps >= 256).all()  # 256 training steps plus the eval episodes
    _, state, _ = load_checkpoint(latest_checkpoint(run))
    assert set(state["policy"]) == {"w0", "b0", "w1", "b1", "w2", "b2", "log_std"}
    if trust_region == "kl":
        assert all(0 < k <= 0.015 for k in m["kl"])


def test_a_resumed_trpo_run_is_the_uninterrupted_run_bit_for_bit(ray_session, tmp_path, capsys):
    """``bges-train --resume`` of a 2-iteration KL run to 4 repeats the uninterrupted run's
    iterations 3-4 (every trust region's learner state, the adaptive β, Adam's and the
    sampled regions' streams included, resumes through a checkpoint on disk in
    tests/test_pg_resume.py)."""
    full, part = tmp_path / "full", tmp_path / "part"
    _train(full, 4, "trust_region=kl")
    _train(part, 2, "trust_region=kl")
    assert train_main(["--resume", str(part), "--set", "iterations=4", "--no-progress"]) == 0
    capsys.readouterr()
    a, b = _metrics(full), _metrics(part)
    assert b["iteration"] == [1, 2, 3, 4]
    for key in ("eval_return", "reward_mean", "kl", "wd", "beta", "update_divergence",
                "value_loss", "timesteps_total"):  # fmt: skip
        assert a[key] == b[key], key
    _, sa, _ = load_checkpoint(latest_checkpoint(full))
    _, sb, _ = load_checkpoint(latest_checkpoint(part))
    for key in sa["policy"]:
        np.testing.assert_array_equal(sa["policy"][key], sb["policy"][key])


@pytest.fixture(scope="module")
def two_workers(ray_session, tmp_path_factory):
    """(run directory, summary) of a 2-iteration KL run on two workers, two stream groups
    per worker: the run the next tests compare with and read back."""
    run = tmp_path_factory.mktemp("two-workers") / "run"
    summary, _ = _train(run, 2, "num_workers=2")
    return run, summary


def test_the_worker_count_does_not_change_a_run(two_workers, tmp_path):
    one, _ = _train(tmp_path / "one", 2, "num_workers=1")
    run, two = two_workers
    assert _metrics(tmp_path / "one")["kl"] == _metrics(run)["kl"]
    assert one["eval_return"] == two["eval_return"]


def test_stream_groups_do_not_change_a_run(two_workers, tmp_path):
    """A task runs a group of streams (by default two tasks per worker); one stream per
    task gives the same run."""
    run, grouped = two_workers
    single, _ = _train(tmp_path / "single", 2, "num_workers=2", "chunk_streams=1")
    assert _metrics(run)["kl"] == _metrics(tmp_path / "single")["kl"]
    assert grouped["eval_return"] == single["eval_return"]


def test_a_killed_worker_s_streams_are_re_dispatched_and_the_iteration_is_unchanged(
    ray_session,
):
    """SIGKILL a rollout worker in the middle of a policy-gradient iteration: Ray restarts
    it, its group of streams runs again, and the iteration is the one without the fault."""
    import os
    import signal
    import time

    import ray

    from workers.master import Master

    cfg = build_config(
        "hopper-trpo",
        ["steps_per_iteration=16384", "num_streams=8", "num_workers=2", "eval_every=1000"],
    )

    def two_iterations(kill: bool):
        master = Master.remote(cfg)
        try:
            ray.get(master.run_iteration.remote())  # compiles the learner
            victim = ray.get(master.worker_locations.remote())[0]["pid"]
            ref = master.run_iteration.remote()
            if kill:
                time.sleep(0.3)  # 16384 steps on two workers take over a second
                os.kill(victim, signal.SIGKILL)
            out = ray.get(ref, timeout=120)
            pids = {loc["pid"] for loc in ray.get(master.worker_locations.remote())}
            return out, ray.get(master.theta.remote()), victim, pids
        finally:
            ray.kill(master)

    expected, expected_theta, _, _ = two_iterations(kill=False)
    out, theta, victim, pids = two_iterations(kill=True)
    assert out.worker_failures >= 1
    # episodes that ended in the chunks, each counted once though its task ran twice
    assert out.episodes == expected.episodes > 0
    assert victim not in pids and len(pids) == 2  # Ray restarted the process
    assert out.result.reward_mean == expected.result.reward_mean
    assert out.result.kl == expected.result.kl
    np.testing.assert_array_equal(theta, expected_theta)


def test_bad_trpo_settings_are_one_line(capsys, tmp_path):
    cases = [
        (["--set", "trust_region=ppo"], "trust_region must be one of"),
        (["--set", "trust_region=wd", "--set", "beta=0"], "needs beta > 0"),
        (["--set", "steps_per_iteration=1000", "--set", "num_streams=3"], "multiple of"),
        (["--set", "policy=linear"], "needs policy = 'mlp'"),
        (["--set", "env=CartPole-v1"], "continuous (Box) action"),
        (["--set", "chunk_streams=-1"], "chunk_streams must be >= 0"),
        (["--set", "learner_threads=-2"], "learner_threads must be >= 0"),
    ]
    for args, needle in cases:
        out = tmp_path / "run"
        code = train_main(["--config", "hopper-trpo", *args, "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and needle in err, err
        assert not out.exists()


def test_eval_plot_and_load_policy_work_on_trpo_runs(two_workers, tmp_path, capsys):
    run, _ = two_workers
    assert eval_main([str(run), "--episodes", "1"]) == 0
    assert eval_main([str(run), "--best", "--episodes", "1"]) == 0
    assert plot_main([str(run), "-o", str(tmp_path / "p.png")]) == 0
    capsys.readouterr()
    policy = bges.load_policy(run)
    action = policy(np.zeros(11))
    assert action.shape == (3,) and np.all(np.abs(action) <= 1.0)
    # the mean action of the checkpoint's Gaussian policy, normalised as in training
    from bges.pg.gaussian import mean_action

    expected = np.clip(
        mean_action(policy.state["policy"], -policy.obs_mean / policy.obs_std), -1, 1
    )
    np.testing.assert_allclose(action, expected)


def test_a_ppo_run_through_the_service_and_its_resume(ray_session, tmp_path):
    """An interrupted PPO run resumed from its checkpoint repeats the uninterrupted one bit
    for bit, the annealed step size included (its count lives in the optimiser state)."""
    from workers.driver import train

    sets = ["steps_per_iteration=256", "num_streams=4", "ppo_minibatches=8", "eval_every=1"]
    cfg = build_config("hopper-ppo", [*sets, "iterations=3", "checkpoint_every=1"])
    full, part = tmp_path / "full", tmp_path / "part"
    train(cfg, full, progress=False)
    iteration, state, _ = load_checkpoint(full / "checkpoints" / "ckpt-000002")
    train(cfg, part, state=state, start_iteration=iteration, progress=False)
    a, b = _metrics(full), _metrics(part)
    assert iteration == 2 and b["iteration"] == [3]
    assert a["kl"][2] == b["kl"][0] and a["eval_return"][2] == b["eval_return"][0]
    assert a["line_search_step"] == [None] * 3 and all(v > 0 for v in a["value_loss"])


def test_the_pg_benchmark_reports_each_trust_region_against_the_bare_loop_and_kl(ray_session):
    """bges-bench pg on the live session: steps/s, the learner's share and the ratio to two
    bare loops and the update against KL's for the regions asked, each from measured times
    (positive, shares below 1)."""
    from workers.bench.service import bench_pg

    cfg = build_config("hopper-trpo", [*TINY, "num_workers=2"])
    out = bench_pg(cfg, iterations=1, trust_regions=("kl", "wd", "w2_natural"))
    assert out["bare_steps_per_s"] > 0 and out["steps_per_iteration"] == 256
    for trust_region in ("kl", "wd", "w2_natural"):
        r = out[trust_region]
        assert r["steps_per_s"] > 0 and 0 < r["learner_frac"] < 1
        assert r["efficiency"] == pytest.approx(r["steps_per_s"] / (2 * out["bare_steps_per_s"]))
    assert out["wd"]["wd_states"] == 32 and out["kl"]["wd_states"] is None
    assert out["w2_natural"]["wd_states"] is None and out["kl"]["update_over_kl"] == 1.0
    assert out["wd"]["update_over_kl"] == pytest.approx(
        out["wd"]["update_s_mean"] / out["kl"]["update_s_mean"]
    )
