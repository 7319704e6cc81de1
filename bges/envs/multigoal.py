"""``bges/Multigoal-v0``: a point on the plane and two goals (App. B.4, Figs. 11–12).

The appendix's repulsion / attraction task for Algorithm 8: state s ∈ ℝ², action a ∈ ℝ² a
velocity, next state s + a, reward ``−30‖a‖² − min(d(s, g₁), d(s, g₂))²`` for the action a
taken at state s, initial state from N(0, 0.1·I) (variance 0.1). Two optimal behaviours: go
left or go right.

What the appendix leaves open, chosen here:

* Goals at (±5, 0), as in the multi-goal environment of soft Q-learning (Haarnoja et al.
  2017), which also clips actions to [−1, 1] per coordinate; the reward charges the clipped
  action (the velocity actually applied).
* Horizon 30 steps (that environment's episode length). The trade-off it gives: standing
  still at the origin costs 25 per step (750 over an episode); walking to a goal at speed v
  costs about 150·v + 125/(3v), least (≈ 158) near v ≈ 0.53, so both goals are worth
  reaching and neither is preferred.
* No termination and no goal bonus: the episode always runs to the horizon, so every
  trajectory has the same length and its embedding (the mean x-displacement, Alg. 8) is
  comparable across policies.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.spaces import Box

__all__ = ["GOALS", "MultigoalEnv", "goal_index", "multigoal_reward"]

GOALS = np.array([[5.0, 0.0], [-5.0, 0.0]])  # g₁ right, g₂ left
ACTION_COST = 30.0
INIT_VARIANCE = 0.1


def multigoal_reward(state: np.ndarray, action: np.ndarray) -> float:
    """−30‖a‖² − min_g ‖s − g‖² for the (clipped) action a at state s, both (2,)."""
    s, a = np.asarray(state, np.float64), np.asarray(action, np.float64)
    dist2 = np.min(np.sum((GOALS - s) ** 2, axis=1))
    return float(-ACTION_COST * (a @ a) - dist2)


def goal_index(states: np.ndarray) -> np.ndarray:
    """Index of the nearest goal (0 = right (5, 0), 1 = left (−5, 0)) of states (..., 2)."""
    s = np.asarray(states, np.float64)
    d = np.sum((s[..., None, :] - GOALS) ** 2, axis=-1)
    return np.argmin(d, axis=-1)


class MultigoalEnv(gym.Env):
    """Point on the plane, two goals at (±5, 0).

    Observation ``(2,)`` float64: the position s. Action ``(2,)`` float64 in [−1, 1]: the
    velocity (clipped to the box). Reward :func:`multigoal_reward` of the state before the
    step and the clipped action. Never terminates; ``gymnasium.make("bges/Multigoal-v0")``
    truncates at 30 steps.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    #: the part of the plane a frame shows: x and y from −VIEW to VIEW (y scaled to the frame)
    VIEW = 8.0

    def __init__(self, render_mode: str | None = None, size: tuple[int, int] = (240, 320)):
        self.observation_space = Box(-np.inf, np.inf, shape=(2,), dtype=np.float64)
        self.action_space = Box(-1.0, 1.0, shape=(2,), dtype=np.float64)
        self.state = np.zeros(2)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode, self.size = render_mode, tuple(size)
        self._path: list[np.ndarray] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.state = self.np_random.normal(0.0, np.sqrt(INIT_VARIANCE), size=2)
        self._path = [self.state.copy()]
        return self.state.copy(), {}

    def step(self, action):
        a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        reward = multigoal_reward(self.state, a)
        self.state = self.state + a
        self._path.append(self.state.copy())
        return self.state.copy(), reward, False, False, {}

    def render(self) -> np.ndarray | None:
        """The plane as an RGB frame ``(height, width, 3)`` uint8: the two goals (green),
        the path so far (grey) and the point (red), x from −8 to 8 left to right."""
        if self.render_mode != "rgb_array":
            return None
        height, width = self.size
        scale = width / (2 * self.VIEW)  # pixels per unit, the same on both axes
        rows, cols = np.mgrid[0:height, 0:width]
        x = (cols + 0.5) / scale - self.VIEW
        y = (height / 2 - rows - 0.5) / scale
        image = np.full((height, width, 3), 245, np.uint8)
        image[(np.abs(x) < 0.5 / scale) | (np.abs(y) < 0.5 / scale)] = (200, 200, 200)  # axes

        def disc(centre, radius, colour):
            image[(x - centre[0]) ** 2 + (y - centre[1]) ** 2 <= radius**2] = colour

        for goal in GOALS:
            disc(goal, 0.6, (40, 170, 60))
        for point in self._path[:-1]:
            disc(point, 0.12, (150, 150, 150))
        disc(self.state, 0.3, (210, 40, 40))
        return image
