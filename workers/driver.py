"""The training driver: connect to Ray, create the master, loop, log and checkpoint.

``bges-train`` calls :func:`train` after it has validated the config and prepared the run
directory. Without an address (and no ``RAY_ADDRESS``) a local Ray is started on
127.0.0.1 with one CPU per worker; with one, the driver joins that cluster (this is how
``ray job submit`` runs it).
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import ray
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from bges.checkpoint import save_checkpoint
from bges.config import Config, to_toml
from bges.metrics import RunLog
from workers.master import Master

log = logging.getLogger("bges")

# The address every Ray process of a local start uses. Ray 2.x on Linux replaces 127.0.0.1
# given as the node address by the machine's primary address (so its own traffic would
# leave loopback); any other 127.x.y.z is kept and still routes over the loopback device.
LOOPBACK_NODE_IP = "127.0.0.2" if sys.platform.startswith("linux") else "127.0.0.1"


def connect(address: str | None, cfg: Config) -> bool:
    """Join a cluster or start a local Ray; returns True when this call started Ray."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if ray.is_initialized():
        return False
    if address or os.environ.get("RAY_ADDRESS"):
        ray.init(address=address or None, log_to_driver=False)
        return False
    num_cpus = max(1, math.ceil(cfg.num_workers * cfg.cpus_per_worker))
    ray.init(
        num_cpus=num_cpus,
        include_dashboard=False,
        _node_ip_address=LOOPBACK_NODE_IP,
        log_to_driver=False,
        configure_logging=False,
    )
    return True


def _setup_logging(run_dir: Path) -> logging.Handler:
    handler = logging.FileHandler(run_dir / "train.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    for name in ("bges", "bges.pool"):
        logging.getLogger(name).addHandler(handler)
        logging.getLogger(name).setLevel(logging.INFO)
    return handler


def _write_json(path: Path, doc: dict) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, path)


def checkpoint_meta(cfg: Config) -> dict:
    return {"config": cfg.to_dict(), "written_at": time.time()}


def train(
    cfg: Config,
    run_dir: Path,
    *,
    address: str | None = None,
    state: dict | None = None,
    start_iteration: int = 0,
    expert: np.ndarray | None = None,
    init: dict | None = None,
    progress: bool = True,
) -> dict:
    """Run iterations ``start_iteration … cfg.iterations − 1``; returns a summary dict.

    ``init`` (from :func:`bges.cli.load_init`) warm-starts a new run: its ``theta`` and
    ``obs_stat`` replace the random θ_0 and the empty observation statistics.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.toml").write_text(to_toml(cfg))
    handler = _setup_logging(run_dir)
    started = connect(address, cfg)
    runlog = RunLog(
        run_dir,
        resume_iteration=start_iteration if state is not None else None,
        save_embeddings=cfg.save_embeddings,
    )
    wall0 = time.perf_counter()
    prev_wall = runlog.rows[-1]["wall_s"] if runlog.rows else 0.0
    master = Master.remote(cfg, state, expert, init)
    console = Console(stderr=True)
    columns = [
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("it {task.completed:.0f}/{task.total:.0f}"),
        TextColumn("eval {task.fields[eval]:>9}"),
        TextColumn("WD {task.fields[wd]:>8}"),
        TextColumn("{task.fields[sps]:>7} steps/s"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    ]
    summary: dict = {
        "run_dir": str(run_dir),
        "iteration": start_iteration,
        "eval_return": None,
        "worker_failures": 0,
        "dropped_pairs": 0,
        "wd_flat_iterations": 0,
        "rollouts_per_node": {},
    }
    log.info("run %s: iterations %d..%d", run_dir, start_iteration, cfg.iterations - 1)
    if init is not None:  # the CLI passes none for a resumed run
        log.info("warm start from %s", init["checkpoint"])
    try:
        with Progress(*columns, console=console, disable=not progress, transient=False) as bar:
            task = bar.add_task(
                cfg.env, total=cfg.iterations, completed=start_iteration, eval="-", wd="-", sps="-"
            )
            for it in range(start_iteration, cfg.iterations):
                out = ray.get(master.run_iteration.remote())
                info = out["info"]
                row = {
                    "iteration": info.iteration,
                    "timesteps_total": out["timesteps_total"],
                    "eval_return": info.eval_return,
                    "reward_mean": info.reward_mean,
                    "reward_max": info.reward_max,
                    "wd_mean": info.wd_mean,
                    "wd_estimate": info.wd_estimate,
                    "grad_norm": info.grad_norm,
                    "beta": info.beta,
                    "wd_flat": info.wd_flat,
                    "steps_per_s": info.timesteps / out["iteration_s"],
                    "wall_s": prev_wall + time.perf_counter() - wall0,
                    "iteration_s": out["iteration_s"],
                    "rollout_s": out["rollout_s"],
                    "update_s": out["update_s"],
                    "dropped_pairs": info.dropped_pairs,
                    "worker_failures": out["worker_failures"],
                }
                runlog.log(row, out["embeddings"])
                if out["worker_failures"]:
                    log.warning(
                        "iteration %d: %d worker failure(s), chunks re-dispatched",
                        it,
                        out["worker_failures"],
                    )
                if info.wd_flat:
                    log.warning(
                        "iteration %d: every behaviour score tied (the WD dual kept p = 0, "
                        "λ1 ≡ 0): the β term had no effect",
                        it,
                    )
                if info.dropped_pairs:
                    log.warning(
                        "iteration %d: dropped %d pair(s) with a non-finite return",
                        it,
                        info.dropped_pairs,
                    )
                for node, n in out["rollouts_per_node"].items():
                    summary["rollouts_per_node"][node] = (
                        summary["rollouts_per_node"].get(node, 0) + n
                    )
                summary["worker_failures"] += out["worker_failures"]
                summary["dropped_pairs"] += info.dropped_pairs
                summary["wd_flat_iterations"] += info.wd_flat
                done = it + 1
                if done % cfg.checkpoint_every == 0 or done == cfg.iterations:
                    save_checkpoint(
                        run_dir, done, ray.get(master.state_dict.remote()), checkpoint_meta(cfg)
                    )
                bar.update(
                    task,
                    completed=done,
                    eval=f"{info.eval_return:.1f}",
                    wd=f"{info.wd_mean:.3g}",
                    sps=f"{row['steps_per_s']:.0f}",
                )
                if progress and not console.is_terminal:
                    console.print(
                        f"it {done}/{cfg.iterations} eval {info.eval_return:.2f} "
                        f"wd {info.wd_mean:.3g} steps/s {row['steps_per_s']:.0f}"
                    )
                summary.update(iteration=done, eval_return=info.eval_return)
        summary["worker_locations"] = ray.get(master.worker_locations.remote())
        _write_json(run_dir / "summary.json", summary)
    finally:
        runlog.close()
        ray.kill(master)
        for name in ("bges", "bges.pool"):
            logging.getLogger(name).removeHandler(handler)
        handler.close()
        if started:
            ray.shutdown()
    return summary
