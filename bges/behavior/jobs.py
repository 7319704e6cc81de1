"""A pipelined master's update as data (``dual_pipeline``): the fit job and the score job.

:class:`FitJob` is one update of Algorithm 1, whole, for any process to run
(:func:`bges.behavior.wasserstein.run_fit`); :class:`ScoreJob` is λ1 of that update's start,
to score embeddings with anywhere (:func:`score_blocks`, in blocks of :data:`SCORE_BLOCK`).
Both are arrays and JSON-able values only. :func:`spearman` measures how far a pipelined
iteration's scores are from its fresh fit's.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from threadpoolctl import threadpool_limits

from bges.behavior.ascent import lambda_in_frame
from bges.behavior.dual import unit_features
from bges.behavior.geometry import Frame

__all__ = ["SCORE_BLOCK", "FitJob", "FitOutcome", "ScoreJob", "score_blocks", "spearman"]


@dataclass(frozen=True)
class FitJob:
    """One update of Algorithm 1, whole (:meth:`WassersteinRegularizer.begin_update`).

    ``state``: the regulariser's :meth:`~WassersteinRegularizer.state_dict` before the update
    (λ_{t−1}); ``x`` (n', d), ``y`` (m', d): the points the dual is fitted on (after the
    ``fit_points`` subsample); ``rng``: the update's seeded stream after that subsample (a
    PCG64 ``bit_generator.state``). Arrays and JSON-able values only, so a job is also what a
    checkpoint keeps of a fit in progress.
    """

    state: dict
    x: np.ndarray
    y: np.ndarray
    rng: dict


@dataclass(frozen=True)
class FitOutcome:
    """What :func:`run_fit` returns: the state after the update and how much the scores
    moved (``spearman``: rank correlation, at the job's x, of λ1 at the ascent's start with
    λ1 at its end; NaN when either is constant)."""

    state: dict
    spearman: float


SCORE_BLOCK = 256  # rows scored together: the same blocks in every process


@functools.lru_cache(maxsize=4)
def _cached_features(input_dim: int, num_features: int, seed: int):
    """The unit feature map, built once per process (its (d, D) draw is the cost)."""
    return unit_features(input_dim, num_features, seed)


@dataclass(frozen=True)
class ScoreJob:
    """λ1 of a pipelined update as data (:meth:`WassersteinRegularizer.begin_update`), to
    score embeddings with in any process: ``score(x) = a · pᵀφ(u(x)) − const`` with
    ``u(x) = (x − center) / input_scale``, the unit feature map of (``input_dim``,
    ``num_features``, ``seed``), p (D,) and the cost scale ``a``."""

    center: np.ndarray
    scale: float
    input_scale: float
    p: np.ndarray
    a: float
    const: float
    input_dim: int
    num_features: int
    seed: int

    def block(self, x: np.ndarray) -> np.ndarray:
        """Scores (n,) of at most :data:`SCORE_BLOCK` embeddings x (n, d)."""
        frame = Frame(self.center, self.scale, self.input_scale)
        features = _cached_features(self.input_dim, self.num_features, self.seed)
        return self.a * lambda_in_frame(x, frame, self.p, features) - self.const


def score_blocks(job: ScoreJob, x: np.ndarray) -> np.ndarray:
    """Scores (n,) of x (n, d), block after block (:meth:`ScoreJob.block`), BLAS on one
    thread, so a block's scores do not depend on the process that computes them: what the
    service computes when its workers score the blocks (:class:`bges.es.scoring.ScoreAsk`)."""
    with threadpool_limits(limits=1, user_api="blas"):
        parts = [job.block(x[s : s + SCORE_BLOCK]) for s in range(0, x.shape[0], SCORE_BLOCK)]
    return np.concatenate(parts) if parts else np.zeros(0)


def _ranks(a: np.ndarray) -> np.ndarray:
    """Ranks 1 … n of ``a`` (n,), ties sharing their mean rank."""
    order = np.argsort(a, kind="stable")
    ranks = np.empty(a.size)
    ranks[order] = np.arange(1, a.size + 1)
    _, group, counts = np.unique(a, return_inverse=True, return_counts=True)
    sums = np.bincount(group, weights=ranks)
    return (sums / counts)[group]


def spearman(a: ArrayLike, b: ArrayLike) -> float:
    """Spearman's rank correlation of two (n,) samples; NaN when either is constant."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.size < 2 or np.ptp(a) == 0.0 or np.ptp(b) == 0.0:
        return float("nan")
    ra, rb = _ranks(a) - (a.size + 1) / 2, _ranks(b) - (b.size + 1) / 2
    return float(ra @ rb / np.sqrt((ra @ ra) * (rb @ rb)))
