"""``bges-bench fit``: could a compiled fit hide the synchronous master's dual update?

The synchronous BGES master fits λ1, λ2 (Alg. 1: ``dual_steps`` warm-started Adam steps of
the log-partition dual, Lemma C.2) after every barrier while the workers wait. Most of a step
is elementwise — the (n, m) logits, their exp and their row and column sums — which NumPy
runs as separate passes over memory and XLA can fuse into one. This benchmark times the
ascent of :func:`bges.behavior.ascent.ascend` on one core at the shape every update has once
``dual_fit_points`` caps it (n = m = 1 000 embeddings of 1 000 dimensions, D = 1 000 random
features, 100 steps from p = 0):

- ``numpy_ms``: :func:`~bges.behavior.ascent.ascend` itself (float32 features and
  products, float64 logits), BLAS on one thread;
- ``xla_f64_ms``: the same step rule as one compiled ``lax.fori_loop`` (float32 products,
  float64 logits), XLA on one thread;
- ``xla_f32_ms``: the same with float32 logits;

and, for each compiled loop, how far its end point is from NumPy's (``*_param_rel``: the
relative L2 distance of p) and how its λ1 ranks the points against NumPy's
(``*_score_spearman``: what the ES gradient reads). The compiled loops are measurements, not
a backend of the package: their float sums differ from NumPy's, so a run would not repeat
its NumPy twin bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from workers.bench.core import _median_ms, _reward_to_go, _single_blas_thread

__all__ = ["bench_fit"]

POINTS = 1000  # each side, as dual_fit_points caps it
STEPS = 100
NUM_FEATURES = 1000


def _problem():
    from bges.behavior.ascent import BANDWIDTH, DualProblem
    from bges.behavior.dual import unit_features
    from bges.behavior.geometry import Frame, pooled_standardization

    rng = np.random.default_rng(0)
    x = _reward_to_go(rng, POINTS, 0.52)
    y = _reward_to_go(rng, POINTS, 0.50)
    center, scale = pooled_standardization(x, y)
    frame = Frame.fit(center, scale, 2 * POINTS, BANDWIDTH)
    features = unit_features(x.shape[1], NUM_FEATURES, 0)
    return DualProblem(
        x, y, frame=frame, features=features, cost="sqeuclidean", gamma=1.0,
        max_pairs=10**6, rng=rng,
    )  # fmt: skip


def _numpy_ascent(prob, steps: int, lr: float) -> np.ndarray:
    from bges.behavior.ascent import ascend
    from bges.common.optim import Adam

    params = np.zeros(2 * NUM_FEATURES)
    ascend(prob, params, Adam(params.size, lr), steps, lr, 256, np.random.default_rng(0))
    return params


def _compiled_ascent(prob, steps: int, lr: float, logits_dtype):
    """The step rule of :func:`bges.behavior.ascent.ascend` (full product, Adam in ascent
    form, cosine decay, γ annealing) as one jitted loop; returns a function of p0."""
    import jax
    import jax.numpy as jnp

    from bges.behavior.ascent import _GAMMA_OPT_MIN, _GAMMA_REF

    fx, fy = jnp.asarray(prob.phi_x), jnp.asarray(prob.phi_y)
    costs = jnp.asarray(prob.costs, logits_dtype)
    n, m, d = prob.n, prob.m, NUM_FEATURES
    gamma_opt = max(prob.gamma_std, _GAMMA_OPT_MIN)
    gamma_hi = max(gamma_opt, _GAMMA_REF)
    anneal = max(1, steps // 2)
    b1, b2, eps = 0.9, 0.999, 1e-8

    def body(k, carry):
        p, mom, var = carry
        kf = k.astype(jnp.float64)
        gamma_k = gamma_hi * (gamma_opt / gamma_hi) ** jnp.minimum(1.0, kf / anneal)
        p32 = p.astype(jnp.float32)
        l1 = (fx @ p32[:d]).astype(logits_dtype)
        l2 = (fy @ p32[d:]).astype(logits_dtype)
        logits = (l1[:, None] - l2[None, :] - costs) / gamma_k.astype(logits_dtype)
        e = jnp.exp(logits - logits.max())
        z = e.sum()
        rows, cols = e.sum(1) / z, e.sum(0) / z
        g = jnp.concatenate([
            fx.T @ (1.0 / n - rows).astype(jnp.float32),
            fy.T @ (cols - 1.0 / m).astype(jnp.float32),
        ]).astype(jnp.float64)  # fmt: skip
        t = kf + 1.0
        mom = b1 * mom + (1 - b1) * g
        var = b2 * var + (1 - b2) * g * g
        cos_k = 0.5 * (1.0 + jnp.cos(math.pi * kf / steps))
        step = lr * cos_k * jnp.sqrt(jnp.minimum(1.0, gamma_k / _GAMMA_REF))
        p = p + step * (mom / (1 - b1**t)) / (jnp.sqrt(var / (1 - b2**t)) + eps)
        return p, mom, var

    @jax.jit
    def run(p0):
        zeros = jnp.zeros_like(p0)
        return jax.lax.fori_loop(0, steps, body, (p0, zeros, zeros))[0]

    return run


def bench_fit(repeats: int = 3, steps: int = STEPS) -> dict:
    """Median milliseconds of ``steps`` ascent steps at 1 000 × 1 000 points, NumPy against
    two compiled loops, and how close the compiled loops' results are (module docstring).
    JAX's 64-bit types are on only inside (the caller's JAX keeps its defaults)."""
    import jax

    with jax.enable_x64(True):
        return _bench_fit(repeats, steps)


def _bench_fit(repeats: int, steps: int) -> dict:
    import jax

    from bges.behavior.ascent import LR
    from bges.behavior.jobs import spearman

    prob = _problem()
    out: dict = {"points": POINTS, "num_features": NUM_FEATURES, "steps": steps}
    with _single_blas_thread() as threads:
        p_np = _numpy_ascent(prob, steps, LR)
        ms = _median_ms(lambda: _numpy_ascent(prob, steps, LR), repeats)
        out["numpy_ms"] = round(ms, 2)
    out["blas_threads"] = threads
    scores_np = prob.phi_x.astype(np.float64) @ p_np[:NUM_FEATURES]
    p0 = jax.numpy.zeros(2 * NUM_FEATURES, jax.numpy.float64)
    for name, dtype in (("xla_f64", jax.numpy.float64), ("xla_f32", jax.numpy.float32)):
        run = _compiled_ascent(prob, steps, LR, dtype)
        p = np.asarray(run(p0).block_until_ready())  # compiles
        ms = _median_ms(lambda run=run: run(p0).block_until_ready(), repeats)
        out[f"{name}_ms"] = round(ms, 2)
        out[f"{name}_param_rel"] = float(np.linalg.norm(p - p_np) / np.linalg.norm(p_np))
        scores = prob.phi_x.astype(np.float64) @ p[:NUM_FEATURES]
        out[f"{name}_score_spearman"] = spearman(scores, scores_np)
        out[f"{name}_speedup"] = round(out["numpy_ms"] / out[f"{name}_ms"], 2)
    out["jax"] = jax.__version__
    return out
