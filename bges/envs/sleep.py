"""A synthetic env for measuring the service at scale (``bges-bench scale``): a step costs a
fixed wall time without holding a core.

``bges/Sleep-v0``: observation (``obs_dim``,), action (2,) in [−1, 1]; the state decays
towards the action, the reward is −‖a − 0.5‖²; episodes never end before the horizon. Each
step sleeps ``step_s`` seconds — or, with ``sleep_every`` = k > 1, ``k · step_s`` every k-th
step, so that a 1 000-step episode costs 1 000 · ``step_s`` of wall time but few system calls.
Sleeping releases the CPU, so 64 worker actors fit on 2 cores; the wall time of an iteration
against (simulated rollout time ÷ workers) is then the service's own overhead.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np


class SleepEnv(gym.Env):
    """See the module docstring; ``obs_dim``, ``step_s``, ``sleep_every`` as there."""

    def __init__(self, obs_dim: int = 8, step_s: float = 1e-4, sleep_every: int = 100):
        self.obs_dim, self.step_s, self.sleep_every = int(obs_dim), float(step_s), int(sleep_every)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.obs_dim,), np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float64)
        self._state = np.zeros(self.obs_dim)
        self._t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._state = 0.1 * self.np_random.standard_normal(self.obs_dim)
        self._t = 0
        return self._state.copy(), {}

    def step(self, action):
        # as little CPU as a step can take, so that the sleep is the step's cost
        a0 = min(max(float(action[0]), -1.0), 1.0)
        a1 = min(max(float(action[1]), -1.0), 1.0)
        state = self._state
        state *= 0.9
        state[0] += 0.1 * a0
        state[1] += 0.1 * a1
        self._t += 1
        if self._t % self.sleep_every == 0:
            time.sleep(self.sleep_every * self.step_s)
        return state.copy(), -((a0 - 0.5) ** 2 + (a1 - 0.5) ** 2), False, False, {}
