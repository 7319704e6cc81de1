"""Entropic WD_γ between a Gaussian policy's actions and a narrower copy of them (common
random numbers, as the WD trust region samples them): does shrinking the new policy's std
lower the penalty? Exact entropic OT (POT's log-domain Sinkhorn) between M = 10 samples in
a = 3 dimensions, γ = 0.1 (App. B.1), mean over 200 draws.

Usage: ``python experiments/entropic_bias.py`` (POT comes with the ``test`` extra)
"""

from __future__ import annotations

import numpy as np
import ot

GAMMA, SAMPLES, DIM, DRAWS = 0.1, 10, 3, 200
RATIOS = (1.0, 0.5, 0.2, 0.05, 0.01)


def entropic_wd(x: np.ndarray, y: np.ndarray, gamma: float) -> float:
    """⟨P, C⟩ + γ·KL(P ‖ a ⊗ b) at the entropic plan P, uniform weights, cost ‖x − y‖²."""
    cost = ot.dist(x, y)
    a = np.full(len(x), 1.0 / len(x))
    plan = ot.sinkhorn(a, a, cost, gamma, numItermax=5000, method="sinkhorn_log")
    return float(
        np.sum(plan * cost) + gamma * np.sum(plan * np.log(plan / np.outer(a, a) + 1e-300))
    )


def main() -> None:
    rng = np.random.default_rng(0)
    print("| σ_old | " + " | ".join(f"σ_new = {r:g} σ_old" for r in RATIOS) + " |")
    print("|---:|" + "---:|" * len(RATIOS))
    for s_old in (1.0, 0.3, 0.1):
        row = []
        for ratio in RATIOS:
            eps = rng.standard_normal((DRAWS, SAMPLES, DIM))
            row.append(np.mean([entropic_wd(s_old * e, ratio * s_old * e, GAMMA) for e in eps]))
        print(f"| {s_old:g} | " + " | ".join(f"{v:.4f}" for v in row) + " |")


if __name__ == "__main__":
    main()
