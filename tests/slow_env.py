"""A test-only toy env whose construction and steps can be slowed down (``slow_env``).

``SLOW_ENV_MARKERS``: a folder where every construction writes ``<pid>``, so a test can tell
when the rollout workers (processes other than the driver) are being built;
``SLOW_ENV_INIT_S`` / ``SLOW_ENV_STEP_S``: seconds to sleep in ``__init__`` / per step;
``SLOW_ENV_ACTOR_INIT_S``: seconds to sleep in ``__init__`` inside Ray actors only (the
master, the rollout workers), not in the driver's check of the env.
"""

import os
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np


class SlowPoint(gym.Env):
    """1-d point; reward −|x − 1| per step."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float64)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self):
        markers = os.environ.get("SLOW_ENV_MARKERS")
        if markers:
            Path(markers, str(os.getpid())).touch()
        time.sleep(float(os.environ.get("SLOW_ENV_INIT_S", "0")))
        if "ray" in sys.modules and sys.modules["ray"].is_initialized():
            time.sleep(float(os.environ.get("SLOW_ENV_ACTOR_INIT_S", "0")))
        self.step_s = float(os.environ.get("SLOW_ENV_STEP_S", "0"))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = 0.0, 0
        return np.array([self.x, 0.0]), {}

    def step(self, action):
        if self.step_s:
            time.sleep(self.step_s)
        self.x += 0.1 * float(action[0])
        self.t += 1
        return np.array([self.x, self.t / 10]), -abs(self.x - 1.0), False, False, {}


gym.register("slow_env/SlowPoint-v0", entry_point="slow_env:SlowPoint", max_episode_steps=20)
