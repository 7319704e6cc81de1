"""Pick the WD trust region's β from runs that differ only in β: the run with the best mean
eval return over its last 10 % of iterations. Prints that β (as the run's config has it).

Usage: ``python experiments/trpo_beta.py RUN_DIR RUN_DIR ...``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bges.common.metrics import read_metrics
from bges.config import load_toml, stored_config


def final_return(run_dir: str) -> float:
    """Mean eval return over the last 10 % of a run's iterations (evaluated ones only)."""
    m = read_metrics(Path(run_dir))
    evals = np.array([v for v in m["eval_return"] if v is not None and np.isfinite(v)])
    if evals.size == 0:
        raise ValueError(f"{run_dir} has no eval returns")
    tail = max(1, int(np.ceil(0.1 * evals.size)))
    return float(evals[-tail:].mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+")
    args = parser.parse_args()
    try:
        scores = {d: final_return(d) for d in args.run_dirs}
    except (OSError, ValueError) as err:
        parser.error(str(err))
    best = max(scores, key=scores.get)
    beta = stored_config(load_toml(Path(best) / "config.toml")).beta
    print(f"{beta:g}")


if __name__ == "__main__":
    main()
