"""Behavioural embedding maps (BEMs, Sec. 3.1 of the paper): trajectory → fixed-length vector.

A trajectory of ``T ≤ H`` steps (``H`` = horizon) is given as raw arrays:

- ``observations``: ``(T + 1, obs_dim)`` — s_0 … s_T, the last one after the final action;
- ``actions``: ``(T, act_dim)``;
- ``rewards``: ``(T,)``;
- ``positions``: ``(T + 1, 2)`` — the body's (x, y) in the plane, read from the simulator
  (``data.qpos[:2]`` for MuJoCo envs); used by ``positions`` and ``x_displacement``.

Every map returns a float32 vector whose length depends only on the env's spaces and H.

Fields a map does not read (see ``uses``) are left as zeros by the rollout, which then
need not record them every step.

Padding rule for episodes that end early (termination before H): the agent is treated as
frozen in an absorbing state. States and positions repeat the last one, actions and
rewards after the end are zero, so the reward-to-go of a padded step is 0.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Trajectory:
    observations: np.ndarray  # (T + 1, obs_dim)
    actions: np.ndarray  # (T, act_dim)
    rewards: np.ndarray  # (T,)
    positions: np.ndarray  # (T + 1, 2)

    @property
    def length(self) -> int:
        return int(self.rewards.shape[0])


EmbeddingFn = Callable[[Trajectory, int], np.ndarray]


def _pad_repeat(x: np.ndarray, rows: int) -> np.ndarray:
    """First ``rows`` rows of ``x``, padded by repeating its last row."""
    if x.shape[0] >= rows:
        return x[:rows]
    return np.concatenate([x, np.repeat(x[-1:], rows - x.shape[0], axis=0)])


def _pad_zero(x: np.ndarray, rows: int) -> np.ndarray:
    if x.shape[0] >= rows:
        return x[:rows]
    pad = np.zeros((rows - x.shape[0], *x.shape[1:]), dtype=x.dtype)
    return np.concatenate([x, pad])


def final_state(traj: Trajectory, horizon: int) -> np.ndarray:
    """The last observation s_T, shape ``(obs_dim,)`` (the state an early end froze in)."""
    return np.asarray(traj.observations[-1], dtype=np.float32)


def reward_to_go(traj: Trajectory, horizon: int) -> np.ndarray:
    """Σ_{t' ≥ t} r_t' for t = 0 … H−1, shape ``(H,)``; zero after an early end."""
    r = _pad_zero(np.asarray(traj.rewards, dtype=np.float64), horizon)
    return np.cumsum(r[::-1])[::-1].astype(np.float32)


def states(traj: Trajectory, horizon: int) -> np.ndarray:
    """s_1 … s_H concatenated, shape ``(H · obs_dim,)``; the last state repeats after an end."""
    return _pad_repeat(np.asarray(traj.observations[1:]), horizon).astype(np.float32).ravel()


def actions(traj: Trajectory, horizon: int) -> np.ndarray:
    """a_0 … a_{H−1} concatenated, shape ``(H · act_dim,)``; zero actions after an end."""
    return _pad_zero(np.asarray(traj.actions), horizon).astype(np.float32).ravel()


def positions(traj: Trajectory, horizon: int) -> np.ndarray:
    """The body's path (x_1, y_1, …, x_H, y_H), shape ``(2H,)``; the last one repeats after an end.

    The plane-position part of ``states``: in a maze what a policy does is where it goes,
    and for the ant this is 2 numbers per step instead of 113.
    """
    return _pad_repeat(np.asarray(traj.positions[1:]), horizon).astype(np.float32).ravel()


def x_displacement(traj: Trajectory, horizon: int) -> np.ndarray:
    """Mean over t = 1 … H of x_t − x_0 (Sec. B.4), shape ``(1,)``."""
    x = _pad_repeat(np.asarray(traj.positions[:, 0], dtype=np.float64), horizon + 1)
    return np.array([np.mean(x[1:] - x[0])], dtype=np.float32)


# What each built-in map reads, so rollouts record only that (a user callable without a
# ``uses`` attribute gets every field).
final_state.uses = frozenset({"observations"})
reward_to_go.uses = frozenset({"rewards"})
states.uses = frozenset({"observations"})
actions.uses = frozenset({"actions"})
positions.uses = frozenset({"positions"})
x_displacement.uses = frozenset({"positions"})
ALL_FIELDS = frozenset({"observations", "actions", "rewards", "positions"})


def fields_used(fn: EmbeddingFn) -> frozenset[str]:
    """Trajectory fields a BEM reads (all of them unless it declares ``uses``)."""
    return getattr(fn, "uses", ALL_FIELDS)


EMBEDDINGS: dict[str, EmbeddingFn] = {
    "final_state": final_state,
    "reward_to_go": reward_to_go,
    "states": states,
    "actions": actions,
    "positions": positions,
    "x_displacement": x_displacement,
}


def get_embedding(spec: str | EmbeddingFn) -> EmbeddingFn:
    """A BEM by name, by ``"module:function"`` path, or a callable ``(traj, horizon) → vector``."""
    if callable(spec):
        return spec
    if spec in EMBEDDINGS:
        return EMBEDDINGS[spec]
    if isinstance(spec, str) and ":" in spec:
        module, _, name = spec.partition(":")
        try:
            fn = getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError) as err:
            raise ValueError(f"cannot load embedding {spec!r}: {err}") from None
        if not callable(fn):
            raise ValueError(f"embedding {spec!r} is not callable")
        return fn
    names = ", ".join(sorted(EMBEDDINGS))
    raise ValueError(f"unknown embedding {spec!r}; expected one of {names} or 'module:function'")


@dataclass(frozen=True)
class Standardizer:
    """z ↦ (z − center) / scale per coordinate, fitted on a fixed reference set.

    ``center`` and ``scale`` have shape ``(k,)``: the reference set's mean and standard
    deviation (:meth:`fit`), or the observation statistics repeated over the observations of
    Φ (:meth:`per_observation`). In :meth:`fit`, a coordinate the reference does not vary in
    (std < 10·machine ε times the largest one) keeps scale 1, as scikit-learn's
    ``StandardScaler`` does, so a constant coordinate is only shifted, never blown up.
    """

    center: np.ndarray
    scale: np.ndarray

    @classmethod
    def fit(cls, reference: np.ndarray) -> Standardizer:
        """From ``reference`` of shape ``(m, k)``, m ≥ 1 embeddings."""
        ref = np.asarray(reference, dtype=np.float64)
        if ref.ndim != 2 or ref.shape[0] < 1:
            raise ValueError(f"reference must be an (m, k) array, got shape {ref.shape}")
        std = ref.std(axis=0)
        tiny = 10 * np.finfo(np.float64).eps * max(float(std.max(initial=0.0)), 1.0)
        return cls(center=ref.mean(axis=0), scale=np.where(std < tiny, 1.0, std))

    @classmethod
    def per_observation(cls, mean: np.ndarray, std: np.ndarray, embed_dim: int) -> Standardizer:
        """For embeddings made of whole observations (``states``, ``final_state``).

        ``mean``, ``std``: ``(obs_dim,)``, repeated over the ``embed_dim / obs_dim``
        observations s_t of Φ, so every state variable is standardised at every t.
        """
        reps, rest = divmod(int(embed_dim), np.shape(mean)[0])
        if rest or reps < 1:
            raise ValueError(
                f"embedding size {embed_dim} is not a multiple of obs_dim {np.shape(mean)[0]}"
            )
        return cls(center=np.tile(mean, reps), scale=np.tile(std, reps))

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """``z`` of shape ``(..., k)`` → float64 array of the same shape."""
        return (np.asarray(z, dtype=np.float64) - self.center) / self.scale


def embed(fn: EmbeddingFn, traj: Trajectory, horizon: int) -> np.ndarray:
    """Apply a BEM and check its output: a finite-or-NaN 1-d float32 vector."""
    out = np.asarray(fn(traj, horizon), dtype=np.float32)
    if out.ndim != 1:
        raise ValueError(f"embedding must return a 1-d vector, got shape {out.shape}")
    return out
