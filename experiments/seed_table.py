"""Markdown table of final eval returns per seed, one row per variant.

Run directories are named ``<variant>-s<seed>`` (as the experiment scripts name them); the
final eval return is the last evaluated iteration's. With ``--rewards N`` the value is
instead the mean ``reward_mean`` (the training episodes' return) of the last N iterations,
what the policy-gradient literature reports. Columns: every seed, the median, the number of
runs at or above ``--threshold`` (optional) and the wd_flat total (iterations whose
behaviour scores all tied), when the runs have that column.

Usage: ``python experiments/seed_table.py RUN_DIR ... [--threshold 300] [--rewards 50]``
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import numpy as np

from bges.common.metrics import read_metrics


def final(run: Path, rewards: int | None = None) -> tuple[float, int | None]:
    m = read_metrics(run)
    if rewards is not None:
        tail = [v for v in m["reward_mean"][-rewards:] if v is not None and np.isfinite(v)]
        evals = [float(np.mean(tail))] if tail else []
    else:
        evals = [v for v in m["eval_return"] if v is not None]
    if not evals:
        raise ValueError(f"{run}: no returns to report")
    flat = m.get("wd_flat")
    flat_total = (
        None
        if flat is None or all(v is None for v in flat)
        else int(np.nansum([0 if v is None else v for v in flat]))
    )
    return float(evals[-1]), flat_total


def table(run_dirs: list[str], threshold: float | None = None, rewards: int | None = None) -> str:
    rows: dict[str, dict[int, tuple[float, int | None]]] = {}
    for d in run_dirs:
        match = re.fullmatch(r"(.+)-s(\d+)", Path(d).name)
        if not match:
            raise ValueError(f"{d}: not named <variant>-s<seed>")
        rows.setdefault(match.group(1), {})[int(match.group(2))] = final(Path(d), rewards)
    seeds = sorted({s for r in rows.values() for s in r})
    head = ["variant", *[f"s{s}" for s in seeds], "median"]
    if threshold is not None:
        head.append(f"≥ {threshold:g}")
    head.append("wd_flat")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for variant, runs in rows.items():
        values = [runs[s][0] for s in seeds if s in runs]
        cells = [variant, *[f"{runs[s][0]:.1f}" if s in runs else "" for s in seeds]]
        cells.append(f"{np.median(values):.1f}")
        if threshold is not None:
            cells.append(f"{sum(v >= threshold for v in values)}/{len(values)}")
        flats = [runs[s][1] for s in seeds if s in runs and runs[s][1] is not None]
        cells.append(str(sum(flats)) if flats else "")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+")
    parser.add_argument("--threshold", type=float, default=None)
    parser.add_argument(
        "--rewards", type=int, default=None, metavar="N",
        help="mean training-episode return of the last N iterations instead of the final eval",
    )  # fmt: skip
    args = parser.parse_args()
    try:
        print(table(args.run_dirs, args.threshold, args.rewards), end="")
    except (OSError, ValueError) as err:
        parser.error(str(err))


if __name__ == "__main__":
    main()
