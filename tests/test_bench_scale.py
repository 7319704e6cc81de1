"""``bges-bench scale`` (:mod:`workers.bench_scale`) on the session's local Ray."""

from __future__ import annotations

import pytest


@pytest.mark.service
def test_the_scale_benchmark_times_both_families_on_the_live_session(ray_session):
    """bges-bench scale at its smallest: one ES and one PG setting over the sleeping env,
    each against its ideal, with the master's share, the bytes and the memory."""
    from workers.bench_scale import bench_scale

    out = bench_scale((2,), (8,), (2,), (256,), iterations=1)
    assert out["cores"] == 2.0 and len(out["es"]) == len(out["pg"]) == 1
    for row in (*out["es"], *out["pg"]):
        assert row["num_workers"] == 2
        assert 0 < row["ideal_s"] < row["iteration_s"] and 0 < row["efficiency"] < 1
        assert 0 < row["update_frac"] < 1 and row["bytes_per_iteration"] > 0
        assert row["driver_rss_mb"] > 50 and row["master_rss_mb"] > 50
    # 8 perturbations and 1 eval episode of 2 · 1 ms each, on 2 workers
    assert out["es"][0]["ideal_s"] == pytest.approx(9 * 2 * 1e-3 / 2)
