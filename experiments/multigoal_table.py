"""Markdown table of Alg. 8 runs: per β, how many seeds' two policies end at different goals.

A policy's goal is where the majority of its last iteration's 100 trajectories end (x > 0:
the right goal (5, 0), else the left one; metrics columns ``right_a``, ``right_b``). Columns:
β, seeds, seeds whose policies end at different goals, the median final eval return (mean of
both policies' mean-action episodes), the median |embedding| (mean x-displacement; ≈ 4 for a
policy that walks to its goal and stays) and the median final WD estimate.

A second table gives each seed's outcome: ≠ (different goals) or = (the same goal).

Usage: ``python experiments/multigoal_table.py RUNS_DIR`` (run directories
``<variant>-s<seed>`` as experiments/multigoal.sh names them).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np

from bges.common.metrics import read_metrics
from bges.config import load_toml, stored_config


def summarise(runs_dir: Path) -> list[dict]:
    groups: dict[str, list] = {}
    for run in sorted(runs_dir.iterdir()):
        m = re.fullmatch(r"(.+)-s(\d+)", run.name)
        if not m or not (run / "summary.json").is_file():
            continue
        groups.setdefault(m.group(1), []).append(run)
    rows = []
    for variant, runs in groups.items():
        finals = []
        runs = sorted(runs, key=lambda r: int(r.name.rsplit("-s", 1)[1]))
        for run in runs:
            met = read_metrics(run)
            finals.append(
                {
                    "different": (met["right_a"][-1] > 0.5) != (met["right_b"][-1] > 0.5),
                    "eval": met["eval_return"][-1],
                    "emb": (abs(met["embedding_a"][-1]) + abs(met["embedding_b"][-1])) / 2,
                    "wd": met["wd_estimate"][-1],
                    "seed": int(run.name.rsplit("-s", 1)[1]),
                }
            )
        beta = stored_config(load_toml(runs[0] / "config.toml")).beta
        rows.append(
            {
                "variant": variant,
                "beta": beta,
                "seeds": len(runs),
                "different": sum(f["different"] for f in finals),
                "eval": float(np.median([f["eval"] for f in finals])),
                "emb": float(np.median([f["emb"] for f in finals])),
                "wd": float(np.median([f["wd"] for f in finals])),
                "per_seed": {f["seed"]: f["different"] for f in finals},
            }
        )
    return sorted(rows, key=lambda r: -r["beta"])


def table(rows: list[dict]) -> str:
    lines = [
        "| variant | β | seeds | different goals | median eval return | median abs(Φ) | "
        "median WD |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['variant']} | {r['beta']:g} | {r['seeds']} | {r['different']}/{r['seeds']} | "
            f"{r['eval']:.1f} | {r['emb']:.2f} | {r['wd']:.2f} |"
        )
    seeds = sorted({s for r in rows for s in r["per_seed"]})
    lines += ["", "| variant | " + " | ".join(f"s{s}" for s in seeds) + " |"]
    lines.append("|---|" + "---|" * len(seeds))
    for r in rows:
        marks = [
            "" if s not in r["per_seed"] else ("≠" if r["per_seed"][s] else "=") for s in seeds
        ]
        lines.append(f"| {r['variant']} | " + " | ".join(marks) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(table(summarise(Path(sys.argv[1]))))
