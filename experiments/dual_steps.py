"""Have a run's warm-started dual steps converged the WD scores its updates used?

Alg. 7 step 4 runs only ``dual_steps`` (100 in B.2) steps of Alg. 1 per iteration, warm
started from the previous iteration's test functions. This script replays that chain on the
embeddings a run saved (``embeddings.parquet``; reference set as in the run: the previous
``num_prev`` iterations' rollouts, θ_0's own embedding at t = 0, or the expert's) and, every
``--every`` iterations, also fits the same μ, ν from scratch with ``--steps`` cold steps (a
near-converged dual). Printed per measured iteration:

* the run's WD estimate and the converged one (cost units; both are lower bounds on WD_γ,
  so a larger value is a better-converged dual);
* the Spearman correlation of the two sets of per-policy scores (Alg. 7 step 5). BGES ranks
  the scores (``fitness_shaping = "centered_rank"``), so only their order reaches θ: a
  correlation near 1 means that more dual steps would not change the update.

Usage: ``python experiments/dual_steps.py RUN_DIR [--every N] [--steps S] [--iterations T]``.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections import deque
from pathlib import Path

import numpy as np

from bges.cli import load_expert
from bges.config import build_config
from bges.metrics import read_embeddings
from bges.strategy import behaviour_space, regularizer_for


def _ranks(a: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(a)).astype(np.float64)


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(_ranks(a), _ranks(b))[0, 1])


def convergence(
    run_dir: str, every: int = 5, steps: int = 2000, iterations: int | None = None
) -> list[tuple[int, float, float, float]]:
    """Rows (t, run's WD estimate, converged WD estimate, Spearman of the two score sets).

    Raises ValueError for a run whose regulariser is not the WD (no dual to converge).
    """
    cfg = build_config(str(Path(run_dir) / "config.toml"))
    if cfg.embedding_norm == "obs":  # its map changed every iteration with the statistics
        raise ValueError(f"{run_dir}: embedding_norm = 'obs' runs cannot be replayed")
    if cfg.regularizer != "wd":
        raise ValueError(f"{run_dir} uses regularizer {cfg.regularizer!r}, which has no dual steps")
    data = read_embeddings(Path(run_dir))
    it, kind, emb = data["iteration"], data["kind"], data["embedding"]
    expert = load_expert(cfg.expert)  # the (m, k) float32 set training uses, or None
    space = behaviour_space(cfg, expert)  # embedding_norm, as in training
    emb = space(emb)
    expert = None if expert is None else space(expert)
    chain = regularizer_for(cfg, emb.shape[1])
    converged_cfg = dataclasses.replace(cfg, dual_steps=steps)
    history: deque[np.ndarray] = deque(maxlen=cfg.num_prev)
    last = int(it.max()) if iterations is None else min(int(it.max()), iterations - 1)
    rows = []
    for t in range(last + 1):
        now = it == t
        plus, minus = emb[now & (kind == "+")], emb[now & (kind == "-")]
        x = np.stack([plus, minus], axis=1).reshape(-1, emb.shape[1])  # the run's pair order
        center = emb[now & (kind == "center")]
        if expert is not None:
            y = expert
        else:
            y = np.concatenate(list(history)) if history else center
        estimate = chain.update(x, y)
        if t % every == 0:
            fresh = regularizer_for(converged_cfg, emb.shape[1])
            converged = fresh.update(x, y)
            rows.append((t, estimate, converged, _spearman(chain.scores(x), fresh.scores(x))))
        history.append(np.concatenate([x, center]))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--every", type=int, default=5, help="measure every N iterations")
    parser.add_argument("--steps", type=int, default=2000, help="cold dual steps of the reference")
    parser.add_argument("--iterations", type=int, default=None, help="only the first T")
    args = parser.parse_args()
    if args.every < 1 or args.steps < 1:
        parser.error("--every and --steps must be positive")
    try:
        rows = convergence(args.run_dir, args.every, args.steps, args.iterations)
    except (OSError, ValueError) as err:
        parser.error(str(err))
    print(f"iteration  WD (run's chain)  WD ({args.steps} cold steps)  spearman(scores)")
    for t, est, conv, rho in rows:
        print(f"{t:9d}  {est:17.4g}  {conv:21.4g}  {rho:16.2f}")
    print(f"median     {'':17s}  {'':21s}  {np.median([r[3] for r in rows]):16.2f}")


if __name__ == "__main__":
    main()
