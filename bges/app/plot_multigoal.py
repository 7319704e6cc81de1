"""``bges-plot --multigoal``: the two policies of an Alg. 8 run and their test functions
(Figs. 11–12 of the appendix).

One column per iteration: at iteration 0 the initial policies (and the test functions that
the first update fits to their trajectories), at later ones the checkpoint of that iteration.
Top: each policy's trajectories in the plane (a fresh batch of ``steps_per_iteration /
horizon`` episodes, rolled out here in one process), goals as stars. Bottom: λ^a (λ1) and
λ^b (λ2) as functions of the embedding Φ (mean x-displacement), with each policy's Φ's as
ticks; at a checkpoint they are the test functions of that iteration's update, fitted on
the trajectories of the policies that iteration started from.
"""

from __future__ import annotations

import re
from pathlib import Path

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bges.common.checkpoint import checkpoint_dir, load_checkpoint  # noqa: E402
from bges.config import Config, ConfigError, load_toml, stored_config  # noqa: E402
from bges.envs.multigoal import GOALS  # noqa: E402

__all__ = ["checkpoint_iterations", "multigoal_snapshots", "plot_multigoal"]

COLORS = ("tab:blue", "tab:red")


def checkpoint_iterations(run_dir: Path) -> list[int]:
    """Iterations of the run's numbered checkpoints, ascending."""
    found = [
        int(m.group(1))
        for p in (run_dir / "checkpoints").glob("ckpt-*")
        if (m := re.fullmatch(r"ckpt-(\d+)", p.name))
    ]
    return sorted(found)


def _config(run_dir: Path) -> Config:
    path = run_dir / "config.toml"
    if not path.is_file():
        raise ConfigError(f"{run_dir} is not a run directory (no config.toml)")
    cfg = stored_config(load_toml(path))
    if cfg.algo != "repulsion":
        raise ConfigError(f"--multigoal needs an algo = 'repulsion' run; {run_dir} is {cfg.algo!r}")
    return cfg


def multigoal_snapshots(run_dir: Path, iterations: list[int] | None = None) -> list[dict]:
    """Per iteration: ``iteration``, ``paths`` (2 × (M, H + 1, 2) positions), ``embeddings``
    (2 × (M,)), and the test functions ``lambda_a``, ``lambda_b`` (callables on (k,) Φ's).

    ``iterations``: 0 and checkpoint iterations; default 0 and up to three checkpoints
    spread over the run. Raises ConfigError naming a missing checkpoint.
    """
    from bges.envs.make import env_spaces
    from bges.pg.repulsion import PairLearner, episodes
    from bges.pg.streams import collect_ask

    cfg = _config(run_dir)
    have = checkpoint_iterations(run_dir)
    if iterations is None:
        picks = [have[i] for i in sorted({0, len(have) // 3, 2 * len(have) // 3, len(have) - 1})]
        iterations = [0, *picks] if have else [0]
    missing = [i for i in iterations if i != 0 and i not in have]
    if missing:
        raise ConfigError(f"{run_dir} has no checkpoint of iteration {missing[0]} (has {have})")
    obs_dim, act_dim, _, _ = env_spaces(cfg.env, cfg.env_kwargs)
    env = gym.make(cfg.env, **cfg.env_kwargs)
    out = []
    for it in iterations:
        learner = PairLearner(cfg, obs_dim, act_dim)
        if it:
            _, state, _ = load_checkpoint(checkpoint_dir(run_dir, it))
            learner.load_state_dict(state)
        res = collect_ask(env, learner.ask(), cfg.horizon)
        batches = [episodes(r, cfg.horizon) for r in res.members]
        if not it:  # the first update's test functions, fitted on these trajectories
            x, y = batches[0]["embedding"], batches[1]["embedding"]
            learner.reg.update(x[:, None], y[:, None])
        reg = learner.reg
        out.append(
            {
                "iteration": it,
                "paths": [
                    np.concatenate([b["obs"][:, :1], b["next_obs"]], axis=1) for b in batches
                ],
                "embeddings": [b["embedding"] for b in batches],
                "lambda_a": lambda z, reg=reg: reg.lambda1(np.asarray(z)[:, None]),
                "lambda_b": lambda z, reg=reg: reg.lambda2(np.asarray(z)[:, None]),
            }
        )
    env.close()
    return out


def plot_multigoal(run_dir: Path, output: Path, iterations: list[int] | None = None) -> None:
    """Write the PNG of :func:`multigoal_snapshots` (one column per iteration)."""
    snaps = multigoal_snapshots(run_dir, iterations)
    fig, axes = plt.subplots(2, len(snaps), figsize=(3.4 * len(snaps), 6.4), squeeze=False)
    lo = min(min(e.min() for e in s["embeddings"]) for s in snaps) - 1.0
    hi = max(max(e.max() for e in s["embeddings"]) for s in snaps) + 1.0
    grid = np.linspace(lo, hi, 200)
    for col, snap in enumerate(snaps):
        ax = axes[0, col]
        for k, paths in enumerate(snap["paths"]):
            for p in paths:
                ax.plot(p[:, 0], p[:, 1], color=COLORS[k], alpha=0.15, lw=0.8)
        ax.plot(GOALS[:, 0], GOALS[:, 1], "k*", ms=12)
        ax.set_xlim(-8, 8)
        ax.set_ylim(-5, 5)
        ax.set_aspect("equal")
        ax.set_title(f"iteration {snap['iteration']}", fontsize=10)
        ax = axes[1, col]
        for k, name in enumerate(("lambda_a", "lambda_b")):
            label = ("λ^a (λ1)", "λ^b (λ2)")[k]
            ax.plot(grid, snap[name](grid), color=COLORS[k], label=label)
            emb = snap["embeddings"][k]
            ax.plot(emb, np.full(emb.shape, 0.0), "|", color=COLORS[k], ms=8, alpha=0.5)
        ax.set_xlabel("Φ(τ): mean x-displacement")
        ax.grid(alpha=0.3)
        if col == 0:
            ax.legend(fontsize=8)
    axes[0, 0].set_ylabel("y (π^a blue, π^b red)")
    axes[1, 0].set_ylabel("test function (cost units)")
    fig.suptitle(f"{run_dir.name}: β = {_config(run_dir).beta:g}", fontsize=11)
    fig.tight_layout()
    fig.savefig(output, dpi=110, bbox_inches="tight")
    plt.close(fig)
