"""A discrete-event model of one ES iteration on the service (issue 37), fed with measured costs.

What one iteration is, event by event, as :class:`workers.pool.WorkerPool` runs it: the
master puts ``INFLIGHT`` tasks on every worker, then one more on a worker each time it has
taken that worker's result; every submission and every result costs the master ``c_task / 2``
of serial CPU (``master_cpu_per_task_ms`` of ``bges-bench scale``); a worker runs its tasks in
order, a task lasting the sum of its episodes (two per antithetic pair, ``chunk`` pairs a task
as :meth:`bges.es.rollout.Ask.tasks` splits them, the eval episode its own task). After the last
result, the serial path (``serial_s``: synchronous, the fit and scoring; pipelined, scoring and
the wait for a fit that outlasted the rollouts) ends the iteration. Efficiency is the ideal —
the episodes' total time ÷ W — over the iteration's wall time, the bench's definition.

Validated on ``bges-bench scale`` rows (the sleeping env: every episode lasts W · worker_ms,
stretched by the measured busy ÷ ideal), then run with a real episode-length distribution:
Hopper-v5's under ES perturbations (``--lengths``: a ``.npy`` of episode lengths; default:
measured here by :func:`hopper_lengths`), scaled to a mean episode time (``--episode-ms``).

Usage::

    python experiments/scale_model.py BENCH.json [--episode-ms 50] [--workers 256 1024] \\
        [-o results/pipeline/scale_model.png] [--what-if 0.2 0.01]
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import sys
from pathlib import Path

import numpy as np

INFLIGHT = 2  # workers/pool.py
TASKS_PER_WORKER = 16  # bges/es/rollout.py


def chunk_pairs(workers: int, pairs: int, c_task: float, busy_s: float) -> int:
    """Pairs a task, as the pool asks after its first iteration
    (:func:`bges.common.tasks.tasks_per_worker`: k* = √(T / (2·W·c)), at most 16 a worker)."""
    k = TASKS_PER_WORKER
    if c_task > 0 and busy_s > 0:
        k = max(1, min(k, int(math.sqrt(busy_s / (2.0 * workers * c_task)))))
    return math.ceil(pairs / (workers * k))


def iteration(
    workers: int,
    episodes: np.ndarray,
    eval_s: float,
    c_task: float,
    serial_s: float,
    chunk: int,
) -> tuple[float, float]:
    """(wall time, rollout wall) of one iteration; ``episodes`` (2·pairs,) in seconds."""
    pairs = episodes.size // 2
    tasks = [eval_s] + [
        float(episodes[2 * s : 2 * min(s + chunk, pairs)].sum()) for s in range(0, pairs, chunk)
    ]
    queue = list(range(len(tasks)))[::-1]  # pop() gives task 0 first
    master = 0.0
    worker_free = [0.0] * workers
    results: list[tuple[float, int]] = []

    def submit(w: int) -> None:
        nonlocal master
        master += c_task / 2
        start = max(master, worker_free[w])
        worker_free[w] = start + tasks[queue.pop()]
        heapq.heappush(results, (worker_free[w], w))

    for _ in range(INFLIGHT):
        for w in range(workers):
            if queue:
                submit(w)
    while results:
        end, w = heapq.heappop(results)
        master = max(master, end) + c_task / 2
        if queue:
            submit(w)
    return master + serial_s, master


def efficiency(
    workers: int,
    pairs: int,
    sample,
    c_task: float,
    serial_s: float,
    fit_s: float = 0.0,
    iterations: int = 5,
    seed: int = 0,
) -> float:
    """Median efficiency over ``iterations`` simulated iterations; ``sample(rng, n)`` draws n
    episode times in seconds; ``fit_s`` > 0: pipelined (the master waits for a fit longer
    than the rollouts)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(iterations):
        eps = sample(rng, 2 * pairs)
        eval_s = float(sample(rng, 1)[0])
        chunk = chunk_pairs(workers, pairs, c_task, float(eps.sum()) / workers)
        wall, rollout = iteration(workers, eps, eval_s, c_task, serial_s, chunk)
        wall += max(0.0, fit_s - rollout)
        out.append((eps.sum() + eval_s) / workers / wall)
    return float(np.median(out))


def validate(rows: list[dict]) -> list[tuple[dict, float]]:
    """(row, modelled efficiency) for each measured ES row of ``bges-bench scale``."""
    found = []
    for r in rows:
        w, pairs = r["num_workers"], r["num_perturbations"] // 2
        stretch = r["busy_ideal_s"] / r["ideal_s"]
        episode = r["ideal_s"] * w / (2 * pairs + 1) * stretch

        def sample(rng, n, episode=episode):
            return np.full(n, episode)

        c = r["master_cpu_per_task_ms"] * 1e-3
        model = efficiency(w, pairs, sample, c, r["serial_s"], r.get("fit_s", 0.0), 1)
        found.append((r, model / stretch))  # the bench's ideal counts the nominal episode time
    return found


def hopper_lengths(episodes: int = 400, sigma: float = 0.1, seed: int = 0) -> np.ndarray:
    """Episode lengths of Hopper-v5 under linear policies θ = σε (ε ~ N(0, I)), a thousand
    steps at most: mostly early terminations, as ES's first iterations on Hopper see."""
    import gymnasium as gym

    env = gym.make("Hopper-v5")
    rng = np.random.default_rng(seed)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    lengths = []
    for i in range(episodes):
        theta = sigma * rng.standard_normal((act_dim, obs_dim)) * (1 + 4 * (i % 4))
        obs, _ = env.reset(seed=seed + i)
        steps, done = 0, False
        while not done and steps < 1000:
            obs, _, term, trunc, _ = env.step(np.clip(theta @ obs, -1, 1))
            steps, done = steps + 1, term or trunc
        lengths.append(steps)
    return np.array(lengths)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("bench", type=Path, help="bges-bench scale's JSON")
    parser.add_argument("--episode-ms", type=float, default=50.0)
    parser.add_argument("--workers", type=int, nargs="+", default=[64, 256, 1024])
    parser.add_argument("--lengths", type=Path, help=".npy of episode lengths (default: Hopper)")
    parser.add_argument("-o", "--out", type=Path, help="PNG of the measured and modelled rows")
    parser.add_argument("--fixed", action="store_true", help="every episode --episode-ms long")
    parser.add_argument("--what-if", type=float, nargs=2, metavar=("C_TASK_MS", "SERIAL_S"),
                        help="also model other master costs at the Hopper episodes")  # fmt: skip
    args = parser.parse_args()
    doc = json.loads(args.bench.read_text())
    rows = doc.get("scale", doc)["es"]
    print("| W | perturbations | pipelined | iteration s | serial s | fit s | dispatch s | "
          "master CPU/task ms | MB in | measured | modelled | error |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    checked = validate(rows)
    for r, m in checked:
        print(f"| {r['num_workers']} | {r['num_perturbations']} | {r['dual_pipeline']} | "
              f"{r['iteration_s']:.3f} | {r['serial_s']:.3f} | {r.get('fit_s', 0.0):.3f} | "
              f"{r['dispatch_s']:.3f} | {r['master_cpu_per_task_ms']:.2f} | "
              f"{r['bytes_per_iteration'] / 1e6:.1f} | {r['efficiency']:.3f} | {m:.3f} | "
              f"{m - r['efficiency']:+.3f} |")  # fmt: skip
    if args.fixed:
        print(f"\nEvery episode {args.episode_ms:g} ms\n")

        def sample(rng, n):
            return np.full(n, args.episode_ms * 1e-3)

    else:
        lengths = np.load(args.lengths) if args.lengths else hopper_lengths()
        scale = args.episode_ms * 1e-3 / lengths.mean()
        print(f"\nHopper episode lengths: mean {lengths.mean():.0f}, median "
              f"{np.median(lengths):.0f}, 90th percentile {np.percentile(lengths, 90):.0f}, "
              f"longest {lengths.max()} steps; episodes of {args.episode_ms:g} ms on "
              "average\n")  # fmt: skip

        def sample(rng, n):
            return rng.choice(lengths, size=n) * scale

    print("| W | perturbations | pipelined | c_task ms | serial s | fit s | modelled |")
    print("|---|---|---|---|---|---|---|")
    predicted = []
    for r in rows:
        if r["num_workers"] != max(x["num_workers"] for x in rows):
            continue  # the costs of the largest measured W
        for w in args.workers:
            pairs = r["num_perturbations"] // 2
            c = r["master_cpu_per_task_ms"] * 1e-3
            e = efficiency(w, pairs, sample, c, r["serial_s"], r.get("fit_s", 0.0))
            predicted.append((w, r, e))
            print(f"| {w} | {r['num_perturbations']} | {r['dual_pipeline']} | "
                  f"{r['master_cpu_per_task_ms']:.2f} | {r['serial_s']:.3f} | "
                  f"{r.get('fit_s', 0.0):.2f} | {e:.3f} |")  # fmt: skip
    if args.what_if:
        c, serial = args.what_if
        print(f"\nWhat if the master's CPU per task were {c:g} ms and its serial path {serial:g} s "
              "(the fit hidden):\n")  # fmt: skip
        print("| W | perturbations | modelled |")
        print("|---|---|---|")
        for p in sorted({r["num_perturbations"] for r in rows}):
            for w in args.workers:
                e = efficiency(w, p // 2, sample, c * 1e-3, serial)
                print(f"| {w} | {p} | {e:.3f} |")
    if args.out:
        _plot(checked, predicted, args.out)
        print(f"\n{args.out}")


def _plot(checked, predicted, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    keys = sorted({(r["num_perturbations"], r["dual_pipeline"]) for r, _ in checked})
    for i, (p, pipe) in enumerate(keys):
        color = f"C{i}"
        label = f"{p} perturbations, {'pipelined' if pipe else 'synchronous'}"
        mine = sorted((r["num_workers"], r["efficiency"], m) for r, m in checked
                      if (r["num_perturbations"], r["dual_pipeline"]) == (p, pipe))  # fmt: skip
        ax.plot([a for a, _, _ in mine], [b for _, b, _ in mine], "o-", color=color, label=label)
        ax.plot([a for a, _, _ in mine], [c for _, _, c in mine], "x:", color=color)
        pred = sorted((w, e) for w, r, e in predicted
                      if (r["num_perturbations"], r["dual_pipeline"]) == (p, pipe))  # fmt: skip
        ax.plot([a for a, _ in pred], [b for _, b in pred], "s--", color=color, alpha=0.6)
    ax.axhline(0.9, color="grey", lw=0.8, ls="--")
    ax.axhline(0.8, color="grey", lw=0.8, ls=":")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("workers")
    ax.set_ylabel("ES parallel efficiency")
    ax.set_ylim(0, 1.05)
    ax.set_title("measured (o), modelled at the measured W (x), predicted, Hopper lengths (■)",
                 fontsize=9)  # fmt: skip
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(out, dpi=120)


if __name__ == "__main__":
    sys.exit(main())
