"""The policy-gradient family's algorithms, ``trpo``, ``ppo``, ``bgpg`` and ``repulsion``:
the keys they read, their defaults and their validation rules (no JAX: :mod:`bges.config`
composes them without starting the learner).

All four roll out a Gaussian MLP in ``num_streams`` streams of ``steps_per_iteration``
timesteps in all (:data:`PG_KEYS`). TRPO, PPO and BGPG share the learner skeleton of
:mod:`bges.pg.learner` (GAE advantages, :data:`LEARNER_KEYS`); TRPO and BGPG fit the value
network by its own Adam (:data:`VALUE_FIT_KEYS`), PPO in its joint loss. Each
default set is the recipe of the shipped configs: TRPO the reference implementation's MuJoCo
defaults with App. B.1's WD trust region (``hopper-trpo``), PPO the well-known single-file
implementation's (``hopper-ppo``), BGPG App. B.1's behaviour term on the TRPO batch
(``hopper-bgpg``), and the two-policy repulsion of Alg. 8 App. B.4's (``multigoal``).
"""

from __future__ import annotations

import math

from bges.common.config import AlgorithmSettings, Config, ConfigError
from bges.pg.gaussian import ACTIVATIONS

__all__ = [
    "BGPG_EMBEDDINGS", "BGPG_SETTINGS", "CONSTRAINED_REGIONS", "PENALTY_REGIONS", "PG_KEYS",
    "PPO_SETTINGS", "REGION_KEYS", "REPULSION_SETTINGS", "SAMPLED_REGIONS", "TRPO_SETTINGS",
    "TRUST_REGIONS", "check_pg",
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

#: what every policy-gradient algorithm reads: the Gaussian MLP's step, the batch in
#: streams, the eval cadence, the learner's threads and compilation cache, the workers' tasks
PG_KEYS = (
    "policy", "policy_lr", "steps_per_iteration", "num_streams", "obs_clip", "learner_threads",
    "jax_cache", "chunk_streams", "eval_every",
)  # fmt: skip
#: what the learner skeleton (TRPO, PPO, BGPG) adds: returns, GAE, the initial weights
LEARNER_KEYS = ("discount", "gae_lambda", "policy_init")
#: its own value-network fit (TRPO, BGPG; PPO fits the value in its joint loss)
VALUE_FIT_KEYS = ("vf_epochs", "vf_lr", "vf_batch_size")
#: the WD between action or behaviour embeddings by random-feature test functions (B.1)
WD_KEYS = ("beta", "gamma", "num_features", "dual_steps", "dual_lr", "wd_states",
           "wd_kernel_width")  # fmt: skip


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


def _positive(cfg: Config, *names: str) -> None:
    for name in names:
        value = getattr(cfg, name)
        _check(math.isfinite(value) and value > 0, f"{name} must be > 0, got {value}")


def _at_least_one(cfg: Config, *names: str) -> None:
    for name in names:
        _check(getattr(cfg, name) >= 1, f"{name} must be >= 1, got {getattr(cfg, name)}")


def check_pg(cfg: Config) -> None:
    """The rules of :data:`PG_KEYS`, which every policy-gradient algorithm reads."""
    _check(cfg.policy == "mlp", f"algo = {cfg.algo!r} needs policy = 'mlp' (a Gaussian MLP)")
    _check(cfg.num_streams >= 1, f"num_streams must be >= 1, got {cfg.num_streams}")
    _check(
        cfg.steps_per_iteration >= cfg.num_streams
        and cfg.steps_per_iteration % cfg.num_streams == 0,
        f"steps_per_iteration ({cfg.steps_per_iteration}) must be a multiple of "
        f"num_streams ({cfg.num_streams})",
    )
    _positive(cfg, "policy_lr")
    _check(cfg.obs_clip >= 0, f"obs_clip must be >= 0, got {cfg.obs_clip}")
    _check(cfg.learner_threads >= 0, f"learner_threads must be >= 0, got {cfg.learner_threads}")
    _check(cfg.chunk_streams >= 0, f"chunk_streams must be >= 0, got {cfg.chunk_streams}")
    _check(cfg.eval_every >= 1, f"eval_every must be >= 1, got {cfg.eval_every}")


def _check_learner(cfg: Config) -> None:
    check_pg(cfg)
    _check(0 < cfg.discount <= 1, f"discount must be in (0, 1], got {cfg.discount}")
    _check(0 <= cfg.gae_lambda <= 1, f"gae_lambda must be in [0, 1], got {cfg.gae_lambda}")
    _check(
        cfg.policy_init in POLICY_INITS,
        f"policy_init must be 'glorot' or 'orthogonal', got {cfg.policy_init!r}",
    )


def _check_value_fit(cfg: Config) -> None:
    _positive(cfg, "vf_lr")
    _at_least_one(cfg, "vf_epochs")
    _check(
        1 <= cfg.vf_batch_size <= cfg.steps_per_iteration,
        f"vf_batch_size must be in [1, steps_per_iteration], got {cfg.vf_batch_size}",
    )


def _check_wd(cfg: Config) -> None:
    _positive(cfg, "dual_lr", "wd_kernel_width")
    _check(cfg.wd_states >= 0, f"wd_states must be >= 0, got {cfg.wd_states}")
    _check(cfg.wd_dual in WD_DUALS, f"wd_dual must be one of {WD_DUALS}, got {cfg.wd_dual!r}")
    _check(
        not cfg.wd_debias or cfg.wd_dual == "log_partition",
        "wd_debias = true needs wd_dual = 'log_partition' (the self terms by the same estimator)",
    )
    _at_least_one(cfg, "ao_steps", "sinkhorn_iters")


def _not_adaptive(cfg: Config) -> None:
    _check(
        cfg.beta_schedule != "adaptive",
        f"algo = {cfg.algo!r} takes beta_schedule 'constant' or 'linear', not 'adaptive'",
    )
    _check(math.isfinite(cfg.beta), f"beta must be finite, got {cfg.beta}")


def check_trpo(cfg: Config) -> None:
    _check_learner(cfg)
    _check_value_fit(cfg)
    _check_wd(cfg)
    _check(
        cfg.trust_region in TRUST_REGIONS,
        f"trust_region must be one of {TRUST_REGIONS}, got {cfg.trust_region!r}",
    )
    _check(
        cfg.trust_region in (*CONSTRAINED_REGIONS, "none") or cfg.beta > 0,
        f"trust_region = {cfg.trust_region!r} needs beta > 0 (B.1: 0.1, 1 or 10), got {cfg.beta}",
    )
    _positive(cfg, "wd_step")
    _check(
        cfg.beta_measure in BETA_MEASURES,
        f"beta_measure must be one of {BETA_MEASURES}, got {cfg.beta_measure!r}",
    )
    _check(cfg.beta_target >= 0, f"beta_target must be >= 0, got {cfg.beta_target}")
    _check(
        cfg.beta_target_on in ("kl", "wd"),
        f"beta_target_on must be 'kl' or 'wd', got {cfg.beta_target_on!r}",
    )
    _positive(cfg, "max_kl", "cg_damping")
    _at_least_one(cfg, "cg_iters", "line_search_steps", "wd_action_samples", "ao_steps")
    _at_least_one(cfg, "sinkhorn_iters")
    _check(cfg.max_wd >= 0, f"max_wd must be >= 0, got {cfg.max_wd}")


def check_ppo(cfg: Config) -> None:
    _check_learner(cfg)
    _check(
        cfg.ppo_epochs >= 1 and cfg.ppo_minibatches >= 1,
        "ppo_epochs and ppo_minibatches must be >= 1",
    )
    _check(
        cfg.steps_per_iteration % cfg.ppo_minibatches == 0,
        f"steps_per_iteration ({cfg.steps_per_iteration}) must be a multiple of "
        f"ppo_minibatches ({cfg.ppo_minibatches})",
    )
    _check(cfg.clip_coef > 0, f"clip_coef must be > 0, got {cfg.clip_coef}")
    _positive(cfg, "max_grad_norm")


def check_bgpg(cfg: Config) -> None:
    _check_learner(cfg)
    _check_value_fit(cfg)
    _check_wd(cfg)
    _not_adaptive(cfg)
    _check(
        cfg.bgpg_embedding in BGPG_EMBEDDINGS,
        f"bgpg_embedding must be one of {BGPG_EMBEDDINGS}, got {cfg.bgpg_embedding!r}",
    )
    _check(cfg.bgpg_fresh >= 0, f"bgpg_fresh must be >= 0, got {cfg.bgpg_fresh}")
    _check(
        cfg.bgpg_fresh < cfg.dual_steps,
        f"bgpg_fresh ({cfg.bgpg_fresh}) must be below dual_steps ({cfg.dual_steps}): "
        "every block needs a policy step",
    )
    if cfg.bgpg_embedding == "on_policy":
        from bges.behavior.embeddings import fields_used, get_embedding

        try:
            used = fields_used(get_embedding(cfg.embedding))
        except ValueError as err:
            raise ConfigError(str(err)) from None
        _check(
            "positions" not in used,
            f"bgpg_embedding = 'on_policy' embeds observations, actions or rewards; "
            f"embedding {cfg.embedding!r} reads positions",
        )


def check_repulsion(cfg: Config) -> None:
    check_pg(cfg)
    _not_adaptive(cfg)
    _check(
        cfg.activation in ACTIVATIONS,
        f"activation must be one of {ACTIVATIONS}, got {cfg.activation!r}",
    )
    per_stream = cfg.steps_per_iteration // cfg.num_streams
    _check(
        per_stream % cfg.horizon == 0,
        f"algo = 'repulsion' rolls out whole episodes: steps_per_iteration / "
        f"num_streams ({per_stream}) must be a multiple of horizon ({cfg.horizon})",
    )
    _check(
        cfg.steps_per_iteration // cfg.horizon >= 2,
        "algo = 'repulsion' needs at least 2 episodes per policy per iteration",
    )
    _check(
        math.isfinite(cfg.action_noise) and cfg.action_noise > 0,
        f"action_noise must be > 0, got {cfg.action_noise}",
    )


# the learner and batch of the TRPO configs (trpo_mpi's MuJoCo defaults: tanh MLP 2 × 32,
# 1024 timesteps per batch in 8 streams) and B.1's WD (γ = 0.1, D = 100, T = 100)
_TRPO_BATCH = {
    "policy": "mlp",
    "hidden_sizes": (32, 32),
    "steps_per_iteration": 1024,
    "num_streams": 8,
    "gamma": 0.1,
    "num_features": 100,
    "eval_every": 10,
    "checkpoint_every": 50,
}

TRPO_SETTINGS = AlgorithmSettings(
    name="trpo",
    family="pg",
    summary="TRPO with the KL trust region of the reference implementation, the appendix's "
    "Wasserstein trust region (trust_region = wd, wd_particles: Fig. 9) or none",
    keys=(
        *PG_KEYS,
        *LEARNER_KEYS,
        *VALUE_FIT_KEYS,
        *(k for k in WD_KEYS if k != "dual_steps"),
        "policy_steps",
        "trust_region",
        "max_kl",
        "cg_iters",
        "cg_damping",
        "line_search_steps",
        "wd_action_samples",
        "ao_steps",
        "sinkhorn_iters",
        "max_wd",
        "wd_dual",
        "wd_debias",
        "wd_whiten",
        "beta_target",
        "beta_target_on",
        "beta_measure",
        "wd_step",
        "policy_opt_carry",
    ),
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
    },  # fmt: skip
    check=check_trpo,
)

PPO_SETTINGS = AlgorithmSettings(
    name="ppo",
    family="pg",
    summary="PPO-clip (Schulman et al. 2017) with the settings of the well-known single-file "
    "implementation",
    keys=(
        *PG_KEYS,
        *LEARNER_KEYS,
        "ppo_epochs",
        "ppo_minibatches",
        "clip_coef",
        "vf_coef",
        "ent_coef",
        "max_grad_norm",
        "anneal_lr",
        "reward_scaling",
    ),
    # tanh MLP 64 × 64 with orthogonal weights, 2048 steps per update, GAE 0.95,
    # observation normalisation clipped at 10, reward scaling
    defaults={
        "policy": "mlp",
        "policy_init": "orthogonal",
        "steps_per_iteration": 2048,
        "num_streams": 8,
        "gae_lambda": 0.95,
        "obs_clip": 10.0,
        "reward_scaling": True,
        "eval_every": 10,
        "checkpoint_every": 50,
    },
    check=check_ppo,
)

BGPG_SETTINGS = AlgorithmSettings(
    name="bgpg",
    family="pg",
    summary="behaviour-guided policy gradients (Alg. 5, 6): the surrogate plus β times the WD "
    "to the previous policies' behaviour (β < 0 a trust region, β > 0 repulsion)",
    keys=(
        *PG_KEYS,
        *LEARNER_KEYS,
        *VALUE_FIT_KEYS,
        *WD_KEYS,
        "beta_schedule",
        "beta_decay_iters",
        "embedding",
        "num_prev",
        "bgpg_embedding",
        "bgpg_fresh",
        "wd_dual",
        "wd_debias",
        "wd_whiten",
        "ao_steps",
        "sinkhorn_iters",
    ),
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
    check=check_bgpg,
)

REPULSION_SETTINGS = AlgorithmSettings(
    name="repulsion",
    family="pg",
    summary="two policies that repel (β > 0) or attract (β < 0) by REINFORCE on the return "
    "plus β times their share of the WD dual between their behaviours (Alg. 8)",
    keys=(
        *PG_KEYS,
        "beta",
        "beta_schedule",
        "beta_decay_iters",
        "gamma",
        "relative_gamma",
        "cost",
        "num_features",
        "dual_steps",
        "dual_warm_start",
        "dual_fit_points",
        "action_noise",
        "activation",
    ),
    # App. B.4: MLPs of two hidden layers of 5 ReLU units, 100 trajectories of 30 steps per
    # policy per iteration; β, γ, the noise and the step size are ours (results/multigoal)
    defaults={
        "policy": "mlp",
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
    check=check_repulsion,
)

#: the policy-gradient algorithms by their ``algo`` name (:data:`bges.config.ALGORITHMS` holds
#: every family's)
PG_SETTINGS: dict[str, AlgorithmSettings] = {
    s.name: s for s in (TRPO_SETTINGS, PPO_SETTINGS, BGPG_SETTINGS, REPULSION_SETTINGS)
}
