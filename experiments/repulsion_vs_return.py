"""How much of a run's repulsion signal is just its return.

For each iteration t of a run directory, the perturbed policies' embeddings (from
``embeddings.parquet``) are compared with the reference set BGES repels from, the rollouts of
iterations t−1 and t−2 (``num_prev = 2``): the mean squared distance of each embedding to the
reference set is a proxy for its WD score. Printed per iteration: the Pearson correlation of
that distance with the rollout's return R_k, and with |R_k − R̄_ref| (how far its return is
from the reference set's mean return). A correlation near −1 with R_k means that, at that
iteration, moving away from the previous policies in embedding space is the same as losing
return. Usage: ``python experiments/repulsion_vs_return.py RUN_DIR [--every N]``.
"""

from __future__ import annotations

import argparse

import numpy as np
import pyarrow.parquet as pq


def correlations(run_dir: str, every: int) -> list[tuple[int, float, float]]:
    table = pq.read_table(f"{run_dir}/embeddings.parquet")
    it = table.column("iteration").to_numpy()
    kind = table.column("kind").to_numpy(zero_copy_only=False)
    rew = table.column("reward").to_numpy()
    emb = np.stack(table.column("embedding").to_numpy(zero_copy_only=False)).astype(np.float64)
    rows = []
    for t in range(2, int(it.max()) + 1, every):
        ref = (it == t - 1) | (it == t - 2)
        cur = (it == t) & (kind != "center")
        x, r = emb[cur], rew[cur]
        y = emb[ref]
        dist = (x * x).sum(1) - 2.0 * (x @ y.mean(0)) + (y * y).sum(1).mean()  # mean ‖x − y‖²
        rows.append(
            (
                t,
                float(np.corrcoef(dist, r)[0, 1]),
                float(np.corrcoef(dist, np.abs(r - rew[ref].mean()))[0, 1]),
            )
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--every", type=int, default=10)
    args = parser.parse_args()
    rows = correlations(args.run_dir, args.every)
    print("iteration  corr(dist, R)  corr(dist, |R - R_ref|)")
    for t, c1, c2 in rows:
        print(f"{t:9d}  {c1:13.2f}  {c2:23.2f}")
    c1 = np.array([r[1] for r in rows])
    c2 = np.array([r[2] for r in rows])
    print(f"median     {np.median(c1):13.2f}  {np.median(c2):23.2f}")


if __name__ == "__main__":
    main()
