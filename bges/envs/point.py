"""``bges/Point-v0``: a point mass, a U-shaped trap, and a goal behind it.

Design note
-----------
The paper's point task (App. B, "Efficient Exploration"): 6-dim state, 2-dim action,
reward per step ``-||(25, 0) - (x, y)||``, horizon 50. The back wall follows the public
demo (a box at (14, 0) with half-size (0.3, 2, 2)); the two side walls are longer than the
demo's: boxes at (10, ±2) with half-size (4, 0.3, 2), so the U runs from x = 6 to 14 and
opens towards the start at the origin. The goal marker at (25, 0) is visual only. With the
demo's short side walls (x 12 ... 14) a constant sideways thrust of 0.15 already got past
them *and scored better than the trap*, so there was no valley to cross, and ES (SGD, lr 0.01)
left the "trap" on 3 of 5 seeds; see the landscape below.

A literal port of the demo model is fragile under MuJoCo >= 3: its sphere sits on the
floor and turns about a free z-hinge that also carries an off-centre "arrow" geom, so any
rotation (reset noise on the angle, or spin picked up under lateral thrust) couples into
the slides and slows the body badly (full thrust then stops around x = 5.5 instead of at
the wall, and a quick ES never reaches the trap). This model is built so that only the
two slides matter:

* No floor contact. The floor is visual; the only contacts are sphere-against-wall, and
  they are frictionless (``condim=1``), so the agent slides along the walls.
* The rotation hinge ``rot`` is kept, so the observation stays ``qpos (x, y, rot) +
  qvel (3)`` = 6, but it is locked in effect: the sphere is centred on the hinge axis,
  the heading arrow is massless and visual, and a frictionless contact force points
  through the sphere centre, so nothing can torque the hinge; it is damped as well, and
  reset noise never touches it. ``rot`` and its velocity stay 0 (to ~1e-17), and even a
  hinge set spinning by hand cannot change the x/y motion (the slides are decoupled).
* Viscous slide damping makes the motors a velocity control: mass 25, motor gear 2000
  (demo), damping 125 give a top speed of 16 per second per axis and a 0.2 s time
  constant. Timestep 0.02 with RK4 and ``frame_skip`` 2 (demo), so one step is 0.04 s
  and an episode 2 s.

The landscape this gives (measured; ``tests/test_envs.py`` checks it): full thrust
``(+1, 0)`` reaches the back wall (sphere centre x ≈ 13.20, the wall face is at 13.7)
at step ≈ 26 and stays there; return ≈ -777 (-774...-779 over reset seeds), the demo's
-775...-790. It is a local maximum: without reset noise, constant actions ``(1, δ)`` with
0 < |δ| ≤ 0.28 slide along a side wall into a corner of the U with a lower return, and
``(1 - ε, 0)`` is worse too; random per-step action perturbations (σ = 0.02...0.1) never
improve it; an affine policy ``clip(b + A s)`` pushing straight, perturbed in its
parameters with σ ≤ 0.02 (features scaled to O(1)), gains at most 0.003 (from cancelling
the reset's y offset) and never escapes. A valley separates it from the way around: every
constant thrust that leaves the U (|δ| ≥ 0.29) scores *worse* than the trap (-838 at
δ = 0.29, -800 at best, δ = 0.5), so only a policy that steers — out sideways, then back
towards the goal — does better: up at full diagonal thrust for 12 steps, down for 20,
braking from step 43 gives ≈ -607 (the best such open-loop schedule found, ≈ -605).
Reset: ``x, y`` get U(±0.1) and their velocities N(0, 0.1²); the hinge starts at rest
at 0.
"""

from __future__ import annotations

import numpy as np
from gymnasium import utils
from gymnasium.envs.mujoco import MujocoEnv
from gymnasium.spaces import Box

from bges.envs import asset_path

GOAL = (25.0, 0.0)

DEFAULT_CAMERA_CONFIG = {
    "distance": 32.0,
    "elevation": -55.0,
    "azimuth": 90.0,
    "lookat": np.array([12.0, 0.0, 0.0]),
}


class PointEnv(MujocoEnv, utils.EzPickle):
    """Point mass on slides x, y (+ a locked hinge ``rot``); reach ``goal`` past the trap.

    Observation ``(6,)`` float64: ``[x, y, rot, vx, vy, vrot]``. Action ``(2,)`` float32
    in [-1, 1]: motor force on the x and y slides. Reward ``-||goal - (x, y)||`` after
    the step. Never terminates; ``gymnasium.make("bges/Point-v0")`` truncates at 50.
    """

    metadata = {
        "render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"],
    }

    def __init__(
        self,
        xml_file: str | None = None,
        frame_skip: int = 2,
        goal: tuple[float, float] = GOAL,
        reset_noise_scale: float = 0.1,
        default_camera_config: dict | None = None,
        **kwargs,
    ):
        utils.EzPickle.__init__(
            self, xml_file, frame_skip, goal, reset_noise_scale, default_camera_config, **kwargs
        )
        self._goal = np.asarray(goal, dtype=np.float64)
        self._reset_noise_scale = float(reset_noise_scale)
        observation_space = Box(low=-np.inf, high=np.inf, shape=(6,), dtype=np.float64)
        MujocoEnv.__init__(
            self,
            asset_path("point.xml") if xml_file is None else xml_file,
            frame_skip,
            observation_space=observation_space,
            default_camera_config=(
                DEFAULT_CAMERA_CONFIG if default_camera_config is None else default_camera_config
            ),
            **kwargs,
        )
        self.metadata = {
            "render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"],
            "render_fps": int(np.round(1.0 / self.dt)),
        }

    @property
    def goal(self) -> np.ndarray:
        return self._goal.copy()

    def distance_to_goal(self) -> float:
        return float(np.linalg.norm(self._goal - self.data.qpos[0:2]))

    def step(self, action):
        self.do_simulation(action, self.frame_skip)
        distance = self.distance_to_goal()
        reward = -distance
        observation = self._get_obs()
        info = {
            "x_position": float(self.data.qpos[0]),
            "y_position": float(self.data.qpos[1]),
            "distance_to_goal": distance,
        }
        if self.render_mode == "human":
            self.render()
        return observation, reward, False, False, info

    def _get_obs(self) -> np.ndarray:
        return np.concatenate([self.data.qpos.flat, self.data.qvel.flat]).astype(np.float64)

    def reset_model(self) -> np.ndarray:
        s = self._reset_noise_scale
        qpos = self.init_qpos.copy()
        qvel = self.init_qvel.copy()
        qpos[0:2] += self.np_random.uniform(low=-s, high=s, size=2)
        qvel[0:2] += s * self.np_random.standard_normal(2)
        self.set_state(qpos, qvel)
        return self._get_obs()

    def _get_reset_info(self) -> dict[str, float]:
        return {
            "x_position": float(self.data.qpos[0]),
            "y_position": float(self.data.qpos[1]),
            "distance_to_goal": self.distance_to_goal(),
        }
