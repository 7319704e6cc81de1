"""How far are a pipelined master's scores from the fresh fit's? (issue 37, ``dual_pipeline``)

Runs a BGES config in one process (the README's ask/tell loop, synchronous: the fresh fit
scores every iteration) and, at each iteration after the first, also computes the scores
the pipelined master would have used from the same state — the last fit's coefficients in
this iteration's frame (``refine 0``), and that start refined by k ascent steps on this
iteration's points (``--refine K ...``) — then prints, per variant, the median and 10th
percentile over iterations of their Spearman correlation with the fresh fit's scores, and
how often it is negative.

Usage::

    python experiments/pipeline_staleness.py --config point --seeds 0 3 --refine 5 10 20
"""

from __future__ import annotations

import argparse

import numpy as np

from bges.behavior.embeddings import get_embedding
from bges.behavior.wasserstein import score_blocks, spearman
from bges.config import build_config
from bges.es.noise import NoiseTable
from bges.es.rollout import build_policy, initial_theta, rollout_ask, run_env
from bges.es.strategy import BGES


def staleness(config: str, seed: int, refines: list[int], sets: list[str]) -> dict:
    """{k: Spearman per iteration} for one run (k = 0: the stale start itself)."""
    cfg = build_config(config, [f"seed={seed}", *sets])
    policy = build_policy(cfg)
    noise = NoiseTable.from_seed(policy.num_params, cfg.noise_size, cfg.seed)
    strategy = BGES(cfg, policy.num_params, policy.obs_dim, noise, initial_theta(policy, seed))
    env, embedding = run_env(cfg), get_embedding(cfg.embedding)
    found: dict[int, list[float]] = {k: [] for k in [0, *refines]}
    pending: dict[int, np.ndarray] = {}
    ensure = strategy._ensure_regularizer

    def probed_ensure(embed_dim: int) -> None:  # the regulariser, probed once it is built
        if strategy.regularizer is None:
            ensure(embed_dim)
            probe(strategy.regularizer)

    strategy._ensure_regularizer = probed_ensure

    def probe(reg) -> None:
        update, scores = reg.update, reg.scores

        def probed_update(x, y):
            pending.clear()
            if reg.num_updates > 0:
                for k in found:
                    pending[k] = score_blocks(reg.begin_update(x, y, refine_steps=k)[1], x)
            return update(x, y)

        def probed_scores(x):
            fresh = scores(x)
            for k, stale in pending.items():
                found[k].append(spearman(stale, fresh))
            return fresh

        reg.update, reg.scores = probed_update, probed_scores

    for _ in range(cfg.iterations):
        ask = strategy.ask()
        strategy.tell(ask, rollout_ask(env, policy, noise, ask, cfg.horizon, embedding))
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default="point")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 3])
    parser.add_argument("--refine", type=int, nargs="*", default=[5, 10, 20])
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    print("| seed | scores from | median Spearman | 10th percentile | negative |")
    print("|---|---|---|---|---|")
    for seed in args.seeds:
        for k, values in staleness(args.config, seed, args.refine, args.set).items():
            v = np.array(values)
            v = v[np.isfinite(v)]
            name = "p_{t−1} in frame t" if k == 0 else f"… refined {k} steps"
            print(f"| {seed} | {name} | {np.median(v):.2f} | {np.percentile(v, 10):.2f} | "
                  f"{(v < 0).mean():.0%} |")  # fmt: skip


if __name__ == "__main__":
    main()
