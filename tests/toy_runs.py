"""What the subprocess tests of ``bges-train`` share: the toy run (``tests/slow_env.py``), its
environment, and waiting on it."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pyarrow.parquet as pq

TESTS = Path(__file__).resolve().parent
TOY = [
    "--set", "env=slow_env:slow_env/SlowPoint-v0", "--set", "horizon=20",
    "--set", "num_perturbations=8", "--set", "noise_size=20000", "--set", "num_features=50",
    "--set", "dual_steps=5", "--set", "embedding=final_state", "--no-progress",
]  # fmt: skip
EXIT_BOUND_S = 8.0  # from a signal to the exit (the iteration under way and its checkpoint)


def exit_bound(run: Path) -> float:
    """The time a run may take from a signal to its exit: :data:`EXIT_BOUND_S`, or on a
    machine loaded enough to stretch the run's iterations, 3 × its slowest iteration so far
    plus 5 s (the iteration under way, its checkpoint, the shutdown) — a bound the load
    moves with, so that it cannot break it."""
    try:
        slowest = max(pq.read_table(run / "metrics.parquet").column("iteration_s").to_pylist())
    except (OSError, ValueError, KeyError):
        slowest = 0.0
    return max(EXIT_BOUND_S, 3.0 * slowest + 5.0)


def toy_env(**extra: str) -> dict:
    """This process's environment without Ray's and the toy env's settings, the tests folder
    on PYTHONPATH (the toy env imports there), and ``extra``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("RAY_", "SLOW_ENV_"))}
    env.update(
        PYTHONPATH=os.pathsep.join(p for p in (str(TESTS), os.environ.get("PYTHONPATH")) if p),
        RAY_USAGE_STATS_ENABLED="0",
        **extra,
    )
    return env


def rows(run: Path) -> int:
    """Rows of a run's ``metrics.parquet`` so far (0 before the first)."""
    try:
        return pq.read_table(run / "metrics.parquet").num_rows
    except (OSError, ValueError):
        return 0


def wait_for(cond, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)
