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

The workers' tasks (:mod:`bges.common.tasks`): a :class:`StreamsTask` collects the
:class:`Chunk`s of a group of one policy's streams, an :class:`EvalTask` runs the mean-action
eval episodes; a :class:`PGAsk` (or the :class:`PairAsk` of two policies) splits itself into
them and assembles their outputs into :class:`PGResults`.

Envs are stepped through ``env.unwrapped`` with the time limit (``horizon``) kept here
(gymnasium's v5 locomotion envs through the same step written against MuJoCo,
:func:`bges.envs.mujoco_steps.direct_step`).
The physics state is MuJoCo's (``mj_getState``) of a gymnasium MuJoCo env or of a DeepMind
Control task through shimmy (whose ``Dict`` observations are flattened as
``gymnasium.wrappers.FlattenObservation`` does, and whose own time limit
:func:`bges.es.rollout.make_env` lifts). For other envs the physics state cannot be saved:
their streams start a new episode at every iteration.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import gymnasium as gym
import mujoco
import numpy as np

from bges.common.running_stat import RunningStat
from bges.common.tasks import EVAL, TaskResult, WorkerKit, run_in_process
from bges.envs.mujoco_steps import direct_step
from bges.pg.gaussian import mean_action, sample_action

__all__ = [
    "Chunk",
    "EvalEpisodes",
    "EvalTask",
    "PGAsk",
    "PGResults",
    "PairAsk",
    "PairResults",
    "StreamChunks",
    "StreamState",
    "StreamsTask",
    "assemble_streams",
    "collect",
    "collect_ask",
    "episode_seed",
    "load_streams",
    "run_mean_episode",
    "stream_tasks",
    "streams_state",
]

_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
TASKS_PER_WORKER = 2  # stream tasks per worker by default: few, large (a round trip costs ms)


@dataclass(frozen=True)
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


def streams_state(streams: list[StreamState | None]) -> list[dict | None]:
    """Stream states as checkpoint state (dicts of arrays and numbers; None: a new episode)."""
    return [None if s is None else s.to_dict() for s in streams]


def load_streams(state: list[dict | None]) -> list[StreamState | None]:
    """The inverse of :func:`streams_state`."""
    return [None if s is None else StreamState.from_dict(s) for s in state]


@dataclass(frozen=True)
class Chunk:
    """One stream's ``steps`` timesteps of an iteration (T = steps; d, a the observation and
    action sizes). Per-step ``rewards``; the returns are those of the episodes that ended in
    the chunk."""

    obs: np.ndarray  # (T, d) raw observations the actions were taken at
    next_obs: np.ndarray  # (T, d) raw observations after each step
    actions: np.ndarray  # (T, a) sampled, unclipped
    rewards: np.ndarray  # (T,)
    terminated: np.ndarray  # (T,) bool: the episode ended in a terminal state
    truncated: np.ndarray  # (T,) bool: the time limit (``horizon``), not the chunk's end
    episode_returns: np.ndarray  # (episodes,) of the episodes that ended in the chunk
    episode_lengths: np.ndarray  # (episodes,) int64
    obs_stat: np.ndarray  # packed RunningStat of ``obs``, (2·d + 1,)
    state: StreamState  # where the stream stands after the chunk
    # (T,) the running discounted return G_t that reward scaling divides by; None without
    disc_returns: np.ndarray | None = None

    @property
    def steps(self) -> int:
        return int(self.rewards.shape[0])

    @property
    def done(self) -> np.ndarray:
        """(T,) bool: an episode ended at this step (terminated or truncated)."""
        return self.terminated | self.truncated

    @property
    def episodes(self) -> int:
        return int(self.episode_returns.shape[0])


def episode_seed(run_seed: int, stream: int, episode: int) -> int:
    """Env reset seed of a stream's ``episode``-th episode."""
    return int(np.random.SeedSequence([run_seed, stream, episode, 0x5EED]).generate_state(1)[0])


def unwrapped_step(env: gym.Env):
    """``env.unwrapped.step``, or for gymnasium's v5 locomotion envs the same step written
    against MuJoCo (:func:`bges.envs.mujoco_steps.direct_step`, bit for bit; its info is
    empty)."""
    return direct_step(env.unwrapped) or env.unwrapped.step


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
) -> Chunk:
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
        return_discount: if given, the chunk also has ``disc_returns`` (T,), the running
            discounted return G_t = γ·G_{t−1}·(1 − terminated) + r_t that reward scaling
            divides by (as gymnasium's NormalizeReward keeps it).
    """
    if state is None or not _restore(env, state, run_seed, stream):
        state = _reset(env, run_seed, stream, 0 if state is None else state.episode)
    d, a = state.obs.shape[0], params["log_std"].shape[0]
    flat = _flattener(env)
    space = env.action_space
    low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
    obs_out, next_out = np.empty((steps, d)), np.empty((steps, d))
    actions, rewards = np.empty((steps, a)), np.empty(steps)
    terminal, truncation = np.zeros(steps, dtype=bool), np.zeros(steps, dtype=bool)
    disc_returns = None if return_discount is None else np.empty(steps)
    returns, lengths = [], []
    obs, elapsed, ep_return, disc = state.obs, state.elapsed, state.ep_return, state.disc_return
    inv_std = 1.0 / obs_std
    step = unwrapped_step(env)
    for t in range(steps):
        z = _normalise(obs, obs_mean, inv_std, obs_clip)
        action = sample_action(params, z, rng, activation)
        next_obs, reward, terminated, _, _ = step(np.clip(action, low, high))
        next_obs = flat(next_obs)
        elapsed += 1
        ep_return += float(reward)
        truncated = elapsed >= horizon and not terminated
        obs_out[t], next_out[t], actions[t], rewards[t] = obs, next_obs, action, reward
        terminal[t], truncation[t] = terminated, truncated
        if disc_returns is not None:
            disc = return_discount * disc + float(reward)
            disc_returns[t] = disc
            if terminated:
                disc = 0.0
        if terminated or truncated:
            returns.append(ep_return)
            lengths.append(elapsed)
            state = _reset(env, run_seed, stream, state.episode)
            obs, elapsed, ep_return = state.obs, 0, 0.0
        else:
            obs = next_obs
    return Chunk(
        obs=obs_out,
        next_obs=next_out,
        actions=actions,
        rewards=rewards,
        terminated=terminal,
        truncated=truncation,
        episode_returns=np.array(returns),
        episode_lengths=np.array(lengths, dtype=np.int64),
        obs_stat=RunningStat.from_batch(obs_out).to_array(),
        state=StreamState(_physics(env), obs, elapsed, state.episode, ep_return, disc),
        disc_returns=disc_returns,
    )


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
    flat, step = _flattener(env), unwrapped_step(env)
    for t in range(horizon):
        z = _normalise(flat(obs), obs_mean, inv_std, obs_clip)
        obs, reward, terminated, _, _ = step(np.clip(mean_action(params, z, activation), low, high))
        total += float(reward)
        if terminated:
            return total, t + 1
    return total, horizon


def chunk_noise(ask: PGAsk, stream: int) -> np.random.Generator:
    """The action-noise generator of a stream's chunk in an iteration."""
    return np.random.default_rng([int(ask.noise_seeds[stream]), stream])


def collect_stream(env: gym.Env, ask: PGAsk, stream: int, horizon: int) -> Chunk:
    """One stream's chunk of ``ask``."""
    return collect(
        env,
        ask.policy,
        ask.obs_mean,
        ask.obs_std,
        ask.steps,
        horizon,
        ask.run_seed,
        stream,
        ask.streams[stream],
        chunk_noise(ask, stream),
        ask.obs_clip,
        ask.return_discount,
        ask.activation,
    )


@dataclass(frozen=True)
class EvalEpisodes:
    """The mean-action episodes of an iteration's eval."""

    returns: np.ndarray  # (eval_episodes,)
    lengths: np.ndarray  # (eval_episodes,) int64

    @property
    def episodes(self) -> int:
        return int(self.returns.shape[0])


def run_eval(env: gym.Env, ask: PGAsk, horizon: int) -> EvalEpisodes:
    """The mean-action eval episodes of ``ask``."""
    runs = [
        run_mean_episode(
            env, ask.policy, ask.obs_mean, ask.obs_std, horizon, s, ask.obs_clip, ask.activation
        )
        for s in ask.eval_seeds
    ]
    return EvalEpisodes(
        np.array([r for r, _ in runs]), np.array([n for _, n in runs], dtype=np.int64)
    )


@dataclass(frozen=True)
class StreamChunks:
    """The chunks of a task's streams, in stream order."""

    chunks: tuple[Chunk, ...]

    @property
    def episodes(self) -> int:
        return sum(c.episodes for c in self.chunks)


@dataclass(frozen=True)
class StreamsTask:
    """Consecutive ``streams`` of policy ``member`` (0 unless the ask has two policies);
    id = member · num_streams + its first stream."""

    id: int
    member: int
    streams: tuple[int, ...]

    def run(self, ask: PGAsk | PairAsk, kit: WorkerKit) -> StreamChunks:
        m = ask.members[self.member]
        return StreamChunks(tuple(collect_stream(kit.env, m, j, kit.horizon) for j in self.streams))


@dataclass(frozen=True)
class EvalTask:
    """The eval episodes of policy ``member``; id −1 − member."""

    id: int
    member: int

    def run(self, ask: PGAsk | PairAsk, kit: WorkerKit) -> EvalEpisodes:
        return run_eval(kit.env, ask.members[self.member], kit.horizon)


def stream_tasks(
    members: tuple[PGAsk, ...], num_workers: int, per_worker: int | None = None
) -> list[StreamsTask | EvalTask]:
    """The tasks of an iteration of one or two policies: the eval tasks first (only in
    iterations that evaluate), then each member's streams in groups of ``chunk_streams``
    (by default as many as give every worker ``min(per_worker, TASKS_PER_WORKER)`` tasks)."""
    n = members[0].num_streams
    k = min(per_worker or TASKS_PER_WORKER, TASKS_PER_WORKER)
    size = members[0].chunk_streams or math.ceil(n / (num_workers * k))
    evals = [EvalTask(EVAL - k, k) for k, m in enumerate(members) if len(m.eval_seeds)]
    streams = [
        StreamsTask(k * n + s, k, tuple(range(s, min(s + size, n))))
        for k in range(len(members))
        for s in range(0, n, size)
    ]
    return [*evals, *streams]


def assemble_streams(members: tuple[PGAsk, ...], done: Mapping[int, TaskResult]) -> list:
    """Each member's :class:`PGResults` from the outputs of :func:`stream_tasks`, by id."""
    n = members[0].num_streams
    results = []
    for k in range(len(members)):
        chunks: list[Chunk] = []
        while len(chunks) < n:  # a streams task's id is its first stream's
            chunks.extend(done[k * n + len(chunks)].output.chunks)
        evals = done[EVAL - k].output if (EVAL - k) in done else None
        results.append(
            PGResults(
                chunks=chunks,
                eval_returns=np.zeros(0) if evals is None else evals.returns,
                eval_lengths=np.zeros(0, np.int64) if evals is None else evals.lengths,
            )
        )
    return results


@dataclass(frozen=True)
class PGAsk:
    """What the rollout workers need for one policy-gradient iteration.

    Its tasks (:func:`stream_tasks`): the eval episodes (:class:`EvalTask`, in iterations that
    evaluate) and the streams in groups (:class:`StreamsTask`).
    """

    iteration: int
    policy: dict  # {name: (…) float64} Gaussian policy (bges.pg.gaussian)
    obs_mean: np.ndarray  # (obs_dim,) frozen for this iteration
    obs_std: np.ndarray  # (obs_dim,)
    steps: int  # timesteps per stream
    streams: list  # per stream: its StreamState, or None (a new episode)
    noise_seeds: np.ndarray  # (num_streams,) seeds of each chunk's action noise
    eval_seeds: np.ndarray  # (eval_episodes,) env seeds of the mean-action episodes
    run_seed: int
    obs_clip: float | None = None  # clip normalised observations to ±obs_clip (PPO)
    return_discount: float | None = None  # track the discounted return (reward scaling)
    activation: str = "tanh"  # hidden units of the policy's mean network
    chunk_streams: int = 0  # streams per task; 0: two tasks per worker

    @property
    def num_streams(self) -> int:
        return len(self.streams)

    @property
    def members(self) -> tuple[PGAsk]:
        """The policies rolled out: this one (a :class:`PairAsk` has two)."""
        return (self,)

    def tasks(
        self, num_workers: int, per_worker: int | None = None
    ) -> list[StreamsTask | EvalTask]:
        return stream_tasks(self.members, num_workers, per_worker)

    def assemble(self, done: Mapping[int, TaskResult]) -> PGResults:
        return assemble_streams(self.members, done)[0]

    def policy_snapshot(self) -> dict:
        """What a checkpoint of the policy rolled out keeps: the Gaussian ``policy``."""
        return {"policy": {k: np.asarray(v) for k, v in self.policy.items()}}


@dataclass
class PGResults:
    """What the workers return for a :class:`PGAsk`: one :class:`Chunk` per stream (in stream
    order) and the eval episodes (none in iterations that do not evaluate)."""

    chunks: list[Chunk]
    eval_returns: np.ndarray  # (eval_episodes,)
    eval_lengths: np.ndarray  # (eval_episodes,)

    @property
    def timesteps(self) -> int:
        """Environment steps of the chunks and the eval episodes."""
        return int(sum(c.steps for c in self.chunks) + self.eval_lengths.sum())

    @property
    def episode_returns(self) -> np.ndarray:
        """Returns of the episodes that ended in the batch, in stream order."""
        return np.concatenate([c.episode_returns for c in self.chunks])

    def embeddings_to_save(self) -> None:
        """None: the policy-gradient learners save no embeddings."""
        return None


@dataclass(frozen=True)
class PairAsk:
    """One iteration of two policies (Alg. 8): a :class:`PGAsk` per member, rolled out by
    the same workers (a task names the member and the streams)."""

    iteration: int
    members: tuple  # (PGAsk of π^a, PGAsk of π^b)

    def tasks(
        self, num_workers: int, per_worker: int | None = None
    ) -> list[StreamsTask | EvalTask]:
        return stream_tasks(self.members, num_workers, per_worker)

    def assemble(self, done: Mapping[int, TaskResult]) -> PairResults:
        return PairResults(assemble_streams(self.members, done))

    def policy_snapshot(self) -> dict:
        """Both members' Gaussian ``policies``, π^a's first."""
        return {"policies": [m.policy_snapshot()["policy"] for m in self.members]}


@dataclass
class PairResults:
    """The :class:`PGResults` of each member of a :class:`PairAsk`, in member order."""

    members: list

    @property
    def timesteps(self) -> int:
        return sum(r.timesteps for r in self.members)

    def embeddings_to_save(self) -> None:
        return None


def collect_ask(env: gym.Env, ask: PGAsk | PairAsk, horizon: int) -> PGResults | PairResults:
    """A whole iteration's rollouts in this process (the no-Ray path of the learners): the
    same tasks and assembly as on the service's workers."""
    return run_in_process(ask, WorkerKit(env, horizon))
