"""The training driver: connect to Ray, run the master, log, checkpoint, survive failures.

``bges-train`` (and :func:`bges.train`) call :func:`train` once the config is validated and
the run directory checked. Without an address (and no ``RAY_ADDRESS``) a local Ray is
started on loopback with the CPUs this process may use; with one, the driver joins that
cluster (this is how ``ray job submit`` runs it). Rollout workers that need more CPUs than
the cluster has are refused before any actor is created.

The loop in :func:`train` reads top to bottom: one ``run_iteration`` call on the master per
iteration, then :class:`_Run` logs the row, warns, keeps the best policy and checkpoints.
Failures leave nothing half-done:

- nothing is written to a new run directory until the master is up; a run that fails or is
  interrupted before its first iteration completes removes the directory it created;
- SIGINT / SIGTERM end the current iteration, checkpoint it and raise :class:`Interrupted`
  (the CLI prints one line and exits 130 / 143); a second signal stops at once; during the
  start-up (Ray starting, the actors being placed), when nothing is written yet, the first
  signal abandons the start at once;
- if the master actor's process dies, a new master is started from the latest checkpoint
  (the lost iterations are run again, bit for bit) and the deaths are counted in
  ``summary.json``; after ``MAX_MASTER_DEATHS`` deaths without a completed iteration in
  between, :class:`MasterFailed` stops the run.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shutil
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import ray
from ray.exceptions import ActorDiedError, ActorUnavailableError, RayActorError
from ray.util.placement_group import PlacementGroup
from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy

from bges.common.checkpoint import (
    CheckpointError,
    latest_checkpoint,
    load_checkpoint,
    save_best,
    save_checkpoint,
)
from bges.common.metrics import RunLog, metrics_row
from bges.common.provenance import platform_summary
from bges.common.records import ServiceStats
from bges.config import Config, stored_dict, to_toml

# the connection's names stay importable from here (bges.app and older callers use them)
from workers.connect import LOOPBACK_NODE_IP, ConnectError, check_fit, connect, local_cpus
from workers.master import IterationOutput, Master
from workers.progress import Progress

__all__ = [
    "LOOPBACK_NODE_IP", "ConnectError", "Interrupted", "MasterFailed", "Signals", "check_fit",
    "checkpoint_meta", "connect", "local_cpus", "main_thread", "train", "train_plan",
    "write_json",
]  # fmt: skip

log = logging.getLogger("bges")

START_TIMEOUT_S = 120.0  # the master and its workers must be up within this
MAX_MASTER_DEATHS = 3  # in a row, without a completed iteration between them
VIDEO_SEED = 10_000  # the env seed of the training videos' episode (bges-eval's default)
MASTER_DIED = (RayActorError, ActorDiedError, ActorUnavailableError)


class Interrupted(RuntimeError):
    """SIGINT or SIGTERM stopped the run after checkpointing ``iteration``."""

    def __init__(self, signum: int, iteration: int, run_dir: Path, wrote: bool):
        self.signum, self.iteration, self.run_dir, self.wrote = signum, iteration, run_dir, wrote
        if wrote:
            message = (
                f"interrupted at iteration {iteration}; continue with bges-train --resume {run_dir}"
            )
        else:
            message = "interrupted before the first iteration; nothing was written"
        super().__init__(message)

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class MasterFailed(RuntimeError):
    """The master actor died ``MAX_MASTER_DEATHS`` times in a row (one line)."""


# -- connecting -----------------------------------------------------------------------------


START_POLL_S = 0.1  # the wait for the workers wakes this often (a signal is seen at once)


def _wait_for_start(
    master, workers: int, cpus_per_worker: float, signals: Signals
) -> list[dict] | None:
    """The workers' locations once the master and its pool are up, or None as soon as a
    signal arrives (nothing is written yet, so there is nothing to wait for); ConnectError
    (one line) when they cannot be placed within ``START_TIMEOUT_S`` (e.g. the cluster's
    CPUs are taken by other jobs)."""
    locations = master.worker_locations.remote()
    deadline = time.monotonic() + START_TIMEOUT_S
    while signals.received is None:
        if ray.wait([locations], timeout=START_POLL_S)[0]:
            return ray.get(locations)
        if time.monotonic() > deadline:
            free = ray.available_resources().get("CPU", 0.0)
            raise ConnectError(
                f"the {workers} rollout workers did not start within {START_TIMEOUT_S:.0f} s: "
                f"they need {workers * cpus_per_worker:g} CPUs and the cluster has {free:g} "
                "free (set num_workers or cpus_per_worker)"
            )
    return None


# -- signals --------------------------------------------------------------------------------


class _StartStopped(BaseException):
    """A signal while Ray starts: the start is abandoned at once (nothing is written yet)."""


class Signals:
    """SIGINT / SIGTERM set ``received``; a second one raises KeyboardInterrupt at once.

    While ``at_once`` (Ray starting, which takes seconds) the first one also raises
    :class:`_StartStopped` at once. Everywhere else the driver looks at ``received`` between
    its calls to Ray: an exception raised inside one of them can break it."""

    def __init__(self) -> None:
        self.received: int | None = None
        self.at_once = False
        self.stopped_start = False

    def _handle(self, signum, frame) -> None:
        first = self.received is None
        if first:
            self.received = signum
        if self.at_once:
            self.stopped_start = True
            raise _StartStopped
        if not first:
            raise KeyboardInterrupt

    def request(self, signum: int = signal.SIGINT) -> None:
        """Stop as a first signal would (from another thread: a sweep's stop request)."""
        if self.received is None:
            self.received = signum

    def install(self) -> None:
        """(Re)install the handlers; ``ray.init`` replaces the SIGTERM handler with its own."""
        if sys.platform != "win32" and main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                signal.signal(s, self._handle)

    @contextmanager
    def installed(self):
        if sys.platform == "win32" or not main_thread():
            yield self
            return
        old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        self.install()
        try:
            yield self
        finally:
            for s, handler in old.items():
                signal.signal(s, handler)


def main_thread() -> bool:
    """Whether this is the interpreter's main thread (where signal handlers can be set)."""
    import threading

    return threading.current_thread() is threading.main_thread()


# -- the run directory ----------------------------------------------------------------------


def write_json(path: Path, doc: dict) -> None:
    """``doc`` as JSON at ``path``, atomically (a temporary file, then a rename)."""
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, path)


def checkpoint_meta(cfg: Config) -> dict:
    return {"config": stored_dict(cfg), "written_at": time.time()}


class _Run:
    """The outputs of one run directory: rows, warnings, best policy, checkpoints, summary."""

    def __init__(self, cfg: Config, run_dir: Path, start_iteration: int, resumed: bool):
        self.cfg, self.run_dir = cfg, run_dir
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.toml").write_text(to_toml(cfg))
        self.handler = logging.FileHandler(run_dir / "train.log")
        self.handler.setFormatter(
            logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")
        )
        for name in ("bges", "bges.pool"):
            logging.getLogger(name).addHandler(self.handler)
            logging.getLogger(name).setLevel(logging.INFO)
        self.runlog = RunLog(
            run_dir,
            resume_iteration=start_iteration if resumed else None,
            save_embeddings=getattr(cfg, "save_embeddings", False),  # an ES key
        )
        self.done = start_iteration
        self.prev_wall = self.runlog.rows[-1]["wall_s"] if self.runlog.rows else 0.0
        self.wall0 = time.perf_counter()
        finished = [r["eval_return"] for r in self.runlog.rows if r["eval_return"] is not None]
        self.best = max((r for r in finished if np.isfinite(r)), default=-np.inf)
        self.summary: dict = {
            "run_dir": str(run_dir),
            "iteration": start_iteration,
            "eval_return": self.runlog.rows[-1]["eval_return"] if self.runlog.rows else None,
            "best_eval_return": None if self.best == -np.inf else self.best,
            "worker_failures": 0,
            "master_restarts": 0,
            "dropped_pairs": 0,
            "wd_flat_iterations": 0,
            "episodes_per_node": {},
            "platform": platform_summary(),  # what bit-for-bit results depend on
        }
        if resumed:
            self._carry_counters(start_iteration)

    _COUNTERS = ("worker_failures", "master_restarts", "dropped_pairs", "wd_flat_iterations")

    def _carry_counters(self, start_iteration: int) -> None:
        """A resumed run's counters go on from the summary of the run it continues, when that
        summary was written at the checkpoint it resumes from (else they count from here)."""
        try:
            old = json.loads((self.run_dir / "summary.json").read_text())
        except (OSError, ValueError):
            return
        if not isinstance(old, dict) or old.get("iteration") != start_iteration:
            return
        for key in self._COUNTERS:
            if isinstance(old.get(key), int):
                self.summary[key] = old[key]
        nodes = old.get("episodes_per_node")
        if isinstance(nodes, dict):
            self.summary["episodes_per_node"] = {
                str(k): int(v) for k, v in nodes.items() if isinstance(v, int)
            }

    def record(self, out: IterationOutput) -> dict:
        """Log one iteration's row, warnings and counters; keep its policy if it is the best."""
        r = out.result
        service = ServiceStats(
            steps_per_s=r.timesteps / out.iteration_s,
            wall_s=self.prev_wall + time.perf_counter() - self.wall0,
            iteration_s=out.iteration_s,
            rollout_s=out.rollout_s,
            update_s=out.update_s,
            worker_failures=out.worker_failures,
        )
        row = metrics_row(r, service)
        self.runlog.log(row, out.embeddings)
        if out.worker_failures:
            log.warning(
                "iteration %d: %d worker failure(s), tasks re-dispatched",
                r.iteration,
                out.worker_failures,
            )
        if r.wd_flat:  # None for the policy-gradient learners
            log.warning(
                "iteration %d: every behaviour score tied (the WD dual kept p = 0, λ1 ≡ 0): "
                "the β term had no effect",
                r.iteration,
            )
        if r.dropped_pairs:
            log.warning(
                "iteration %d: dropped %d pair(s) with a non-finite return",
                r.iteration,
                r.dropped_pairs,
            )
        s = self.summary
        for node, n in out.episodes_per_node.items():
            s["episodes_per_node"][node] = s["episodes_per_node"].get(node, 0) + n
        s["worker_failures"] += out.worker_failures
        s["dropped_pairs"] += r.dropped_pairs or 0
        s["wd_flat_iterations"] += r.wd_flat or 0
        if r.eval_return is not None and np.isfinite(r.eval_return) and r.eval_return > self.best:
            self.best = r.eval_return
            meta = checkpoint_meta(self.cfg)
            save_best(self.run_dir, r.iteration, out.policy, r.eval_return, meta)
            s["best_eval_return"] = r.eval_return
        if self.cfg.video_every and r.iteration % self.cfg.video_every == 0:
            self.video(r.iteration, r.timesteps_total, out.policy)
        self.done = r.iteration
        s["iteration"] = r.iteration
        if r.eval_return is not None:
            s["eval_return"] = r.eval_return
        return row

    def video(self, iteration: int, step: int, policy: dict) -> None:
        """``videos/iter-NNNNNN.mp4`` and a TensorBoard GIF of one episode of the policy the
        iteration evaluated (``policy``: its θ or Gaussian(s) and observation statistics;
        both members in turn for a pair), rendered here: nothing the run computes reads it."""
        from bges.envs.video import SIZE, encode_gif, record, write_video
        from bges.policy import MEMBERS, member_state, policy_of

        frames, fps = [], 30.0
        for member in MEMBERS if "policies" in policy else (None,):
            act = policy_of(member_state(policy, member), self.cfg)
            label = f"{member}: " if member else ""
            shot, _, fps = record(act, self.cfg, 1, VIDEO_SEED, f"iter {iteration}  {label}")
            frames += shot
        folder = self.run_dir / "videos"
        folder.mkdir(exist_ok=True)
        write_video(folder / f"iter-{iteration:06d}.mp4", frames, fps)
        self.runlog.video(step, encode_gif(frames[::2], fps / 2), SIZE)

    def checkpoint(self, state: dict) -> None:
        save_checkpoint(self.run_dir, self.done, state, checkpoint_meta(self.cfg))

    def rewind(self, iteration: int) -> None:
        """Forget the rows after ``iteration`` (a restarted master continues from there)."""
        self.runlog.truncate(iteration)
        self.done = iteration
        self.prev_wall = self.runlog.rows[-1]["wall_s"] if self.runlog.rows else 0.0
        self.wall0 = time.perf_counter()

    def close(self, worker_locations: list | None) -> None:
        if worker_locations is not None:
            self.summary["worker_locations"] = worker_locations
            write_json(self.run_dir / "summary.json", self.summary)
        self.runlog.close()
        for name in ("bges", "bges.pool"):
            logging.getLogger(name).removeHandler(self.handler)
        self.handler.close()


# -- the loop -------------------------------------------------------------------------------


def _restart_point(run_dir: Path, state: dict | None, start: int) -> tuple[dict | None, int]:
    """State and iteration a new master continues from: the latest checkpoint, else the
    state this call started with."""
    try:
        iteration, latest, _ = load_checkpoint(latest_checkpoint(run_dir))
    except CheckpointError:
        return state, start
    return (latest, iteration) if iteration >= start else (state, start)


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
    placement_group: PlacementGroup | None = None,
    signals: Signals | None = None,
) -> dict:
    """Run iterations ``start_iteration + 1 … cfg.iterations``; returns the summary dict.

    ``state``/``start_iteration``: a checkpoint to resume from (None/0 for a new run).
    ``init`` (from :func:`bges.app.cli.load_init`) warm-starts a new run: its ``theta`` and
    ``obs_stat`` replace the random θ_0 and the empty observation statistics.
    ``placement_group``: the master and one rollout worker per bundle go into it (a sweep's
    run; ``cfg.num_workers`` is then the bundle count). ``signals``: a :class:`Signals`
    whose :meth:`~Signals.request` stops the run as SIGINT would (a caller outside the main
    thread, where no handler is installed).

    Raises:
        ConnectError: the cluster at ``address`` cannot be joined (nothing written).
        Interrupted: SIGINT/SIGTERM; the last completed iteration is checkpointed.
        MasterFailed: the master died ``MAX_MASTER_DEATHS`` times in a row.
    """
    run_dir = Path(run_dir)
    created = not run_dir.exists() or not any(run_dir.iterdir())
    signals = signals or Signals()
    run: _Run | None = None
    started = False
    master = None
    locations = None
    try:
        with signals.installed():
            signals.at_once = True
            started = connect(address, cfg)
            signals.at_once = False
            signals.install()
            if placement_group is None:
                workers = cfg.worker_count(ray.cluster_resources().get("CPU"))
            else:
                workers = len(placement_group.bundle_specs)
            actor_cfg = dataclasses.replace(cfg, num_workers=workers)  # "auto" resolved
            new_master = _master_factory(placement_group)
            master = new_master(actor_cfg, state, expert, init)
            locations = _wait_for_start(master, workers, cfg.cpus_per_worker, signals)
            if signals.received is None:
                run = _Run(cfg, run_dir, start_iteration, resumed=state is not None)
                log.info(
                    "run %s: iterations %d..%d on %d workers",
                    run_dir,
                    start_iteration + 1,
                    cfg.iterations,
                    workers,
                )
                if init is not None:
                    log.info("warm start from %s", init["checkpoint"])
            deaths = 0
            with Progress(cfg, start_iteration, enabled=progress) as bar:
                while run is not None and run.done < cfg.iterations and signals.received is None:
                    try:
                        out = ray.get(master.run_iteration.remote())
                    except MASTER_DIED as err:
                        deaths += 1
                        run.summary["master_restarts"] += 1
                        if deaths >= MAX_MASTER_DEATHS:
                            raise MasterFailed(
                                f"the master actor died {deaths} times in a row "
                                f"({type(err).__name__}); the run stopped after iteration "
                                f"{run.done}; continue with bges-train --resume {run_dir}"
                            ) from None
                        state, start_iteration = _restart_point(run_dir, state, start_iteration)
                        log.warning(
                            "the master actor died (%s); restarting it from iteration %d",
                            type(err).__name__,
                            start_iteration,
                        )
                        run.rewind(start_iteration)
                        master = new_master(actor_cfg, state, expert, init)
                        continue
                    deaths = 0
                    row = run.record(out)
                    if run.done % cfg.checkpoint_every == 0 or run.done == cfg.iterations:
                        run.checkpoint(ray.get(master.state_dict.remote()))
                    bar.update(row)
            if run is not None:
                if signals.received is not None and run.done > start_iteration:
                    run.checkpoint(ray.get(master.state_dict.remote()))
                locations = ray.get(master.worker_locations.remote())
    except BaseException:
        if run is not None:
            run.close(None)
            run = None
        if created and not _has_iterations(run_dir):
            shutil.rmtree(run_dir, ignore_errors=True)
        if not signals.stopped_start:  # else what the signal raised while Ray started
            raise  # (_StartStopped, or the error of a Ray call it cut short): Interrupted
    finally:
        if master is not None:
            ray.kill(master)
        if started:
            ray.shutdown()
    if run is None:  # a signal during start-up
        if created:
            shutil.rmtree(run_dir, ignore_errors=True)
        raise Interrupted(signals.received or signal.SIGINT, start_iteration, run_dir, False)
    if signals.received is not None and run.done > start_iteration:
        log.warning(
            "stopped by %s at iteration %d, checkpointed; continue with bges-train --resume %s",
            signal.Signals(signals.received).name, run.done, run_dir,
        )  # fmt: skip
    run.close(locations)
    if signals.received is not None:
        if run.done == start_iteration and created:  # no iteration completed: no run
            shutil.rmtree(run_dir, ignore_errors=True)
            raise Interrupted(signals.received, run.done, run_dir, False)
        raise Interrupted(signals.received, run.done, run_dir, True)
    return run.summary


def train_plan(plan, **options) -> dict:
    """:func:`train` of a checked run (:class:`bges.app.training.RunPlan`: its config,
    directory, checkpoint state, start iteration, expert and warm start); ``options`` are
    train's others (address, progress, placement_group, signals)."""
    return train(
        plan.cfg,
        plan.run_dir,
        state=plan.state,
        start_iteration=plan.start_iteration,
        expert=plan.expert,
        init=plan.init,
        **options,
    )


def _master_factory(placement_group: PlacementGroup | None):
    """``Master.remote``, into ``placement_group`` when given: the master and the rollout
    workers it creates (they follow it there) take that group's bundles."""
    if placement_group is None:
        return Master.remote
    strategy = PlacementGroupSchedulingStrategy(
        placement_group, placement_group_capture_child_tasks=True
    )
    return Master.options(scheduling_strategy=strategy).remote


def _has_iterations(run_dir: Path) -> bool:
    """Whether a run directory holds a checkpoint (so it is worth keeping)."""
    return (run_dir / "checkpoints").is_dir() and any((run_dir / "checkpoints").glob("ckpt-*"))
