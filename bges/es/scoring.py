"""The pipelined master's scoring as an ask: blocks of embeddings scored on the workers.

With ``dual_pipeline`` the scores of iteration t's perturbations (Alg. 7 step 5) come from a
:class:`~bges.behavior.wasserstein.ScoreJob` — the coefficients, frame and feature seed of λ1
— and need no fit, so the service need not compute them on the master: a :class:`ScoreAsk`
splits the embeddings into tasks of whole :data:`~bges.behavior.wasserstein.SCORE_BLOCK`
blocks that any worker runs (the random features regenerated from their seed), and assembles
the scores in row order. Each block is scored as :func:`~bges.behavior.wasserstein.score_blocks`
scores it in one process, so the scores are the same bit for bit whoever computes them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from bges.behavior.wasserstein import SCORE_BLOCK, ScoreJob, score_blocks
from bges.common.tasks import TaskResult, WorkerKit

__all__ = ["ScoreAsk", "ScoreTask", "Scores"]

TASKS_PER_WORKER = 2  # a few blocks' worth each: the scoring is short, its dispatch is not


@dataclass(frozen=True)
class Scores:
    """One task's scores, (rows,) float64."""

    scores: np.ndarray

    @property
    def episodes(self) -> int:
        return 0


@dataclass(frozen=True)
class ScoreTask:
    """Rows ``id`` … ``stop`` of the embeddings (``id`` a multiple of the block size)."""

    id: int
    stop: int

    def run(self, ask: ScoreAsk, kit: WorkerKit) -> Scores:
        return Scores(score_blocks(ask.job, ask.x[self.id : self.stop]))


@dataclass(frozen=True)
class ScoreAsk:
    """Score x (n, d) with ``job``; the pool runs it like a rollout ask."""

    job: ScoreJob
    x: np.ndarray

    def tasks(self, num_workers: int, per_worker: int | None = None) -> list[ScoreTask]:
        """Tasks of whole blocks, about :data:`TASKS_PER_WORKER` a worker."""
        n = self.x.shape[0]
        blocks = math.ceil(n / SCORE_BLOCK)
        size = SCORE_BLOCK * max(1, math.ceil(blocks / (num_workers * TASKS_PER_WORKER)))
        return [ScoreTask(s, min(s + size, n)) for s in range(0, n, size)]

    def assemble(self, done: Mapping[int, TaskResult]) -> np.ndarray:
        """The scores (n,) in row order."""
        return np.concatenate([done[k].output.scores for k in sorted(done)])

    def policy_snapshot(self) -> dict:
        return {}
