"""How much of a run's behaviour signal is just its return.

For each iteration t of a run directory, the perturbed policies' embeddings (from
``embeddings.parquet``) are compared with the reference set of the run: the shipped or given
expert's embeddings when the run's config names an ``expert`` (imitation, β < 0), else the
rollouts of iterations t−1 and t−2 (``num_prev = 2``, the set BGES repels from). Printed
per iteration:

* the Pearson correlation of the mean squared distance of each embedding to the reference
  set (a proxy for its WD score) with the rollout's return R_k, and with |R_k − R̄_ref|
  (how far its return is from the reference set's mean return);
* the Spearman (rank) correlation of the run's own regulariser scores (Alg. 7 step 5,
  rebuilt from the run's config and updated at every iteration as in the run) with R_k.
  BGES ranks the scores and the rewards separately (``fitness_shaping = "centered_rank"``),
  so a rank correlation near ±1 means that the behaviour term orders the perturbations as
  the reward does: for β < 0 and a correlation near −1 the update is ES's, rescaled.

A correlation near −1 with R_k means that, at that iteration, moving away from the reference
in embedding space is the same as losing return. Usage:
``python experiments/repulsion_vs_return.py RUN_DIR [--every N]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bges.behavior.regularizers import regularizer_for
from bges.common.metrics import read_embeddings
from bges.config import load_toml, resolve_expert_path, stored_config
from bges.es.strategy import behaviour_space


def _ranks(a: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(a)).astype(np.float64)


def _expert(spec: str) -> tuple[np.ndarray, float]:
    """Embeddings (m, k) and mean return of an expert .npz path or shipped name."""
    with np.load(resolve_expert_path(spec), allow_pickle=False) as npz:
        returns = npz["returns"] if "returns" in npz else np.array([np.nan])
        return np.asarray(npz["embeddings"], dtype=np.float64), float(np.mean(returns))


def correlations(run_dir: str, every: int) -> list[tuple[int, float, float, float]]:
    """Rows (t, corr(dist, R), corr(dist, |R − R̄_ref|), spearman(score, R)) every ``every``."""
    cfg = stored_config(load_toml(Path(run_dir) / "config.toml"))
    if cfg.embedding_norm == "obs":  # its map changed every iteration with the statistics
        raise ValueError(f"{run_dir}: embedding_norm = 'obs' runs cannot be replayed")
    data = read_embeddings(Path(run_dir))
    it, kind, rew = data["iteration"], data["kind"], data["reward"]
    emb = data["embedding"].astype(np.float64)
    expert = _expert(cfg.expert) if cfg.expert else None
    space = behaviour_space(cfg, None if expert is None else expert[0])  # as in training
    emb = space(emb)
    expert = None if expert is None else (space(expert[0]), expert[1])
    reg = regularizer_for(cfg, emb.shape[1])
    steps = np.unique(it)  # iteration numbers as saved (from 1; runs before bges 0.2: from 0)
    rows = []
    for i, t in enumerate(steps if expert is not None else steps[2:]):
        cur = (it == t) & (kind != "center")
        x, r = emb[cur], rew[cur]
        if expert is not None:
            y, r_ref = expert
        else:
            ref = (it == t - 1) | (it == t - 2)
            y, r_ref = emb[ref], float(rew[ref].mean())
        reg.update(x, y)
        if i % every:
            continue
        dist = (x * x).sum(1) - 2.0 * (x @ y.mean(0)) + (y * y).sum(1).mean()  # mean ‖x − y‖²
        rows.append(
            (
                int(t),
                float(np.corrcoef(dist, r)[0, 1]),
                float(np.corrcoef(dist, np.abs(r - r_ref))[0, 1]),
                float(np.corrcoef(_ranks(reg.scores(x)), _ranks(r))[0, 1]),
            )
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--every", type=int, default=10)
    args = parser.parse_args()
    if args.every < 1:
        parser.error("--every must be positive")
    try:
        rows = correlations(args.run_dir, args.every)
    except (OSError, ValueError) as err:
        parser.error(str(err))
    print("iteration  corr(dist, R)  corr(dist, |R - R_ref|)  spearman(score, R)")
    for t, c1, c2, c3 in rows:
        print(f"{t:9d}  {c1:13.2f}  {c2:23.2f}  {c3:18.2f}")
    med = np.median(np.array([r[1:] for r in rows]), axis=0)
    print(f"median     {med[0]:13.2f}  {med[1]:23.2f}  {med[2]:18.2f}")


if __name__ == "__main__":
    main()
