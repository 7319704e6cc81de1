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
  correlation near 1 means that more dual steps would not change the update;
* which candidate the update kept (ascent end, its start, or p = 0, which makes every score
  tie; see :attr:`bges.behavior.wasserstein.WassersteinRegularizer.kept`).

``--grid 10,30,100,...`` asks instead whether the warm start pays: for each step count k and
each warm start (``function``, ``relative``, ``none`` = cold; see
:mod:`bges.behavior.wasserstein`) it replays a chain with k steps per iteration and prints the
median Spearman against the ``--steps`` fit, with the number of measured iterations whose update
kept p = 0.

Usage: ``python experiments/dual_steps.py RUN_DIR [--every N] [--steps S] [--iterations T]
[--grid K1,K2,...]``.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections import deque
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from bges.app.training import load_expert
from bges.behavior.regularizers import regularizer_for
from bges.behavior.wasserstein import WARM_STARTS
from bges.common.metrics import read_embeddings
from bges.config import Config, load_toml, stored_config
from bges.es.strategy import behaviour_space


def _ranks(a: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(a)).astype(np.float64)


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return 0.0  # tied scores carry no order
    return float(np.corrcoef(_ranks(a), _ranks(b))[0, 1])


def _load(run_dir: str) -> Config:
    cfg = stored_config(load_toml(Path(run_dir) / "config.toml"))
    if cfg.embedding_norm == "obs":  # its map changed every iteration with the statistics
        raise ValueError(f"{run_dir}: embedding_norm = 'obs' runs cannot be replayed")
    if cfg.regularizer != "wd":
        raise ValueError(f"{run_dir} uses regularizer {cfg.regularizer!r}, which has no dual steps")
    return cfg


def replay_inputs(
    run_dir: str, cfg: Config, iterations: int | None = None
) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """(t, μ's support x (n, k), ν's support y (m, k)) of each iteration, as training saw them."""
    data = read_embeddings(Path(run_dir))
    it, kind, emb = data["iteration"], data["kind"], data["embedding"]
    expert = load_expert(cfg.expert)  # the (m, k) float32 set training uses, or None
    space = behaviour_space(cfg, expert)  # embedding_norm, as in training
    emb = space(emb)
    expert = None if expert is None else space(expert)
    history: deque[np.ndarray] = deque(maxlen=cfg.num_prev)
    steps = np.unique(it)  # iteration numbers as saved (from 1; runs before bges 0.2: from 0)
    for t in steps if iterations is None else steps[:iterations]:
        now = it == t
        plus, minus = emb[now & (kind == "+")], emb[now & (kind == "-")]
        x = np.stack([plus, minus], axis=1).reshape(-1, emb.shape[1])  # the run's pair order
        center = emb[now & (kind == "center")]
        if expert is not None:
            y = expert
        else:
            y = np.concatenate(list(history)) if history else center
        yield int(t), x, y
        history.append(np.concatenate([x, center]))


def convergence(
    run_dir: str, every: int = 5, steps: int = 2000, iterations: int | None = None
) -> list[tuple[int, float, float, float, str]]:
    """Rows (t, run's WD estimate, converged WD estimate, Spearman of the two score sets,
    candidate the run's update kept).

    Raises ValueError for a run whose regulariser is not the WD (no dual to converge).
    """
    cfg = _load(run_dir)
    converged_cfg = dataclasses.replace(cfg, dual_steps=steps)
    chain = None
    rows = []
    for i, (t, x, y) in enumerate(replay_inputs(run_dir, cfg, iterations)):
        chain = chain or regularizer_for(cfg, x.shape[1])
        estimate = chain.update(x, y)
        if i % every == 0:
            fresh = regularizer_for(converged_cfg, x.shape[1])
            converged = fresh.update(x, y)
            rho = _spearman(chain.scores(x), fresh.scores(x))
            rows.append((t, estimate, converged, rho, chain.kept))
    return rows


def warm_versus_cold(
    run_dir: str,
    grid: list[int],
    every: int = 5,
    steps: int = 2000,
    iterations: int | None = None,
) -> list[tuple[int, dict[str, float], dict[str, int]]]:
    """Rows (k, {warm start: median Spearman}, {warm start: iterations that kept p = 0}).

    For each warm start of :data:`bges.behavior.wasserstein.WARM_STARTS` a chain runs k steps at
    every iteration, as a run with dual_steps = k would (``"none"`` is a cold fit). Spearman
    is against a ``steps``-step cold fit on the same μ, ν, at every ``every``-th iteration.
    """
    cfg = _load(run_dir)
    inputs = list(replay_inputs(run_dir, cfg, iterations))
    dim = inputs[0][1].shape[1]
    reference = {}
    for t, x, y in inputs[::every]:
        fresh = regularizer_for(dataclasses.replace(cfg, dual_steps=steps), dim)
        fresh.update(x, y)
        reference[t] = fresh.scores(x)
    rows = []
    for k in grid:
        rho, zero = {}, {}
        for mode in WARM_STARTS:
            k_cfg = dataclasses.replace(cfg, dual_steps=k, dual_warm_start=mode)
            chain = regularizer_for(k_cfg, dim)
            values, zero[mode] = [], 0
            for t, x, y in inputs:
                chain.update(x, y)
                if t in reference:
                    zero[mode] += chain.kept == "zero"
                    values.append(_spearman(chain.scores(x), reference[t]))
            rho[mode] = float(np.median(values))
        rows.append((k, rho, zero))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--every", type=int, default=5, help="measure every N iterations")
    parser.add_argument("--steps", type=int, default=2000, help="cold dual steps of the reference")
    parser.add_argument("--iterations", type=int, default=None, help="only the first T")
    parser.add_argument("--grid", default="", help="comma-separated step counts: warm vs cold")
    args = parser.parse_args()
    if args.every < 1 or args.steps < 1:
        parser.error("--every and --steps must be positive")
    try:
        grid = [int(k) for k in args.grid.split(",") if k.strip()]
    except ValueError:
        parser.error(f"--grid expects comma-separated integers, got {args.grid!r}")
    if any(k < 0 for k in grid):
        parser.error("--grid step counts must be >= 0")
    try:
        if grid:
            rows = warm_versus_cold(args.run_dir, grid, args.every, args.steps, args.iterations)
        else:
            rows = convergence(args.run_dir, args.every, args.steps, args.iterations)
    except (OSError, ValueError) as err:
        parser.error(str(err))
    if grid:
        print(f"median Spearman of the scores against a {args.steps}-step cold fit")
        header = "  ".join(f"{m:>9}" for m in WARM_STARTS)
        print(f"steps  {header}   p = 0 kept ({', '.join(WARM_STARTS)})")
        for k, rho, zero in rows:
            cells = "  ".join(f"{rho[m]:9.2f}" for m in WARM_STARTS)
            print(f"{k:5d}  {cells}   {', '.join(str(zero[m]) for m in WARM_STARTS)}")
        return
    print(f"iteration  WD (run's chain)  WD ({args.steps} cold steps)  spearman(scores)  kept")
    for t, est, conv, rho, kept in rows:
        print(f"{t:9d}  {est:17.4g}  {conv:21.4g}  {rho:16.2f}  {kept}")
    print(f"median     {'':17s}  {'':21s}  {np.median([r[3] for r in rows]):16.2f}")
    print(f"p = 0 kept in {sum(r[4] == 'zero' for r in rows)} of {len(rows)} measured iterations")


if __name__ == "__main__":
    main()
