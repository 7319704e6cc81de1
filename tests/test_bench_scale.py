"""``bges-bench scale`` (:mod:`workers.bench.scale`) on the session's local Ray."""

from __future__ import annotations

import pytest


@pytest.mark.service
def test_the_scale_benchmark_times_both_families_on_the_live_session(ray_session):
    """bges-bench scale at its smallest: one ES and one PG setting over the sleeping env,
    each against its ideal, with the master's share, the bytes and the memory."""
    from workers.bench.scale import bench_scale

    out = bench_scale((2,), (8,), (2,), (256,), iterations=1, overrides=["dual_fit_points=4"])
    assert out["cores"] == 2.0 and len(out["es"]) == 2 and len(out["pg"]) == 1
    assert [r["dual_pipeline"] for r in out["es"]] == [False, True]
    assert out["es"][0]["fit_s"] == 0 < out["es"][1]["fit_s"]  # the fitter's time, pipelined
    assert all(0 < r["serial_s"] < r["iteration_s"] for r in (*out["es"], *out["pg"]))
    assert all(r["master_cpu_per_task_ms"] > 0 for r in (*out["es"], *out["pg"]))
    assert out["overrides"] == ["dual_fit_points=4"]
    for row in (*out["es"], *out["pg"]):
        assert row["num_workers"] == 2
        assert 0 < row["ideal_s"] < row["iteration_s"] and 0 < row["efficiency"] < 1
        assert 0 < row["update_frac"] < 1 and row["bytes_per_iteration"] > 0
        assert row["driver_rss_mb"] > 50 and row["master_rss_mb"] > 50
    # 8 perturbations and 1 eval episode of 2 · 1 ms each, on 2 workers
    assert out["es"][0]["ideal_s"] == out["es"][1]["ideal_s"] == pytest.approx(9 * 2 * 1e-3 / 2)
    only = bench_scale((2,), (8,), (), (), iterations=1, overrides=["dual_pipeline=true"])
    assert [r["dual_pipeline"] for r in only["es"]] == [True]


@pytest.mark.unit
def test_a_part_of_the_scale_grid_and_its_overrides_are_routed_by_family():
    from bges.config import ConfigError
    from workers.bench.scale import ES_PERTURBATIONS, PG_STEPS, scale_grid, split_overrides

    assert scale_grid(workers=[64], perturbations=[1000]) == {
        "es_workers": (64,), "es_perturbations": (1000,), "pg_workers": (), "pg_steps": PG_STEPS,
    }  # fmt: skip
    assert scale_grid(steps=[65536])["es_workers"] == ()
    both = scale_grid(workers=[8], perturbations=[80], steps=[1024])
    assert both["es_workers"] == both["pg_workers"] == (8,)
    assert scale_grid()["es_perturbations"] == ES_PERTURBATIONS
    es, pg = split_overrides(["dual_fit_points=500", "learner_threads=0", "num_workers=4"])
    assert es == ["dual_fit_points=500", "num_workers=4"]
    assert pg == ["learner_threads=0", "num_workers=4"]
    with pytest.raises(ConfigError, match="neither"):
        split_overrides(["no_such_key=1"])


@pytest.mark.unit
@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["scale", "--workers", "0"], "--workers: expected a positive integer, got '0'"),
        (["core", "--steps", "1024"], "go with `scale`"),
        (["scale", "--set", "no_such_key=1"], "--set no_such_key: neither"),
        (["pg", "--iterations", "0"], "--iterations: expected a positive integer, got '0'"),
    ],
)
def test_bad_scale_arguments_are_one_line_and_exit_2(argv, message, capsys):
    from bges.app.cli import bench_main

    assert bench_main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


@pytest.mark.unit
def test_a_benchmark_that_dies_inside_ray_is_one_line_and_exit_1(monkeypatch, capsys):
    """What a crash in Ray's core reaches Python as (an error from a Ray call): one line
    naming the benchmark and the error, exit 1, no traceback."""
    from ray.exceptions import RaySystemError

    import workers.bench.scale
    from bges.app.cli import bench_main

    def crash(**_):
        raise RaySystemError("the raylet died\nstack: logging.cc:…")

    monkeypatch.setattr(workers.bench.scale, "bench_scale", crash)
    assert bench_main(["scale", "--workers", "2", "--perturbations", "8"]) == 1
    err = capsys.readouterr().err
    assert err == "bges-bench: error: scale failed: RaySystemError: System error: the raylet died\n"
