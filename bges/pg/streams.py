"""Fixed-length rollout chunks of a stochastic policy, with episodes that continue across
iterations (the policy-gradient side of the rollout workers; no Ray).

A policy-gradient batch of ``steps_per_iteration`` timesteps is split into ``num_streams``
**streams** of equal length. A stream is one environment whose episode goes on from one
iteration to the next, as in the reference TRPO, so chunking never cuts an episode short.
Its state travels with the data, not with the worker: a chunk returns the stream's state
(the MuJoCo physics state, the step count of the episode, the last observation) and the next
iteration's ask hands it to whichever worker runs that stream. A chunk is therefore a pure
function of (policy, stream state, seeds): a re-dispatched chunk, or one run on another
worker, gives the same data, and a run is deterministic for a seed whatever the worker count.

Envs are stepped through ``env.unwrapped`` with the time limit (``horizon``) kept here.
The physics state is MuJoCo's (``mj_getState``) of a gymnasium MuJoCo env or of a DeepMind
Control task through shimmy (whose ``Dict`` observations are flattened as
``gymnasium.wrappers.FlattenObservation`` does, and whose own time limit
:func:`bges.es.rollout.make_env` lifts). For other envs the physics state cannot be saved:
their streams start a new episode at every iteration.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import mujoco
import numpy as np

from bges.common.running_stat import RunningStat
from bges.pg.gaussian import mean_action, sample

__all__ = [
    "PGAsk",
    "PGResults",
    "PairAsk",
    "PairResults",
    "StreamState",
    "collect",
    "collect_ask",
    "episode_seed",
    "run_mean_episode",
]

_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


@dataclass(frozen=True)
class PGAsk:
    """What the rollout workers need for one policy-gradient iteration."""

    iteration: int
    policy: dict  # {name: (…) float64} Gaussian policy (bges.pg.gaussian)
    obs_mean: np.ndarray  # (obs_dim,) frozen for this iteration
    obs_std: np.ndarray  # (obs_dim,)
    steps: int  # timesteps per stream
    streams: list  # per stream: a StreamState dict, or None (a new episode)
    noise_seeds: np.ndarray  # (num_streams,) seeds of each chunk's action noise
    eval_seeds: np.ndarray  # (eval_episodes,) env seeds of the mean-action episodes
    run_seed: int
    obs_clip: float | None = None  # clip normalised observations to ±obs_clip (PPO)
    return_discount: float | None = None  # track the discounted return (reward scaling)
    activation: str = "tanh"  # hidden units of the policy's mean network

    @property
    def num_streams(self) -> int:
        return len(self.streams)


@dataclass
class PGResults:
    """What the workers return for a :class:`PGAsk`: one dict per stream (in stream order,
    :func:`bges.pg.streams.collect`) and the eval episodes."""

    chunks: list
    eval_returns: np.ndarray  # (eval_episodes,)
    eval_lengths: np.ndarray  # (eval_episodes,)


@dataclass(frozen=True)
class PairAsk:
    """One iteration of two policies (Alg. 8): a :class:`PGAsk` per member, rolled out by
    the same workers (a task names the member and the stream)."""

    iteration: int
    members: tuple  # (PGAsk of π^a, PGAsk of π^b)


@dataclass
class PairResults:
    """The :class:`PGResults` of each member of a :class:`PairAsk`, in member order."""

    members: list


@dataclass
class StreamState:
    """Where a stream's episode stands between iterations (arrays and ints only)."""

    physics: np.ndarray  # MuJoCo mjSTATE_INTEGRATION state, (n,); empty if not MuJoCo
    obs: np.ndarray  # (obs_dim,) the raw observation the next step acts on
    elapsed: int  # steps of the current episode so far
    episode: int  # episodes this stream has started (seeds the next reset)
    ep_return: float  # return of the current episode so far
    disc_return: float = 0.0  # discounted return so far (for reward scaling; reset at ends)

    def to_dict(self) -> dict:
        return {
            "physics": self.physics.copy(),
            "obs": self.obs.copy(),
            "elapsed": self.elapsed,
            "episode": self.episode,
            "ep_return": self.ep_return,
            "disc_return": self.disc_return,
        }

    @classmethod
    def from_dict(cls, d: dict) -> StreamState:
        return cls(
            np.asarray(d["physics"], dtype=np.float64),
            np.asarray(d["obs"], dtype=np.float64),
            int(d["elapsed"]),
            int(d["episode"]),
            float(d["ep_return"]),
            float(d.get("disc_return", 0.0)),
        )


def episode_seed(run_seed: int, stream: int, episode: int) -> int:
    """Env reset seed of a stream's ``episode``-th episode."""
    return int(np.random.SeedSequence([run_seed, stream, episode, 0x5EED]).generate_state(1)[0])


def _mujoco(env: gym.Env):
    """(MjModel, MjData, dm_control physics or None) of a MuJoCo env, else None.

    A gymnasium MuJoCo env has ``model`` and ``data``; a dm_control task through shimmy has a
    ``physics`` (shimmy forwards attributes to the dm_control environment) whose ``ptr``s are
    the same MuJoCo structs.
    """
    u = env.unwrapped
    if getattr(u, "data", None) is not None:
        return u.model, u.data, None
    physics = getattr(u, "physics", None)
    if physics is not None and hasattr(physics, "model"):
        return physics.model.ptr, physics.data.ptr, physics
    return None


def _flattener(env: gym.Env):
    """obs ↦ one float64 vector for observations of ``env.unwrapped`` (a ``Dict`` flattened);
    looked up once per chunk, not per step."""
    space = env.unwrapped.observation_space
    if isinstance(space, gym.spaces.Dict):
        return lambda obs: np.asarray(gym.spaces.flatten(space, obs), dtype=np.float64)
    return lambda obs: np.asarray(obs, dtype=np.float64)


def _physics(env: gym.Env) -> np.ndarray:
    handles = _mujoco(env)
    if handles is None:
        return np.zeros(0)
    model, data, _ = handles
    state = np.empty(mujoco.mj_stateSize(model, _STATE_SPEC))
    mujoco.mj_getState(model, data, state, _STATE_SPEC)
    return state


def _restore(env: gym.Env, state: StreamState, run_seed: int, stream: int) -> bool:
    """Put the env where ``state`` left it; False when it cannot (not MuJoCo, or no state).

    A dm_control environment is first reset (seeded by the episode's seed, so that it is in
    an episode and its task's random state is a function of ``state``), then given the
    physics state and its derived quantities (``physics.forward()``, which dm_control's
    step assumes).
    """
    handles = _mujoco(env)
    if state.physics.size == 0 or handles is None:
        return False
    model, data, physics = handles
    if physics is not None:
        env.unwrapped.reset(seed=episode_seed(run_seed, stream, state.episode - 1))
    mujoco.mj_setState(model, data, state.physics, _STATE_SPEC)
    if physics is not None:
        physics.forward()
    return True


def _reset(env: gym.Env, run_seed: int, stream: int, episode: int) -> StreamState:
    obs, _ = env.unwrapped.reset(seed=episode_seed(run_seed, stream, episode))
    return StreamState(np.zeros(0), _flattener(env)(obs), 0, episode + 1, 0.0)


def _normalise(obs, mean, inv_std, clip):
    z = (obs - mean) * inv_std
    return z if clip is None else np.clip(z, -clip, clip)


def collect(
    env: gym.Env,
    params: dict[str, np.ndarray],
    obs_mean: np.ndarray,
    obs_std: np.ndarray,
    steps: int,
    horizon: int,
    run_seed: int,
    stream: int,
    state: StreamState | None,
    rng: np.random.Generator,
    obs_clip: float | None = None,
    return_discount: float | None = None,
    activation: str = "tanh",
) -> dict:
    """``steps`` timesteps of the stochastic policy on one stream.

    Args:
        env: the stream's env (any instance of the run's env).
        params: Gaussian policy (:mod:`bges.pg.gaussian`); observations are normalised with
            ``obs_mean``, ``obs_std`` (d,) (and clipped to ±``obs_clip``) before it sees them.
        steps: timesteps to collect.
        horizon: episode length limit (truncation).
        run_seed, stream: seed the env resets (:func:`episode_seed`).
        state: where the stream stopped last iteration; None starts a new episode.
        rng: the action noise of this chunk.
        return_discount: if given, also return ``disc_returns`` (T,), the running
            discounted return G_t = γ·G_{t−1}·(1 − terminated) + r_t that reward scaling
            divides by (as gymnasium's NormalizeReward keeps it).

    Returns:
        ``obs`` (T, d), ``next_obs`` (T, d) raw observations; ``actions`` (T, a) sampled,
        unclipped; ``logp`` (T,); ``rewards`` (T,); ``terminated``, ``truncated`` (T,) bool
        (truncated = the time limit, not the end of the chunk); ``episode_returns``,
        ``episode_lengths`` of the episodes that ended in the chunk; ``obs_stat`` the packed
        :class:`RunningStat` of ``obs``; ``state`` the stream's :class:`StreamState` dict.
    """
    if state is None or not _restore(env, state, run_seed, stream):
        state = _reset(env, run_seed, stream, 0 if state is None else state.episode)
    d, a = state.obs.shape[0], params["log_std"].shape[0]
    flat = _flattener(env)
    space = env.action_space
    low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
    out = {
        "obs": np.empty((steps, d)),
        "next_obs": np.empty((steps, d)),
        "actions": np.empty((steps, a)),
        "logp": np.empty(steps),
        "rewards": np.empty(steps),
        "terminated": np.zeros(steps, dtype=bool),
        "truncated": np.zeros(steps, dtype=bool),
    }
    if return_discount is not None:
        out["disc_returns"] = np.empty(steps)
    returns, lengths = [], []
    obs, elapsed, ep_return, disc = state.obs, state.elapsed, state.ep_return, state.disc_return
    inv_std = 1.0 / obs_std
    for t in range(steps):
        z = _normalise(obs, obs_mean, inv_std, obs_clip)
        action, logp = sample(params, z, rng, activation)
        next_obs, reward, terminated, _, _ = env.unwrapped.step(np.clip(action, low, high))
        next_obs = flat(next_obs)
        elapsed += 1
        ep_return += float(reward)
        truncated = elapsed >= horizon and not terminated
        out["obs"][t], out["next_obs"][t], out["actions"][t] = obs, next_obs, action
        out["logp"][t], out["rewards"][t] = logp, reward
        out["terminated"][t], out["truncated"][t] = terminated, truncated
        if return_discount is not None:
            disc = return_discount * disc + float(reward)
            out["disc_returns"][t] = disc
            if terminated:
                disc = 0.0
        if terminated or truncated:
            returns.append(ep_return)
            lengths.append(elapsed)
            state = _reset(env, run_seed, stream, state.episode)
            obs, elapsed, ep_return = state.obs, 0, 0.0
        else:
            obs = next_obs
    out["episode_returns"] = np.array(returns)
    out["episode_lengths"] = np.array(lengths, dtype=np.int64)
    out["obs_stat"] = RunningStat.from_batch(out["obs"]).to_array()
    out["state"] = StreamState(
        _physics(env), obs, elapsed, state.episode, ep_return, disc
    ).to_dict()
    return out


def run_mean_episode(
    env: gym.Env,
    params: dict[str, np.ndarray],
    obs_mean: np.ndarray,
    obs_std: np.ndarray,
    horizon: int,
    seed: int,
    obs_clip: float | None = None,
    activation: str = "tanh",
) -> tuple[float, int]:
    """Return and length of one episode of the mean action μ(s) (the eval return)."""
    space = env.action_space
    low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
    obs, _ = env.unwrapped.reset(seed=int(seed))
    total, inv_std = 0.0, 1.0 / obs_std
    flat = _flattener(env)
    for t in range(horizon):
        z = _normalise(flat(obs), obs_mean, inv_std, obs_clip)
        obs, reward, terminated, _, _ = env.unwrapped.step(
            np.clip(mean_action(params, z, activation), low, high)
        )
        total += float(reward)
        if terminated:
            return total, t + 1
    return total, horizon


def chunk_noise(ask: PGAsk, stream: int) -> np.random.Generator:
    """The action-noise generator of a stream's chunk in an iteration."""
    return np.random.default_rng([int(ask.noise_seeds[stream]), stream])


def collect_stream(env: gym.Env, ask: PGAsk, stream: int, horizon: int) -> dict:
    """One stream's chunk of ``ask`` (what a rollout worker runs)."""
    state = ask.streams[stream]
    return collect(
        env,
        ask.policy,
        ask.obs_mean,
        ask.obs_std,
        ask.steps,
        horizon,
        ask.run_seed,
        stream,
        None if state is None else StreamState.from_dict(state),
        chunk_noise(ask, stream),
        ask.obs_clip,
        ask.return_discount,
        ask.activation,
    )


def run_eval(env: gym.Env, ask: PGAsk, horizon: int) -> dict:
    """The mean-action eval episodes of ``ask``: ``eval_returns``, ``eval_lengths``."""
    runs = [
        run_mean_episode(
            env, ask.policy, ask.obs_mean, ask.obs_std, horizon, s, ask.obs_clip, ask.activation
        )
        for s in ask.eval_seeds
    ]
    return {
        "eval_returns": np.array([r for r, _ in runs]),
        "eval_lengths": np.array([n for _, n in runs], dtype=np.int64),
    }


def collect_ask(env: gym.Env, ask: PGAsk | PairAsk, horizon: int) -> PGResults | PairResults:
    """A whole iteration's rollouts in this process (the no-Ray path of the learners)."""
    if isinstance(ask, PairAsk):
        return PairResults([collect_ask(env, m, horizon) for m in ask.members])
    chunks = [collect_stream(env, ask, j, horizon) for j in range(ask.num_streams)]
    return PGResults(chunks=chunks, **run_eval(env, ask, horizon))
