"""Single-core timing of the BGES master's per-iteration core at the paper's settings.

Settings (App. B.2): D = 1000 random features, 100 warm-start dual steps per iteration,
n = 80 perturbed policies scored against the embeddings of the previous 2 policies
(160 = 2 × 80 reward-to-go vectors), reward-to-go embeddings of length 1000 with values in
the hundreds. Two numbers are reported, each the median over ``repeats`` runs:

(a) ``iteration_ms``: ``WassersteinRegularizer.update`` (Alg. 1, Alg. 7 step 4) +
    ``scores`` (step 5) + the ES gradient of step 6, ``g = (weights @ eps) / (n · σ)``,
    with a stand-in ``eps`` of shape (80, P = 1000) (the ES module itself lives elsewhere);
(b) ``estimate_wd_ms``: ``estimate_wd(x, y, gamma=1.0, num_features=1000, steps=100)``;
(c) ``update_1000_ms``: the update alone at 1 000 perturbed policies against 2 000 reference
    embeddings (the minibatch regime of the dual, n·m > 10⁶; ``bges-bench scale``'s wall).

BLAS is pinned to one thread while timing, with threadpoolctl (``blas_threads`` in the
result says what was in force).
"""

from __future__ import annotations

import contextlib
import platform
import time
from collections.abc import Iterator

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from bges.behavior.wasserstein import WassersteinRegularizer, estimate_wd

__all__ = ["bench_core"]

NUM_PERTURBATIONS = 80
NUM_REFERENCE = 160
EMBED_DIM = 1000
NUM_FEATURES = 1000
DUAL_STEPS = 100
NUM_PARAMS = 1000
SIGMA = 0.02
BETA = 0.5
LARGE = 1000  # perturbed policies of the large update (against 2 × LARGE references)


@contextlib.contextmanager
def _single_blas_thread() -> Iterator[int | None]:
    """Pin the BLAS NumPy uses to one thread inside the block (threadpoolctl); yields the
    thread count in force (None when no BLAS library was found)."""
    with threadpool_limits(limits=1, user_api="blas"):
        blas = [info["num_threads"] for info in threadpool_info() if info["user_api"] == "blas"]
        yield max(blas) if blas else None


def _reward_to_go(rng: np.random.Generator, num: int, drift: float) -> np.ndarray:
    """(num, EMBED_DIM) reward-to-go vectors; per-step rewards ≈ drift ± noise, sums ~ 100s."""
    rewards = drift + 0.05 * rng.standard_normal((num, 1))
    rewards = rewards + 0.3 * rng.standard_normal((num, EMBED_DIM))
    return np.cumsum(rewards[:, ::-1], axis=1)[:, ::-1]


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e3)


def bench_core(repeats: int = 5) -> dict:
    """Median wall-clock milliseconds of the master's core, one core, paper settings.

    Args:
        repeats: timed runs per measurement (after one untimed warm-up run each).

    Returns:
        JSON-able dict with ``iteration_ms`` (update + scores + ES gradient),
        ``update_ms``, ``scores_ms``, ``es_gradient_ms``, ``estimate_wd_ms``, the settings,
        the last WD estimates (cost units) and ``blas_threads``.
    """
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    rng = np.random.default_rng(0)
    x = _reward_to_go(rng, NUM_PERTURBATIONS, 0.52)  # perturbed policies' embeddings (μ)
    y = _reward_to_go(rng, NUM_REFERENCE, 0.50)  # previous 2 policies' embeddings (ν)
    eps = rng.standard_normal((NUM_PERTURBATIONS, NUM_PARAMS))
    rewards = rng.standard_normal(NUM_PERTURBATIONS)
    reg = WassersteinRegularizer(
        EMBED_DIM, gamma=1.0, num_features=NUM_FEATURES, steps=DUAL_STEPS, seed=0
    )
    out: dict[str, object] = {}

    def es_gradient(scores: np.ndarray) -> np.ndarray:
        # Alg. 7 step 6 with z-scored terms, g = (weights @ eps) / (n σ)
        wd = (scores - scores.mean()) / (scores.std() + 1e-12)
        weights = (1.0 - BETA) * rewards + BETA * wd
        return (weights @ eps) / (NUM_PERTURBATIONS * SIGMA)

    def iteration() -> None:
        out["wd"] = reg.update(x, y)
        out["grad_norm"] = float(np.linalg.norm(es_gradient(reg.scores(x))))

    def parts() -> None:
        t0 = time.perf_counter()
        reg.update(x, y)
        t1 = time.perf_counter()
        scores = reg.scores(x)
        t2 = time.perf_counter()
        es_gradient(scores)
        t3 = time.perf_counter()
        split.append((t1 - t0, t2 - t1, t3 - t2))

    def estimate() -> None:
        out["estimate_wd"] = estimate_wd(
            x, y, gamma=1.0, num_features=NUM_FEATURES, steps=DUAL_STEPS
        )

    large_x = _reward_to_go(rng, LARGE, 0.52)
    large_y = _reward_to_go(rng, 2 * LARGE, 0.50)
    large = WassersteinRegularizer(
        EMBED_DIM, gamma=1.0, num_features=NUM_FEATURES, steps=DUAL_STEPS, seed=0
    )

    def large_update() -> None:
        out["wd_1000"] = large.update(large_x, large_y)

    split: list[tuple[float, float, float]] = []
    with _single_blas_thread() as threads:
        iteration()  # warm-up: feature map construction, caches
        iteration_ms = _median_ms(iteration, repeats)
        for _ in range(repeats):
            parts()
        estimate()
        estimate_ms = _median_ms(estimate, repeats)
        large_update()
        large_ms = _median_ms(large_update, max(1, repeats // 2))
    update_ms, scores_ms, grad_ms = (float(v) * 1e3 for v in np.median(np.array(split), axis=0))
    return {
        "iteration_ms": round(iteration_ms, 3),
        "update_ms": round(update_ms, 3),
        "scores_ms": round(scores_ms, 3),
        "es_gradient_ms": round(grad_ms, 3),
        "estimate_wd_ms": round(estimate_ms, 3),
        "update_1000_ms": round(large_ms, 3),
        "target_ms": 50.0,
        "repeats": int(repeats),
        "blas_threads": threads,
        "num_perturbations": NUM_PERTURBATIONS,
        "num_reference": NUM_REFERENCE,
        "embed_dim": EMBED_DIM,
        "num_features": NUM_FEATURES,
        "dual_steps": DUAL_STEPS,
        "num_params": NUM_PARAMS,
        "wd_estimate": float(out["wd"]),
        "estimate_wd_value": float(out["estimate_wd"]),
        "numpy": np.__version__,
        "machine": platform.machine(),
    }
