"""A run's configuration, built and validated once at the edge.

:func:`build_config` resolves defaults ← TOML file ← ``--set`` overrides and
:func:`validate` names the first value that breaks a rule, as a :class:`ConfigError` of one
line (``bges-train`` prints it and exits 2). The keys, their defaults and meanings and the
TOML loading are :mod:`bges.common.config` (re-exported here); the names of the choices
come from the modules that implement them.
"""

from __future__ import annotations

import math

from bges.behavior.geometry import COSTS
from bges.behavior.regularizers import REGULARIZERS
from bges.behavior.wasserstein import WARM_STARTS
from bges.common.config import (
    FIELDS,
    PACKAGE_DIR,
    Config,
    ConfigError,
    from_mapping,
    key_docs,
    load_toml,
    parse_set,
    resolve_config_path,
    resolve_expert_path,
    shipped_configs,
    to_toml,
)
from bges.common.optim import OPTIMIZERS
from bges.es.estimator import SHAPINGS
from bges.pg.gaussian import ACTIVATIONS
from bges.pg.trust_regions import TRUST_REGIONS

__all__ = [
    "FIELDS", "PACKAGE_DIR", "Config", "ConfigError", "build_config", "from_mapping",
    "key_docs", "load_toml", "parse_set", "resolve_config_path", "resolve_expert_path",
    "shipped_configs", "to_toml", "validate",
]  # fmt: skip

ALGOS = ("bges", "es", "trpo", "ppo", "bgpg", "repulsion")
PG_ALGOS = ("trpo", "ppo", "bgpg", "repulsion")
BGPG_EMBEDDINGS = ("off_policy", "on_policy")
BETA_SCHEDULES = ("constant", "linear", "adaptive")
POLICIES = ("linear", "mlp")
EMBEDDING_NORMS = ("none", "expert", "obs")
OBSERVATION_EMBEDDINGS = ("states", "final_state")  # vectors made of whole observations


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


def validate(cfg: Config) -> Config:
    """Raise ``ConfigError`` naming the first bad value; return ``cfg`` unchanged."""
    _check(cfg.algo in ALGOS, f"algo must be one of {ALGOS}, got {cfg.algo!r}")
    _check(math.isfinite(cfg.sigma) and cfg.sigma > 0, f"sigma must be > 0, got {cfg.sigma}")
    _check(math.isfinite(cfg.lr) and cfg.lr > 0, f"lr must be > 0, got {cfg.lr}")
    if cfg.algo in PG_ALGOS:
        _check(
            cfg.trust_region in TRUST_REGIONS,
            f"trust_region must be one of {TRUST_REGIONS}, got {cfg.trust_region!r}",
        )
        _check(
            cfg.algo != "trpo" or not cfg.trust_region.startswith("wd") or cfg.beta > 0,
            f"trust_region = {cfg.trust_region!r} needs beta > 0 (B.1: 0.1, 1 or 10), "
            f"got {cfg.beta}",
        )
        _check(cfg.ao_steps >= 1, f"ao_steps must be >= 1, got {cfg.ao_steps}")
        _check(cfg.sinkhorn_iters >= 1, f"sinkhorn_iters must be >= 1, got {cfg.sinkhorn_iters}")
        _check(cfg.max_wd >= 0, f"max_wd must be >= 0, got {cfg.max_wd}")
        _check(cfg.policy == "mlp", f"algo = {cfg.algo!r} needs policy = 'mlp' (a Gaussian MLP)")
        _check(not cfg.init, "init (a warm start from another run) works for ES runs only")
        _check(cfg.num_streams >= 1, f"num_streams must be >= 1, got {cfg.num_streams}")
        _check(
            cfg.steps_per_iteration >= cfg.num_streams
            and cfg.steps_per_iteration % cfg.num_streams == 0,
            f"steps_per_iteration ({cfg.steps_per_iteration}) must be a multiple of "
            f"num_streams ({cfg.num_streams})",
        )
        _check(
            1 <= cfg.vf_batch_size <= cfg.steps_per_iteration,
            f"vf_batch_size must be in [1, steps_per_iteration], got {cfg.vf_batch_size}",
        )
        for name in ("max_kl", "cg_damping", "vf_lr", "policy_lr", "dual_lr", "wd_kernel_width"):
            value = getattr(cfg, name)
            _check(math.isfinite(value) and value > 0, f"{name} must be > 0, got {value}")
        _check(cfg.wd_states >= 0, f"wd_states must be >= 0, got {cfg.wd_states}")
        _check(
            cfg.policy_init in ("glorot", "orthogonal"),
            f"policy_init must be 'glorot' or 'orthogonal', got {cfg.policy_init!r}",
        )
        _check(cfg.obs_clip >= 0, f"obs_clip must be >= 0, got {cfg.obs_clip}")
        _check(
            cfg.activation in ACTIVATIONS,
            f"activation must be one of {ACTIVATIONS}, got {cfg.activation!r}",
        )
        _check(
            cfg.algo == "repulsion" or cfg.activation == "tanh",
            f"activation = {cfg.activation!r} is for algo = 'repulsion' (the others use tanh)",
        )
        _check(
            cfg.algo not in ("bgpg", "repulsion") or cfg.beta_schedule != "adaptive",
            f"algo = {cfg.algo!r} takes beta_schedule 'constant' or 'linear', not 'adaptive'",
        )
        if cfg.algo == "bgpg":
            _check(
                cfg.bgpg_embedding in BGPG_EMBEDDINGS,
                f"bgpg_embedding must be one of {BGPG_EMBEDDINGS}, got {cfg.bgpg_embedding!r}",
            )
            _check(math.isfinite(cfg.beta), f"beta must be finite, got {cfg.beta}")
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
        if cfg.algo == "repulsion":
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
            _check(math.isfinite(cfg.beta), f"beta must be finite, got {cfg.beta}")
            _check(
                math.isfinite(cfg.action_noise) and cfg.action_noise > 0,
                f"action_noise must be > 0, got {cfg.action_noise}",
            )
        _check(
            cfg.ppo_epochs >= 1 and cfg.ppo_minibatches >= 1,
            "ppo_epochs and ppo_minibatches must be >= 1",
        )
        _check(
            cfg.algo != "ppo" or cfg.steps_per_iteration % cfg.ppo_minibatches == 0,
            f"steps_per_iteration ({cfg.steps_per_iteration}) must be a multiple of "
            f"ppo_minibatches ({cfg.ppo_minibatches})",
        )
        for name in ("cg_iters", "line_search_steps", "vf_epochs", "wd_action_samples"):
            _check(getattr(cfg, name) >= 1, f"{name} must be >= 1, got {getattr(cfg, name)}")
        _check(0 < cfg.discount <= 1, f"discount must be in (0, 1], got {cfg.discount}")
        _check(0 <= cfg.gae_lambda <= 1, f"gae_lambda must be in [0, 1], got {cfg.gae_lambda}")
    else:
        _check(-1.0 <= cfg.beta <= 1.0, f"beta must be in [-1, 1], got {cfg.beta}")
    _check(
        cfg.beta_schedule in BETA_SCHEDULES,
        f"beta_schedule must be one of {BETA_SCHEDULES}, got {cfg.beta_schedule!r}",
    )
    _check(
        cfg.beta_schedule != "adaptive" or cfg.beta > 0,
        "beta_schedule = 'adaptive' needs beta > 0 (its upper bound)",
    )
    _check(cfg.beta_decay_iters >= 1, f"beta_decay_iters must be >= 1, got {cfg.beta_decay_iters}")
    _check(cfg.beta_patience >= 1, f"beta_patience must be >= 1, got {cfg.beta_patience}")
    _check(cfg.beta_step > 0, f"beta_step must be > 0, got {cfg.beta_step}")
    _check(cfg.l2 >= 0, f"l2 must be >= 0, got {cfg.l2}")
    _check(
        cfg.num_perturbations >= 2 and cfg.num_perturbations % 2 == 0,
        f"num_perturbations must be an even number >= 2 (antithetic pairs), "
        f"got {cfg.num_perturbations}",
    )
    _check(cfg.horizon >= 1, f"horizon must be >= 1, got {cfg.horizon}")
    _check(cfg.iterations >= 1, f"iterations must be >= 1, got {cfg.iterations}")
    _check(
        cfg.optimizer in OPTIMIZERS,
        f"optimizer must be one of {OPTIMIZERS}, got {cfg.optimizer!r}",
    )
    _check(
        cfg.regularizer in REGULARIZERS,
        f"unknown regularizer {cfg.regularizer!r}; expected one of {', '.join(REGULARIZERS)}",
    )
    _check(cfg.cost in COSTS, f"cost must be one of {COSTS}, got {cfg.cost!r}")
    _check(cfg.gamma > 0, f"gamma must be > 0, got {cfg.gamma}")
    _check(cfg.num_features >= 1, f"num_features must be >= 1, got {cfg.num_features}")
    _check(cfg.dual_steps >= 0, f"dual_steps must be >= 0, got {cfg.dual_steps}")
    _check(
        cfg.dual_warm_start in WARM_STARTS,
        f"dual_warm_start must be one of {WARM_STARTS}, got {cfg.dual_warm_start!r}",
    )
    _check(cfg.num_prev >= 1, f"num_prev must be >= 1, got {cfg.num_prev}")
    _check(
        cfg.embedding_norm in EMBEDDING_NORMS,
        f"embedding_norm must be one of {EMBEDDING_NORMS}, got {cfg.embedding_norm!r}",
    )
    _check(
        cfg.embedding_norm != "expert" or bool(cfg.expert),
        "embedding_norm = 'expert' needs an expert (expert = NAME or PATH)",
    )
    _check(
        cfg.embedding_norm != "obs" or cfg.embedding in OBSERVATION_EMBEDDINGS,
        f"embedding_norm = 'obs' needs an embedding made of observations "
        f"({' or '.join(OBSERVATION_EMBEDDINGS)}), got {cfg.embedding!r}",
    )
    _check(
        cfg.fitness_shaping in SHAPINGS,
        f"fitness_shaping must be one of {SHAPINGS}, got {cfg.fitness_shaping!r}",
    )
    _check(cfg.policy in POLICIES, f"policy must be one of {POLICIES}, got {cfg.policy!r}")
    _check(all(h >= 1 for h in cfg.hidden_sizes), "hidden_sizes must be positive")
    _check(
        cfg.num_workers == "auto" or (isinstance(cfg.num_workers, int) and cfg.num_workers >= 1),
        f'num_workers must be >= 1 or "auto", got {cfg.num_workers!r}',
    )
    _check(
        all(isinstance(k, str) for k in cfg.env_kwargs),
        "env_kwargs must be a table of keyword arguments",
    )
    _check(cfg.cpus_per_worker > 0, f"cpus_per_worker must be > 0, got {cfg.cpus_per_worker}")
    _check(cfg.chunk_pairs >= 0, f"chunk_pairs must be >= 0, got {cfg.chunk_pairs}")
    _check(cfg.learner_threads >= 0, f"learner_threads must be >= 0, got {cfg.learner_threads}")
    _check(cfg.chunk_streams >= 0, f"chunk_streams must be >= 0, got {cfg.chunk_streams}")
    _check(cfg.noise_size >= 1000, f"noise_size must be >= 1000, got {cfg.noise_size}")
    _check(cfg.checkpoint_every >= 1, "checkpoint_every must be >= 1")
    _check(cfg.eval_episodes >= 1, "eval_episodes must be >= 1")
    _check(cfg.eval_every >= 1, f"eval_every must be >= 1, got {cfg.eval_every}")
    _check(cfg.seed >= 0, f"seed must be >= 0, got {cfg.seed}")
    from bges.behavior.embeddings import get_embedding  # local: embeddings imports nothing heavy

    try:
        get_embedding(cfg.embedding)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    return cfg


def build_config(config: str | None = None, overrides: list[str] | None = None) -> Config:
    """Defaults ← TOML file ← ``--set`` overrides, validated."""
    cfg = Config()
    if config:
        cfg = from_mapping(load_toml(resolve_config_path(config)), cfg)
    cfg = from_mapping(parse_set(overrides or []), cfg)
    return validate(cfg)
