"""The config keys of the behaviour terms that algorithms of both families share, each
declared once: the entropic WD's γ and random features (:class:`WDKeys`), the dual of
Alg. 1 on random features (:class:`DualKeys`: BGES and repulsion), the behavioural embedding
and reference set (:class:`BehaviourKeys`: BGES and BGPG) and β's schedule
(:class:`BetaScheduleKeys`). An algorithm's config (:mod:`bges.es.settings`,
:mod:`bges.pg.settings`) derives from the groups it reads; β itself is declared by each
algorithm, with its meaning and range there.
"""

from __future__ import annotations

from dataclasses import dataclass

from bges.behavior.geometry import COSTS
from bges.behavior.wasserstein import WARM_STARTS
from bges.common.config import Config
from bges.common.keys import ConfigError, at_least, key, one_of, positive

__all__ = ["BETA_SCHEDULES", "BehaviourKeys", "BetaScheduleKeys", "DualKeys", "WDKeys"]

BETA_SCHEDULES = ("constant", "linear", "adaptive")


def _embedding(name: str, value: str) -> None:
    from bges.behavior.embeddings import get_embedding  # imports nothing heavy

    try:
        get_embedding(value)
    except ValueError as err:
        raise ConfigError(str(err)) from None


@dataclass(frozen=True)
class WDKeys(Config):
    """WD_γ between two sets of samples, estimated by test functions on random features."""

    gamma: float = key(
        1.0,
        "γ of WD_γ (the entropic smoothing), in cost units (BGES, repulsion: a fraction of "
        "the mean pairwise cost with `relative_gamma`)",
        check=positive,
    )
    num_features: int = key(1000, "D random features of λ1, λ2 (B.2: 1000)", check=at_least(1))


@dataclass(frozen=True)
class DualKeys(WDKeys):
    """Alg. 1's entropy-regularised dual between two embedding sets, warm-started from one
    iteration to the next (:class:`bges.behavior.wasserstein.WassersteinRegularizer`)."""

    relative_gamma: bool = key(False, "γ in units of the mean pairwise cost")
    cost: str = key(
        "sqeuclidean", "ground cost of the WD: `sqeuclidean`, `l1`, `l2`", check=one_of(COSTS)
    )
    dual_steps: int = key(
        1000, "warm-started Alg. 1 steps per iteration (B.2: 100)", check=at_least(0)
    )
    dual_warm_start: str = key(
        "relative",
        "how Alg. 1 starts each iteration: `relative` (the previous coefficients in a frame "
        "refitted to the new data: λ moves with the data), `function` (the previous λ1, λ2 "
        "as the same functions of the embedding), `none` (from 0)",
        check=one_of(WARM_STARTS),
    )
    dual_fit_points: int = key(
        1000,
        "most embeddings of each side (μ, ν) Alg. 1 is fitted on: a larger side is "
        "subsampled uniformly each iteration (so the fit stays on the full product of pairs "
        "up to 1000 × 1000), every perturbation still scored; 0 = all",
        check=at_least(0),
        since=0,
    )


@dataclass(frozen=True)
class BehaviourKeys(Config):
    """The behavioural embedding Φ(τ) and the reference set of previous policies."""

    embedding: str = key(
        "states",
        "behavioural embedding Φ(τ): `states` (s_1 … s_H), `final_state`, `reward_to_go`, "
        "`actions`, `positions` (the body's (x, y) at t = 1 … H), `x_displacement`, or "
        "`module:function` taking `(Trajectory, horizon)`",
        check=_embedding,
    )
    num_prev: int = key(
        2, "reference set: embeddings of the previous k policies (B.2: 2)", check=at_least(1)
    )


@dataclass(frozen=True)
class BetaScheduleKeys(Config):
    """How β changes over the run (:mod:`bges.common.schedules`)."""

    beta_schedule: str = key(
        "linear",
        "`constant`; `linear`: β_t = β·max(0, 1 − t/`beta_decay_iters`); `adaptive` (BGES): "
        "β ∈ [0, β] up by `beta_step` after `beta_patience` iterations without a new best "
        "eval return, down at each new best (NSRA-ES style)",
        check=one_of(BETA_SCHEDULES),
    )
    beta_decay_iters: int = key(
        100, "`linear`: iterations over which β falls to 0", check=at_least(1)
    )

    @property
    def effective_beta(self) -> float:
        """β as the algorithm's schedule starts from (``es``: 0, its baseline)."""
        return self.beta
