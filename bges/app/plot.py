"""``bges-plot``: learning curves across seeds and, for the mazes, policy paths in the plane.

Runs are grouped by environment (one panel each) and, within one, by their resolved config
with the seed (and settings that do not change results, such as the worker count) left out;
each group is one curve: the median eval return (or, with ``metric = "reward_mean"``, the
training episodes' mean return) over seeds against timesteps, with the min–max range shaded.
Iterations without a value (no eval that iteration, no episode ended) are skipped, and curves
of different seeds are put on a common timestep grid by linear interpolation.
"""

from __future__ import annotations

import dataclasses
import functools
import re
from collections import Counter
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402
from matplotlib.backend_bases import FigureCanvasBase  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from bges.behavior.settings import DualKeys  # noqa: E402
from bges.common.checkpoint import latest_checkpoint, load_checkpoint  # noqa: E402
from bges.config import (  # noqa: E402
    ALGORITHMS,
    COMMON_KEYS,
    PACKAGE_DIR,
    ConfigError,
    from_mapping,
    load_toml,
    resolve_expert_path,
    settings_of,
    stored_config,
)
from bges.envs import POINT_ID, QUADRUPED_ID, wall_boxes  # noqa: E402
from bges.pg.settings import REGION_KEYS  # noqa: E402

#: keys by which runs are not told apart: the seed (runs of one config over seeds are one
#: group) and those the results do not depend on (declared ``results=False``)
NOT_GROUPED = {"seed"} | {
    k for s in ALGORITHMS.values() for k, f in s.fields.items() if not f.metadata["results"]
}
# settings only the WD regulariser reads (Alg. 1's dual, bges.behavior.settings.DualKeys):
# runs with a KDE divergence (Fig. 6) ignore them
WD_ONLY = {f.name for f in dataclasses.fields(DualKeys)} - set(COMMON_KEYS)


def ignored_keys(cfg: dict) -> set[str]:
    """Keys that do not change the results of a run with config ``cfg``: those of
    :data:`NOT_GROUPED`, those its algorithm does not read (vanilla ES's tolerated
    behaviour keys among them), the WD's for a KDE divergence, and for TRPO those only other
    trust regions read (:data:`bges.pg.settings.REGION_KEYS`)."""
    reads = set(settings_of(cfg.get("algo", "bges")).reads)
    ignored = NOT_GROUPED | (set(cfg) - reads)
    if cfg.get("regularizer", "wd") != "wd":
        ignored |= WD_ONLY
    if cfg.get("algo") == "trpo":  # the keys only other trust regions read
        region = cfg.get("trust_region", "kl")
        ignored |= {k for k, regions in REGION_KEYS.items() if region not in regions}
    return ignored


def check_output(path: Path, option: str, figure: bool) -> None:
    """Raise ConfigError (one line) unless ``path`` can be written as it is named: its folder
    exists, it is not a folder, and for a figure (``figure``) its suffix is one matplotlib
    writes (no suffix is refused, not silently given ``.png``). Called before any run is
    read; nothing is created."""
    if figure:
        formats = FigureCanvasBase.get_supported_filetypes()
        if not path.suffix:
            raise ConfigError(f"{option} {path}: give the figure's file name with its suffix, "
                              f"e.g. {path.name}.png")  # fmt: skip
        if path.suffix[1:].lower() not in formats:
            raise ConfigError(
                f"{option} {path}: cannot write a {path.suffix} figure; "
                f"give one of {', '.join('.' + f for f in sorted(formats))}"
            )
    if path.is_dir():
        raise ConfigError(f"{option} {path} is a folder; give a file name")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError(f"{option} {path}: {parent} is a file, not a folder")
            break
    if not path.parent.is_dir():
        raise ConfigError(f"{option} {path}: no folder {path.parent}")


@functools.cache  # one read of each file per process, however many runs name it
def shipped_expert_name(spec: str) -> str:
    """The shipped expert's name if ``spec`` is a file with the same bytes, else ``spec``.

    Runs that named a copy of a shipped expert then group (and are labelled) with the runs
    that named it by its name.
    """
    if not spec:
        return spec
    try:
        data = resolve_expert_path(spec).read_bytes()
    except (ConfigError, OSError):
        return spec
    for shipped in sorted((PACKAGE_DIR / "experts").glob("*.npz")):
        if shipped.read_bytes() == data:
            return shipped.stem
    return spec


def load_run(run_dir: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """(resolved config dict, metrics columns) of a run directory."""
    cfg_path, metrics_path = run_dir / "config.toml", run_dir / "metrics.parquet"
    if not cfg_path.is_file() or not metrics_path.is_file():
        raise ConfigError(f"{run_dir} is not a run directory (no config.toml/metrics.parquet)")
    cfg = stored_config(load_toml(cfg_path)).to_dict()  # keys it does not store: defaults
    if "expert" in cfg:  # the ES family's
        cfg["expert"] = shipped_expert_name(cfg["expert"])
    table = pq.read_table(metrics_path)
    return cfg, {name: table.column(name).to_numpy() for name in table.column_names}


MAX_LABEL = 80  # longer config-difference labels give way to the run directories' names


def group_runs(runs: list[tuple[Path, dict, dict]]) -> dict[str, list[tuple[Path, dict, dict]]]:
    """Group runs by config minus seed; labels name only the keys that differ."""

    def key(cfg: dict) -> tuple:
        ignored = ignored_keys(cfg)
        return tuple(sorted((k, "-" if k in ignored else str(v)) for k, v in cfg.items()))

    keys = [key(cfg) for _, cfg, _ in runs]
    values: dict[str, set[str]] = {}
    for kv in keys:
        for k, v in kv:
            if v != "-":  # a setting a run ignores does not make its group differ
                values.setdefault(k, set()).add(v)
    varying = sorted(k for k, vs in values.items() if len(vs) > 1)
    groups: dict[str, list] = {}
    for kv, run in zip(keys, runs, strict=True):
        d = dict(kv)
        shown = [k for k in varying if d[k] != "-"]
        label = " ".join(f"{k}={d[k]}" for k in shown) or d.get("algo", "run")
        groups.setdefault(label, []).append(run)
    if all(len(label) <= MAX_LABEL for label in groups):
        return groups
    # runs of different algorithms differ in many keys: name each group by its run
    # directories instead, less the experiment scripts' seed suffix (``<variant>-s<seed>``)
    named: dict[str, list] = {}
    for label, members in groups.items():
        if len(label) > MAX_LABEL:
            label = ", ".join(sorted({re.sub(r"-s\d+$", "", Path(m[0]).name) for m in members}))
        while label in named:
            label += "'"
        named[label] = members
    return named


METRICS = {
    "eval_return": "eval return",
    "reward_mean": "training episodes' mean return",
}


def metric_curve(run_dir: Path, metrics: dict, metric: str) -> tuple[np.ndarray, np.ndarray]:
    """(timesteps, values) of ``metric`` at the iterations that have a value (policy-gradient
    runs evaluate every ``eval_every`` iterations; an iteration may end no episode)."""
    x, y = metrics["timesteps_total"], np.asarray(metrics[metric], dtype=float)
    keep = np.isfinite(y)
    if not keep.any():
        raise ConfigError(f"{run_dir} has no values of {metric}")
    return x[keep], y[keep]


def _band(curves: list[tuple[np.ndarray, np.ndarray]], points: int = 100):
    end = min(x[-1] for x, _ in curves)
    start = max(x[0] for x, _ in curves)
    grid = np.linspace(start, end, points) if end > start else np.array([start])
    ys = np.array([np.interp(grid, x, y) for x, y in curves])
    return grid, np.median(ys, axis=0), ys.min(axis=0), ys.max(axis=0)


def _path(traj, horizon: int) -> np.ndarray:
    """A BEM-shaped helper: the (x, y) path padded to H + 1 points, flattened."""
    pos = traj.positions
    if pos.shape[0] < horizon + 1:
        pos = np.concatenate([pos, np.repeat(pos[-1:], horizon + 1 - pos.shape[0], axis=0)])
    return pos.ravel()


def _draw_walls(ax, env) -> None:
    """Draw the maze's walls (:func:`bges.envs.wall_boxes`), projected on the plane."""
    for x, y, hx, hy in wall_boxes(env):
        ax.add_patch(Rectangle((x - hx, y - hy), 2 * hx, 2 * hy, color="0.3"))


def plot_trajectories(ax, runs: list[tuple[Path, dict, dict]], episodes: int = 3) -> None:
    """The latest policies' paths in the plane for runs of one env, with its walls and goal."""
    from bges.app.trained import deterministic_policy, policy_from_state
    from bges.envs.make import run_env
    from bges.es.rollout import rollout

    env = None
    for i, (run_dir, cfg_dict, _) in enumerate(runs):
        cfg = from_mapping(cfg_dict)
        env = env or run_env(cfg)
        _, state, _ = load_checkpoint(latest_checkpoint(run_dir))
        policy = deterministic_policy(state, cfg)
        theta, mean, std = policy_from_state(state, cfg)
        for e in range(episodes):
            r = rollout(env, policy, theta, mean, std, cfg.horizon, 10_000 + e, _path)
            xy = r.embedding.reshape(-1, 2)
            label = f"{run_dir.name} ({r.episode_return:.0f})" if e == 0 else None
            ax.plot(xy[:, 0], xy[:, 1], color=f"C{i % 10}", alpha=0.7, label=label)
    if env is not None:
        _draw_walls(ax, env)
        goal = getattr(env.unwrapped, "goal", None)
        if goal is not None:
            ax.plot(*np.asarray(goal)[:2], marker="*", ms=15, color="gold", mec="k")
        env.close()
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title(f"{runs[0][1]['env']}: paths of the latest policies", fontsize=9)
    ax.legend(fontsize=7, loc="best", framealpha=0.8)


def seed_list(seeds: list[int]) -> str:
    """The number of runs and their seeds, three or more consecutive seeds as a range:
    ``[0, 1, 2, 3, 4]`` → ``"5 (0–4)"``, ``[7]`` → ``"1 (7)"``, ``[2, 0, 0]`` → ``"3 (0 ×2, 2)"``.
    """
    counts = Counter(seeds)
    parts: list[str] = []
    block: list[int] = []  # consecutive seeds of one run each

    def flush() -> None:
        parts.extend([f"{block[0]}–{block[-1]}"] if len(block) >= 3 else map(str, block))
        block.clear()

    for seed in sorted(counts):
        if block and (seed != block[-1] + 1 or counts[seed] > 1):
            flush()
        if counts[seed] > 1:
            parts.append(f"{seed} ×{counts[seed]}")
        else:
            block.append(seed)
    flush()
    return f"{len(seeds)} ({', '.join(parts)})"


def results_table(run_dirs: list[Path]) -> str:
    """A markdown table, one row per config group: final eval return over seeds and cost.

    "seeds" is the number of runs in the group and their seeds (:func:`seed_list`). Final
    eval return = the eval return of each run's last evaluated iteration; timesteps and wall
    time are the medians over the group's runs.
    """
    runs = [(d, *load_run(d)) for d in run_dirs]
    lines = [
        "| group | seeds | median final eval return | range (min – max) | iterations "
        "| timesteps | wall time |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, members in sorted(group_runs(runs).items()):
        finals = np.array([metric_curve(d, m, "eval_return")[1][-1] for d, _, m in members])
        seeds = [int(cfg.get("seed", 0)) for _, cfg, _ in members]
        its = int(np.median([len(m["iteration"]) for _, _, m in members]))
        steps = float(np.median([m["timesteps_total"][-1] for _, _, m in members]))
        wall = float(np.median([m["wall_s"][-1] for _, _, m in members]))
        lines.append(
            f"| {label} | {seed_list(seeds)} | {np.median(finals):.1f} "
            f"| {finals.min():.1f} – {finals.max():.1f} | {its} | {steps:.3g} | {wall:.0f} s |"
        )
    return "\n".join(lines) + "\n"


def expert_return(spec: str) -> float | None:
    """Mean return stored with an expert (path or shipped name), None if it has none."""
    try:
        with np.load(resolve_expert_path(spec), allow_pickle=False) as npz:
            returns = np.asarray(npz["returns"], dtype=np.float64) if "returns" in npz else None
    except (ConfigError, OSError, ValueError):
        return None  # moved or unreadable: the curves are still worth drawing
    return float(returns.mean()) if returns is not None and returns.size else None


def expert_levels(specs) -> dict[float, list[str]]:
    """{mean return (1 decimal): expert names} for the non-empty expert specs among ``specs``.

    Files of one expert (e.g. its reward-to-go and its states embeddings) share a level and
    so one line in the plot; experts without stored returns are left out.
    """
    levels: dict[float, list[str]] = {}
    for spec in sorted({s for s in specs if s}):
        level = expert_return(spec)
        if level is not None:
            levels.setdefault(round(level, 1), []).append(Path(spec).stem)
    return levels


def _curves(ax, runs: list[tuple[Path, dict, dict]], metric: str) -> None:
    """Median and min–max ``metric`` over seeds for each config group of one env."""
    for i, (label, members) in enumerate(sorted(group_runs(runs).items())):
        curves = [metric_curve(d, m, metric) for d, _, m in members]
        grid, med, lo, hi = _band(curves)
        ax.plot(grid, med, color=f"C{i % 10}", label=f"{label} (n={len(members)})")
        ax.fill_between(grid, lo, hi, color=f"C{i % 10}", alpha=0.2)
    # imitation runs: the level of the expert they imitate
    for level, names in expert_levels(cfg.get("expert", "") for _, cfg, _ in runs).items():
        label = f"expert {', '.join(names)} ({level:.1f})"
        ax.axhline(level, color="k", ls="--", lw=1, label=label)
    ax.set_xlabel("timesteps")
    ax.set_ylabel(f"{METRICS[metric]} (median, min–max over seeds)")
    ax.set_title(runs[0][1].get("env", ""), fontsize=10)
    ax.grid(alpha=0.3)


def plot_runs(
    run_dirs: list[Path],
    output: Path,
    trajectories: bool = False,
    metric: str = "eval_return",
) -> None:
    """Write a PNG with the learning curves of ``run_dirs`` (``metric``: a key of
    :data:`METRICS`), one panel per environment (grouped by config within it), and with
    ``trajectories`` the policies' paths of every environment whose runs move a body in the
    plane (the mazes)."""
    runs = [(d, *load_run(d)) for d in run_dirs]
    by_env: dict[str, list] = {}
    for run in runs:
        by_env.setdefault(run[1]["env"], []).append(run)
    panels = [("curves", env, members) for env, members in by_env.items()]
    if trajectories:
        panels += [("paths", env, members) for env, members in by_env.items() if _planar(env)]
    fig, axes = plt.subplots(len(panels), 1, figsize=(7.5, 4.6 * len(panels)), squeeze=False)
    for ax, (kind, _, members) in zip(axes[:, 0], panels, strict=True):
        if kind == "curves":
            _curves(ax, members, metric)
            # the legend below the axes, so long group labels never hide the curves
            ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
        else:
            plot_trajectories(ax, members)
    fig.tight_layout()
    fig.savefig(output, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _planar(env_id: str) -> bool:
    """Whether an env's body moves in a plane with walls worth drawing (the bges mazes)."""
    return env_id in (POINT_ID, QUADRUPED_ID)
