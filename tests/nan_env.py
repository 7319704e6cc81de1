"""A test-only env whose return is NaN for some seeds (``nan_env:NaNPoint-v0``)."""

import gymnasium as gym
import numpy as np


class NaNPoint(gym.Env):
    """1-d point; reward −|x − 1| per step, NaN at step 3 when the reset seed is odd."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float64)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.bad = seed is not None and seed % 2 == 1
        self.x, self.t = 0.0, 0
        return np.array([self.x, 0.0]), {}

    def step(self, action):
        self.x += 0.1 * float(action[0])
        self.t += 1
        reward = float("nan") if (self.bad and self.t == 3) else -abs(self.x - 1.0)
        return np.array([self.x, self.t / 10]), reward, False, False, {}


gym.register("nan_env/NaNPoint-v0", entry_point="nan_env:NaNPoint", max_episode_steps=20)
