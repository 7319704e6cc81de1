"""Typed per-iteration records: what one iteration reports, and the one source of its names.

:class:`IterationResult` is what the algorithm's ``tell`` returns; :class:`ServiceStats`
what the service measures around it (rollout and update times, worker failures). A row of
``metrics.parquet``, the TensorBoard tags and the metrics reference in the docs are the
fields of both, in this order (:data:`METRIC_COLUMNS`, :func:`metric_docs`).

Iterations are counted from 1: the row with ``iteration = N`` is the N-th iteration, and
checkpoint ``ckpt-N`` holds the state after it (``summary.json`` and the progress bar count
the same way).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

__all__ = ["METRIC_COLUMNS", "IterationResult", "ServiceStats", "metric_docs"]


def _metric(doc: str) -> Any:
    return field(metadata={"doc": doc})


def _optional(doc: str) -> Any:
    """A column only some algorithms have: None (null) for the others."""
    return field(default=None, metadata={"doc": doc})


@dataclass(frozen=True)
class IterationResult:
    """One iteration of an algorithm, as its ``tell`` reports it; a column an algorithm does
    not have is None (null in ``metrics.parquet``)."""

    iteration: int = _metric("iteration number, counted from 1")
    timesteps_total: int = _metric("environment steps of the run so far, this iteration's included")
    timesteps: int = _metric("environment steps of this iteration (training and eval rollouts)")
    eval_return: float | None = _metric(
        "mean return of the unperturbed (ES) or mean-action (policy gradients) policy over "
        "`eval_episodes` episodes; null on iterations without an eval (`eval_every`)"
    )
    reward_mean: float = _metric(
        "ES: mean return of the perturbed policies; policy gradients: mean return of the "
        "episodes that ended in the iteration's batch (NaN if none did)"
    )
    reward_max: float = _metric("the best of those returns")
    wd_estimate: float | None = _optional(
        "BGES: behavioural distance of the perturbed policies to the reference set, the "
        "regulariser's estimate after its update (for `wd` the WD_γ lower bound, which the "
        "per-policy scores average to); 0 for ES"
    )
    wd_flat: int | None = _optional(
        "BGES: 1 when every perturbed policy got the same behaviour score, so the β term had "
        "no effect (for `wd`: the dual update kept p = 0, λ1 ≡ 0); else 0"
    )
    score_spearman: float | None = _optional(
        "BGES with `dual_pipeline`: Spearman correlation, at the last fit's points, of the "
        "scores by the coefficients the fit started from (what scored those perturbations, "
        "unless `dual_pipeline_refine` refined them) with the fit's own; it is of the "
        "previous iteration's fit, which ended during this "
        "one (NaN when none did or either score is constant); as `wd_estimate`, which is then "
        "the previous fit's"
    )
    grad_norm: float | None = _optional("ES: norm of the ES gradient of the update")
    beta: float | None = _optional("β used in this update (BGES: moves with `beta_schedule`)")
    dropped_pairs: int | None = _optional(
        "ES: antithetic pairs left out for a non-finite return or embedding"
    )
    kl: float | None = _optional("policy gradients: mean KL(π_old ‖ π_new) over the batch's states")
    wd: float | None = _optional(
        "`trust_region = wd`, `wd_particles`, `w2_gaussian`, `w2_natural`, `wd_natural`: the "
        "divergence between π_old and π_new (WD_γ, S_γ or W2²), "
        "averaged over states; `bgpg`: the dual's WD_γ lower bound between the reference "
        "policies' behaviour and the new policy's at the last alternating step"
    )
    update_divergence: float | None = _optional(
        "`trpo` penalties: D(π_old, π_θ) of the penalised update before the line search, what "
        "β's rule reads (`beta_measure = update`); `wd` is D after the line search"
    )
    policy_loss: float | None = _optional("policy gradients: −surrogate at the new policy")
    value_loss: float | None = _optional("policy gradients: value network's MSE after its fit")
    entropy: float | None = _optional("policy gradients: entropy of the new policy per state")
    embedding_a: float | None = _optional(
        "`repulsion`: mean embedding Φ (mean x-displacement) of π^a's trajectories"
    )
    embedding_b: float | None = _optional("`repulsion`: the same for π^b")
    right_a: float | None = _optional(
        "`repulsion`: fraction of π^a's trajectories that end at x > 0 (`bges/Multigoal-v0`: "
        "nearer the right goal)"
    )
    right_b: float | None = _optional("`repulsion`: the same for π^b")
    line_search_step: int | None = _optional(
        "`trpo` with a line search: halvings the accepted step needed; −1 when every step was "
        "rejected (θ unchanged)"
    )


@dataclass(frozen=True)
class ServiceStats:
    """What the service measured around one iteration."""

    steps_per_s: float = _metric("environment steps per second of wall time, this iteration")
    wall_s: float = _metric("wall time of the run so far, in seconds")
    iteration_s: float = _metric("wall time of this iteration (rollouts + update)")
    rollout_s: float = _metric("wall time of the rollouts on the workers, dispatch included")
    update_s: float = _metric("wall time of the master's update (tell)")
    worker_failures: int = _metric("rollout tasks re-dispatched because a worker died")


METRIC_COLUMNS = tuple(
    f.name for cls in (IterationResult, ServiceStats) for f in dataclasses.fields(cls)
)


def metric_docs() -> list[tuple[str, str]]:
    """(column, meaning) of every metrics column, in column order."""
    return [
        (f.name, f.metadata["doc"])
        for cls in (IterationResult, ServiceStats)
        for f in dataclasses.fields(cls)
    ]
