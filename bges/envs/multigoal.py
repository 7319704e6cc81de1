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

    metadata = {"render_modes": []}

    def __init__(self):
        self.observation_space = Box(-np.inf, np.inf, shape=(2,), dtype=np.float64)
        self.action_space = Box(-1.0, 1.0, shape=(2,), dtype=np.float64)
        self.state = np.zeros(2)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.state = self.np_random.normal(0.0, np.sqrt(INIT_VARIANCE), size=2)
        return self.state.copy(), {}

    def step(self, action):
        a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        reward = multigoal_reward(self.state, a)
        self.state = self.state + a
        return self.state.copy(), reward, False, False, {}
