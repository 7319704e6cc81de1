"""Behavioural test functions λ1, λ2 kept across BGES iterations (Alg. 7 step 4, Alg. 1).

:class:`WassersteinRegularizer` is the stateful part of the WD machinery: the coefficients
(p_μ, p_ν) of λ1 = p_μᵀφ and λ2 = p_νᵀφ, the :class:`~bges.behavior.geometry.Frame` their random
features are evaluated in, and the cost scale. Each :meth:`~WassersteinRegularizer.update`
runs Algorithm 1 (:func:`bges.behavior.ascent.solve`) on this iteration's μ (perturbed policies'
embeddings) and ν (reference embeddings); :meth:`~WassersteinRegularizer.scores` scores
each perturbed policy (Eq. 5, Alg. 7 step 5). The dual itself, its standardisation and the
one-shot estimator :func:`estimate_wd` live in :mod:`bges.behavior.dual` and
:mod:`bges.behavior.ascent`; costs and frames in
:mod:`bges.behavior.geometry` (all re-exported here under their historical names).

Warm start (Alg. 7), three ways (``warm_start``):

- ``"relative"`` (default): every update fits a new frame to its own data and keeps p (times
  a_old/a_new), so λ keeps its values at corresponding points of the data's frame — the
  potential moves with the pooled centre and radius, as μ and ν move together from one BGES
  iteration to the next. It is not the same function of the embedding, but it is the variant
  with which BGES escapes the Point and Swimmer traps (``results/point``,
  ``results/swimmer``).
- ``"function"``: each update starts from the previous test functions as the same
  functions of the embedding. The frame is kept while the new data's pooled centre stays
  within ``FRAME_SHIFT`` = 0.5 radii of it and its radius within a factor ``FRAME_STRETCH``
  = 1.5; only the cost scale a then moves, and p·a_old/a_new keeps λ exact in cost units.
  When the data leaves the frame, a new one is fitted and p is re-fitted in it by least
  squares at the update's points, so λ1 and λ2 keep their values there.
- ``"none"``: every update starts from p = 0.

Which candidate is kept. After the ascent, the update keeps the best of its end point, its
start and p = 0 (:attr:`WassersteinRegularizer.kept`). When p = 0 wins, λ1 ≡ 0 and every
perturbed policy gets the same score (:attr:`WassersteinRegularizer.flat`): the WD term
carries no signal that iteration, though the estimate (the p = 0 lower bound) is positive.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from threadpoolctl import threadpool_limits

from bges.behavior.ascent import (
    BANDWIDTH,
    BATCH_SIZE,
    LR,
    MAX_PAIRS,
    DualProblem,
    ascend,
    estimate_wd,
    sample_indices,
    solve,
)
from bges.behavior.ascent import lambda_values as _lambda
from bges.behavior.dual import (
    check_gamma,
    dual_gradient,
    dual_objective,
    log_partition_dual,
    unit_features,
)
from bges.behavior.geometry import (
    COSTS,
    FRAME_SHIFT,
    FRAME_STRETCH,
    Frame,
    check_cost,
    cost_matrix,
    pooled_standardization,
    squared_distances,
    validate_point_sets,
    validate_points,
)
from bges.behavior.jobs import (
    SCORE_BLOCK,
    FitJob,
    FitOutcome,
    ScoreJob,
    score_blocks,
    spearman,
)
from bges.common.optim import Adam

__all__ = [
    "COSTS",
    "FRAME_SHIFT",
    "FRAME_STRETCH",
    "WARM_STARTS",
    "FitJob",
    "FitOutcome",
    "Frame",
    "SCORE_BLOCK",
    "ScoreJob",
    "WassersteinRegularizer",
    "cost_matrix",
    "dual_gradient",
    "dual_objective",
    "estimate_wd",
    "log_partition_dual",
    "pooled_standardization",
    "run_fit",
    "score_blocks",
    "spearman",
    "squared_distances",
    "validate_point_sets",
    "validate_points",
]

_TRANSFER_POINTS = 1000  # most points at which λ is carried into a new frame
WARM_STARTS = ("function", "relative", "none")


def _warm_start_mode(value: str | bool | int) -> str:
    """``"function"``, ``"relative"`` or ``"none"``. True / False mean ``"function"`` /
    ``"none"``; the integers 1 / 0 of checkpoints written before 0.2, whose warm start was the
    relative one, mean ``"relative"`` / ``"none"``."""
    if isinstance(value, bool):
        return "function" if value else "none"
    if isinstance(value, int | np.integer):
        return "relative" if value else "none"
    if value not in WARM_STARTS:
        raise ValueError(f"warm_start must be one of {WARM_STARTS}, got {value!r}")
    return str(value)


def run_fit(job: FitJob) -> FitOutcome:
    """Run a :class:`FitJob`: a pure function of it (BLAS on one thread, the seeded stream), so
    it gives the same outcome in any process, early or late, and again after a killed fitter."""
    with threadpool_limits(limits=1, user_api="blas"):
        reg = WassersteinRegularizer.from_state(job.state)
        rng = np.random.Generator(np.random.PCG64())
        rng.bit_generator.state = job.rng
        prob = reg._prepare(job.x, job.y, rng)
        rows = np.arange(prob.n)
        start = _lambda(prob.phi_x, prob.ux, rows, reg.p_mu, reg._features)
        reg._solve(prob, job.x, rng)
        end = reg._last_lambda1
        if end is None:
            end = _lambda(prob.phi_x, prob.ux, rows, reg.p_mu, reg._features)
        return FitOutcome(reg.state_dict(), spearman(start, end))


def _subsample(z: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """``z`` itself when it has at most ``k`` rows (no draw), else ``k`` of its rows."""
    return z if z.shape[0] <= k else z[sample_indices(rng, z.shape[0], k)]


def _subsample_parts(parts: list[np.ndarray], k: int, rng: np.random.Generator) -> np.ndarray:
    """:func:`_subsample` of the concatenation of ``parts`` (k > 0), without concatenating
    what is not drawn: the same draw, the same rows in the same order."""
    sizes = [p.shape[0] for p in parts]
    total = sum(sizes)
    if total <= k:
        return np.concatenate(parts)
    idx = sample_indices(rng, total, k)
    bounds = np.cumsum([0, *sizes])
    return np.concatenate(
        [
            p[idx[(idx >= lo) & (idx < hi)] - lo]
            for p, lo, hi in zip(parts, bounds[:-1], bounds[1:], strict=True)
        ]
    )


class WassersteinRegularizer:
    """Behavioural test functions λ1 = p_μᵀφ, λ2 = p_νᵀφ kept by the BGES master (Alg. 7).

    ``update(x, y)`` runs ``steps`` warm-started ascent steps of Algorithm 1 on the
    log-partition dual with μ = x (perturbed policies' embeddings) and ν = y (reference
    embeddings), and returns the WD_γ estimate in cost units. ``scores(x)`` gives each
    perturbed policy's WD score with the current λ's (Eq. 5, Alg. 7 step 5).

    Args:
        input_dim: d, embedding dimension.
        gamma: γ > 0 of WD_γ, in cost units (B.2 gives none for BGES; the public demo used 1);
            see ``relative_gamma``.
        cost: ground cost, one of :data:`COSTS`.
        num_features: D random features (B.2: m = 1000).
        steps: ascent steps per :meth:`update` (B.2: 100 warm-start steps).
        seed: seed of the feature map and of minibatch sampling.
        bandwidth: RBF length scale relative to the pooled RMS radius, before Scott's factor
            N^(−1/(d+4)) (see :mod:`bges.behavior.ascent`).
        lr: Adam step, cosine-decayed to 0 within each update.
        beta1, beta2, eps: Adam constants.
        max_pairs: largest n·m optimised on the full product; beyond it, minibatches.
        batch_size: rows and columns of a minibatch block.
        warm_start: ``"relative"`` (default), ``"function"`` or ``"none"`` (see the module
            docstring); True and False mean ``"function"`` and ``"none"``.
        relative_gamma: if True, ``gamma`` is in standardised units, i.e. a fraction of each
            update's mean pairwise cost a (WD_{γ·a} is estimated); scale-free, e.g. for
            reward-to-go embeddings in the hundreds, where γ = 1 in cost units is ≈ 1e-6 a.
        fit_points: if positive, the most points of each side an update fits the dual on:
            a larger x or y is replaced by a uniform subsample without replacement of that
            many (drawn from the update's seeded stream), so the fit's cost stops growing
            with the batch; :meth:`scores` still scores every perturbed policy. 0: all.

    State (see :meth:`state_dict`): p_mu (D,), p_nu (D,) (coefficients of λ/a, i.e. in
    standardised units), the update count (it seeds the minibatch sampler), the
    standardisation of the last update (center (d,), input_scale, cost_scale a) and the score
    offset E_ν λ2ᶜ. Adam's moments are reset at every update, so they are not state.
    """

    def __init__(
        self,
        input_dim: int,
        gamma: float = 1.0,
        cost: str = "sqeuclidean",
        num_features: int = 1000,
        steps: int = 100,
        seed: int = 0,
        *,
        bandwidth: float = BANDWIDTH,
        lr: float = LR,
        beta1: float = 0.9,
        beta2: float = 0.999,
        eps: float = 1e-8,
        max_pairs: int = MAX_PAIRS,
        batch_size: int = BATCH_SIZE,
        warm_start: str | bool = "relative",
        relative_gamma: bool = False,
        fit_points: int = 0,
    ) -> None:
        if int(input_dim) != input_dim or input_dim < 1:
            raise ValueError(f"input_dim must be a positive integer, got {input_dim!r}")
        if int(num_features) != num_features or num_features < 1:
            raise ValueError(f"num_features must be a positive integer, got {num_features!r}")
        if int(steps) != steps or steps < 0:
            raise ValueError(f"steps must be a non-negative integer, got {steps!r}")
        for name, val in (("bandwidth", bandwidth), ("lr", lr)):
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be a finite positive number, got {val!r}")
        if not (0.0 <= beta1 < 1.0 and 0.0 <= beta2 < 1.0 and eps > 0):
            raise ValueError("Adam constants need 0 <= beta1, beta2 < 1 and eps > 0")
        if max_pairs < 1 or batch_size < 1:
            raise ValueError("max_pairs and batch_size must be positive")
        if int(fit_points) != fit_points or fit_points < 0:
            raise ValueError(f"fit_points must be a non-negative integer, got {fit_points!r}")
        self.input_dim = int(input_dim)
        self.gamma = check_gamma(gamma)
        self.cost = check_cost(cost)
        self.num_features = int(num_features)
        self.steps = int(steps)
        self.seed = int(seed)
        self.bandwidth = float(bandwidth)
        self.lr = float(lr)
        self.max_pairs = int(max_pairs)
        self.batch_size = int(batch_size)
        self.warm_start = _warm_start_mode(warm_start)
        self.relative_gamma = bool(relative_gamma)
        self.fit_points = int(fit_points)
        self._features = unit_features(self.input_dim, self.num_features, self.seed)
        self._params = np.zeros(2 * self.num_features)  # (p_μ, p_ν)
        self._adam = Adam(2 * self.num_features, lr, float(beta1), float(beta2), float(eps))
        self.num_updates = 0
        self.frame: Frame | None = None
        self.cost_scale = 1.0
        self.offset = 0.0
        self.last_value = 0.0
        self.kept = "none"  # which candidate the last update kept: ascent, start or zero
        self._last_x: np.ndarray | None = None
        self._last_lambda1: np.ndarray | None = None

    @classmethod
    def from_config(cls, cfg: Any, input_dim: int) -> WassersteinRegularizer:
        """The regulariser of a run config (:class:`bges.config.Config`): its γ, cost,
        random features, dual steps and seed."""
        return cls(
            input_dim,
            gamma=cfg.gamma,
            relative_gamma=cfg.relative_gamma,
            cost=cfg.cost,
            num_features=cfg.num_features,
            steps=cfg.dual_steps,
            seed=cfg.seed,
            warm_start=cfg.dual_warm_start,
            fit_points=cfg.dual_fit_points,
        )

    # -- parameters ------------------------------------------------------------------------
    @property
    def p_mu(self) -> np.ndarray:
        """(D,) coefficients of λ1 (standardised units), a view."""
        return self._params[: self.num_features]

    @property
    def p_nu(self) -> np.ndarray:
        """(D,) coefficients of λ2 (standardised units), a view."""
        return self._params[self.num_features :]

    # -- Algorithm 1 -----------------------------------------------------------------------
    def update(self, x: ArrayLike, y: ArrayLike) -> float:
        """Warm-started Algorithm 1 on μ = x, ν = y; returns the WD_γ estimate (cost units).

        Args:
            x: (n, d) embeddings of the perturbed policies (μ).
            y: (m, d) reference embeddings (ν), e.g. of the previous policies.

        With ``fit_points`` = K > 0, a side of more than K points is subsampled to K first
        (the dual, the estimate and the score offset are then those of the subsample).

        Returns:
            ``a · (E_μ λ1 − E_ν λ2ᶜ)`` at the final p (see the module docstring): a lower
            bound on WD_γ(μ, ν) in cost units, tight up to the optimisation's progress.
        """
        x, y, rng = self._fit_inputs(x, y)
        prob = self._prepare(x, y, rng)
        self._solve(prob, x, rng)
        return self.last_value

    # -- the same update in two halves (the pipelined master, ``dual_pipeline``) ----------
    def begin_update(
        self, x: ArrayLike, y: ArrayLike, refine_steps: int = 0
    ) -> tuple[FitJob, ScoreJob]:
        """What :meth:`update` (x, y) would fit, and the function that scores x meanwhile.

        Nothing here changes this regulariser. The job (:func:`run_fit`, pure) is the fit of
        :meth:`update`; :meth:`finish_update` with its outcome leaves this regulariser as
        :meth:`update` would, bit for bit. The score job (:func:`score_blocks` gives x's
        scores) is λ1 at the start of the ascent — the last fit's coefficients p_{t−1}
        carried into this update's frame (``warm_start``) — less the last fit's score
        offset, in cost units: ``a_t · p_startᵀφ(u_t(x)) − a_{t−1} · offset_{t−1}``; for the
        relative warm start ``a_t · p_start = a_{t−1} · p_{t−1}``, so it needs the frame only.
        With ``refine_steps`` = k > 0 it is the λ1 of k ascent steps from that start on this
        update's points (their own cosine schedule, a copy of the update's stream and a fresh
        Adam): a short fit on the critical path, the whole one still the job's.
        """
        x, y, rng = self._fit_inputs(x, y)
        job = FitJob(self.state_dict(), x, y, rng.bit_generator.state)
        const = self.cost_scale * self.offset
        if refine_steps > 0 or self.warm_start != "relative":
            trial = WassersteinRegularizer.from_state(job.state)
            prob = trial._prepare(x, y, rng)
            if refine_steps > 0:
                ascend(prob, trial._params, trial._adam, int(refine_steps), trial.lr,
                       trial.batch_size, rng)  # fmt: skip
            frame, p, a = trial.frame, trial.p_mu.copy(), prob.cost_scale
        else:
            # p·a_{t−1}/a_t in frame t, times a_t: a_{t−1}·p_{t−1}ᵀφ(u_t(x)) — only the frame,
            # the pooled standardisation of this update's points, is needed (no dual problem)
            center, scale = pooled_standardization(x, y)
            frame = Frame.fit(center, scale, x.shape[0] + y.shape[0], self.bandwidth)
            p, a = self.p_mu.copy(), self.cost_scale
        scorer = ScoreJob(frame.center, frame.scale, frame.input_scale, p, a, const,
                          self.input_dim, self.num_features, self.seed)  # fmt: skip
        return job, scorer

    def finish_update(self, outcome: FitOutcome) -> float:
        """Take the fit of :meth:`begin_update`'s job; returns its WD_γ estimate (cost units)."""
        if int(outcome.state["num_updates"]) != self.num_updates + 1:
            raise ValueError(
                f"the fit is of update {outcome.state['num_updates']}, not {self.num_updates + 1}"
            )
        self.load_state_dict(outcome.state)
        return self.last_value

    @classmethod
    def from_state(cls, state: dict) -> WassersteinRegularizer:
        """A regulariser with the :meth:`state_dict` ``state``."""
        reg = cls(int(state["input_dim"]), num_features=int(state["num_features"]),
                  seed=int(state["seed"]))  # fmt: skip
        reg.load_state_dict(state)
        return reg

    # -- the parts of an update ------------------------------------------------------------
    def _fit_inputs(self, x: ArrayLike, y: ArrayLike):
        """The checked points the update fits on (``fit_points``' subsample), float64, and its
        stream. The subsample is drawn before the conversion to float64 (it depends only on
        the sizes), so a large reference set is not converted whole every iteration; y may be
        a list of (m_i, d) parts, ν as BGES keeps it (one per previous iteration), which is
        then never concatenated whole."""
        rng = np.random.default_rng([self.seed, self.num_updates])
        x = validate_points(x, "x", convert=False)
        parts = [
            validate_points(z, "y", convert=False) for z in (y if isinstance(y, list) else [y])
        ]
        for z in (x, *parts):
            if z.shape[1] != self.input_dim:
                raise ValueError(
                    f"expected embeddings of dimension {self.input_dim}, got {z.shape[1]}"
                )
        if self.fit_points:
            x = _subsample(x, self.fit_points, rng)
            y = _subsample_parts(parts, self.fit_points, rng)
        else:
            y = parts[0] if len(parts) == 1 else np.concatenate(parts)
        return np.asarray(x, np.float64), np.asarray(y, np.float64), rng

    def _prepare(self, x: np.ndarray, y: np.ndarray, rng: np.random.Generator) -> DualProblem:
        """The update's frame and dual problem; p set to the warm start (Alg. 7)."""
        center, scale = pooled_standardization(x, y)
        frame = self.frame
        relative = self.warm_start == "relative"
        if frame is None or relative or not frame.holds(center, scale):
            frame = Frame.fit(center, scale, x.shape[0] + y.shape[0], self.bandwidth)
        prob = DualProblem(
            x,
            y,
            frame=frame,
            features=self._features,
            cost=self.cost,
            gamma=self.gamma,
            max_pairs=self.max_pairs,
            rng=rng,
            relative_gamma=self.relative_gamma,
        )
        if self.warm_start == "none":
            self._params[:] = 0.0
        elif relative and self.num_updates > 0 and prob.cost_scale > 0 and self.cost_scale > 0:
            self._params *= self.cost_scale / prob.cost_scale  # same values, new frame
        elif self.num_updates > 0 and self._params.any():
            self._carry_over(frame, prob.cost_scale, np.concatenate([x, y]), rng)
        self.frame = frame
        return prob

    def _solve(self, prob: DualProblem, x: np.ndarray, rng: np.random.Generator) -> None:
        """Algorithm 1's ascent from the warm start, and the state it leaves."""
        value, offset, lambda1, self.kept = solve(
            prob, self._params, self._adam, self.steps, self.batch_size, rng, self.lr
        )
        self.cost_scale = prob.cost_scale
        self.offset = offset
        self.num_updates += 1
        self.last_value = float(prob.cost_scale * value)
        self._last_x = x.copy() if lambda1 is not None else None
        self._last_lambda1 = lambda1

    def _carry_over(
        self, frame: Frame, cost_scale: float, points: np.ndarray, rng: np.random.Generator
    ) -> None:
        """Keep λ1, λ2 the same functions (in cost units) for the warm start of an update.

        λ = a·pᵀφ(u): when only the cost scale a moves, p·a_old/a_new is exact. When the data
        has left the old frame, p is re-fitted in the new one by least squares (the minimum-
        norm solution when there are fewer points than features), so that λ1 and λ2 keep their
        values at ``points`` (this update's x ∪ y, at most ``_TRANSFER_POINTS`` of them).
        """
        ratio = self.cost_scale / cost_scale if cost_scale > 0 and self.cost_scale > 0 else 1.0
        if frame is self.frame:
            self._params *= ratio
            return
        if points.shape[0] > _TRANSFER_POINTS:
            points = points[sample_indices(rng, points.shape[0], _TRANSFER_POINTS)]
        size = self.num_features
        old = self._features(self.frame.feature_inputs(points))
        targets = ratio * (old @ self._params.reshape(2, size).T)  # (N, 2): λ1, λ2
        new = self._features(frame.feature_inputs(points))
        with threadpool_limits(1):  # LAPACK's result must not depend on the thread count
            solution = np.linalg.lstsq(new, targets, rcond=None)[0]  # (D, 2)
        self._params[:size] = solution[:, 0]
        self._params[size:] = solution[:, 1]

    @property
    def flat(self) -> bool:
        """True when λ1 ≡ 0 (p_μ = 0 was kept): every WD score ties, β has no effect."""
        return not self.p_mu.any()

    def lambda1(self, x: ArrayLike) -> np.ndarray:
        """λ1(x) = a·p_μᵀφ(u), the test function on μ's side, (n,) in cost units."""
        return self._test_function(x, self.p_mu)

    def lambda2(self, y: ArrayLike) -> np.ndarray:
        """λ2(y) = a·p_νᵀφ(u), the random-feature test function on ν's side, (m,) in cost units.

        (Scores use its soft c-transform on ν's support instead; see the module docstring.)
        """
        return self._test_function(y, self.p_nu)

    def _test_function(self, z: ArrayLike, p: np.ndarray) -> np.ndarray:
        z = validate_points(z, "z")
        if z.shape[1] != self.input_dim:
            raise ValueError(f"expected embeddings of dimension {self.input_dim}, got {z.shape[1]}")
        if self.frame is None:
            return np.zeros(z.shape[0])
        return self.cost_scale * (self._features(self.frame.feature_inputs(z)) @ p)

    def scores(self, x: ArrayLike) -> np.ndarray:
        """Per-perturbed-policy WD scores (Eq. 5 with the current λ1, λ2; Alg. 7 step 5).

        ``score_k = a · (λ1(x_k) − E_ν λ2ᶜ)``: the dual's μ-integrand at x_k, with λ1 = p_μᵀφ
        and the reference term E_ν λ2ᶜ of the last :meth:`update` (for which the
        log-partition term is 0, see the module docstring). For that update's x the scores
        average exactly to the returned estimate. Larger = farther from the reference set
        (λ1 is the potential that charges μ's mass for its transport to ν).

        Args:
            x: (n, d) embeddings.

        Returns:
            (n,) float64 scores in cost units.
        """
        if self.num_updates == 0:
            raise RuntimeError("call update(x, y) before scores(x)")
        x = validate_points(x, "x")
        if x.shape[1] != self.input_dim:
            raise ValueError(f"expected embeddings of dimension {self.input_dim}, got {x.shape[1]}")
        if (
            self._last_x is not None
            and x.shape == self._last_x.shape
            and np.array_equal(x, self._last_x)
        ):
            lambda1 = self._last_lambda1
        else:
            u = self.frame.feature_inputs(x)
            lambda1 = _lambda(None, u, np.arange(x.shape[0]), self.p_mu, self._features)
        return self.cost_scale * (lambda1 - self.offset)

    # -- checkpoints -----------------------------------------------------------------------
    _FEATURE_KEYS = ("input_dim", "num_features", "seed")

    def state_dict(self) -> dict[str, np.ndarray | float | int | str]:
        """Everything needed to continue bit-for-bit: arrays and JSON-able scalars only.

        The feature map is not stored; it is rebuilt from (seed, input_dim, num_features).
        """
        frame = self.frame
        return {
            "kind": "wd",
            "input_dim": self.input_dim,
            "num_features": self.num_features,
            "seed": self.seed,
            "gamma": self.gamma,
            "cost": self.cost,
            "steps": self.steps,
            "bandwidth": self.bandwidth,
            "lr": self.lr,
            "beta1": self._adam.beta1,
            "beta2": self._adam.beta2,
            "eps": self._adam.eps,
            "max_pairs": self.max_pairs,
            "batch_size": self.batch_size,
            "warm_start": self.warm_start,
            "relative_gamma": int(self.relative_gamma),
            "fit_points": self.fit_points,
            "p_mu": self.p_mu.copy(),
            "p_nu": self.p_nu.copy(),
            "num_updates": self.num_updates,
            # the feature frame; frame_scale 0 = none yet
            "center": np.zeros(self.input_dim) if frame is None else frame.center.copy(),
            "frame_scale": 0.0 if frame is None else frame.scale,
            "input_scale": 1.0 if frame is None else frame.input_scale,
            "cost_scale": self.cost_scale,
            "kept": self.kept,
            "offset": self.offset,
            "last_value": self.last_value,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict`; the feature-defining keys must match this instance."""
        # a state saved before `fit_points` existed fitted on every point
        missing = [k for k in self.state_dict() if k not in state and k != "fit_points"]
        if missing:
            raise ValueError(f"state dict lacks keys {missing}")
        if state["kind"] != "wd":
            raise ValueError(f"state dict is for a {state['kind']!r} regularizer, not 'wd'")
        for key in self._FEATURE_KEYS:
            if int(state[key]) != getattr(self, key):
                raise ValueError(
                    f"state dict has {key}={state[key]!r}, this regularizer {getattr(self, key)!r}"
                )
        size = self.num_features
        arrays = {}
        for key, shape in (
            ("p_mu", (size,)),
            ("p_nu", (size,)),
            ("center", (self.input_dim,)),
        ):
            arr = np.asarray(state[key], dtype=np.float64)
            if arr.shape != shape:
                raise ValueError(
                    f"state dict entry {key!r} has shape {arr.shape}, expected {shape}"
                )
            arrays[key] = arr
        self.gamma = check_gamma(float(state["gamma"]))
        self.cost = check_cost(str(state["cost"]))
        self.steps = int(state["steps"])
        self.bandwidth = float(state["bandwidth"])
        self.lr = float(state["lr"])
        self.max_pairs = int(state["max_pairs"])
        self.batch_size = int(state["batch_size"])
        self._adam = Adam(
            2 * size, self.lr, float(state["beta1"]), float(state["beta2"]), float(state["eps"])
        )
        self.warm_start = _warm_start_mode(state["warm_start"])
        self.relative_gamma = bool(state["relative_gamma"])
        self.fit_points = int(state.get("fit_points", 0))
        self._params[:size] = arrays["p_mu"]
        self._params[size:] = arrays["p_nu"]
        self.num_updates = int(state["num_updates"])
        frame_scale = float(state["frame_scale"])
        self.frame = None
        if frame_scale > 0:
            self.frame = Frame(arrays["center"].copy(), frame_scale, float(state["input_scale"]))
        self.kept = str(state["kept"])
        self.cost_scale = float(state["cost_scale"])
        self.offset = float(state["offset"])
        self.last_value = float(state["last_value"])
        self._last_x = None
        self._last_lambda1 = None
