"""Per-run statistics of policy-gradient runs, as the results pages quote them.

One Markdown row per run directory: the mean ``reward_mean`` (training episodes' return) of
the last N iterations, the mean of the last 10 mean-action evals, the median KL(π_old ‖
π_new) per iteration, the final policy entropy, and the median seconds per iteration of
the rollouts and of the learner's update.

Usage: ``python experiments/pg_stats.py RUN_DIR ... [--rewards 50]``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bges.common.metrics import read_metrics

#: the columns of :func:`row` (``{rewards}``: the N of the reward column)
HEAD = ["run", "iterations", "reward_mean, last {rewards}", "eval, last 10", "median KL",
        "final entropy", "rollout s", "update s"]  # fmt: skip


def _values(m: dict, key: str) -> np.ndarray:
    return np.array([v for v in m.get(key, []) if v is not None and np.isfinite(v)], float)


def row(run: Path, rewards: int = 50) -> list[str]:
    m = read_metrics(run)
    if len(m.get("iteration", [])) == 0:
        raise ValueError(f"{run}: no iterations")
    tail = _values({"r": m["reward_mean"][-rewards:]}, "r")
    evals = _values(m, "eval_return")[-10:]
    cells = [run.name, str(m["iteration"][-1])]
    for values, stat in (
        (tail, np.mean), (evals, np.mean), (_values(m, "kl"), np.median),
        (_values(m, "entropy")[-1:], np.mean), (_values(m, "rollout_s"), np.median),
        (_values(m, "update_s"), np.median),
    ):  # fmt: skip
        cells.append(f"{stat(values):.4g}" if values.size else "")
    return cells


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+")
    parser.add_argument("--rewards", type=int, default=50, metavar="N")
    args = parser.parse_args()
    head = [h.format(rewards=args.rewards) for h in HEAD]
    try:
        rows = [row(Path(d), args.rewards) for d in args.run_dirs]
    except (OSError, ValueError) as err:
        parser.error(str(err))
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for cells in rows:
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
