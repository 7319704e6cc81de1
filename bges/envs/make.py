"""Making a run's environment: gymnasium ids (the bges envs, ``module:EnvId``, dm_control),
the episode horizon, flattened observations, MuJoCo's warnings to a logger; both families
and the workers build their envs here.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable

import gymnasium as gym
import numpy as np

__all__ = ["env_spaces", "headless", "lean_step", "log_mujoco_warnings", "make_env", "run_env"]


def make_env(env_id: str, horizon: int, env_kwargs: dict | None = None) -> gym.Env:
    """``gymnasium.make(env_id, max_episode_steps=horizon, **env_kwargs)``.

    ``import bges`` has registered the bges envs; a ``module:EnvId`` id imports ``module``
    (``shimmy:dm_control/cheetah-run-v0`` is a DeepMind Control task). A ``Dict``
    observation space (dm_control's named observations) is flattened in key order by
    ``gymnasium.wrappers.FlattenObservation``, so every policy sees one ``(obs_dim,)`` vector.
    For a dm_control id the task's own time limit is lifted (``task_kwargs``
    ``time_limit = inf`` unless given), so that an episode is ``horizon`` steps (1000 for the
    suite's 1000-step tasks), and ``MUJOCO_GL`` defaults to ``disable``: rollouts never
    render, so no OpenGL context is looked for on a headless node. MuJoCo's warnings go to
    the ``bges.mujoco`` logger (:func:`log_mujoco_warnings`).
    """
    kwargs = dict(env_kwargs or {})
    headless(env_id)
    log_mujoco_warnings()
    if "dm_control/" in env_id:
        # the episode length is `horizon`, kept by TimeLimit here and by the PG streams
        # (which continue an episode across iterations on any worker's env instance)
        kwargs["task_kwargs"] = {"time_limit": float("inf"), **kwargs.get("task_kwargs", {})}
    env = gym.make(env_id, max_episode_steps=horizon, **kwargs)
    if isinstance(env.observation_space, gym.spaces.Dict):
        env = gym.wrappers.FlattenObservation(env)
    return env


#: the wrappers of ``gymnasium.make`` whose work a rollout loop that resets first and stops
#: at the horizon does itself: TimeLimit (truncation at ``max_episode_steps`` = the horizon),
#: OrderEnforcing (reset before step), PassiveEnvChecker (checks of the first calls only)
MAKE_WRAPPERS = frozenset({"TimeLimit", "OrderEnforcing", "PassiveEnvChecker"})


def lean_step(env: gym.Env) -> tuple[Callable, bool]:
    """The step function for a loop that resets ``env`` first and stops at its horizon,
    and whether that step copies the action it is given (so the loop may pass one reused
    buffer).

    When every wrapper around the env is one of :data:`MAKE_WRAPPERS`: the step of gymnasium's
    v5 Swimmer, HalfCheetah, Hopper and Walker2d written against MuJoCo directly
    (:func:`bges.envs.mujoco_steps.direct_step`), else the unwrapped env's ``step`` — the same
    transitions, rewards and observations, bit for bit, without three Python calls a step.
    Otherwise ``env.step``. Only gymnasium's ``MujocoEnv`` (which writes the action into
    ``data.ctrl`` and reads it within the step) is known to copy the action.
    """
    from gymnasium.envs.mujoco import MujocoEnv

    from bges.envs.mujoco_steps import direct_step

    inner, lean = env, True
    while isinstance(inner, gym.Wrapper):
        lean = lean and type(inner).__name__ in MAKE_WRAPPERS
        inner = inner.env
    if not lean:
        return env.step, False
    return direct_step(inner) or inner.step, isinstance(inner, MujocoEnv)


def headless(env_id: str) -> None:
    """Before dm_control is imported for ``env_id``: ``MUJOCO_GL`` defaults to ``disable``
    (rollouts never render, and dm_control otherwise looks for a display at import)."""
    if "dm_control/" in env_id:
        os.environ.setdefault("MUJOCO_GL", "disable")


_mujoco_warnings_seen: set[str] = set()


def _log_mujoco_warning(message: str) -> None:
    if message not in _mujoco_warnings_seen:
        _mujoco_warnings_seen.add(message)
        logging.getLogger("bges.mujoco").warning("MuJoCo: %s", message)


def log_mujoco_warnings() -> None:
    """Send MuJoCo's warnings to the ``bges.mujoco`` logger, each distinct text once a process.

    MuJoCo's default handler prints every warning and appends it to ``MUJOCO_LOG.TXT`` in the
    working directory; gymnasium's HalfCheetah model warns at each compile (its deprecated
    ``settotalmass``), so without this every env instance of every worker would add a copy.
    A handler installed by someone else (dm_control installs its own) is left in place.
    """
    import mujoco

    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(_log_mujoco_warning)


def run_env(cfg) -> gym.Env:
    """The env of a run config: its id, horizon and ``env_kwargs``."""
    return make_env(cfg.env, cfg.horizon, cfg.env_kwargs)


def env_spaces(
    env_id: str, env_kwargs: dict | None = None
) -> tuple[int, int, np.ndarray, np.ndarray]:
    """(obs_dim, act_dim, action low, action high) of an env; raises gymnasium's errors.

    Raises:
        ValueError: the action space is not continuous (a ``gymnasium.spaces.Box``).
    """
    env = make_env(env_id, 1, env_kwargs)
    try:
        space = env.action_space
        if not isinstance(space, gym.spaces.Box):
            raise ValueError(
                f"env {env_id!r} has a {type(space).__name__} action space; bges supports "
                "continuous (Box) action spaces only"
            )
        obs_dim = int(np.prod(env.observation_space.shape))
        return obs_dim, int(np.prod(space.shape)), space.low, space.high
    finally:
        env.close()
