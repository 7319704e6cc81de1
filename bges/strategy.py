"""Behavior-Guided ES (Algorithm 7) as an ask/tell object that runs in one process.

One iteration, following Alg. 7 step by step::

    ask = strategy.ask()        # 1. ε_1 … ε_n as noise-table indices (antithetic ± pairs)
    results = evaluate(ask)     # 2–3. roll out θ_t ± σε_k, embed each trajectory (BEM Φ);
                                #      also roll out θ_t itself (R_t and its embedding)
    info = strategy.tell(results)
                                # 4. update λ1, λ2 by Alg. 1 with μ = this iteration's
                                #    perturbed embeddings and ν = the reference set
                                # 5. score each perturbed policy: WD_k (Eq. 5, current λ's)
                                # 6. θ_{t+1} = θ_t + η ∇, ∇ = (1/nσ) Σ_k [(1−β) R̃_k + β W̃D_k] ε_k

The reference set ν is made of the embeddings of the previous ``num_prev`` policies
(default 2, B.2): for each earlier iteration, the embeddings of its perturbed policies and
of its unperturbed θ. Before any history exists (t = 0) it is the embedding of θ_0 itself
(Alg. 7, "Initialize"). For imitation (β < 0) a fixed set of expert embeddings replaces it.
With ``embedding_norm = "expert"`` every embedding is first standardised per coordinate by
the expert set's mean and standard deviation; with ``"obs"`` (for the ``states`` and
``final_state`` embeddings) each observation in it by the running observation mean and
standard deviation the policy is normalised with, so every state variable counts in units
of its own spread (:func:`behaviour_space`).

With ``beta_schedule = "linear"`` β is annealed, β_t = β·max(0, 1 − t/``beta_decay_iters``):
strong repulsion while the search is young, plain ES after ``beta_decay_iters``, so a
policy that has left a trap is no longer pushed on by the repulsion.

With ``beta_schedule = "adaptive"`` β moves within [0, cfg.beta] in the spirit of NSRA-ES
(Conti et al. 2018): it starts at 0 (plain ES), rises by ``beta_step`` each time the eval
return R_t has not set a new best for ``beta_patience`` iterations (stuck: explore), and
falls by ``beta_step`` at every new best (progress: exploit). The test functions are
updated every iteration either way, so they are warm when β turns positive.

Rewards and WD scores are shaped separately (centered ranks by default, see
:func:`bges.es.bges_fitness`) so that β trades two terms of the same scale. A perturbation
pair whose return or embedding is not finite is dropped from the update and counted.

Everything is deterministic in ``cfg.seed``: the noise indices, env seeds and the
test-function features all come from seeded generators whose state is checkpointed.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from bges.config import Config
from bges.embeddings import Standardizer
from bges.es import antithetic_gradient, bges_fitness
from bges.noise import NoiseTable
from bges.optim import make_optimizer
from bges.policies import RunningStat
from bges.regularizers import Regularizer, regularizer_for


def _identity(z: np.ndarray) -> np.ndarray:
    return z


def behaviour_space(
    cfg: Config,
    expert: np.ndarray | None,
    obs_stat: RunningStat | None = None,
    embed_dim: int = 0,
) -> Callable[[np.ndarray], np.ndarray]:
    """The map applied to every embedding ``(..., k)`` (μ's and ν's) before the regulariser.

    ``embedding_norm = "expert"``: a :class:`~bges.embeddings.Standardizer` fitted on the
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


@dataclass(frozen=True)
class Ask:
    """What the evaluators need for one iteration; no noise vectors, only indices."""

    iteration: int
    theta: np.ndarray  # (P,) float64, θ_t
    sigma: float
    indices: np.ndarray  # (pairs,) int64 noise-table start indices of ε_k
    env_seeds: np.ndarray  # (pairs,) int64, one env seed per ± pair (common random numbers)
    eval_seeds: np.ndarray  # (eval_episodes,) int64 env seeds for rolling out θ_t itself
    obs_mean: np.ndarray  # (obs_dim,) normalisation frozen for this iteration
    obs_std: np.ndarray  # (obs_dim,)

    @property
    def num_pairs(self) -> int:
        return int(self.indices.shape[0])


@dataclass
class Results:
    """What the evaluators return for one :class:`Ask`, in pair order.

    ``obs_stats`` holds one packed :class:`RunningStat` per rollout (``(pairs, 2, 2d+1)``);
    they are merged in pair order so the result does not depend on arrival order.
    """

    rewards: np.ndarray  # (pairs, 2) returns of θ + σε_k (col 0) and θ − σε_k (col 1)
    lengths: np.ndarray  # (pairs, 2) episode lengths
    embeddings: np.ndarray  # (pairs, 2, k) float32 Φ(τ)
    obs_stats: np.ndarray  # (pairs, 2, 2·obs_dim + 1)
    eval_rewards: np.ndarray  # (eval_episodes,) returns of θ_t
    eval_lengths: np.ndarray  # (eval_episodes,)
    eval_embeddings: np.ndarray  # (eval_episodes, k)


@dataclass
class TellInfo:
    iteration: int
    eval_return: float
    reward_mean: float
    reward_max: float
    wd_mean: float  # mean WD score of the perturbed policies against ν (0 for ES)
    wd_estimate: float  # set-level estimate after the test-function update
    grad_norm: float
    beta: float  # β used for this update (changes with beta_schedule "linear" / "adaptive")
    # 1 when every perturbed policy got the same behaviour score, so the β term carried no
    # signal (for the WD: the dual update kept p = 0, λ1 ≡ 0); 0 otherwise and for ES
    wd_flat: int
    timesteps: int
    dropped_pairs: int
    extra: dict = field(default_factory=dict)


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
        self.adaptive = cfg.beta_schedule == "adaptive" and self.beta_max > 0
        self.beta = 0.0 if self.adaptive else self.beta_max
        self.best_return = -np.inf
        self.stagnation = 0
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
        )

    def normalization(self) -> tuple[np.ndarray, np.ndarray]:
        """(mean, std) applied to observations, ``(obs_dim,)`` each; identity without data."""
        return self.obs_stat.normalization(self.cfg.obs_norm)

    # --- tell ------------------------------------------------------------------------
    def _reference_set(self, eval_embeddings: np.ndarray) -> np.ndarray:
        """ν: expert embeddings, else the previous k policies', else θ_t's own (t = 0)."""
        if self.expert is not None:
            return self.expert
        if self.reference:
            return np.concatenate(list(self.reference))
        return eval_embeddings

    def _ensure_regularizer(self, embed_dim: int) -> None:
        if self.regularizer is None:
            self.regularizer = regularizer_for(self.cfg, embed_dim)

    def tell(self, ask: Ask, res: Results) -> TellInfo:
        """Steps 4–6 of Alg. 7 for the results of ``ask``; returns the iteration's metrics."""
        cfg = self.cfg
        if ask.iteration != self.iteration:
            raise ValueError(f"results are for iteration {ask.iteration}, not {self.iteration}")
        pairs, _, embed_dim = res.embeddings.shape
        finite = np.isfinite(res.rewards).all(axis=1) & np.isfinite(res.embeddings).all(axis=(1, 2))
        dropped = int(pairs - finite.sum())
        rewards = res.rewards[finite]
        embeddings = res.embeddings[finite]
        eval_return = float(np.mean(res.eval_rewards))

        if self.adaptive:
            self._adapt_beta(eval_return)
        elif cfg.beta_schedule == "linear":
            self.beta = self.beta_max * max(0.0, 1.0 - self.iteration / cfg.beta_decay_iters)
        wd_scores, wd_estimate = None, 0.0
        if self.beta_max != 0.0 and rewards.shape[0] > 0:
            self._ensure_regularizer(embed_dim)
            space, nu = self.fixed_space, self._reference_set(res.eval_embeddings)
            if space is None:  # the statistics this iteration's ask normalised with
                space = behaviour_space(cfg, self.expert, self.obs_stat, embed_dim)
                nu = space(nu)
            x = space(embeddings.reshape(-1, embed_dim))  # μ: the n policies' Φ(τ_k)
            wd_estimate = float(self.regularizer.update(x, nu))  # step 4 (Alg. 1)
            wd_scores = self.regularizer.scores(x).reshape(-1, 2)  # step 5 (Eq. 5)

        grad = np.zeros_like(self.theta)
        if rewards.shape[0] > 0:  # step 6
            fitness = bges_fitness(rewards, wd_scores, self.beta, cfg.fitness_shaping, eval_return)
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
        return TellInfo(
            iteration=ask.iteration,
            eval_return=eval_return,
            reward_mean=float(rewards.mean()) if rewards.size else float("nan"),
            reward_max=float(rewards.max()) if rewards.size else float("nan"),
            wd_mean=float(wd_scores.mean()) if wd_scores is not None else 0.0,
            wd_estimate=wd_estimate,
            grad_norm=float(np.linalg.norm(grad)),
            beta=self.beta,
            wd_flat=int(wd_scores is not None and bool(np.ptp(wd_scores) == 0.0)),
            timesteps=steps,
            dropped_pairs=dropped,
        )

    def _adapt_beta(self, eval_return: float) -> None:
        """Adaptive β: down at a new best R_t, up after ``beta_patience`` iterations without."""
        cfg = self.cfg
        if eval_return > self.best_return:
            self.best_return, self.stagnation = eval_return, 0
            self.beta = max(0.0, self.beta - cfg.beta_step)
        else:
            self.stagnation += 1
            if self.stagnation >= cfg.beta_patience:
                self.beta = min(self.beta_max, self.beta + cfg.beta_step)
                self.stagnation = 0

    # --- checkpoint state ------------------------------------------------------------
    def state_dict(self) -> dict:
        """All state as arrays and JSON-able values (no pickle); see :mod:`bges.checkpoint`."""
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
            "beta": self.beta,
            "best_return": float(self.best_return),
            "stagnation": self.stagnation,
        }
        if self.regularizer is not None:
            state["embed_dim"] = int(self.regularizer.input_dim)
        return state

    def load_state_dict(self, state: dict) -> None:
        self.theta = np.array(state["theta"], dtype=np.float64)
        self.iteration = int(state["iteration"])
        self.timesteps_total = int(state["timesteps_total"])
        self.dropped_pairs_total = int(state["dropped_pairs_total"])
        self.beta = float(state.get("beta", self.beta))  # absent before adaptive β
        self.best_return = float(state.get("best_return", -np.inf))
        self.stagnation = int(state.get("stagnation", 0))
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
