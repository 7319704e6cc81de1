"""A deterministic policy from a checkpoint's state: what ``bges-eval``, ``bges.load_policy``
and the training videos roll out.

A checkpoint keeps θ (ES) or a learner's Gaussian ``policy`` (one, or two ``policies`` for
Alg. 8's pair), and the observation statistics it was trained with; :class:`TrainedPolicy`
turns that into ``policy(obs) -> action``, normalising and clipping exactly as training did
(for a Gaussian: its mean action). No Ray, no file access: :mod:`bges.app.trained` reads the
run directories.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bges.common.running_stat import RunningStat
from bges.config import Config
from bges.envs.make import env_spaces
from bges.es.rollout import build_policy
from bges.pg.gaussian import mean_action

__all__ = [
    "MEMBERS", "MeanGaussianPolicy", "TrainedPolicy", "deterministic_policy", "member_state",
    "policy_from_state", "policy_of",
]  # fmt: skip


class MeanGaussianPolicy:
    """The mean action of a policy-gradient learner's Gaussian policy, clipped to the action
    bounds, behind the interface of :mod:`bges.es.policies` (``set_params``, ``act``) so that
    :func:`bges.es.rollout.rollout` can run it; θ is unused (the parameters are fixed)."""

    def __init__(self, params: dict, low: np.ndarray, high: np.ndarray, activation: str = "tanh"):
        self.params = {k: np.asarray(v, dtype=np.float64) for k, v in params.items()}
        self.activation = activation
        self.low, self.high = np.asarray(low, np.float64), np.asarray(high, np.float64)
        self.act_dim = self.params["log_std"].shape[0]
        self.obs_dim = self.params["w0"].shape[0]

    def set_params(self, theta: np.ndarray) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.clip(mean_action(self.params, obs, self.activation), self.low, self.high)


MEMBERS = ("a", "b")  # the two policies of an ``algo = "repulsion"`` run (Alg. 8)


def member_state(state: dict, member: str | None) -> dict:
    """The state of one policy of a checkpoint: for a two-policy run (``policies``, Alg. 8)
    member ``"a"`` or ``"b"`` as a one-policy state; any other state unchanged (``member``
    must then be None). Raises ValueError naming what is wrong."""
    if "policies" not in state:
        if member is not None:
            raise ValueError(f"member {member!r}: this run has one policy")
        return state
    if member not in MEMBERS:
        raise ValueError(f"this run has two policies: choose member 'a' or 'b', got {member!r}")
    rest = {k: v for k, v in state.items() if k != "policies"}
    return {**rest, "policy": state["policies"][MEMBERS.index(member)]}


def policy_from_state(state: dict, cfg: Config) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(θ, obs mean, obs std) from a state dict, as the master would use them (θ is empty
    for a policy-gradient learner's state, whose parameters :func:`deterministic_policy`
    holds)."""
    stat = RunningStat.from_array(np.asarray(state["obs_stat"]))
    theta = np.asarray(state["theta"], dtype=np.float64) if "theta" in state else np.zeros(0)
    return theta, *stat.normalization(cfg.obs_norm)


def deterministic_policy(state: dict, cfg: Config):
    """The deterministic policy object of a checkpoint state (``set_params`` / ``act``):
    the ES policy of ``cfg``, or the mean action of a learner's Gaussian ``policy``."""
    if "policy" in state:
        _, _, low, high = env_spaces(cfg.env, cfg.env_kwargs)
        activation = getattr(cfg, "activation", "tanh")  # a repulsion key; the others: tanh
        return MeanGaussianPolicy(state["policy"], low, high, activation)
    return build_policy(cfg)


@dataclass
class TrainedPolicy:
    """A deterministic trained policy: ``policy(obs) -> action``.

    ``obs`` is a raw observation ``(obs_dim,)`` or a batch ``(n, obs_dim)``; it is
    normalised with ``obs_mean``, ``obs_std`` and the action clipped to the action space,
    exactly as in training (for the policy-gradient learners: their mean action).
    ``predict`` is the same call (Stable-Baselines3's name).
    """

    config: Config
    theta: np.ndarray  # (P,) ES parameters; empty for a policy-gradient learner
    obs_mean: np.ndarray  # (obs_dim,)
    obs_std: np.ndarray  # (obs_dim,)
    iteration: int  # the checkpoint's iteration
    checkpoint: Path
    state: dict | None = None  # the checkpoint state (a learner's ``policy`` lives there)

    def __post_init__(self) -> None:
        self._policy = deterministic_policy(self.state or {}, self.config)
        self._policy.set_params(self.theta)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        norm = (obs - self.obs_mean) / self.obs_std
        if norm.ndim == 1:
            return self._policy.act(norm)
        return np.stack([self._policy.act(o) for o in norm])

    predict = __call__


def policy_of(state: dict, cfg: Config, iteration: int = 0, checkpoint: Path = Path()):
    """The :class:`TrainedPolicy` of a one-policy checkpoint ``state`` (:func:`member_state`
    of a two-policy one) under its run config ``cfg``."""
    theta, mean, std = policy_from_state(state, cfg)
    return TrainedPolicy(cfg, theta, mean, std, iteration, Path(checkpoint), state)
