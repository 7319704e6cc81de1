"""The policy-gradient family's configurations, ``trpo``, ``ppo``, ``bgpg`` and
``repulsion``: their keys, defaults and rules (no JAX: :mod:`bges.config` registers them
without starting the learner).

All four roll out a Gaussian MLP in ``num_streams`` streams of ``steps_per_iteration``
timesteps in all (:class:`PGKeys`). TRPO, PPO and BGPG share the learner skeleton of
:mod:`bges.pg.learner` (GAE advantages, :class:`LearnerKeys`); TRPO and BGPG fit the value
network by its own Adam (:class:`ValueFitKeys`), PPO in its joint loss, and compare sampled
actions or behaviours by the WD of :class:`ActionWDKeys`. Each recipe is the one of its
shipped config: TRPO the reference implementation's MuJoCo defaults with App. B.1's WD trust
region (``hopper-trpo``), PPO the well-known single-file implementation's (``hopper-ppo``),
BGPG App. B.1's behaviour term on the TRPO batch (``hopper-bgpg``), and the two-policy
repulsion of Alg. 8 App. B.4's (``multigoal``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from bges.behavior.settings import BehaviourKeys, BetaScheduleKeys, DualKeys, WDKeys
from bges.common.config import Config, algorithm
from bges.common.keys import ConfigError, at_least, key, one_of, positive, within
from bges.pg.gaussian import ACTIVATIONS

__all__ = [
    "ActionWDKeys", "BGPGConfig", "BGPG_EMBEDDINGS", "CONSTRAINED_REGIONS", "LearnerKeys",
    "PENALTY_REGIONS", "PGKeys", "PPOConfig", "REGION_KEYS", "RepulsionConfig",
    "SAMPLED_REGIONS", "TRPOConfig", "TRUST_REGIONS", "ValueFitKeys",
]  # fmt: skip

#: trust regions by their kind (:mod:`bges.pg.trust_regions`): a natural step under a
#: constraint, or a penalty on the surrogate's Adam steps
CONSTRAINED_REGIONS = ("kl", "w2_natural", "wd_natural")
PENALTY_REGIONS = ("wd", "w2_gaussian", "kl_penalty", "wd_particles", "none")
TRUST_REGIONS = CONSTRAINED_REGIONS + PENALTY_REGIONS
#: the regions that compare sampled actions on ``wd_states`` of the batch's states
SAMPLED_REGIONS = ("wd_natural", "wd", "w2_gaussian", "wd_particles")
BETA_MEASURES = ("update", "line_searched")
_WD_ESTIMATORS = ("wd", "wd_natural", "wd_particles")  # the sampled actions' WD_γ / S_γ
#: the ``trpo`` keys only some trust regions read (the others ignore them: a plot does not
#: tell runs apart by them, :func:`bges.app.plot.ignored_keys`)
REGION_KEYS: dict[str, tuple[str, ...]] = {
    "max_kl": ("kl",),
    "cg_iters": CONSTRAINED_REGIONS,
    "cg_damping": CONSTRAINED_REGIONS,
    "wd_step": ("w2_natural", "wd_natural"),
    **{k: PENALTY_REGIONS for k in ("policy_steps", "policy_lr", "max_wd", "policy_opt_carry")},
    **{
        k: PENALTY_REGIONS[:-1] for k in ("beta", "beta_target", "beta_target_on", "beta_measure")
    },  # fmt: skip
    **{k: ("wd",) for k in ("wd_dual", "dual_lr", "num_features", "wd_kernel_width")},
    "ao_steps": ("wd",),
    "wd_debias": ("wd", "wd_natural"),
    "wd_whiten": ("wd", "wd_natural", "w2_gaussian", "w2_natural"),
    "wd_states": SAMPLED_REGIONS,
    "wd_action_samples": SAMPLED_REGIONS,
    "sinkhorn_iters": _WD_ESTIMATORS,
    "gamma": _WD_ESTIMATORS,
}
WD_DUALS = ("log_partition", "exp")
BGPG_EMBEDDINGS = ("off_policy", "on_policy")
POLICY_INITS = ("glorot", "orthogonal")


def _finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ConfigError(f"{name} must be finite, got {value}")


def _multiple(cfg: Config, total: str, part: str) -> None:
    a, b = getattr(cfg, total), getattr(cfg, part)
    if not (a >= b and a % b == 0):
        raise ConfigError(f"{total} ({a}) must be a multiple of {part} ({b})")


def _not_adaptive(cfg: Config) -> None:
    if cfg.beta_schedule == "adaptive":
        raise ConfigError(
            f"algo = {cfg.algo!r} takes beta_schedule 'constant' or 'linear', not 'adaptive'"
        )


@dataclass(frozen=True)
class PGKeys(Config):
    """What every policy-gradient algorithm reads: the Gaussian MLP's step, the batch in
    streams, the eval cadence, the learner's threads and compilation cache, the workers'
    tasks."""

    policy: str = key("mlp", "`mlp`: a Gaussian MLP (tanh, or `activation`)")
    policy_lr: float = key(
        3e-4,
        "Adam step of the policy (`trpo`: with a penalty or `none`; `ppo`: its start)",
        check=positive,
    )
    steps_per_iteration: int = key(
        1024, "timesteps per iteration (all streams)", check=at_least(1), compiled=False
    )
    num_streams: int = key(
        8,
        "environment streams the batch is split into (each its own episode)",
        check=at_least(1),
        compiled=False,
    )
    obs_clip: float = key(
        0.0, "clip normalised observations (0 = off)", check=at_least(0), compiled=False
    )
    learner_threads: int = key(
        1,
        "CPU threads of the learner's XLA runtime (0: one per core); its small operations "
        "lose more to hand-offs between threads than they gain",
        check=at_least(0),
        compiled=False,
        results=False,
    )
    jax_cache: bool = key(
        True,
        "keep the learner's compiled JAX programs in `$XDG_CACHE_HOME/bges/jax` (default "
        "`~/.cache/bges/jax`): a later run skips compiling",
        compiled=False,
        results=False,
    )
    chunk_streams: int = key(
        0,
        "streams per worker task; 0 = automatic (two tasks per worker, or one when the pool "
        "measures that dispatch outweighs the imbalance)",
        check=at_least(0),
        compiled=False,
        resumable=True,
        results=False,
    )
    eval_every: int = key(
        1,
        "iterations between eval episodes (and at the last)",
        check=at_least(1),
        compiled=False,
    )

    def check(self) -> None:
        super().check()
        if self.policy != "mlp":
            raise ConfigError(f"algo = {self.algo!r} needs policy = 'mlp' (a Gaussian MLP)")
        _multiple(self, "steps_per_iteration", "num_streams")


@dataclass(frozen=True)
class LearnerKeys(PGKeys):
    """The learner skeleton's (TRPO, PPO, BGPG): returns, GAE, the initial weights."""

    discount: float = key(
        0.99, "γ of the returns", check=within(0.0, 1.0, open_low=True), compiled=False
    )
    gae_lambda: float = key(0.98, "λ of GAE", check=within(0.0, 1.0), compiled=False)
    policy_init: str = key(
        "glorot", "`glorot` or `orthogonal` (gain √2) initial weights", check=one_of(POLICY_INITS)
    )


@dataclass(frozen=True)
class ValueFitKeys(LearnerKeys):
    """The value network's own Adam fit (TRPO, BGPG; PPO fits it in its joint loss)."""

    vf_epochs: int = key(
        5, "epochs of the value-network fit per iteration", check=at_least(1), compiled=False
    )
    vf_lr: float = key(1e-3, "Adam step of the value network", check=positive)
    vf_batch_size: int = key(
        64, "minibatch of the value-network fit", check=at_least(1), compiled=False
    )

    def check(self) -> None:
        super().check()
        if not self.vf_batch_size <= self.steps_per_iteration:
            raise ConfigError(
                f"vf_batch_size must be in [1, steps_per_iteration], got {self.vf_batch_size}"
            )


@dataclass(frozen=True)
class ActionWDKeys(WDKeys):
    """The WD_γ between two policies' sampled actions (TRPO) or behaviours (BGPG), by
    test functions: B.1's random features on the exp form, or the exact log-partition dual."""

    dual_lr: float = key(0.01, "ascent step of the test functions (B.1: 0.01)", check=positive)
    wd_states: int = key(
        0,
        "states per iteration the WD term compares (`bgpg`: with `off_policy`; 0 = every state)",
        check=at_least(0),
        compiled=False,
    )
    wd_kernel_width: float = key(
        0.1, "σ of the RBF kernel exp(−‖x − y‖²/σ²) of the test functions", check=positive
    )
    wd_dual: str = key(
        "exp",
        "the WD_γ estimator: `log_partition` (λ1 on μ's samples by warm-started Sinkhorn, "
        "`sinkhorn_iters` at each iteration's start and `ao_steps` per policy step, λ2 its "
        "soft c-transform: the exact WD_γ of the samples) or `exp` (B.1's random-feature "
        "test functions on the exp form, `ao_steps` Adam steps per policy step, from 0 every "
        "iteration)",
        check=one_of(WD_DUALS),
        since="exp",
    )
    wd_debias: bool = key(
        False,
        "(`wd_dual = log_partition`) the Sinkhorn divergence S_γ = WD_γ(μ, ν) − ½ WD_γ(μ, μ) "
        "− ½ WD_γ(ν, ν) instead of WD_γ (0 at π_new = π_old)",
        since=False,
    )
    wd_whiten: bool = key(
        False,
        "measure actions in π_old's standard deviations (one β means the same at every "
        "policy width; `bgpg`: with `off_policy`)",
        since=False,
    )
    ao_steps: int = key(
        1,
        "test-function steps per policy step (Fig. 9's T ∈ {1, 5, 10}): Adam steps (`exp`) "
        "or Sinkhorn iterations (`log_partition`)",
        check=at_least(1),
    )
    sinkhorn_iters: int = key(
        50,
        "`wd_dual = log_partition`: Sinkhorn iterations at each iteration's start and in the "
        "line search (`trpo` `wd_particles`: per policy step)",
        check=at_least(1),
    )

    def check(self) -> None:
        super().check()
        if self.wd_debias and self.wd_dual != "log_partition":
            raise ConfigError(
                "wd_debias = true needs wd_dual = 'log_partition' (the self terms by the same "
                "estimator)"
            )


# the learner and batch of the TRPO configs (trpo_mpi's MuJoCo defaults: tanh MLP 2 × 32,
# 1024 timesteps per batch in 8 streams, 977 iterations: 1 M timesteps on Hopper) and
# B.1's WD (γ = 0.1, D = 100, T = 100)
_TRPO_BATCH = {
    "env": "Hopper-v5",
    "iterations": 977,
    "hidden_sizes": (32, 32),
    "steps_per_iteration": 1024,
    "num_streams": 8,
    "gamma": 0.1,
    "num_features": 100,
    "eval_every": 10,
    "checkpoint_every": 50,
}


@algorithm(
    "trpo",
    family="pg",
    summary="TRPO with the KL trust region of the reference implementation, the appendix's "
    "Wasserstein trust region (trust_region = wd, wd_particles: Fig. 9) or none",
    # wd_states = 64: the WD term compares the policies on 64 of the 1024 states (an
    # unbiased estimate of the all-state average, ≈ 10 × faster; results/performance.md)
    # the WD trust region (issue 30): the exact WD_γ of the samples (log-partition dual by
    # warm-started Sinkhorn), debiased (S_γ), in π_old's standard deviations; β adapted to
    # the penalised update's S_γ ≈ 0.02 (a mean move of W2² 0.02 has KL 0.01, KL-TRPO's
    # max_kl), the appendix's line search a safety net at 0.04, above the rule's doubling
    # threshold 1.5 × 0.02 so that the cap cannot decide the rule (issue 36); the natural
    # Wasserstein steps bounded by the same 0.02; wd_dual = "exp", wd_debias = wd_whiten =
    # false, beta_target = max_wd = 0: B.1's estimator as in 0.2 (results/trpo)
    defaults={
        **_TRPO_BATCH,
        "beta": 1.0,
        "wd_states": 64,
        "wd_dual": "log_partition",
        "wd_debias": True,
        "wd_whiten": True,
        "beta_target": 0.02,
        "beta_target_on": "wd",
        "max_wd": 0.04,
    },
)
class TRPOConfig(ActionWDKeys, ValueFitKeys):
    """TRPO's keys (App. B.1, Fig. 8, 9): the trust region, its bound or penalty."""

    beta: float = key(
        0.5,
        "the penalties' weight of D (> 0; B.1: 0.1, 1 or 10), or its start with `beta_target`",
        check=_finite,
    )
    policy_steps: int = key(
        100,
        "penalties: Adam steps of θ on L − β·D per update (App. B.1's T)",
        check=at_least(0),
        formerly=("dual_steps",),
    )
    trust_region: str = key(
        "kl",
        "constrained (the natural step: CG on the divergence's Hessian at θ_old, a line "
        "search): `kl` (KL ≤ `max_kl`), `w2_natural` (the Gaussians' closed-form W2² ≤ "
        "`wd_step`, Gauss–Newton metric), `wd_natural` (the sampled actions' S_γ or WD_γ ≤ "
        "`wd_step`); penalties (surrogate − β·D by `policy_steps` Adam steps): `wd` (WD_γ of "
        "the sampled actions, `ao_steps` test-function steps each), `w2_gaussian` "
        "(closed-form W2²), `kl_penalty` (the KL, PPO's adaptive-KL form), `wd_particles` "
        "(WD_γ by Sinkhorn on `wd_action_samples` particles per state, Fig. 9), `none` "
        "(surrogate ascent). Of the Wasserstein ones `w2_natural` (whitened) matched or beat "
        "`kl` on Hopper, HalfCheetah and Walker2d and the sampled-action ones did not "
        "(results/trpo); `wd` is the sampled-action WD penalty at its best settings found",
        check=one_of(TRUST_REGIONS),
    )
    max_kl: float = key(0.01, "`kl`: trust-region bound on the mean KL", check=positive)
    cg_iters: int = key(10, "constrained: conjugate-gradient iterations", check=at_least(1))
    cg_damping: float = key(
        0.1, "constrained: damping added to the Fisher-vector products", check=positive
    )
    line_search_steps: int = key(
        10, "constrained: halvings of the backtracking line search", check=at_least(1)
    )
    wd_action_samples: int = key(
        10,
        "actions sampled per state and policy (the embedding, B.1: 10)",
        check=at_least(1),
        compiled=False,
    )
    max_wd: float = key(
        0.0,
        "penalties: if > 0, a backtracking line search halves the update until "
        "D(π_old, π_new) − D(π_old, π_old) ≤ `max_wd` and the surrogate improves (for "
        "`kl_penalty` D is the KL)",
        check=at_least(0),
        compiled=False,
    )
    beta_target: float = key(
        0.0,
        "penalties: if > 0, β adapts as PPO's KL penalty: ×2 after an update whose "
        "divergence (`beta_target_on`, read as `beta_measure` says) exceeds 1.5 · target, ÷2 "
        "below target / 1.5",
        check=at_least(0),
        since=0.0,
    )
    beta_target_on: str = key(
        "kl",
        "what `beta_target` bounds: `kl` or `wd` (the penalty's D) of π_new from π_old "
        "(`kl_penalty`: the KL either way)",
        check=one_of(("kl", "wd")),
        since="kl",
    )
    beta_measure: str = key(
        "update",
        "penalties: the update β's rule reads: `update` (the penalised update, before the "
        "line search) or `line_searched` (after it, as 0.3 did: `max_wd` at or below 1.5 · "
        "`beta_target` then lets β only fall)",
        check=one_of(BETA_MEASURES),
        compiled=False,
        since="line_searched",
    )
    wd_step: float = key(
        0.02,
        "`w2_natural`, `wd_natural`: the natural step's size, ½ sᵀHs = `wd_step`; the line "
        "search rejects D above 1.5 · `wd_step` (whitened, W2² 0.02 is a mean move of KL "
        "0.01)",
        check=positive,
    )
    policy_opt_carry: bool = key(
        True,
        "penalties: the policy's Adam state carries across iterations (true) or starts fresh "
        "at every update (false)",
        compiled=False,
        since=True,
    )

    def check(self) -> None:
        super().check()
        if self.trust_region not in (*CONSTRAINED_REGIONS, "none") and not self.beta > 0:
            raise ConfigError(
                f"trust_region = {self.trust_region!r} needs beta > 0 (B.1: 0.1, 1 or 10), "
                f"got {self.beta}"
            )


@algorithm(
    "ppo",
    family="pg",
    summary="PPO-clip (Schulman et al. 2017) with the settings of the well-known single-file "
    "implementation",
    # tanh MLP 64 × 64 with orthogonal weights, 2048 steps per update, GAE 0.95,
    # observation normalisation clipped at 10, reward scaling; 489 iterations: 1 M steps
    defaults={
        "env": "Hopper-v5",
        "iterations": 489,
        "policy_init": "orthogonal",
        "steps_per_iteration": 2048,
        "gae_lambda": 0.95,
        "obs_clip": 10.0,
        "reward_scaling": True,
        "eval_every": 10,
        "checkpoint_every": 50,
    },
)
class PPOConfig(LearnerKeys):
    """PPO's keys: the clipped surrogate's epochs, minibatches and joint loss."""

    ppo_epochs: int = key(10, "epochs over the batch per iteration", check=at_least(1))
    ppo_minibatches: int = key(32, "minibatches per epoch", check=at_least(1))
    clip_coef: float = key(
        0.2, "clip range of the probability ratio (and the value)", check=positive
    )
    vf_coef: float = key(0.5, "weight of the value loss in the joint loss")
    ent_coef: float = key(0.0, "weight of the entropy bonus")
    max_grad_norm: float = key(0.5, "global gradient-norm clip", check=positive)
    anneal_lr: bool = key(True, "the step size falls linearly to 0 over the run")
    reward_scaling: bool = key(
        False, "divide rewards by the running std of the discounted return", compiled=False
    )

    def check(self) -> None:
        super().check()
        _multiple(self, "steps_per_iteration", "ppo_minibatches")


@algorithm(
    "bgpg",
    family="pg",
    summary="behaviour-guided policy gradients (Alg. 5, 6): the surrogate plus β times the WD "
    "to the previous policies' behaviour (β < 0 a trust region, β > 0 repulsion)",
    # B.1's behaviour term on the TRPO batch: β = −1 (a trust region), the previous policy
    # alone as the reference set, off-policy embeddings at 128 states, RBF width 1 for
    # (normalised state, action) pairs
    defaults={
        **_TRPO_BATCH,
        "dual_steps": 100,  # B.1's T alternating steps
        "beta": -1.0,
        "beta_schedule": "constant",
        "num_prev": 1,
        "wd_states": 128,
        "wd_kernel_width": 1.0,
        # the exact, debiased WD_γ in π_old's standard deviations (issue 30); wd_dual =
        # "exp", wd_debias = wd_whiten = false: B.1's estimator as in 0.2 (results/bgpg)
        "wd_dual": "log_partition",
        "wd_debias": True,
        "wd_whiten": True,
        # Alg. 5 as printed: μ_θ from fresh trajectories of π_θ (once per iteration, halfway)
        "bgpg_fresh": 1,
    },
)
class BGPGConfig(BetaScheduleKeys, BehaviourKeys, ActionWDKeys, ValueFitKeys):
    """BGPG's keys (Alg. 5, 6, App. B.1): the behaviour term's embedding and steps."""

    beta: float = key(
        0.5,
        "any sign: < 0 a trust region (the WD to the previous policies as a penalty), > 0 "
        "repulsion from the previous `num_prev` policies",
        check=_finite,
    )
    dual_steps: int = key(
        1000, "the L alternating steps of the dual and the policy", check=at_least(0)
    )
    bgpg_embedding: str = key(
        "off_policy",
        "`off_policy` (Alg. 6: (state, action) pairs at the batch's states, reparameterised) "
        "or `on_policy` (Alg. 5: `embedding` of the batch's trajectories, importance-weighted)",
        check=one_of(BGPG_EMBEDDINGS),
    )
    bgpg_fresh: int = key(
        0,
        "`on_policy`: fresh rollouts of π_θ per iteration (Alg. 5 step a): the `dual_steps` "
        "policy steps in `bgpg_fresh` + 1 blocks, each block's μ_θ the trajectories of the "
        "policy it started from (the first block's: the batch), importance-weighted within "
        "the block; each costs `steps_per_iteration` steps",
        check=at_least(0),
        since=0,
    )

    def check(self) -> None:
        super().check()
        _not_adaptive(self)
        if not self.bgpg_fresh < self.dual_steps:
            raise ConfigError(
                f"bgpg_fresh ({self.bgpg_fresh}) must be below dual_steps ({self.dual_steps}): "
                "every block needs a policy step"
            )
        if self.bgpg_embedding == "on_policy":
            from bges.behavior.embeddings import fields_used, get_embedding

            if "positions" in fields_used(get_embedding(self.embedding)):
                raise ConfigError(
                    f"bgpg_embedding = 'on_policy' embeds observations, actions or rewards; "
                    f"embedding {self.embedding!r} reads positions"
                )


@algorithm(
    "repulsion",
    family="pg",
    summary="two policies that repel (β > 0) or attract (β < 0) by REINFORCE on the return "
    "plus β times their share of the WD dual between their behaviours (Alg. 8)",
    # App. B.4: MLPs of two hidden layers of 5 ReLU units, 100 trajectories of 30 steps per
    # policy per iteration; β, γ, the noise and the step size are ours (results/multigoal)
    defaults={
        "env": "bges/Multigoal-v0",
        "hidden_sizes": (5, 5),
        "activation": "relu",
        "horizon": 30,
        "steps_per_iteration": 3000,
        "num_streams": 10,
        "policy_lr": 0.01,
        "obs_norm": False,
        "beta": 5.0,
        "beta_schedule": "constant",
        "num_features": 200,
        "dual_steps": 200,
    },
)
class RepulsionConfig(BetaScheduleKeys, DualKeys, PGKeys):
    """The two policies' keys (Alg. 8, App. B.4)."""

    beta: float = key(
        0.5, "any sign: > 0 repels the two policies, < 0 attracts them", check=_finite
    )
    action_noise: float = key(
        0.3,
        "fixed std of the Gaussian noise added to the mean velocity (App. B.4 gives none)",
        check=positive,
    )
    activation: str = key(
        "tanh", "hidden units of the policies' mean networks", check=one_of(ACTIVATIONS)
    )

    def check(self) -> None:
        super().check()
        _not_adaptive(self)
        per_stream = self.steps_per_iteration // self.num_streams
        if per_stream % self.horizon:
            raise ConfigError(
                f"algo = 'repulsion' rolls out whole episodes: steps_per_iteration / "
                f"num_streams ({per_stream}) must be a multiple of horizon ({self.horizon})"
            )
        if self.steps_per_iteration // self.horizon < 2:
            raise ConfigError(
                "algo = 'repulsion' needs at least 2 episodes per policy per iteration"
            )


#: the policy-gradient algorithms by their ``algo`` name (:data:`bges.config.ALGORITHMS` holds
#: every family's)
PG_SETTINGS = {
    c.settings.name: c.settings for c in (TRPOConfig, PPOConfig, BGPGConfig, RepulsionConfig)
}
