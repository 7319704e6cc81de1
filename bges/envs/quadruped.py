"""``bges/Quadruped-v0``: the MuJoCo ant behind a U-shaped wall trap.

Design note
-----------
The paper's quadruped task (App. B): Ant-like, 113-dim state, 8-dim action, horizon 400,
reward per step ``-||(15, 0) - torso_xy||``. Facts from the public follow-up code: 8 hinge
motors with gear 50, timestep 0.01, ``frame_skip`` 5 (one step is 0.05 s), wall boxes at
(4.5, ±1.7) with half-size (0.5, 0.3, 3) and at (5, 0) with half-size (0.3, 2, 3), so
the U opens towards the start at the origin. The goal marker at (15, 0) is visual only.

The model (``assets/quadruped.xml``, written for this package) has the usual ant
geometry: a sphere torso (radius 0.25, starting 0.75 above the floor) on a free joint
and four legs, each a hip segment fixed to the torso, a thigh on a vertical hip hinge
(±30°) and a shin on a knee hinge (30°-70°); capsules of radius 0.08, density 5, joint
armature 1 and damping 1, RK4. That is 14 bodies counting the world body.

Observation ``(113,)`` float64: ``qpos`` (15: torso xyz, torso quaternion, 8 joint
angles), ``qvel`` (14), then ``data.cfrc_ext`` of all 14 bodies (world body included,
always 0) clipped to [-1, 1] and flattened (84). Action ``(8,)`` float32 in the motors'
ctrlrange [-1, 1].

Termination: none. There is no "healthy" check; the reward only measures where the torso
is, so an ant that flips over gains nothing from it, and a fixed 400-step horizon keeps
every rollout the same length, which the reward-to-go embedding of BGES needs.
``gymnasium.make("bges/Quadruped-v0")`` truncates at 400. Reset as in Ant: ``qpos`` +
U(±0.1), ``qvel`` + 0.1 · N(0, 1).
"""

from __future__ import annotations

import mujoco
import numpy as np
from gymnasium import utils
from gymnasium.envs.mujoco import MujocoEnv
from gymnasium.spaces import Box

from bges.envs import asset_path

GOAL = (15.0, 0.0)
NUM_BODIES = 14
OBS_DIM = 15 + 14 + NUM_BODIES * 6  # 113

# the whole course from above and behind: the start, the U-shaped wall and the goal
DEFAULT_CAMERA_CONFIG = {
    "distance": 22.0,
    "elevation": -60.0,
    "azimuth": 90.0,
    "lookat": np.array([7.5, 0.0, 0.0]),
}


class QuadrupedEnv(MujocoEnv, utils.EzPickle):
    """Ant with walls; reach ``goal`` past the trap. Never terminates (see module doc)."""

    metadata = {
        "render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"],
    }

    def __init__(
        self,
        xml_file: str | None = None,
        frame_skip: int = 5,
        goal: tuple[float, float] = GOAL,
        contact_force_range: tuple[float, float] = (-1.0, 1.0),
        reset_noise_scale: float = 0.1,
        default_camera_config: dict | None = None,
        **kwargs,
    ):
        utils.EzPickle.__init__(
            self,
            xml_file,
            frame_skip,
            goal,
            contact_force_range,
            reset_noise_scale,
            default_camera_config,
            **kwargs,
        )
        self._goal = np.asarray(goal, dtype=np.float64)
        self._contact_force_range = (float(contact_force_range[0]), float(contact_force_range[1]))
        self._reset_noise_scale = float(reset_noise_scale)
        MujocoEnv.__init__(
            self,
            asset_path("quadruped.xml") if xml_file is None else xml_file,
            frame_skip,
            observation_space=None,
            default_camera_config=(
                DEFAULT_CAMERA_CONFIG if default_camera_config is None else default_camera_config
            ),
            **kwargs,
        )
        self.metadata = {
            "render_modes": ["human", "rgb_array", "depth_array", "rgbd_tuple"],
            "render_fps": int(np.round(1.0 / self.dt)),
        }
        obs_dim = self.model.nq + self.model.nv + self.model.nbody * 6
        self.observation_space = Box(low=-np.inf, high=np.inf, shape=(obs_dim,), dtype=np.float64)

    @property
    def goal(self) -> np.ndarray:
        return self._goal.copy()

    def torso_xy(self) -> np.ndarray:
        """Torso position in the plane: the free joint's translation (always current,
        whereas ``data.xpos`` lags one substep behind after ``mj_step``)."""
        return self.data.qpos[0:2].copy()

    def distance_to_goal(self) -> float:
        return float(np.linalg.norm(self._goal - self.data.qpos[0:2]))

    def contact_forces(self) -> np.ndarray:
        low, high = self._contact_force_range
        return np.clip(self.data.cfrc_ext, low, high)

    def step(self, action):
        self.do_simulation(action, self.frame_skip)
        distance = self.distance_to_goal()
        reward = -distance
        observation = self._get_obs()
        x, y = self.torso_xy()
        info = {"x_position": float(x), "y_position": float(y), "distance_to_goal": distance}
        if self.render_mode == "human":
            self.render()
        return observation, reward, False, False, info

    def _get_obs(self) -> np.ndarray:
        return np.concatenate(
            [self.data.qpos.flat, self.data.qvel.flat, self.contact_forces().flat]
        ).astype(np.float64)

    def reset_model(self) -> np.ndarray:
        s = self._reset_noise_scale
        qpos = self.init_qpos + self.np_random.uniform(low=-s, high=s, size=self.model.nq)
        qvel = self.init_qvel + s * self.np_random.standard_normal(self.model.nv)
        self.set_state(qpos, qvel)
        # contact forces (cfrc_ext) are only filled in by this call, as after every step
        mujoco.mj_rnePostConstraint(self.model, self.data)
        return self._get_obs()

    def _get_reset_info(self) -> dict[str, float]:
        x, y = self.torso_xy()
        return {
            "x_position": float(x),
            "y_position": float(y),
            "distance_to_goal": self.distance_to_goal(),
        }
