"""Per-run statistics of policy-gradient runs, as the results pages quote them.

One Markdown row per run directory: the mean ``reward_mean`` (training episodes' return) of
the last N iterations, the mean of the last 10 mean-action evals, the median KL(π_old ‖
π_new) per iteration, the final policy entropy, and the median seconds per iteration of
the rollouts and of the learner's update.

:func:`beta_row` is what a trust region read and did: for a penalty, how often its
adaptive β doubled and halved, the share of iterations it spent at its floor (10⁻⁴ β₀) and
its final value, and the median divergence of the penalised update (what the rule reads);
for every region the median divergence of the accepted step, and how often the line search
cut a step (a halving or more) or rejected it.

Usage: ``python experiments/pg_stats.py RUN_DIR ... [--rewards 50] [--beta]``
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


#: the columns of :func:`beta_row`
BETA_HEAD = ["run", "β ×2", "β ÷2", "at floor", "final β", "median D, update",
             "median D, accepted", "cut", "rejected"]  # fmt: skip


def beta_row(run: Path) -> list[str]:
    """What the run's trust region read and did (β's columns blank for a natural step)."""
    m = read_metrics(run)
    beta = _values(m, "beta")
    if beta.size >= 2:
        moves = np.diff(np.log2(beta))
        floor = np.isclose(beta, beta[0] * 1e-4, rtol=1e-6)  # TargetBeta's floor: 1e-4 β₀
        cells = [run.name, str(int((moves > 0).sum())), str(int((moves < 0).sum())),
                 f"{floor.mean():.0%}", f"{beta[-1]:.3g}"]  # fmt: skip
    else:
        cells = [run.name, "", "", "", ""]
    steps = np.array([v for v in m.get("line_search_step", []) if v is not None], int)
    update, searched = _values(m, "update_divergence"), _values(m, "wd")
    if not searched.size:  # kl, kl_penalty: the divergence is the KL
        searched = _values(m, "kl")
    cells += [f"{np.median(update):.4f}" if update.size else "", f"{np.median(searched):.4f}"]
    if steps.size:
        cells += [f"{(steps > 0).mean():.0%}", f"{(steps < 0).mean():.0%}"]
    else:
        cells += ["", ""]
    return cells


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+")
    parser.add_argument("--rewards", type=int, default=50, metavar="N")
    parser.add_argument("--beta", action="store_true", help="what the adaptive β did instead")
    args = parser.parse_args()
    head = BETA_HEAD if args.beta else [h.format(rewards=args.rewards) for h in HEAD]
    try:
        rows = [beta_row(Path(d)) if args.beta else row(Path(d), args.rewards)
                for d in args.run_dirs]  # fmt: skip
    except (OSError, ValueError) as err:
        parser.error(str(err))
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for cells in rows:
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
