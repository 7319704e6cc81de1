"""The service protocol (bges.common.tasks) without Ray: an ask's tasks cover its work once,
assemble back in order whatever the completion order, and a worker-side task run in this
process returns its typed result."""

from __future__ import annotations

import dataclasses
import random

import gymnasium as gym
import numpy as np
import pytest

from bges.algorithms import make_algorithm, worker_kit
from bges.common.tasks import EVAL, TaskResult, Work, WorkerKit, run_task, tasks_per_worker
from bges.config import build_config, make_config
from bges.envs import MULTIGOAL_ID
from bges.es.rollout import CenterTask, EvalRollouts, PairRollouts, PairsTask, rollout_ask
from bges.es.strategy import Ask, Results
from bges.pg.streams import (
    Chunk,
    EvalEpisodes,
    EvalTask,
    PairAsk,
    PairResults,
    PGAsk,
    PGResults,
    StreamChunks,
    StreamsTask,
    StreamState,
    collect_ask,
)

pytestmark = pytest.mark.unit


def _es_ask(pairs: int, chunk_pairs: int = 0) -> Ask:
    return Ask(
        iteration=0,
        theta=np.zeros(3),
        sigma=0.1,
        indices=np.arange(pairs, dtype=np.int64),
        env_seeds=np.arange(pairs, dtype=np.int64),
        eval_seeds=np.arange(2, dtype=np.int64),
        obs_mean=np.zeros(2),
        obs_std=np.ones(2),
        chunk_pairs=chunk_pairs,
    )


def _pg_ask(streams: int, evaluate: bool = True, chunk_streams: int = 0, seed: int = 0) -> PGAsk:
    return PGAsk(
        iteration=0,
        policy={},
        obs_mean=np.zeros(2),
        obs_std=np.ones(2),
        steps=3,
        streams=[None] * streams,
        noise_seeds=np.arange(streams),
        eval_seeds=np.arange(2 if evaluate else 0),
        run_seed=seed,
        chunk_streams=chunk_streams,
    )


def _shuffled(done: dict, seed: int) -> dict:
    """``done`` in another completion (insertion) order."""
    items = list(done.items())
    random.Random(seed).shuffle(items)
    return dict(items)


def _fake_es_output(task, ask: Ask):
    """Outputs whose values name the pair (return = pair id, ± in the column)."""
    if isinstance(task, CenterTask):
        n = len(ask.eval_seeds)
        return EvalRollouts(np.full(n, -1.0), np.ones(n, np.int64), np.zeros((n, 1), np.float32))
    ids = np.arange(task.start, task.stop, dtype=float)
    return PairRollouts(
        returns=np.stack([ids, -ids], axis=1),
        lengths=np.ones((ids.size, 2), np.int64),
        embeddings=ids[:, None, None].repeat(2, 1).astype(np.float32),
        obs_stats=np.zeros((ids.size, 2, 5)),
    )


@pytest.mark.parametrize(
    "pairs, workers, chunk_pairs", [(40, 2, 0), (40, 3, 0), (7, 1, 3), (5, 8, 0), (1, 1, 1)]
)
def test_es_tasks_cover_every_pair_once_and_assemble_in_pair_order(pairs, workers, chunk_pairs):
    ask = _es_ask(pairs, chunk_pairs)
    tasks = ask.tasks(workers)
    assert len({t.id for t in tasks}) == len(tasks)
    assert [t.id for t in tasks if isinstance(t, CenterTask)] == [EVAL]
    covered = [p for t in tasks if isinstance(t, PairsTask) for p in range(t.start, t.stop)]
    assert sorted(covered) == list(range(pairs))  # every pair, exactly once
    if chunk_pairs:
        assert all(t.stop - t.start <= chunk_pairs for t in tasks if isinstance(t, PairsTask))
    done = {t.id: TaskResult(t.id, Work(0.0, 0), _fake_es_output(t, ask)) for t in reversed(tasks)}
    for seed in range(3):
        res = ask.assemble(_shuffled(done, seed))
        assert isinstance(res, Results)
        np.testing.assert_array_equal(res.returns[:, 0], np.arange(pairs))
        np.testing.assert_array_equal(res.returns[:, 1], -np.arange(pairs))
        np.testing.assert_array_equal(res.embeddings[:, 0, 0], np.arange(pairs))
        assert res.eval_returns.tolist() == [-1.0, -1.0]
        assert res.rewards is res.returns and res.eval_rewards is res.eval_returns  # 0.2 names


def test_per_worker_asks_for_fewer_tasks_never_more_than_the_default():
    ask = _es_ask(1024)
    pairs = lambda tasks: [t for t in tasks if isinstance(t, PairsTask)]  # noqa: E731
    assert len(pairs(ask.tasks(8))) == 8 * 16 == len(pairs(ask.tasks(8, 100)))
    assert len(pairs(ask.tasks(8, 2))) == 16 and len(pairs(ask.tasks(8, 1))) == 8
    assert len(pairs(_es_ask(1000, chunk_pairs=10).tasks(8, 1))) == 100  # chunk_pairs wins
    streams = _pg_ask(64, evaluate=False)
    assert len(streams.tasks(4)) == 8 and len(streams.tasks(4, 1)) == 4
    assert len(streams.tasks(4, 50)) == 8


def test_tasks_per_worker_balances_the_dispatch_against_the_tail():
    """k* = √(T / (2·W·c)): the dispatcher's W·k·c against half a task's wait, T/(2k)."""
    # 64 workers, 1.15 s busy each, 501 tasks for 0.95 s of dispatch: 2 a worker
    assert tasks_per_worker(1.15, 64, 0.95, 501) == 2
    k = tasks_per_worker(2.4, 2, 0.032, 32)  # 2 workers, 1 ms a task: 24 (the ask caps it)
    assert k == 24
    cost = lambda k, busy, w, c: w * k * c + busy / (2 * k)  # noqa: E731
    for busy, w, c in [(1.15, 64, 0.0019), (10.0, 256, 0.0005), (0.3, 8, 0.002)]:
        k = tasks_per_worker(busy, w, c * 100, 100)
        assert cost(k, busy, w, c) <= min(cost(j, busy, w, c) for j in range(1, 64)) * 1.2
    assert tasks_per_worker(0.001, 64, 1.0, 10) == 1  # at least one
    assert tasks_per_worker(0.0, 2, 0.0, 0) > 16  # nothing measured: no cap


def _fake_chunk(member: int, stream: int) -> Chunk:
    marker = np.full(3, 100.0 * member + stream)
    return Chunk(
        obs=np.zeros((3, 2)),
        next_obs=np.zeros((3, 2)),
        actions=np.zeros((3, 1)),
        rewards=marker,
        terminated=np.zeros(3, bool),
        truncated=np.zeros(3, bool),
        episode_returns=marker[:1],
        episode_lengths=np.array([3]),
        obs_stat=np.zeros(5),
        state=StreamState(np.zeros(0), np.zeros(2), 0, 1, 0.0),
    )


def _fake_pg_output(task):
    if isinstance(task, EvalTask):
        return EvalEpisodes(np.array([float(task.member)]), np.array([7], np.int64))
    return StreamChunks(tuple(_fake_chunk(task.member, j) for j in task.streams))


@pytest.mark.parametrize("pair", [False, True])
@pytest.mark.parametrize(
    "streams, workers, chunk_streams, evaluate",
    [(8, 2, 0, True), (8, 3, 0, False), (5, 1, 2, True), (3, 8, 0, True), (4, 2, 1, False)],
)
def test_stream_tasks_cover_every_stream_once_and_assemble_in_stream_order(
    pair, streams, workers, chunk_streams, evaluate
):
    one = _pg_ask(streams, evaluate, chunk_streams)
    ask = PairAsk(0, (one, dataclasses.replace(one, run_seed=1))) if pair else one
    members = len(ask.members)
    tasks = ask.tasks(workers)
    assert len({t.id for t in tasks}) == len(tasks)
    covered = [(t.member, j) for t in tasks if isinstance(t, StreamsTask) for j in t.streams]
    assert sorted(covered) == [(k, j) for k in range(members) for j in range(streams)]
    evals = sorted(t.member for t in tasks if isinstance(t, EvalTask))
    assert evals == (list(range(members)) if evaluate else [])
    done = {t.id: TaskResult(t.id, Work(0.0, 0), _fake_pg_output(t)) for t in tasks}
    for seed in range(3):
        res = ask.assemble(_shuffled(done, seed))
        assert isinstance(res, PairResults if pair else PGResults)
        per_member = res.members if pair else [res]
        for k, r in enumerate(per_member):
            assert [c.rewards[0] for c in r.chunks] == [100.0 * k + j for j in range(streams)]
            assert r.eval_returns.tolist() == ([float(k)] if evaluate else [])
            assert r.timesteps == 3 * streams + (7 if evaluate else 0)
        assert res.embeddings_to_save() is None


SWIMMER = dict(
    env="Swimmer-v5", horizon=20, num_perturbations=6, noise_size=20_000, num_features=20,
    dual_steps=5, eval_episodes=2, seed=1,
)  # fmt: skip


def test_an_es_task_run_in_this_process_returns_its_typed_result():
    cfg = make_config(**SWIMMER)
    strategy, noise = make_algorithm(cfg)
    kit = worker_kit(cfg, noise)
    ask = strategy.ask()
    center, first, *_ = ask.tasks(2)
    out = run_task(ask, first, kit)
    assert isinstance(out, TaskResult) and out.task_id == first.id == 0
    assert isinstance(out.output, PairRollouts)
    pairs = first.stop - first.start
    assert out.output.returns.shape == (pairs, 2) and out.output.embeddings.shape[:2] == (pairs, 2)
    assert out.work.episodes == 2 * pairs and out.work.busy_s > 0
    ev = run_task(ask, center, kit)
    assert isinstance(ev.output, EvalRollouts) and ev.work.episodes == 2
    # the in-process iteration runs the same tasks: its rows are the task's
    whole = rollout_ask(kit.env, kit.policy, kit.noise, ask, cfg.horizon, kit.embedding)
    np.testing.assert_array_equal(whole.returns[:pairs], out.output.returns)
    np.testing.assert_array_equal(whole.eval_returns, ev.output.returns)


def test_es_results_do_not_depend_on_the_task_split():
    cfg = make_config(**SWIMMER)
    strategy, noise = make_algorithm(cfg)
    kit = worker_kit(cfg, noise)
    ask = strategy.ask()
    split = {t.id: run_task(ask, t, kit) for t in reversed(ask.tasks(3))}
    single = dataclasses.replace(ask, chunk_pairs=ask.num_pairs)
    whole = single.assemble({t.id: run_task(single, t, kit) for t in single.tasks(1)})
    for a, b in zip(
        dataclasses.astuple(ask.assemble(split)), dataclasses.astuple(whole), strict=True
    ):
        np.testing.assert_array_equal(a, b)


def test_a_stream_task_run_in_this_process_returns_typed_chunks():
    cfg = build_config("multigoal", ["steps_per_iteration=120", "num_streams=4"])
    learner, _ = make_algorithm(cfg)
    ask = learner.ask()
    kit = WorkerKit(gym.make(MULTIGOAL_ID), cfg.horizon)
    tasks = ask.tasks(2)
    streams = next(t for t in tasks if isinstance(t, StreamsTask) and t.member == 1)
    out = run_task(ask, streams, kit)
    assert isinstance(out.output, StreamChunks) and len(out.output.chunks) == len(streams.streams)
    chunk = out.output.chunks[0]
    assert isinstance(chunk, Chunk) and isinstance(chunk.state, StreamState)
    assert chunk.steps == ask.members[1].steps and chunk.obs.shape == (chunk.steps, 2)
    assert out.work.episodes == sum(c.episode_returns.size for c in out.output.chunks)
    # the same stream in the whole in-process iteration gives the same chunk
    whole = collect_ask(gym.make(MULTIGOAL_ID), ask, cfg.horizon)
    again = whole.members[1].chunks[streams.streams[0]]
    np.testing.assert_array_equal(again.actions, chunk.actions)
    np.testing.assert_array_equal(again.rewards, chunk.rewards)
    assert ask.policy_snapshot()["policies"][1].keys() == learner.policies[1].keys()
