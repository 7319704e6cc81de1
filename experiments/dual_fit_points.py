"""How close the master's WD fit on a subsample (``dual_fit_points``) comes to the fit on
every point, and what it costs (issue 31: the master's update at 10 000 perturbations).

A synthetic ES run without envs: θ ∈ ℝ^P, the embedding of a policy Φ(θ) = tanh(Aθ + b)·s +
noise (d = 1 000, like a 1 000-step reward-to-go), antithetic pairs θ_t ± σε_k, and the
reference set the embeddings of the two previous iterations' pairs (θ moved by a fixed
step each iteration, as `num_prev = 2` keeps them). For each number of pairs, a full
regulariser and one per cap are updated on the same ``iterations`` iterations (the warm start
is part of the fit), and the last iteration is measured:

- ``flat``: the fit kept p = 0 (λ1 ≡ 0, every score tied: the WD term had no effect);
- ``step_cos``: cosine between the WD part of the ES gradient, Σ_k (s⁺_k − s⁻_k) ε_k, and
  the direction θ moved in (the reference policies lie behind θ_t along it, so a repelling
  WD term points along it; a random direction in ℝ^P has |cos| ≈ 1/√P ≈ 0.06); 0 if flat;
- ``update_s``: wall time of the update plus its scores (one process, one BLAS thread).

Usage: python experiments/dual_fit_points.py [--pairs 500 2000 5000]
       [--caps 0 1000 2048] [--seeds 0 1 2] [--out results/dual_fit_points.json]
       python experiments/dual_fit_points.py --table results/dual_fit_points.json
       (the markdown table of results/performance.md from that file: per setting the seeds'
       step_cos, how many were flat, the median update time)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from bges.behavior.wasserstein import WassersteinRegularizer

DIM, PARAMS, SIGMA, STEP = 1000, 300, 0.05, 0.2


def embeddings(thetas: np.ndarray, a: np.ndarray, b: np.ndarray, rng) -> np.ndarray:
    """Φ(θ) of each row of ``thetas`` (N, P): (N, d) float64, with per-episode noise."""
    clean = 10.0 * np.tanh(thetas @ a.T + b)
    return clean + 0.5 * rng.standard_normal(clean.shape)


def batch(theta, pairs, a, b, rng):
    """(ε (pairs, P), Φ of θ ± σε in pair order (2·pairs, d))."""
    eps = rng.standard_normal((pairs, theta.size))
    thetas = np.stack([theta + SIGMA * eps, theta - SIGMA * eps], axis=1).reshape(-1, theta.size)
    return eps, embeddings(thetas, a, b, rng)


def _cos(u: np.ndarray, v: np.ndarray) -> float:
    return float(u @ v / (np.linalg.norm(u) * np.linalg.norm(v)))


def compare(pairs: int, caps: list[int], iterations: int, seed: int) -> list[dict]:
    """One synthetic run of ``iterations`` + 2 iterations at ``pairs`` antithetic pairs; a
    regulariser per cap (0: every point) updated on each; the last iteration's rows."""
    rng = np.random.default_rng([seed, pairs])
    a = rng.standard_normal((DIM, PARAMS)) / np.sqrt(PARAMS)
    b = rng.standard_normal(DIM)
    direction = rng.standard_normal(PARAMS)
    direction *= STEP / np.linalg.norm(direction)
    regs = {cap: WassersteinRegularizer(DIM, steps=100, seed=seed, fit_points=cap) for cap in caps}
    theta, previous, rows = np.zeros(PARAMS), [], []
    for it in range(iterations + 2):
        eps, x = batch(theta, pairs, a, b, rng)
        if len(previous) == 2:
            y = np.concatenate(previous)
            for cap, reg in regs.items():
                start = time.perf_counter()
                reg.update(x, y)
                scores = reg.scores(x)
                elapsed = time.perf_counter() - start
                if it == iterations + 1:
                    grad = (scores.reshape(-1, 2) @ np.array([1.0, -1.0])) @ eps
                    flat = bool(np.ptp(scores) == 0.0)
                    rows.append({
                        "pairs": pairs, "perturbations": 2 * pairs, "reference": y.shape[0],
                        "fit_points": cap, "seed": seed, "flat": flat,
                        "step_cos": 0.0 if flat else _cos(grad, direction),
                        "update_s": elapsed, "wd": float(reg.last_value),
                    })  # fmt: skip
        previous = [*previous[-1:], x]
        theta = theta + direction
    return rows


def table(rows: list[dict]) -> str:
    """Markdown: one line per (perturbations, fit_points), the seeds' values side by side."""
    lines = [
        "| perturbations | reference | fit_points | step_cos per seed | flat | median update s |",
        "|---|---|---|---|---|---|",
    ]
    keys = sorted({(r["perturbations"], r["fit_points"]) for r in rows})
    for perturbations, cap in keys:
        group = [r for r in rows if (r["perturbations"], r["fit_points"]) == (perturbations, cap)]
        cos = " / ".join("flat" if r["flat"] else f"{r['step_cos']:.2f}" for r in group)
        flat = sum(r["flat"] for r in group)
        update = float(np.median([r["update_s"] for r in group]))
        lines.append(
            f"| {perturbations} | {group[0]['reference']} | {cap or 'all'} | {cos} | "
            f"{flat}/{len(group)} | {update:.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, nargs="+", default=[500, 2000, 5000])
    parser.add_argument("--caps", type=int, nargs="+", default=[0, 1000, 2048])
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--out", type=Path, default=Path("results/dual_fit_points.json"))
    parser.add_argument("--table", type=Path, metavar="FILE.json", help="print the table only")
    args = parser.parse_args(argv)
    if args.table:
        print(table(json.loads(args.table.read_text())["rows"]))
        return 0
    rows = []
    with threadpool_limits(1):
        for pairs in args.pairs:
            for seed in args.seeds:
                for row in compare(pairs, args.caps, args.iterations, seed):
                    rows.append(row)
                    print(json.dumps(row), flush=True)
    args.out.write_text(json.dumps({"dim": DIM, "params": PARAMS, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
