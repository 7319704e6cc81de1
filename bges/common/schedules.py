"""Schedules of β, the weight of the behaviour term in Alg. 7 step 6.

``constant``: β throughout. ``linear``: β_t = β·max(0, 1 − t/``beta_decay_iters``), strong
repulsion while the search is young and plain ES once a policy has left a trap. ``adaptive``
(in the spirit of NSRA-ES, Conti et al. 2018): β moves within [0, β], starting at 0, up by
``beta_step`` each time the eval return has not set a new best for ``beta_patience``
iterations (stuck: explore) and down by ``beta_step`` at every new best (progress: exploit).

A schedule's :meth:`~BetaSchedule.step` is called once per iteration, before the update,
with the 0-based step index t and that iteration's eval return; its state round-trips through
``state_dict`` (keys ``beta``, ``best_return``, ``stagnation``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BetaSchedule", "TargetBeta", "make_beta_schedule"]


@dataclass
class BetaSchedule:
    """β of one run: ``kind`` is ``"constant"``, ``"linear"`` or ``"adaptive"``.

    ``beta_max`` is the configured β (its bound for ``adaptive``); ``beta`` the current value.
    """

    kind: str
    beta_max: float
    decay_iters: int = 100
    patience: int = 10
    step_size: float = 0.05
    beta: float = 0.0
    best_return: float = -np.inf
    stagnation: int = 0

    def __post_init__(self) -> None:
        if self.kind == "adaptive" and self.beta_max <= 0:
            self.kind = "constant"  # nothing to adapt: β = 0 (ES) or attraction
        self.beta = 0.0 if self.kind == "adaptive" else self.beta_max

    def step(self, t: int, eval_return: float) -> float:
        """β for step t (0-based) whose unperturbed policy returned ``eval_return``."""
        if self.kind == "linear":
            self.beta = self.beta_max * max(0.0, 1.0 - t / self.decay_iters)
        elif self.kind == "adaptive":
            if eval_return > self.best_return:
                self.best_return, self.stagnation = eval_return, 0
                self.beta = max(0.0, self.beta - self.step_size)
            else:
                self.stagnation += 1
                if self.stagnation >= self.patience:
                    self.beta = min(self.beta_max, self.beta + self.step_size)
                    self.stagnation = 0
        return self.beta

    def state_dict(self) -> dict:
        return {
            "beta": self.beta,
            "best_return": float(self.best_return),
            "stagnation": self.stagnation,
        }

    def load_state_dict(self, state: dict) -> None:
        self.beta = float(state.get("beta", self.beta))
        self.best_return = float(state.get("best_return", -np.inf))
        self.stagnation = int(state.get("stagnation", 0))


@dataclass
class TargetBeta:
    """β of a penalised trust region that follows a target (PPO's adaptive KL penalty,
    Schulman et al. 2017, Sec. 4): after an update whose measured distance ``d`` (KL or WD
    of π_new from π_old) exceeds 1.5 · ``target``, β doubles; below ``target`` / 1.5 it
    halves; within [β₀ · 1e-4, β₀ · 1e4]. ``target = 0``: β stays β₀."""

    beta: float
    target: float = 0.0

    def __post_init__(self) -> None:
        self.low, self.high = self.beta * 1e-4, self.beta * 1e4

    def update(self, measured: float) -> float:
        """β for the next update, after one whose distance was ``measured``."""
        if self.target > 0 and np.isfinite(measured):
            if measured > 1.5 * self.target:
                self.beta = min(self.high, self.beta * 2.0)
            elif measured < self.target / 1.5:
                self.beta = max(self.low, self.beta / 2.0)
        return self.beta


def make_beta_schedule(cfg) -> BetaSchedule:
    """The schedule of a run config (:class:`bges.config.Config`); β = 0 for ES. It reads
    the keys of its own kind only (``beta_decay_iters`` for ``linear``, ``beta_patience``
    and ``beta_step`` for ``adaptive``)."""
    kind = cfg.beta_schedule
    knobs: dict = {}
    if kind == "linear":
        knobs["decay_iters"] = cfg.beta_decay_iters
    elif kind == "adaptive":
        knobs.update(patience=cfg.beta_patience, step_size=cfg.beta_step)
    return BetaSchedule(kind, cfg.effective_beta, **knobs)
