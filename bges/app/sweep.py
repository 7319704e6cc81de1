"""A sweep: many ``bges-train`` runs of one config, seeds × variants × grid, as one job.

:func:`load_sweep` reads what ``bges-sweep`` was given (and a config file's ``[sweep]``
table) into a :class:`Sweep`; :func:`sweep_runs` lists its runs, one per (variant, grid point,
seed), each a directory under the sweep's folder named for what sets it apart::

    OUT/<variant>-<key>=<value>-...-s<seed>      e.g. runs/point/es-s3, sw/regularizer=kl-s0

:func:`plan_sweep` checks every run before anything starts (bad input is one ConfigError for
the whole sweep) and says what each needs: a new run, a resume from its latest checkpoint
(an interrupted or failed run, or a finished one whose ``iterations`` the sweep raised), or
nothing (finished with this config). A directory that holds a run of another config is an
error, never overwritten. The Ray side is :mod:`workers.sweep`.

The ``[sweep]`` table of a config file (the rest of the file is the runs' config)::

    [sweep]
    seeds = "0-29"                       # or a list of integers
    [sweep.grid]                         # every combination of the listed values
    regularizer = ["wd", "kl"]
    [sweep.variants]                     # named sets of keys, one run family each
    bges = {}
    es = { algo = "es" }
    hopper-kl = { config = "hopper-trpo", trust_region = "kl" }   # a file of its own

``--seeds`` replaces the table's seeds, ``--grid`` and ``--variant`` add to (or replace
keys of) its grid and variants.
"""

from __future__ import annotations

import itertools
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bges.app.training import RunPlan, prepare
from bges.common.checkpoint import CheckpointError, latest_checkpoint, load_checkpoint
from bges.common.config import load_toml, resolve_config_path, toml_value
from bges.config import (
    RESUMABLE_KEYS,
    ConfigError,
    parse_set,
    resolve,
    resumable_keys,
    stored_config,
    stored_dict,
)

__all__ = [
    "PlannedRun",
    "Sweep",
    "SweepRun",
    "clear_for_restart",
    "config_file_values",
    "load_sweep",
    "parse_seeds",
    "plan_sweep",
    "run_values",
    "sweep",
    "sweep_runs",
]

MAX_RUNS = 100_000  # a typo in a seed range should not plan a billion runs


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep: its directory name and the config keys that make it."""

    name: str
    values: dict[str, Any]  # the variant's keys, the grid point's, and ``seed``


@dataclass
class Sweep:
    """The runs' shared config (a mapping of keys, the file's without ``[sweep]``, then
    ``--set``), the seeds, the grid and the variants (a variant's ``config`` key names a
    file of its own under the same ``--set``), and the folder of the run dirs."""

    base: dict[str, Any]
    seeds: list[int]
    out: Path
    grid: dict[str, list[Any]] = field(default_factory=dict)
    variants: dict[str, dict[str, Any]] = field(default_factory=dict)
    sets: dict[str, Any] = field(default_factory=dict)  # ``--set``: over a variant's file too


@dataclass
class PlannedRun:
    """A run with what it needs: ``"new"``, ``"restart"`` (its folder holds no checkpoint:
    cleared, then new), ``"resume"`` or ``"done"`` (``plan`` None)."""

    run: SweepRun
    run_dir: Path
    action: str
    plan: RunPlan | None

    @property
    def name(self) -> str:
        return self.run.name

    @property
    def values(self) -> dict[str, Any]:
        return self.run.values


def parse_seeds(spec: str | int | Sequence[int]) -> list[int]:
    """``"0-11"``, ``"0,3,5-7"``, an integer or a list of integers → the seeds, in order,
    each once; ConfigError (one line) on anything else."""
    if isinstance(spec, bool):
        raise ConfigError(f"seeds: expected integers or ranges like 0-11, got {spec!r}")
    if isinstance(spec, int):
        items: list[Any] = [spec]
    elif isinstance(spec, str):
        items = [p.strip() for p in spec.split(",")]
    else:
        items = list(spec)
    seeds: list[int] = []
    for item in items:
        if isinstance(item, int) and not isinstance(item, bool):
            lo = hi = item
        elif isinstance(item, str):
            first, dash, last = item.partition("-")
            if not first.isdigit() or (dash and not last.isdigit()):
                raise ConfigError(f"seeds: {item!r} is not an integer or a range like 0-11")
            lo, hi = int(first), int(last) if dash else int(first)
        else:
            raise ConfigError(f"seeds: {item!r} is not an integer or a range like 0-11")
        if hi < lo:
            raise ConfigError(f"seeds: the range {item!r} is empty")
        if hi - lo >= MAX_RUNS:
            raise ConfigError(f"seeds: the range {item!r} has more than {MAX_RUNS} seeds")
        seeds.extend(s for s in range(lo, hi + 1) if s not in seeds)
    if not seeds:
        raise ConfigError("seeds: none given")
    return seeds


def split_values(text: str) -> list[str]:
    """``"wd,kl,[32,32]"`` → ``["wd", "kl", "[32,32]"]``: commas inside brackets, braces or
    quotes do not split."""
    parts, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i].strip())
            start = i + 1
    parts.append(text[start:].strip())
    return parts


def parse_grid(items: Sequence[str]) -> dict[str, list[Any]]:
    """``["regularizer=wd,kl,tv"]`` → ``{"regularizer": ["wd", "kl", "tv"]}``; each value a
    TOML literal or a bare word, as ``--set`` reads it."""
    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key or not raw.strip():
            raise ConfigError(f"--grid expects key=value1,value2,..., got {item!r}")
        values = [parse_set([f"{key}={v}"])[key] for v in split_values(raw)]
        if any(v == "" for v in values):
            raise ConfigError(f"--grid {item!r} has an empty value")
        grid[key] = values
    return grid


def parse_variant(item: str) -> tuple[str, dict[str, Any]]:
    """``"es algo=es"`` → ``("es", {"algo": "es"})``: a name, then ``key=value`` words."""
    words = item.split()
    if not words or "=" in words[0]:
        raise ConfigError(f"--variant expects 'NAME [key=value ...]', got {item!r}")
    return words[0], parse_set(words[1:])


def _check_name(name: str, what: str) -> str:
    if not name or name.startswith(".") or any(c in name for c in "/\\\0") or name != name.strip():
        raise ConfigError(f"{what} {name!r} cannot name a run directory")
    return name


def load_sweep(
    config: str | None,
    out: str | Path,
    *,
    seeds: str | Sequence[int] | None = None,
    grid: Sequence[str] = (),
    variants: Sequence[str] = (),
    overrides: Sequence[str] = (),
) -> Sweep:
    """The sweep that ``bges-sweep`` arguments describe (see the module docstring)."""
    base: dict[str, Any] = load_toml(resolve_config_path(config)) if config else {}
    table = base.pop("sweep", {})
    if not isinstance(table, dict):
        raise ConfigError("[sweep] in the config file must be a table")
    unknown = sorted(set(table) - {"seeds", "grid", "variants"})
    if unknown:
        raise ConfigError(f"[sweep] has unknown key {unknown[0]!r} (seeds, grid, variants)")
    sets = parse_set(list(overrides))
    base.update(sets)
    if "seed" in base and (seeds is not None or "seeds" in table):
        raise ConfigError("give the seeds with --seeds (or [sweep] seeds), not with seed =")
    if seeds is not None:
        seed_list = parse_seeds(seeds)
    elif "seeds" in table:
        seed_list = parse_seeds(table["seeds"])
    else:
        seed_list = [int(base.pop("seed", 0))]
    base.pop("seed", None)
    the_grid = dict(table.get("grid", {}))
    for key, values in the_grid.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"[sweep.grid] {key} must be a non-empty list of values")
    the_grid.update(parse_grid(grid))
    the_variants = {
        _check_name(k, "variant"): dict(v) for k, v in table.get("variants", {}).items()
    }
    given: set[str] = set()
    for item in variants:
        name, values = parse_variant(item)
        if name in given:
            raise ConfigError(f"--variant {name!r} is given twice (each name is one run family)")
        given.add(name)
        the_variants[_check_name(name, "variant")] = values
    for key in (*the_grid, *(k for v in the_variants.values() for k in v)):
        if key == "seed":
            raise ConfigError("seed cannot be a grid or variant key; give the seeds with --seeds")
    for name, values in the_variants.items():
        if "config" in values:
            if not isinstance(values["config"], str):
                raise ConfigError(f"variant {name}: config must be a file or config name")
            config_file_values(values["config"])  # exists and is TOML, or one line now
    sets.pop("seed", None)
    return Sweep(base, seed_list, Path(out), the_grid, the_variants, sets)


def _label(value: Any) -> str:
    text = value if isinstance(value, str) else toml_value(value)
    return text.replace(" ", "").replace("/", "_").replace('"', "")


def sweep_runs(sweep: Sweep) -> list[SweepRun]:
    """Every run, the seeds outermost (a sweep cut short has every variant on its first
    seeds), then the variants, then the grid (in the order its keys were given);
    ConfigError when two runs would share a directory."""
    variants = sweep.variants or {"": {}}
    keys = list(sweep.grid)
    points = list(itertools.product(*(sweep.grid[k] for k in keys)))
    if len(variants) * len(points) * len(sweep.seeds) > MAX_RUNS:
        raise ConfigError(f"the sweep has more than {MAX_RUNS} runs")
    runs, names = [], set()
    for seed in sweep.seeds:
        for variant, vvalues in variants.items():
            for point in points:
                parts = [variant] if variant else []
                parts += [f"{k}={_label(v)}" for k, v in zip(keys, point, strict=True)]
                name = "-".join([*parts, f"s{seed}"])
                if name in names:
                    raise ConfigError(f"two runs of the sweep would share the directory {name}")
                names.add(name)
                values = {**vvalues, **dict(zip(keys, point, strict=True)), "seed": seed}
                runs.append(SweepRun(_check_name(name, "run"), values))
    return runs


def config_file_values(config: str) -> dict[str, Any]:
    """The keys of a config file or shipped config (its ``[sweep]`` table dropped)."""
    values = load_toml(resolve_config_path(config))
    values.pop("sweep", None)  # a variant's own file: its runs, not a second sweep
    return values


def run_values(sweep: Sweep, run: SweepRun) -> dict[str, Any]:
    """The config keys of one run: the sweep's (its file, then ``--set``), or with a
    variant's ``config`` that file's keys then the sweep's ``--set``; then the variant's
    keys, the grid point's and the seed."""
    own = dict(run.values)
    config = own.pop("config", None)
    if config is None:
        return {**sweep.base, **own}
    return {**config_file_values(str(config)), **sweep.sets, **own}


def _differences(stored: Mapping[str, Any], wanted: Mapping[str, Any]) -> list[str]:
    keys = [k for k in {**stored, **wanted} if k not in RESUMABLE_KEYS]
    return [k for k in keys if stored.get(k) != wanted.get(k)]


def _plan_one(sweep: Sweep, run: SweepRun) -> PlannedRun:
    run_dir = sweep.out / run.name
    values = run_values(sweep, run)
    if not run_dir.is_dir() or not any(run_dir.iterdir()):
        return PlannedRun(run, run_dir, "new", prepare(values, run_dir))
    try:
        iteration, _, meta = load_checkpoint(latest_checkpoint(run_dir))
    except CheckpointError:
        if not (run_dir / "config.toml").is_file():
            raise ConfigError(
                f"{run_dir} exists and is not a bges run directory; move it or give another --out"
            ) from None
        # a run killed before its first checkpoint: nothing in it can be continued
        plan = prepare(values)  # checked as a new run (its folder is cleared at the start)
        plan.run_dir = run_dir
        return PlannedRun(run, run_dir, "restart", plan)
    wanted = resolve(values)
    try:
        stored = stored_config(meta["config"])
    except (ConfigError, KeyError, TypeError) as err:
        raise ConfigError(f"checkpoint in {run_dir} has a bad config: {err}") from None
    diff = _differences(stored_dict(stored), stored_dict(wanted))
    if diff:
        key = diff[0]
        raise ConfigError(
            f"{run_dir} holds a run with {key} = {getattr(stored, key)!r}, the sweep asks for "
            f"{getattr(wanted, key)!r}; move it or give another --out"
        )
    if iteration >= wanted.iterations:
        return PlannedRun(run, run_dir, "done", None)
    overrides = [
        f"{k}={toml_value(getattr(wanted, k))}" for k in sorted(resumable_keys(wanted.algo))
    ]
    plan = prepare(None, run_dir, overrides=overrides, resume=True)
    return PlannedRun(run, run_dir, "resume", plan)


def plan_sweep(sweep: Sweep) -> list[PlannedRun]:
    """Every run of ``sweep`` checked and planned; ConfigError (one line, naming the run) on
    the first that cannot run. Changes nothing on disk."""
    if sweep.out.exists() and not sweep.out.is_dir():
        raise ConfigError(f"--out {sweep.out} is a file; give a folder for the runs")
    planned = []
    for run in sweep_runs(sweep):
        try:
            planned.append(_plan_one(sweep, run))
        except ConfigError as err:
            raise ConfigError(f"run {run.name}: {err}") from None
    return planned


def clear_for_restart(planned: list[PlannedRun]) -> None:
    """Remove the folders of runs that were killed before their first checkpoint (they hold
    no iteration that could be continued), so that they start again."""
    for p in planned:
        if p.action == "restart":
            shutil.rmtree(p.run_dir)
            p.action = "new"


def sweep(
    config: str | None,
    out: str | Path,
    *,
    seeds: str | Sequence[int] | None = None,
    grid: Sequence[str] = (),
    variants: Sequence[str] = (),
    overrides: Sequence[str] = (),
    address: str | None = None,
    max_concurrent: int | None = None,
    say=print,
) -> dict[str, str]:
    """Run a sweep on Ray, as ``bges-sweep`` does; returns each run's status by name
    (``finished``, ``skipped``, ``failed``, ``interrupted``, ``not started``).

    Raises ConfigError (one line, nothing started) on bad input, and
    :class:`workers.driver.ConnectError` when the cluster cannot be joined.
    """
    the_sweep = load_sweep(
        config, out, seeds=seeds, grid=grid, variants=variants, overrides=overrides
    )
    planned = plan_sweep(the_sweep)
    from workers.sweep import run_sweep  # Ray is imported only for a good sweep

    clear_for_restart(planned)
    outcome = run_sweep(
        planned, the_sweep.out, address=address, max_concurrent=max_concurrent, say=say
    )
    return outcome.status
