"""The paper's deceptive environments, registered with gymnasium on ``import bges.envs``.

* ``bges/Point-v0`` (:class:`bges.envs.point.PointEnv`): a point mass must reach (25, 0)
  past a U-shaped wall trap; horizon 50.
* ``bges/Quadruped-v0`` (:class:`bges.envs.quadruped.QuadrupedEnv`): a MuJoCo ant must
  reach (15, 0) past a similar trap; horizon 400.
* ``bges/Multigoal-v0`` (:class:`bges.envs.multigoal.MultigoalEnv`): a point on the plane
  with two goals at (±5, 0), the repulsion / attraction task of Alg. 8; horizon 30.
* ``bges/Sleep-v0`` (:class:`bges.envs.sleep.SleepEnv`): not a task — a synthetic env whose
  step costs a fixed wall time without holding a core, for ``bges-bench scale``; horizon 1000.

The first two reward ``-||goal - xy||`` every step, so pushing straight at the goal ends in the
trap's back wall: a local maximum that plain ES stays in (Pacchiano et al. 2020, App. B).
The MuJoCo XML files ship as package data in ``bges/envs/assets``.

Registration is idempotent: importing (or calling :func:`register_envs`) again never
re-registers an id, so gymnasium prints no "overriding" warning.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import gymnasium

POINT_ID = "bges/Point-v0"
QUADRUPED_ID = "bges/Quadruped-v0"
POINT_HORIZON = 50
QUADRUPED_HORIZON = 400
MULTIGOAL_ID = "bges/Multigoal-v0"
MULTIGOAL_HORIZON = 30
SLEEP_ID = "bges/Sleep-v0"
SLEEP_HORIZON = 1000

_SPECS = (
    (POINT_ID, "bges.envs.point:PointEnv", POINT_HORIZON),
    (QUADRUPED_ID, "bges.envs.quadruped:QuadrupedEnv", QUADRUPED_HORIZON),
    (MULTIGOAL_ID, "bges.envs.multigoal:MultigoalEnv", MULTIGOAL_HORIZON),
    (SLEEP_ID, "bges.envs.sleep:SleepEnv", SLEEP_HORIZON),
)


def wall_boxes(env) -> list[tuple[float, float, float, float]]:
    """(x, y, half-size x, half-size y) in the plane of every colliding box geom of a MuJoCo
    env's model: the maze's walls (the floor is a plane, the bodies are not boxes)."""
    model = env.unwrapped.model
    boxes = []
    for g in range(model.ngeom):
        if model.geom_type[g] == 6 and model.geom_contype[g] | model.geom_conaffinity[g]:
            (x, y), (hx, hy) = model.geom_pos[g][:2], model.geom_size[g][:2]
            boxes.append((float(x), float(y), float(hx), float(hy)))
    return boxes


def asset_path(name: str) -> str:
    """Absolute file path of a shipped asset, e.g. ``asset_path("point.xml")``."""
    ref = resources.files(__package__).joinpath("assets", name)
    path = Path(str(ref))
    if not path.is_file():
        raise FileNotFoundError(f"bges env asset not found: {name} (looked at {path})")
    return str(path)


def register_envs() -> None:
    """Register the environments with gymnasium unless they already are."""
    for env_id, entry_point, horizon in _SPECS:
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(id=env_id, entry_point=entry_point, max_episode_steps=horizon)


register_envs()

__all__ = [
    "MULTIGOAL_HORIZON",
    "MULTIGOAL_ID",
    "POINT_HORIZON",
    "POINT_ID",
    "QUADRUPED_HORIZON",
    "QUADRUPED_ID",
    "SLEEP_HORIZON",
    "SLEEP_ID",
    "asset_path",
    "register_envs",
]
