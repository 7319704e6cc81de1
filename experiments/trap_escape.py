"""Did a maze run's policy get past the trap? Final positions of its latest θ.

For each run directory of a deceptive maze (``bges/Point-v0``, ``bges/Quadruped-v0``) the
latest checkpoint's θ is rolled out for ``--episodes`` episodes (env seeds 10000, 10001, …,
the seeds ``bges-plot --trajectories`` draws) and the body's final (x, y) is read from the
simulator. An episode has got *past the trap* when its final x lies beyond the far face of
the U's back wall, i.e. beyond every colliding box of the model (walls are the only boxes).
The one-episode eval return of a run jumps from one iteration to the next, so this count
over many episodes is the steadier measure of escape. Prints one markdown row per run:
mean return, median final x, and how many episodes ended past the trap.

Usage: ``python experiments/trap_escape.py RUN_DIR ... [--episodes N]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bges.app.trained import run_episodes
from bges.common.checkpoint import latest_checkpoint, load_checkpoint
from bges.config import load_toml, stored_config
from bges.envs import wall_boxes
from bges.envs.make import make_env

FIRST_SEED = 10_000


def final_position(traj, horizon: int) -> np.ndarray:
    """BEM-shaped helper: the body's (x, y) after the last step, shape ``(2,)``."""
    return np.asarray(traj.positions[-1], dtype=np.float32)


final_position.uses = frozenset({"positions"})


def trap_far_x(env_id: str) -> float:
    """x of the far face of the model's walls: max over :func:`bges.envs.wall_boxes` of x + hx."""
    env = make_env(env_id, 1)
    try:
        faces = [x + hx for x, _, hx, _ in wall_boxes(env)]
    finally:
        env.close()
    if not faces:
        raise ValueError(f"{env_id} has no walls")
    return max(faces)


def escape(cfg, state: dict, episodes: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(returns ``(episodes,)``, final positions ``(episodes, 2)``, far x of the trap)."""
    returns, positions = run_episodes(cfg, state, episodes, FIRST_SEED, final_position)
    return returns, positions.astype(np.float64), trap_far_x(cfg.env)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+")
    parser.add_argument("--episodes", type=int, default=10)
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error("--episodes must be positive")
    print("| run | iteration | mean return | median final x | past the trap |")
    print("|---|---|---|---|---|")
    for run_dir in args.run_dirs:
        try:
            cfg = stored_config(load_toml(Path(run_dir) / "config.toml"))
            iteration, state, _ = load_checkpoint(latest_checkpoint(Path(run_dir)))
            returns, pos, far = escape(cfg, state, args.episodes)
        except (OSError, ValueError) as err:
            parser.error(f"{run_dir}: {err}")
        past = int((pos[:, 0] > far).sum())
        print(
            f"| {run_dir} | {iteration} | {returns.mean():.1f} | {np.median(pos[:, 0]):.2f} "
            f"| {past}/{args.episodes} |"
        )


if __name__ == "__main__":
    main()
