"""Command-line entry points: ``bges-train``, ``bges-eval``, ``bges-bench``, ``bges-plot``.

Bad input never produces a traceback: it is reported as one line on stderr and the
command exits with status 2, before anything in a run directory is created or changed.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from pathlib import Path

import numpy as np

from bges.checkpoint import CheckpointError, latest_checkpoint, load_checkpoint
from bges.config import (
    Config,
    ConfigError,
    build_config,
    from_mapping,
    parse_set,
    resolve_expert_path,
    validate,
)
from bges.embeddings import get_embedding

# keys that may change when a run is resumed without changing its results
RESUMABLE_KEYS = {
    "iterations",
    "checkpoint_every",
    "save_embeddings",
    "num_workers",
    "cpus_per_worker",
    "chunk_pairs",
}


class UsageError(Exception):
    """Bad input: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line instead of usage + message
        raise UsageError(message)


def _fail(prog: str, message: str) -> int:
    print(f"{prog}: error: {message}", file=sys.stderr)
    return 2


def check_env_id(env_id: str) -> None:
    import gymnasium as gym

    import bges.envs  # noqa: F401  (registers the bges environments)

    module, _, name = env_id.rpartition(":")  # gymnasium's "module:EnvId" form
    try:
        if module:
            importlib.import_module(module)
        gym.spec(name)
    except ImportError as err:
        raise ConfigError(f"env id {env_id!r}: cannot import {module!r}: {err}") from None
    except gym.error.Error as err:
        raise ConfigError(f"unknown env id {env_id!r}: {err}") from None


def load_expert(spec: str) -> np.ndarray | None:
    """Expert embeddings ``(m, k)`` from an .npz path or a shipped expert name."""
    if not spec:
        return None
    path = resolve_expert_path(spec)
    try:
        with np.load(path, allow_pickle=False) as npz:
            emb = np.asarray(npz["embeddings"], dtype=np.float32)
    except (OSError, ValueError, KeyError) as err:
        raise ConfigError(f"cannot read expert embeddings from {path}: {err}") from None
    if emb.ndim != 2 or emb.shape[0] < 1 or not np.isfinite(emb).all():
        raise ConfigError(f"expert embeddings in {path} must be a finite (m, k) array")
    return emb


def load_init(cfg: Config) -> dict | None:
    """θ ``(P,)`` and packed observation statistics of ``cfg.init``'s checkpoint, or None.

    ``cfg.init`` is a run directory (its latest checkpoint) or a checkpoint directory. The
    source must have the same env and policy architecture, so its θ fits this run's policy.
    """
    if not cfg.init:
        return None
    path = Path(cfg.init)
    try:
        ckpt = path if (path / "meta.json").is_file() else latest_checkpoint(path)
        _, state, meta = load_checkpoint(ckpt)
        source = validate(from_mapping(meta["config"]))
        theta = np.asarray(state["theta"], dtype=np.float64)
        obs_stat = np.asarray(state["obs_stat"], dtype=np.float64)
    except CheckpointError as err:
        raise ConfigError(f"init {cfg.init!r}: {err}") from None
    except (ConfigError, KeyError, TypeError, ValueError) as err:
        raise ConfigError(f"init {cfg.init!r}: checkpoint {ckpt} is unreadable: {err}") from None
    for key in ("env", "policy", "hidden_sizes", "policy_bias"):
        if getattr(source, key) != getattr(cfg, key):
            raise ConfigError(
                f"init {cfg.init!r} was trained with {key} = {getattr(source, key)!r}, "
                f"this run has {getattr(cfg, key)!r}"
            )
    return {"theta": theta, "obs_stat": obs_stat, "checkpoint": str(ckpt)}


def embedding_dim(cfg: Config) -> int:
    """Length of the run's embedding vector, from a one-step dummy trajectory."""
    from bges.embeddings import Trajectory, embed
    from bges.rollout import env_spaces

    obs_dim, act_dim, _, _ = env_spaces(cfg.env)
    traj = Trajectory(np.zeros((2, obs_dim)), np.zeros((1, act_dim)), np.zeros(1), np.zeros((2, 2)))
    return int(embed(get_embedding(cfg.embedding), traj, cfg.horizon).shape[0])


def default_run_dir(cfg: Config) -> Path:
    name = cfg.env.replace("/", "-")
    return Path("runs") / f"{name}_{cfg.algo}_s{cfg.seed}_{time.strftime('%Y%m%d-%H%M%S')}"


def _prepare_train(args) -> tuple[Config, Path, dict | None, int]:
    if args.resume:
        run_dir = Path(args.resume)
        if args.config:
            raise UsageError("--config cannot be combined with --resume (the run has one)")
        if args.out and Path(args.out) != run_dir:
            raise UsageError("--out cannot differ from the --resume run directory")
        try:
            iteration, state, meta = load_checkpoint(latest_checkpoint(run_dir))
            base = from_mapping(meta["config"])
        except CheckpointError as err:
            raise UsageError(str(err)) from None
        except (ConfigError, KeyError, TypeError) as err:
            raise UsageError(f"checkpoint in {run_dir} has a bad config: {err}") from None
        overrides = parse_set(args.set)
        bad = sorted(set(overrides) - RESUMABLE_KEYS)
        if bad:
            raise UsageError(
                f"cannot change {', '.join(bad)} when resuming; only "
                f"{', '.join(sorted(RESUMABLE_KEYS))}"
            )
        cfg = validate(from_mapping(overrides, base))
        if iteration >= cfg.iterations:
            raise UsageError(
                f"run already has {iteration} iterations; extend it with "
                f"--set iterations=N (N > {iteration})"
            )
        return cfg, run_dir, state, iteration
    cfg = build_config(args.config, args.set)
    run_dir = Path(args.out) if args.out else default_run_dir(cfg)
    if run_dir.exists() and (not run_dir.is_dir() or any(run_dir.iterdir())):
        raise UsageError(
            f"run directory {run_dir} exists and is not empty; "
            "use --resume to continue it or choose another --out"
        )
    return cfg, run_dir, None, 0


def train_main(argv: list[str] | None = None) -> int:
    parser = _Parser(prog="bges-train", description="Train a policy with BGES on Ray.")
    parser.add_argument("--config", help="TOML file or shipped config name (e.g. point)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out", help="run directory (default: runs/<env>_<algo>_s<seed>_<time>)")
    parser.add_argument("--resume", metavar="RUN_DIR", help="continue a run from its checkpoint")
    parser.add_argument("--address", help="Ray cluster address (default: RAY_ADDRESS or local)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    try:
        args = parser.parse_args(argv)
        cfg, run_dir, state, start = _prepare_train(args)
        check_env_id(cfg.env)
        expert = load_expert(cfg.expert)
        if expert is not None and expert.shape[1] != embedding_dim(cfg):
            raise ConfigError(
                f"expert embeddings have dimension {expert.shape[1]}, but {cfg.embedding!r} "
                f"on {cfg.env} with horizon {cfg.horizon} gives {embedding_dim(cfg)}"
            )
        init = load_init(cfg) if state is None else None  # a resumed run has its own θ
    except (UsageError, ConfigError) as err:
        return _fail("bges-train", str(err))
    from workers.driver import train  # Ray is imported only once the input is good

    summary = train(
        cfg,
        run_dir,
        address=args.address,
        state=state,
        start_iteration=start,
        expert=expert,
        init=init,
        progress=not args.no_progress,
    )
    print(json.dumps({k: summary[k] for k in ("run_dir", "iteration", "eval_return")}))
    return 0


def eval_main(argv: list[str] | None = None) -> int:
    parser = _Parser(prog="bges-eval", description="Roll out a run's latest checkpoint.")
    parser.add_argument("run_dir")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=10_000)
    parser.add_argument(
        "--save-expert",
        metavar="FILE.npz",
        help="also write the rollouts' embeddings (an expert file for imitation, β < 0)",
    )
    parser.add_argument("--embedding", help="embedding for --save-expert (default: the run's)")
    try:
        args = parser.parse_args(argv)
        if args.episodes < 1:
            raise UsageError("--episodes must be >= 1")
        ckpt = latest_checkpoint(Path(args.run_dir))
        _, state, meta = load_checkpoint(ckpt)
        cfg = validate(from_mapping(meta["config"]))
        if args.embedding:
            try:
                get_embedding(args.embedding)
            except ValueError as err:
                raise UsageError(str(err)) from None
        if args.save_expert and Path(args.save_expert).exists():
            raise UsageError(f"{args.save_expert} exists; not overwriting it")
    except (UsageError, ConfigError, CheckpointError) as err:
        return _fail("bges-eval", str(err))
    from bges.evaluate import evaluate_state, save_expert

    returns, embeddings = evaluate_state(cfg, state, args.episodes, args.seed, args.embedding)
    if args.save_expert:
        embedding = args.embedding or cfg.embedding
        save_expert(args.save_expert, cfg, state, returns, embeddings, embedding)
    print(
        json.dumps(
            {
                "checkpoint": str(ckpt),
                "episodes": args.episodes,
                "mean_return": float(np.mean(returns)),
                "returns": [float(r) for r in returns],
            }
        )
    )
    return 0


def bench_main(argv: list[str] | None = None) -> int:
    parser = _Parser(prog="bges-bench", description="Benchmarks; prints JSON.")
    parser.add_argument("what", nargs="?", default="all", choices=["core", "service", "all"])
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    try:
        args = parser.parse_args(argv)
        cfg = build_config(None, args.set)
    except (UsageError, ConfigError) as err:
        return _fail("bges-bench", str(err))
    out = {}
    if args.what in ("core", "all"):
        from bges.bench_core import bench_core

        out["core"] = bench_core()
    if args.what in ("service", "all"):
        from workers.bench import bench_service

        out["service"] = bench_service(cfg, args.iterations)
    print(json.dumps(out, indent=1))
    return 0


def plot_main(argv: list[str] | None = None) -> int:
    parser = _Parser(prog="bges-plot", description="Learning curves and Point trajectories.")
    parser.add_argument("run_dirs", nargs="+")
    parser.add_argument("-o", "--output", required=True, help="PNG file")
    parser.add_argument("--table", metavar="FILE.md", help="also write a markdown results table")
    parser.add_argument(
        "--trajectories",
        action="store_true",
        help="also draw the latest policies' paths (bges/Point-v0 runs)",
    )
    try:
        args = parser.parse_args(argv)
        from bges.plot import plot_runs, results_table

        run_dirs = [Path(d) for d in args.run_dirs]
        plot_runs(run_dirs, Path(args.output), args.trajectories)
        if args.table:
            Path(args.table).write_text(results_table(run_dirs))
    except (UsageError, ConfigError, CheckpointError) as err:
        return _fail("bges-plot", str(err))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(train_main())
