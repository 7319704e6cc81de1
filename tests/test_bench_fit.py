"""``bges-bench fit`` (:mod:`workers.bench.fit`): its compiled loops follow the NumPy ascent's
step rule, so its timings compare the same computation."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.unit


def test_the_compiled_ascents_follow_the_numpy_one():
    import jax.numpy as jnp

    from workers.bench.fit import bench_fit

    out = bench_fit(repeats=1, steps=4)
    assert jnp.zeros(1).dtype == jnp.float32  # the caller's JAX keeps its 32-bit defaults
    assert out["xla_f64_param_rel"] < 1e-5  # float32 products in both: not bit for bit
    assert out["xla_f32_param_rel"] < 1e-3
    assert out["xla_f64_score_spearman"] > 0.999 and out["xla_f32_score_spearman"] > 0.99
    assert all(out[k] > 0 for k in ("numpy_ms", "xla_f64_ms", "xla_f32_ms"))
