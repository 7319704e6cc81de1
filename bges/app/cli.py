"""Command-line entry points: ``bges-train``, ``bges-eval``, ``bges-bench``, ``bges-plot``.

Bad input never produces a traceback: it is reported as one line on stderr and the
command exits with status 2, before anything in a run directory is created or changed.
"""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
from pathlib import Path

import numpy as np

from bges.app.training import prepare
from bges.behavior.embeddings import get_embedding
from bges.common.checkpoint import (
    CheckpointError,
    best_checkpoint,
    latest_checkpoint,
    load_checkpoint,
)
from bges.config import ALGORITHMS, ConfigError, build_config, shipped_configs, stored_config
from bges.envs.render import RenderError


class UsageError(Exception):
    """Bad input: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line instead of usage + message
        raise UsageError(message)


def _positive_int(text: str) -> int:
    """An argparse type: a positive integer."""
    if not text.strip().isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return int(text)


def _fail(prog: str, message: str, code: int = 2) -> int:
    print(f"{prog}: error: {message}", file=sys.stderr)
    return code


def list_keys(algo: str | None = None) -> str:
    """The config keys with their defaults and meanings, grouped by algorithm
    (``--list-keys [--algo NAME]``; :func:`bges.app.reference.list_keys`)."""
    from bges.app.reference import list_keys as keys_text

    return keys_text(algo)


_SET_HELP = (
    "set one config key (repeatable; later ones win, over the --config file); VALUE is a TOML "
    "literal, e.g. --set beta=-0.5 --set hidden_sizes=[32,32] --set env=Hopper-v5 (a bare word "
    "is a string). A key the run's algorithm does not read is an error"
)


def _entries(items: dict[str, str]) -> str:
    """``name  text`` lines, the text wrapped under itself."""
    width = max(len(name) for name in items)
    indent = " " * (width + 4)
    return "\n".join(
        textwrap.fill(f"  {n:<{width}}  {text}", 92, subsequent_indent=indent)
        for n, text in items.items()
    )


def _train_epilog() -> str:
    algos = _entries({n: s.summary for n, s in ALGORITHMS.items()})
    names = shipped_configs()
    rows = (", ".join(names[i : i + 6]) for i in range(0, len(names), 6))
    return (
        f"algorithms (--set algo=NAME; each has its own keys and defaults, see --list-keys "
        f"--algo NAME):\n{algos}\n\nshipped configs (--config NAME):\n  " + "\n  ".join(rows)
    )


def train_main(argv: list[str] | None = None) -> int:
    parser = _Parser(
        prog="bges-train",
        description=textwrap.fill(
            "Train a policy on Ray: Behavior-Guided ES and vanilla ES, or the policy-gradient "
            "learners (TRPO, PPO, behaviour-guided policy gradients, two policies that repel). "
            "A run's config is its algorithm's defaults, then the --config file, then --set.",
            92,
        ),
        epilog=_train_epilog(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--config", help="a TOML file or the name of a shipped config (listed below)"
    )
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=_SET_HELP)
    parser.add_argument("--out", help="run directory (default: runs/<env>_<algo>_s<seed>_<time>)")
    parser.add_argument("--resume", metavar="RUN_DIR", help="continue a run from its checkpoint")
    parser.add_argument("--address", help="Ray cluster address (default: RAY_ADDRESS or local)")
    parser.add_argument(
        "--no-progress", action="store_true", help="no progress bar: one line per iteration"
    )
    parser.add_argument(
        "--list-keys",
        action="store_true",
        help="print the config keys with their defaults and meanings: the common keys, then "
        "each algorithm's",
    )
    parser.add_argument(
        "--algo",
        choices=list(ALGORITHMS),
        help="with --list-keys: only the common keys and this algorithm's, with its defaults",
    )
    try:
        args = parser.parse_args(argv)
        if args.algo and not args.list_keys:
            raise UsageError("--algo goes with --list-keys (choose a run's with --set algo=NAME)")
        if args.list_keys:
            print(list_keys(args.algo))
            return 0
        if args.resume and args.config:
            raise UsageError("--config cannot be combined with --resume (the run has one)")
        if args.resume and args.out and Path(args.out) != Path(args.resume):
            raise UsageError("--out cannot differ from the --resume run directory")
        for option in ("out", "resume"):
            if getattr(args, option) is not None and not getattr(args, option).strip():
                raise UsageError(f"--{option} is empty; give a run directory")
        plan = prepare(
            args.config, args.resume or args.out, overrides=args.set, resume=bool(args.resume)
        )
        from workers.driver import (  # Ray: ~1 s
            ConnectError,
            Interrupted,
            MasterFailed,
            train_plan,
        )
    except (UsageError, ConfigError) as err:
        return _fail("bges-train", str(err))
    except KeyboardInterrupt:
        print(
            "bges-train: interrupted before the run started; nothing was written", file=sys.stderr
        )
        return 130

    try:
        summary = train_plan(plan, address=args.address, progress=not args.no_progress)
    except ConnectError as err:
        return _fail("bges-train", str(err))
    except MasterFailed as err:
        return _fail("bges-train", str(err), code=1)
    except Interrupted as err:
        print(f"bges-train: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:  # a second Ctrl-C: stopped at once, after the last checkpoint
        print("bges-train: stopped; the latest checkpoint is kept", file=sys.stderr)
        return 130
    print(json.dumps({k: summary[k] for k in ("run_dir", "iteration", "eval_return")}))
    return 0


def eval_main(argv: list[str] | None = None) -> int:
    parser = _Parser(prog="bges-eval", description="Roll out a run's latest checkpoint.")
    parser.add_argument("run_dir")
    parser.add_argument("--episodes", type=int, default=5, help="episodes to roll out (>= 1)")
    parser.add_argument(
        "--seed", type=int, default=10_000, help="the first episode's env seed (then +1 each)"
    )
    parser.add_argument(
        "--save-expert",
        metavar="FILE.npz",
        help="also write the rollouts' embeddings (an expert file for imitation, β < 0)",
    )
    parser.add_argument("--embedding", help="embedding for --save-expert (default: the run's)")
    parser.add_argument(
        "--best", action="store_true", help="the policy with the best eval return, not the latest"
    )
    parser.add_argument(
        "--member", choices=["a", "b"], help="one policy of a two-policy run (default: both)"
    )
    parser.add_argument(
        "--video",
        metavar="FILE.mp4",
        help="also render the episodes, captioned with step and return, to a new .mp4 or .gif "
        "(headless: EGL or OSMesa; pip install 'bges[video]')",
    )
    try:
        args = parser.parse_args(argv)
        if args.episodes < 1:
            raise UsageError("--episodes must be >= 1")
        ckpt = (
            best_checkpoint(Path(args.run_dir))
            if args.best
            else latest_checkpoint(Path(args.run_dir))
        )
        if args.best and not (ckpt / "meta.json").is_file():
            raise UsageError(f"{args.run_dir} has no best checkpoint ({ckpt})")
        _, state, meta = load_checkpoint(ckpt)
        cfg = stored_config(meta["config"])
        pair = "policies" in state
        if args.member and not pair:
            raise UsageError(f"--member: {args.run_dir} has one policy")
        if pair and args.save_expert and not args.member:
            raise UsageError("--save-expert of a two-policy run needs --member a or b")
        if args.embedding:
            try:
                get_embedding(args.embedding)
            except ValueError as err:
                raise UsageError(str(err)) from None
        if args.save_expert and Path(args.save_expert).exists():
            raise UsageError(f"{args.save_expert} exists; not overwriting it")
        if args.video:
            from bges.envs.video import check_renders, check_video_path

            if pair and not args.member:
                raise UsageError("--video of a two-policy run needs --member a or b")
            check_video_path(Path(args.video))
            check_renders(cfg.env)
    except (UsageError, ConfigError, CheckpointError, RenderError) as err:
        return _fail("bges-eval", str(err))
    from bges.app.trained import member_state, run_embedding, run_episodes, save_expert

    if pair and not args.member:
        members = {}
        for m in ("a", "b"):
            r, _ = run_episodes(cfg, member_state(state, m), args.episodes, args.seed)
            members[m] = {"mean_return": float(np.mean(r)), "returns": [float(x) for x in r]}
        doc = {"checkpoint": str(ckpt), "episodes": args.episodes, "members": members}
        print(json.dumps(doc))
        return 0
    state = member_state(state, args.member)
    returns, embeddings = run_episodes(cfg, state, args.episodes, args.seed, args.embedding)
    if args.save_expert:
        embedding = args.embedding or run_embedding(cfg)
        save_expert(args.save_expert, cfg, state, returns, embeddings, embedding)
    doc = {
        "checkpoint": str(ckpt),
        "episodes": args.episodes,
        "mean_return": float(np.mean(returns)),
        "returns": [float(r) for r in returns],
    }
    if args.video:
        from bges.app.trained import policy_of
        from bges.envs.video import record, write_video

        label = f"{args.member}: " if args.member else ""
        frames, _, fps = record(policy_of(state, cfg), cfg, args.episodes, args.seed, label)
        write_video(Path(args.video), frames, fps)
        doc.update(video=args.video, frames=len(frames))
    print(json.dumps(doc))
    return 0


BENCHMARKS = {
    "core": "the BGES master's per-iteration core (Alg. 1 dual update, scores, ES gradient) "
    "on one core at the paper's settings (App. B.2), in milliseconds",
    "service": "whole BGES iterations on a local Ray: parallel efficiency against a bare env "
    "loop, the master's overhead and the bytes per rollout (--set changes the run's config)",
    "pg": "TRPO iterations on a local Ray with every trust region (hopper-trpo; --set changes "
    "it): steps/s against the bare loop, the learner's share, its update against KL's",
    "wd-trust": "seconds per policy step of the WD trust region by alternating optimisation "
    "(T = 1, 5, 10) and by particles (Fig. 9), on one core",
    "fit": "BGES's dual update (100 Alg. 1 steps at 1 000 × 1 000 points) on one core: NumPy "
    "against one XLA-compiled loop in float64 and in float32 logits, and how close they are",
    "scale": "the service by simulation (bges/Sleep-v0: steps that sleep) at 2–64 workers: "
    "ES at 80–10 000 perturbations, TRPO at 1 024–65 536 steps, iteration time against the "
    "ideal, the master's share, dispatch, bytes, memory (minutes; not in `all`)",
    "all": "all of them but scale",
}


def bench_main(argv: list[str] | None = None) -> int:
    parser = _Parser(
        prog="bges-bench",
        description="Benchmarks; prints one JSON document (results/performance.md explains "
        "the numbers).",
        epilog="benchmarks:\n" + _entries(BENCHMARKS),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "what",
        nargs="?",
        default="all",
        choices=list(BENCHMARKS),
        help="which benchmark to run (default: all; listed below)",
    )
    parser.add_argument(
        "--iterations",
        type=_positive_int,
        default=4,
        help="timed iterations of service, pg and scale (>= 1)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a key of the benchmarked run's config (service: a BGES config, pg: "
        "hopper-trpo); VALUE is a TOML literal",
    )
    parser.add_argument(
        "--out",
        metavar="FILE.json",
        help="write the JSON to this new file (Ray's own warnings may share stdout)",
    )
    scale = parser.add_argument_group(
        "scale", "a part of the grid (default: all of it); --set goes to the ES (bges) and PG "
        "(trpo) settings whose algorithm reads the key"
    )  # fmt: skip
    scale.add_argument("--workers", type=_positive_int, nargs="+", metavar="W")
    scale.add_argument("--perturbations", type=_positive_int, nargs="+", metavar="N")
    scale.add_argument("--steps", type=_positive_int, nargs="+", metavar="S")
    try:
        args = parser.parse_args(argv)
        grid = {k: getattr(args, k) for k in ("workers", "perturbations", "steps")}
        if args.what != "scale" and any(grid.values()):
            raise UsageError("--workers, --perturbations and --steps go with `scale`")
        if args.out:
            out_path = Path(args.out)
            if out_path.exists():
                raise UsageError(f"--out {out_path} exists; not overwriting it")
            if not out_path.parent.is_dir():
                raise UsageError(f"--out {out_path}: no folder {out_path.parent}")
        from workers.bench.service import SERVICE_SETTINGS

        service_cfg = pg_cfg = scale_args = None
        if args.what in ("service", "all"):
            service_cfg = build_config(None, [*SERVICE_SETTINGS, *args.set])
        if args.what in ("pg", "all"):
            pg_cfg = build_config("hopper-trpo", args.set)
        if args.what == "scale":
            from workers.bench.scale import scale_grid, split_overrides

            split_overrides(args.set)  # a key neither family reads: one line, before Ray
            scale_args = scale_grid(**grid)
    except (UsageError, ConfigError) as err:
        return _fail("bges-bench", str(err))
    try:
        out = _run_benchmarks(args, service_cfg, pg_cfg, scale_args)
    except Exception as err:  # Ray's core or a benchmark died: one line, not a traceback
        first = (str(err).strip().splitlines() or [""])[0]
        return _fail("bges-bench", f"{args.what} failed: {type(err).__name__}: {first}", 1)
    text = json.dumps(out, indent=1)
    if args.out:
        tmp = out_path.with_name(out_path.name + ".tmp")
        tmp.write_text(text + "\n")
        tmp.replace(out_path)
        print(out_path)
    else:
        print(text)
    return 0


def _run_benchmarks(args, service_cfg, pg_cfg, scale_args) -> dict:
    out = {}
    if args.what in ("core", "all"):
        from workers.bench.core import bench_core

        out["core"] = bench_core()
    if service_cfg is not None:
        from workers.bench.service import bench_service

        out["service"] = bench_service(service_cfg, args.iterations)
    if args.what in ("wd-trust", "all"):
        out["wd_trust"] = _one_core("wd_trust", "bench_wd_trust")
    if args.what in ("fit", "all"):
        out["fit"] = _one_core("fit", "bench_fit")
    if pg_cfg is not None:
        from workers.bench.service import bench_pg

        out["pg"] = bench_pg(pg_cfg, args.iterations)
    if args.what == "scale":
        from workers.bench.scale import bench_scale

        out["scale"] = bench_scale(iterations=args.iterations, overrides=args.set, **scale_args)
    return out


def _one_core(module: str, function: str) -> dict:
    """``workers.bench.<module>.<function>()`` in a fresh process pinned to one CPU, with JAX's
    thread pools at one thread (they are fixed when JAX is imported)."""
    import os
    import subprocess

    from workers.bench.wd_trust import ONE_CORE_XLA_FLAGS

    code = (
        "import json, os; os.sched_setaffinity(0, {min(os.sched_getaffinity(0))}); "
        f"from workers.bench.{module} import {function}; print(json.dumps({function}()))"
    )
    env = {**os.environ, "XLA_FLAGS": ONE_CORE_XLA_FLAGS}
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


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
    parser.add_argument(
        "--metric",
        choices=["eval_return", "reward_mean"],
        default="eval_return",
        help="the curves' y: the eval return, or the training episodes' mean return",
    )
    parser.add_argument(
        "--multigoal",
        action="store_true",
        help="instead: one algo = repulsion run's two policies and test functions (Figs. 11-12)",
    )
    parser.add_argument(
        "--at", metavar="I,J,...", help="--multigoal: iterations to draw (0 and checkpoints)"
    )
    try:
        args = parser.parse_args(argv)
        run_dirs = [Path(d) for d in args.run_dirs]
        from bges.app.plot import check_output

        check_output(Path(args.output), "-o", figure=True)
        if args.table:
            check_output(Path(args.table), "--table", figure=False)
        if args.multigoal:
            if len(run_dirs) != 1 or args.table or args.trajectories:
                raise UsageError("--multigoal draws one run, without --table or --trajectories")
            try:
                at = [int(i) for i in args.at.split(",")] if args.at else None
            except ValueError:
                raise UsageError(f"--at must be iterations like 0,10,50, got {args.at!r}") from None
            from bges.app.plot_multigoal import plot_multigoal

            plot_multigoal(run_dirs[0], Path(args.output), at)
            print(args.output)
            return 0
        from bges.app.plot import plot_runs, results_table

        plot_runs(run_dirs, Path(args.output), args.trajectories, args.metric)
        print(args.output)
        if args.table:
            Path(args.table).write_text(results_table(run_dirs))
            print(args.table)
    except (UsageError, ConfigError, CheckpointError, OSError) as err:
        return _fail("bges-plot", str(err))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(train_main())


def sweep_main(argv: list[str] | None = None) -> int:
    parser = _Parser(
        prog="bges-sweep",
        description=textwrap.fill(
            "Run many bges-train runs of one config as one Ray job: every seed × variant × "
            "grid point, concurrently, each run's master and workers in one placement group, "
            "on a local Ray or the cluster at --address (ray job submit runs it there). Each "
            "run's directory is a bges-train run's, OUT/<variant>-<key>=<value>-s<seed>. "
            "Rerunning the command skips finished runs and resumes interrupted or failed "
            "ones; Ctrl-C checkpoints every running run.",
            92,
        ),
        epilog=textwrap.dedent(
            """\
            examples:
              bges-sweep --config swimmer --seeds 0-11 --grid regularizer=wd,kl,tv --out runs/sw
              bges-sweep --config point --seeds 0-29 --variant bges --variant 'es algo=es' \\
                  --out runs/point
            exit status: 0 every run finished, 1 some run failed (the others ran), 2 bad
            input (nothing started), 128 + N stopped by signal N (running runs checkpointed)"""
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--config",
        help="a TOML file (it may hold a [sweep] table: seeds, grid, variants) or the name of "
        "a shipped config",
    )
    parser.add_argument("--out", required=True, help="folder of the sweep's run directories")
    parser.add_argument(
        "--seeds", help='seeds: "0-11", "0,3,5-7" (default: the config\'s seed, or [sweep])'
    )
    parser.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="one run per value (repeatable: every combination); values as --set reads them",
    )
    parser.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="'NAME [KEY=VALUE ...]'",
        help="a named set of keys (repeatable): one family of runs each, OUT/NAME-...-s<seed>; "
        "its keys win over --set, and config=FILE gives it a config file of its own",
    )
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=_SET_HELP)
    parser.add_argument("--address", help="Ray cluster address (default: RAY_ADDRESS or local)")
    parser.add_argument(
        "--max-concurrent", type=int, help="at most this many runs at once (default: all that fit)"
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="list the runs and what each needs, start nothing"
    )
    try:
        args = parser.parse_args(argv)
        if args.max_concurrent is not None and args.max_concurrent < 1:
            raise UsageError("--max-concurrent must be >= 1")
        from bges.app.sweep import clear_for_restart, load_sweep, plan_sweep

        sweep = load_sweep(
            args.config,
            args.out,
            seeds=args.seeds,
            grid=args.grid,
            variants=args.variant,
            overrides=args.set,
        )
        planned = plan_sweep(sweep)
        if args.dry_run:
            for p in planned:
                print(f"{p.action:8} {p.run_dir}")
            return 0
        from workers.driver import ConnectError
        from workers.sweep import run_sweep
    except (UsageError, ConfigError) as err:
        return _fail("bges-sweep", str(err))
    except KeyboardInterrupt:
        print(
            "bges-sweep: interrupted before the sweep started; nothing was written", file=sys.stderr
        )
        return 130

    def say(line: str) -> None:
        print(line, flush=True)

    try:
        clear_for_restart(planned)
        outcome = run_sweep(
            planned, sweep.out, address=args.address, max_concurrent=args.max_concurrent, say=say
        )
    except ConnectError as err:
        return _fail("bges-sweep", str(err))
    except KeyboardInterrupt:
        print("bges-sweep: stopped; the latest checkpoints are kept", file=sys.stderr)
        return 130
    counts = {s: outcome.count(s) for s in ("finished", "skipped", "failed", "interrupted")}
    counts["not_started"] = outcome.count("not started")
    print(json.dumps({"out": str(sweep.out), **counts}))
    if outcome.signum is not None:
        print(
            "bges-sweep: interrupted; the running runs are checkpointed: run the same command "
            "again to continue",
            file=sys.stderr,
        )
    elif counts["failed"]:
        names = [n for n, s in outcome.status.items() if s == "failed"]
        print(
            f"bges-sweep: {len(names)} run(s) failed ({', '.join(names)}); their latest "
            "checkpoints are kept: run the same command again to resume them",
            file=sys.stderr,
        )
    return outcome.exit_code
