"""Steps of gymnasium's v5 locomotion envs written against MuJoCo directly.

``SwimmerEnv.step`` (and HalfCheetah's, Hopper's, Walker2d's) spends about a third of its time
outside MuJoCo on one core: the action's shape check through ``np.array``, an info dict of
five entries, ``state_vector()`` concatenations for the health check (Hopper), and
``mj_rnePostConstraint`` after every simulation (the contact forces and body accelerations
that none of these four envs observes; MuJoCo's dynamics never read them back). The step
here does the same arithmetic in the same order on the same ``MjData`` — the observation,
reward and termination are bit for bit gymnasium's (``tests/test_lean_rollout.py``) — and
returns an empty info dict. The env's own settings are read from it (reward weights, health
ranges, ``exclude_current_positions_from_observation``), so ``env_kwargs`` are kept.

Only these four classes themselves get a direct step (not subclasses, which may change what a
step does), and only without a render mode. Ant and Humanoid observe the contact forces
``mj_rnePostConstraint`` computes, so they keep gymnasium's step.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["direct_step"]

Step = Callable[[np.ndarray], tuple]


def direct_step(env) -> Step | None:
    """The direct step of ``env`` (an unwrapped env), or None when it has none.

    The returned ``step(action)`` is ``env.step(action)`` for the four v5 locomotion envs
    (Swimmer-v5, HalfCheetah-v5, Hopper-v5, Walker2d-v5) with ``{}`` for the info; the action
    is copied into ``data.ctrl`` before it is read, so the caller may reuse its buffer.
    """
    from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
    from gymnasium.envs.mujoco.hopper_v5 import HopperEnv
    from gymnasium.envs.mujoco.swimmer_v5 import SwimmerEnv
    from gymnasium.envs.mujoco.walker2d_v5 import Walker2dEnv

    kind = type(env)
    if kind not in (SwimmerEnv, HalfCheetahEnv, HopperEnv, Walker2dEnv):
        return None
    if env.render_mode is not None:
        return None
    # the observation leaves out the root's (x, y) on Swimmer, its x on the others
    positions = 2 if kind is SwimmerEnv else 1
    health = kind in (HopperEnv, Walker2dEnv)
    return _planar(env, positions, health=health, state_range=kind is HopperEnv)


def _simulate(env) -> Callable[[np.ndarray], None]:
    """``do_simulation(action, frame_skip)`` without ``mj_rnePostConstraint``."""
    import mujoco

    model, data, frame_skip, ctrl = env.model, env.data, env.frame_skip, env.data.ctrl
    shape, mj_step = ctrl.shape, mujoco.mj_step

    def simulate(action: np.ndarray) -> None:
        if np.shape(action) != shape:
            raise ValueError(
                f"Action dimension mismatch. Expected {shape}, found {np.shape(action)}"
            )
        ctrl[:] = action
        mj_step(model, data, nstep=frame_skip)

    return simulate


def _planar(env, positions: int, health: bool, state_range: bool) -> Step:
    """Swimmer-v5 and HalfCheetah-v5 (no health), Hopper-v5 (``state_range``: also every
    state entry after the first two within the healthy state range) and Walker2d-v5: reward
    w_f·ẋ (+ the healthy reward) − w_c·‖a‖², observation (qpos without its first
    ``positions`` entries when the env excludes them, qvel clipped to ±10 for Hopper and
    Walker2d), terminated when unhealthy if the env terminates then."""
    simulate, qpos, qvel, dt = _simulate(env), env.data.qpos, env.data.qvel, env.dt
    w_forward, w_ctrl = env._forward_reward_weight, env._ctrl_cost_weight
    skip = positions if env._exclude_current_positions_from_observation else 0
    if not health:

        def step(action: np.ndarray) -> tuple:
            x_before = qpos[0]
            simulate(action)
            x_velocity = (qpos[0] - x_before) / dt
            reward = w_forward * x_velocity - w_ctrl * np.sum(np.square(action))
            return np.concatenate((qpos[skip:], qvel)), reward, False, False, {}

        return step

    healthy_reward, terminate = env._healthy_reward, env._terminate_when_unhealthy
    min_z, max_z = env._healthy_z_range
    min_angle, max_angle = env._healthy_angle_range
    min_state, max_state = env._healthy_state_range if state_range else (None, None)

    def is_healthy() -> bool:
        z, angle = qpos[1:3]
        healthy = min_z < z < max_z and min_angle < angle < max_angle
        if healthy and state_range:  # state_vector()[2:]: qpos[2:] and all of qvel
            healthy = bool(
                np.all(np.logical_and(min_state < qpos[2:], qpos[2:] < max_state))
                and np.all(np.logical_and(min_state < qvel, qvel < max_state))
            )
        return healthy

    def step(action: np.ndarray) -> tuple:
        x_before = qpos[0]
        simulate(action)
        x_velocity = (qpos[0] - x_before) / dt
        observation = np.concatenate((qpos[skip:], np.clip(qvel, -10, 10)))
        healthy = is_healthy()
        reward = (w_forward * x_velocity + healthy * healthy_reward) - w_ctrl * np.sum(
            np.square(action)
        )
        return observation, reward, (not healthy) and terminate, False, {}

    return step
