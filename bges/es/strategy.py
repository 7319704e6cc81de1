"""Behavior-Guided ES (Algorithm 7) as an ask/tell object that runs in one process.

One iteration, following Alg. 7 step by step::

    ask = strategy.ask()        # 1. ε_1 … ε_n as noise-table indices (antithetic ± pairs)
    results = rollout_ask(...)  # 2–3. roll out θ_t ± σε_k, embed each trajectory (BEM Φ);
                                #      also roll out θ_t itself (R_t and its embedding)
    result = strategy.tell(ask, results)
                                # 4. update λ1, λ2 by Alg. 1 with μ = this iteration's
                                #    perturbed embeddings and ν = the reference set
                                # 5. score each perturbed policy: WD_k (Eq. 5, current λ's)
                                # 6. θ_{t+1} = θ_t + η ∇, ∇ = (1/nσ) Σ_k [(1−β) R̃_k + β W̃D_k] ε_k

(:func:`bges.es.rollout.rollout_ask` does steps 2–3 in this process; the service does them
on Ray workers.) The reference set ν is made of the embeddings of the previous ``num_prev``
policies (default 2, B.2): for each earlier iteration, the embeddings of its perturbed
policies and of its unperturbed θ. Before any history exists (t = 0) it is the embedding of
θ_0 itself (Alg. 7, "Initialize"). For imitation (β < 0) a fixed set of expert embeddings
replaces it.

The roles of μ and ν depart from step 4 as printed, which fits λ1, λ2 between iteration
t − 1's perturbations (μ) and iteration t's (ν) and then scores WD(P_{π_t^k}, P_{π_t}): the
scores are λ1 at each perturbed policy's embedding, so λ1 must be the potential of the
measure the perturbations live in (μ = this iteration's), and ν the set the repulsion (or
attraction) is measured against — the previous policies of B.2 ("we used the previous 2
policies") or the expert. Then score_k grows with the cost of transporting x_k to ν.

With ``embedding_norm = "expert"`` every embedding is first standardised per coordinate by
the expert set's mean and standard deviation; with ``"obs"`` (for the ``states`` and
``final_state`` embeddings) each observation in it by the running observation mean and
standard deviation the policy is normalised with (:func:`behaviour_space`). β follows
``beta_schedule`` (:mod:`bges.common.schedules`).

Rewards and WD scores are shaped separately (centered ranks by default, see
:func:`bges.es.bges_fitness`) so that β trades two terms of the same scale. A perturbation
pair whose return or embedding is not finite is dropped from the update and counted.

Everything is deterministic in ``cfg.seed``: the noise indices, env seeds and the
test-function features all come from seeded generators whose state is checkpointed.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import numpy as np
from threadpoolctl import threadpool_limits

from bges.behavior.embeddings import Standardizer
from bges.behavior.regularizers import Regularizer, regularizer_for
from bges.behavior.wasserstein import FitJob, FitOutcome, ScoreJob, run_fit, score_blocks
from bges.common.config import Config
from bges.common.optim import make_optimizer
from bges.common.records import IterationResult
from bges.common.running_stat import RunningStat
from bges.common.schedules import make_beta_schedule
from bges.es.estimator import antithetic_gradient, bges_fitness
from bges.es.noise import NoiseTable
from bges.es.rollout import Ask, Results

# the ask and its results live with the rollouts (bges.es.rollout); imported here as in 0.2
__all__ = ["BGES", "Ask", "Results", "behaviour_space"]


def _identity(z: np.ndarray) -> np.ndarray:
    return z


def behaviour_space(
    cfg: Config,
    expert: np.ndarray | None,
    obs_stat: RunningStat | None = None,
    embed_dim: int = 0,
) -> Callable[[np.ndarray], np.ndarray]:
    """The map applied to every embedding ``(..., k)`` (μ's and ν's) before the regulariser.

    ``embedding_norm = "expert"``: a :class:`~bges.behavior.embeddings.Standardizer` fitted on the
    expert set ``(m, k)``, so each coordinate of Φ counts in units of the expert's spread;
    ``"obs"``: each of the ``embed_dim`` / obs_dim observations in Φ standardised by
    ``obs_stat``'s mean and std ``(obs_dim,)`` (the running statistics, whatever
    ``obs_norm`` says; the identity before any data); ``"none"``: the identity. The
    ``"obs"`` map moves with the statistics, so :class:`BGES` rebuilds it every iteration
    and maps the stored (raw) reference set again. Saved embeddings stay raw; replays apply
    this map again.
    """
    if cfg.embedding_norm == "none":
        return _identity
    if cfg.embedding_norm == "obs":
        if obs_stat is None:
            raise ValueError("embedding_norm = 'obs' needs the running observation statistics")
        return Standardizer.per_observation(*obs_stat.normalization(), embed_dim)
    if expert is None:
        raise ValueError("embedding_norm = 'expert' needs the expert's embeddings")
    return Standardizer.fit(expert)


class BGES:
    """Alg. 7 with explicit state. ``cfg`` is a validated :class:`Config`."""

    def __init__(
        self,
        cfg: Config,
        num_params: int,
        obs_dim: int,
        noise: NoiseTable,
        theta0: np.ndarray | None = None,
        expert_embeddings: np.ndarray | None = None,
    ):
        self.cfg = cfg
        self.noise = noise
        self.beta_max = cfg.effective_beta
        self.schedule = make_beta_schedule(cfg)
        self.rng = np.random.default_rng(cfg.seed)
        self.theta = np.zeros(num_params) if theta0 is None else np.array(theta0, np.float64)
        self.optimizer = make_optimizer(cfg.optimizer, num_params, cfg.lr, cfg.l2)
        self.obs_stat = RunningStat.zeros(obs_dim)
        self.iteration = 0
        self.timesteps_total = 0
        self.dropped_pairs_total = 0
        self.reference: deque[np.ndarray] = deque(maxlen=cfg.num_prev)
        self.expert = None if expert_embeddings is None else np.asarray(expert_embeddings)
        # a fixed map (the expert is mapped once), or None for "obs", whose map follows the
        # observation statistics and is applied to the raw reference set every iteration
        self.fixed_space = None
        if cfg.embedding_norm != "obs":
            self.fixed_space = behaviour_space(cfg, self.expert)
            if self.expert is not None:
                self.expert = self.fixed_space(self.expert)
        self.regularizer: Regularizer | None = None  # built once the embedding size is known
        # dual_pipeline: iteration t scores with p_{t−1} and leaves λ_t's fit as a job
        self._wd = cfg.regularizer == "wd"
        self.pipeline = bool(cfg.dual_pipeline) and self._wd
        self.pending_fit: FitJob | None = None
        # who scores a pipelined iteration's embeddings (x (n, d) → (n,)): here, block by
        # block; the service's master hands the blocks to its workers, with the same result
        self.score: Callable[[ScoreJob, np.ndarray], np.ndarray] = score_blocks
        self._spearman = float("nan")  # of the fit finished at the start of this tell

    # --- ask -------------------------------------------------------------------------
    def ask(self) -> Ask:
        """Step 1 of Alg. 7: draw ε_k as noise indices, plus env seeds for the rollouts."""
        cfg = self.cfg
        indices = self.noise.sample_indices(self.rng, cfg.num_pairs)
        seeds = self.rng.integers(0, 2**31 - 1, size=cfg.num_pairs + cfg.eval_episodes)
        mean, std = self.normalization()
        return Ask(
            iteration=self.iteration,
            theta=self.theta.copy(),
            sigma=cfg.sigma,
            indices=indices,
            env_seeds=seeds[: cfg.num_pairs],
            eval_seeds=seeds[cfg.num_pairs :],
            obs_mean=mean,
            obs_std=std,
            chunk_pairs=cfg.chunk_pairs,
        )

    def normalization(self) -> tuple[np.ndarray, np.ndarray]:
        """(mean, std) applied to observations, ``(obs_dim,)`` each; identity without data."""
        return self.obs_stat.normalization(self.cfg.obs_norm)

    # --- tell ------------------------------------------------------------------------
    def _reference_set(self, eval_embeddings: np.ndarray, parts: bool = False):
        """ν: expert embeddings, else the previous k policies', else θ_t's own (t = 0);
        ``parts``: the previous policies' as the list of their arrays (the WD subsamples
        them without concatenating them)."""
        if self.expert is not None:
            return self.expert
        if self.reference:
            return list(self.reference) if parts else np.concatenate(list(self.reference))
        return eval_embeddings

    def _ensure_regularizer(self, embed_dim: int) -> None:
        if self.regularizer is None:
            self.regularizer = regularizer_for(self.cfg, embed_dim)

    def tell(self, ask: Ask, res: Results) -> IterationResult:
        """Steps 4–6 of Alg. 7 for the results of ``ask``; returns the iteration's metrics.

        BLAS runs on one thread here, whatever the process was given: a multi-threaded BLAS
        splits some sums (the dual's matrix–vector products) by its thread count, so θ
        would depend on it. One thread is also what the service's master has (a 0-CPU Ray
        actor), so this loop in a library and the service give θ bit for bit."""
        with threadpool_limits(limits=1, user_api="blas"):
            return self._tell(ask, res)

    def finish_fit(self, outcome: FitOutcome) -> None:
        """Take the outcome of :attr:`pending_fit` (``dual_pipeline``), run anywhere
        (:func:`bges.behavior.wasserstein.run_fit`); :meth:`tell` runs it here if nobody did."""
        if self.pending_fit is None:
            raise ValueError("no fit is pending")
        self.regularizer.finish_update(outcome)
        self.pending_fit = None
        self._spearman = outcome.spearman

    def _tell(self, ask: Ask, res: Results) -> IterationResult:
        cfg = self.cfg
        if ask.iteration != self.iteration:
            raise ValueError(f"results are for iteration {ask.iteration}, not {self.iteration}")
        if self.pending_fit is not None:  # λ_{t−1}, if no fitter took the job
            self.finish_fit(run_fit(self.pending_fit))
        spearman, self._spearman = self._spearman, float("nan")
        pairs, _, embed_dim = res.embeddings.shape
        finite = np.isfinite(res.returns).all(axis=1) & np.isfinite(res.embeddings).all(axis=(1, 2))
        dropped = int(pairs - finite.sum())
        every = bool(finite.all())  # then no copies
        returns = res.returns if every else res.returns[finite]
        embeddings = res.embeddings if every else res.embeddings[finite]
        eval_return = float(np.mean(res.eval_returns))

        beta = self.schedule.step(self.iteration, eval_return)
        wd_scores, wd_estimate = None, 0.0
        if self.beta_max != 0.0 and returns.shape[0] > 0:
            self._ensure_regularizer(embed_dim)
            space = self.fixed_space
            nu = self._reference_set(res.eval_embeddings, parts=self._wd and space is not None)
            if space is None:  # the statistics this iteration's ask normalised with
                space = behaviour_space(cfg, self.expert, self.obs_stat, embed_dim)
                nu = space(nu)
            x = space(embeddings.reshape(-1, embed_dim))  # μ: the n policies' Φ(τ_k)
            if self.pipeline and self.regularizer.num_updates > 0:
                # step 5 with p_{t−1} in this iteration's frame; step 4 left as a job
                self.pending_fit, scorer = self.regularizer.begin_update(
                    x, nu, refine_steps=cfg.dual_pipeline_refine
                )
                scores = self.score(scorer, x)
                wd_estimate = float(self.regularizer.last_value)  # λ_{t−1}'s
            else:
                wd_estimate = float(self.regularizer.update(x, nu))  # step 4 (Alg. 1)
                scores = self.regularizer.scores(x)  # step 5 (Eq. 5)
            wd_scores = scores.reshape(-1, 2)

        grad = np.zeros_like(self.theta)
        if returns.shape[0] > 0:  # step 6
            fitness = bges_fitness(returns, wd_scores, beta, cfg.fitness_shaping, eval_return)
            eps = self.noise.rows(ask.indices[finite])
            grad = antithetic_gradient(fitness, eps, cfg.sigma)
            self.theta = self.optimizer.step(self.theta, grad)

        # bookkeeping: observation statistics (pair order), reference set, counters
        for packed in res.obs_stats[finite].reshape(-1, res.obs_stats.shape[-1]):
            self.obs_stat = self.obs_stat.merge(RunningStat.from_array(packed))
        if embeddings.shape[0] > 0:
            self.reference.append(
                np.concatenate([embeddings.reshape(-1, embed_dim), res.eval_embeddings])
            )
        steps = int(res.lengths.sum() + res.eval_lengths.sum())
        self.timesteps_total += steps
        self.dropped_pairs_total += dropped
        self.iteration += 1
        return IterationResult(
            iteration=ask.iteration + 1,
            timesteps_total=self.timesteps_total,
            timesteps=steps,
            eval_return=eval_return,
            reward_mean=float(returns.mean()) if returns.size else float("nan"),
            reward_max=float(returns.max()) if returns.size else float("nan"),
            wd_estimate=wd_estimate,
            wd_flat=int(wd_scores is not None and bool(np.ptp(wd_scores) == 0.0)),
            score_spearman=spearman if self.pipeline else None,
            grad_norm=float(np.linalg.norm(grad)),
            beta=beta,
            dropped_pairs=dropped,
        )

    @property
    def beta(self) -> float:
        """β of the last update (see :mod:`bges.common.schedules`)."""
        return self.schedule.beta

    # --- checkpoint state ------------------------------------------------------------
    def state_dict(self) -> dict:
        """All state as arrays and JSON-able values (no pickle); see
        :mod:`bges.common.checkpoint`."""
        state = {
            "theta": self.theta.copy(),
            "iteration": self.iteration,
            "timesteps_total": self.timesteps_total,
            "dropped_pairs_total": self.dropped_pairs_total,
            "rng": self.rng.bit_generator.state,
            "optimizer": self.optimizer.state_dict(),
            "obs_stat": self.obs_stat.to_array(),
            "reference": [r.copy() for r in self.reference],
            "regularizer": None if self.regularizer is None else self.regularizer.state_dict(),
            "embed_dim": None,
            # dual_pipeline: the fit of λ_t not yet taken (its job; the state is "regularizer")
            "pending_fit": None,
            **self.schedule.state_dict(),  # beta, best_return, stagnation
        }
        if self.pending_fit is not None:
            job = self.pending_fit
            state["pending_fit"] = {"x": job.x.copy(), "y": job.y.copy(), "rng": job.rng}
        if self.regularizer is not None:
            state["embed_dim"] = int(self.regularizer.input_dim)
        return state

    def load_state_dict(self, state: dict) -> None:
        self.theta = np.array(state["theta"], dtype=np.float64)
        self.iteration = int(state["iteration"])
        self.timesteps_total = int(state["timesteps_total"])
        self.dropped_pairs_total = int(state["dropped_pairs_total"])
        self.schedule.load_state_dict(state)
        self.rng.bit_generator.state = state["rng"]
        self.optimizer.load_state_dict(state["optimizer"])
        self.obs_stat = RunningStat.from_array(np.asarray(state["obs_stat"]))
        self.reference = deque(
            (np.asarray(r) for r in state["reference"]), maxlen=self.cfg.num_prev
        )
        self.regularizer = None
        if state.get("regularizer") is not None:
            self._ensure_regularizer(int(state["embed_dim"]))
            self.regularizer.load_state_dict(state["regularizer"])
        self.pending_fit = None
        pending = state.get("pending_fit")
        if pending is not None:
            self.pending_fit = FitJob(
                self.regularizer.state_dict(),
                np.asarray(pending["x"], np.float64),
                np.asarray(pending["y"], np.float64),
                pending["rng"],
            )
