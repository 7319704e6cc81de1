"""The curves, table and cost model of ``bges-bench scale`` (results/performance.md).

Reads the JSON that ``bges-bench scale`` printed and writes a PNG of parallel efficiency
against the number of workers (ES: one line per perturbation count; PG: one per batch size),
then prints a Markdown table of every setting and the cost model fitted to it:

    iteration_s ≈ busy_ideal_s + update_s + c0 + c_task · tasks

``busy_ideal_s`` is what the workers spent per worker (the rollouts' own time), ``update_s``
the master's update (it does not depend on W), and the rest — the dispatch, serial on the
master — is fitted by least squares as a constant and a cost per task. The prediction for
``W`` real workers then takes a real episode's cost (``--episode-ms``, ES; ``--step-us``, PG)
for the rollouts, the measured update at that batch size, and the tasks the pool would ask
for at that cost per task (``bges.common.tasks.tasks_per_worker``: √(T / (2·W·c_task)) a
worker, at most the default).

Usage::

    python experiments/scale_report.py results/scale_bench.json -o results/scale_curves.png
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from bges.common.tasks import tasks_per_worker

ES_TASKS_PER_WORKER = 16  # bges/es/rollout.py: pair tasks per worker by default
PG_TASKS_PER_WORKER = 2  # bges/pg/streams.py: stream tasks per worker by default


def es_tasks(workers: int, perturbations: int, per_worker: int = ES_TASKS_PER_WORKER) -> int:
    """Tasks of one ES iteration (the eval task and the pair tasks), ``per_worker`` at most
    16 a worker as the pool asks."""
    pairs = perturbations // 2
    size = math.ceil(pairs / (workers * min(per_worker, ES_TASKS_PER_WORKER)))
    return 1 + math.ceil(pairs / size)


def pg_tasks(workers: int, per_worker: int = PG_TASKS_PER_WORKER) -> int:
    """Tasks of one PG iteration (max(W, 8) streams, the bench's setting), eval aside."""
    streams = max(workers, 8)
    size = math.ceil(streams / (workers * min(per_worker, PG_TASKS_PER_WORKER)))
    return math.ceil(streams / size)


def fit(rows: list[dict]) -> tuple[float, float]:
    """(c0, c_task) in seconds: least squares of the rows' overhead on their task count."""
    a = np.array([[1.0, r["tasks"]] for r in rows])
    b = np.array([r["iteration_s"] - r["busy_ideal_s"] - r["update_s"] for r in rows])
    (c0, ct), *_ = np.linalg.lstsq(a, b, rcond=None)
    return float(c0), float(ct)


def plot(doc: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, family, key, label in (
        (axes[0], "es", "num_perturbations", "perturbations"),
        (axes[1], "pg", "steps_per_iteration", "steps"),
    ):
        for size in sorted({r[key] for r in doc[family]}):
            rows = sorted(
                (r for r in doc[family] if r[key] == size), key=lambda r: r["num_workers"]
            )
            w = [r["num_workers"] for r in rows]
            ax.plot(w, [r["efficiency"] for r in rows], "o-", label=f"{size} {label}")
        ax.axhline(0.9, color="grey", lw=0.8, ls="--")
        ax.set_xscale("log", base=2)
        ax.set_xlabel("workers (simulated)")
        ax.set_title(f"{family.upper()}: ideal / measured iteration time")
        ax.legend(fontsize=8)
    axes[0].set_ylabel("parallel efficiency")
    axes[0].set_ylim(0, 1.05)
    fig.suptitle(f"bges-bench scale on {doc['cores']:g} cores (bges/Sleep-v0)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def table(doc: dict) -> str:
    cols = ["family", "W", "batch", "tasks", "iteration s", "ideal s", "busy s", "efficiency"]
    cols += ["update s (share)", "dispatch s", "MB returned", "master MB"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for family, key in (("es", "num_perturbations"), ("pg", "steps_per_iteration")):
        for r in sorted(doc[family], key=lambda r: (r[key], r["num_workers"])):
            lines.append(
                f"| {family} | {r['num_workers']} | {r[key]} | {r.get('tasks', '')} | "
                f"{r['iteration_s']:.3f} | {r['ideal_s']:.3f} | {r['busy_ideal_s']:.3f} | "
                f"{r['efficiency']:.2f} | "
                f"{r['update_s']:.3f} ({r['update_frac']:.0%}) | {r['dispatch_s']:.3f} | "
                f"{r['bytes_per_iteration'] / 1e6:.1f} | {r['master_rss_mb']:.0f} |"
            )
    return "\n".join(lines) + "\n"


def predictions(doc: dict, episode_ms: float, step_us: float, workers=(256, 1024)) -> str:
    """Markdown: the fitted model's efficiency at ``workers`` real workers."""
    lines = [
        "| family | batch | c0 s | c_task ms | " + " | ".join(f"W = {w}" for w in workers) + " |"
    ]
    lines.append("|" + "---|" * (4 + len(workers)))
    for family, key in (("es", "num_perturbations"), ("pg", "steps_per_iteration")):
        rows = doc[family]
        if len(rows) < 2:
            continue
        c0, ct = fit(rows)
        for size in sorted({r[key] for r in rows}):
            update = float(np.median([r["update_s"] for r in rows if r[key] == size]))
            cells = []
            for w in workers:
                if family == "es":
                    ideal = (size + 1) * episode_ms * 1e-3 / w
                else:
                    ideal = size * step_us * 1e-6 / w
                # the pool's choice (bges.common.tasks.tasks_per_worker) at c = c_task
                k = tasks_per_worker(ideal, w, max(ct, 1e-6), 1)
                tasks = es_tasks(w, size, k) if family == "es" else pg_tasks(w, k)
                cells.append(f"{ideal / (ideal + update + c0 + ct * tasks):.3f}")
            lines.append(
                f"| {family} | {size} | {c0:.3f} | {ct * 1e3:.2f} | " + " | ".join(cells) + " |"
            )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bench", type=Path, help="the JSON bges-bench scale printed")
    parser.add_argument("-o", "--out", type=Path, required=True, help="PNG of the curves")
    parser.add_argument("--episode-ms", type=float, default=50.0, help="a real ES episode")
    parser.add_argument("--step-us", type=float, default=50.0, help="a real PG env step")
    args = parser.parse_args(argv)
    text = args.bench.read_text()
    start = text.find("\n{") + 1 if not text.startswith("{") else 0  # after Ray's own lines
    doc = json.loads(text[start:])
    doc = doc.get("scale", doc)
    plot(doc, args.out)
    sys.stdout.write(table(doc) + "\n" + predictions(doc, args.episode_ms, args.step_us))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
