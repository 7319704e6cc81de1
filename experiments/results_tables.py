"""The results pages' tables, made from the runs committed beside them.

Every ``results/<experiment>/tables.toml`` names tables: each has an ``output`` (a Markdown
file in that folder, or ``PAGE.md#NAME``: the block between ``<!-- table NAME -->`` and
``<!-- /table -->`` in that page), a ``kind`` and the ``runs`` it reads (names of run
directories under ``results/<experiment>/runs/``, each holding a run's ``config.toml``,
``summary.json`` and ``metrics.parquet``). Kinds:

- ``seeds``: :func:`experiments.seed_table.table` (one row per variant, a column per seed;
  ``rewards = N``: the mean training return of the last N iterations);
- ``pg_stats``: :func:`experiments.pg_stats.row` per run (returns, KL, entropy, timings);
- ``beta``: :func:`experiments.pg_stats.beta_row` per run (what an adaptive β read and did);
- ``intervals``: :func:`experiments.intervals.table` (IQM with a bootstrap interval, the
  ratio to ``reference``'s IQM and the probability of improvement over it, per env and
  variant); its runs are every ``<env>-<variant>-s<seed>`` of ``envs`` × ``variants`` ×
  ``seeds`` that is committed (a sweep still under way gives rows of fewer runs, and says so).

Usage::

    python experiments/results_tables.py            # rewrite every table
    python experiments/results_tables.py --check    # exit 1 naming each table that differs
    python experiments/results_tables.py --add results/trpo RUN_DIR ...
                                                    # copy runs' data (no checkpoints)
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import tomllib

sys.path.insert(0, str(Path(__file__).resolve().parent))

from intervals import table as interval_table  # noqa: E402
from pg_stats import (
    BETA_HEAD,  # noqa: E402
    beta_row,  # noqa: E402
)
from pg_stats import HEAD as PG_HEAD  # noqa: E402
from pg_stats import row as pg_row  # noqa: E402
from seed_table import table as seed_table  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
DATA = ("config.toml", "summary.json", "metrics.parquet")  # what a committed run keeps


def _pg_stats(runs: list[Path], rewards: int) -> str:
    head = [h.format(rewards=rewards) for h in PG_HEAD]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(pg_row(r, rewards)) + " |" for r in runs]
    return "\n".join(lines) + "\n"


def run_names(experiment: Path, spec: dict) -> list[str]:
    """The names of the runs a table reads: its ``runs``, or for ``intervals`` every
    committed ``<env>-<variant>-s<seed>`` of its grid."""
    if spec["kind"] != "intervals":
        return list(spec["runs"])
    names = [f"{e}-{v}-s{s}" for e in spec["envs"] for v in spec["variants"] for s in spec["seeds"]]
    return [n for n in names if (experiment / "runs" / n / "metrics.parquet").is_file()]


def render(experiment: Path, spec: dict) -> str:
    """The Markdown of one table of ``experiment`` (a results folder)."""
    runs = [experiment / "runs" / name for name in run_names(experiment, spec)]
    missing = [str(r) for r in runs if not (r / "metrics.parquet").is_file()]
    if missing:
        raise FileNotFoundError(f"{spec['output']}: no committed run {missing[0]}")
    if spec["kind"] == "intervals":
        return interval_table([str(r) for r in runs], spec["reference"],
                              spec.get("rewards", 50), spec.get("labels"))  # fmt: skip
    if spec["kind"] == "seeds":
        return seed_table([str(r) for r in runs], spec.get("threshold"), spec.get("rewards"))
    if spec["kind"] == "pg_stats":
        return _pg_stats(runs, spec.get("rewards", 50))
    if spec["kind"] == "beta":
        lines = ["| " + " | ".join(BETA_HEAD) + " |", "|" + "---|" * len(BETA_HEAD)]
        lines += ["| " + " | ".join(beta_row(r)) + " |" for r in runs]
        return "\n".join(lines) + "\n"
    raise ValueError(f"{spec['output']}: unknown kind {spec['kind']!r}")


def tables(results: Path = RESULTS):
    """(experiment folder, table spec) of every tables.toml under ``results``."""
    for path in sorted(results.glob("*/tables.toml")):
        for spec in tomllib.loads(path.read_text())["table"]:
            yield path.parent, spec


def _place(experiment: Path, output: str) -> tuple[Path, str | None]:
    page, _, name = output.partition("#")
    return experiment / page, name or None


def _with_table(text: str, name: str | None, table: str) -> str:
    """``text`` with table ``name``'s block replaced by ``table`` (the whole text if None)."""
    if name is None:
        return table
    start, end = f"<!-- table {name} -->\n", "<!-- /table -->"
    head, found, rest = text.partition(start)
    if not found or end not in rest:
        raise ValueError(f"no block '{start.strip()}' … '{end}' in the page")
    return head + start + table + end + rest.split(end, 1)[1]


def check(results: Path = RESULTS) -> list[str]:
    """The tables whose committed Markdown differs from the one their runs give."""
    stale = []
    for experiment, spec in tables(results):
        out, name = _place(experiment, spec["output"])
        text = out.read_text() if out.is_file() else ""
        try:
            fresh = _with_table(text, name, render(experiment, spec))
        except ValueError:
            fresh = None
        if fresh != text:
            stale.append(str(out.relative_to(results.parent)) + (f"#{name}" if name else ""))
    return stale


def write(results: Path = RESULTS) -> None:
    for experiment, spec in tables(results):
        out, name = _place(experiment, spec["output"])
        text = out.read_text() if out.is_file() else ""
        out.write_text(_with_table(text, name, render(experiment, spec)))


def add(experiment: Path, run_dirs: list[str]) -> None:
    """Copy each run's config, summary and metrics to ``experiment/runs/<name>``."""
    for d in map(Path, run_dirs):
        target = experiment / "runs" / d.name
        target.mkdir(parents=True, exist_ok=True)
        for name in DATA:
            shutil.copy2(d / name, target / name)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a table differs")
    parser.add_argument("--add", nargs="+", metavar=("EXPERIMENT", "RUN_DIR"))
    args = parser.parse_args()
    try:
        if args.add:
            add(Path(args.add[0]), args.add[1:])
        elif args.check:
            stale = check()
            for name in stale:
                print(f"{name} differs from its runs: python experiments/results_tables.py")
            sys.exit(1 if stale else 0)
        else:
            write()
    except (OSError, ValueError, KeyError) as err:
        parser.error(str(err))


if __name__ == "__main__":
    main()
