"""The ES family's algorithms, ``bges`` and ``es``: the keys they read, their defaults and
their validation rules (no JAX, no Ray; :mod:`bges.config` composes them).

BGES (Alg. 7) reads the ES keys — the perturbations (σ, n), the optimizer, the fitness
shaping, the linear or MLP policy, the noise table — and the behaviour keys: β and its
schedule, the embedding Φ, the regulariser (the WD dual of Alg. 1 or a Fig. 6 divergence)
and the reference set. Its defaults are the :class:`~bges.common.config.Config` field
defaults, the recommended Swimmer setup (Fig. 6). ``es`` is vanilla ES (Salimans et al.
2017): the same strategy with β = 0, which reads no behaviour key but tolerates them, so
``--config swimmer --set algo=es`` is the swimmer config's baseline at the same budget.
"""

from __future__ import annotations

import math

from bges.common.config import AlgorithmSettings, Config, ConfigError
from bges.common.optim import OPTIMIZERS
from bges.es.estimator import SHAPINGS

__all__ = ["BGES_SETTINGS", "BEHAVIOUR_KEYS", "ES_KEYS", "ES_SETTINGS", "check_es"]

#: what both ES algorithms read: the perturbations, the update, the policy, the noise table
ES_KEYS = (
    "sigma", "lr", "optimizer", "l2", "num_perturbations", "init", "fitness_shaping",
    "policy", "policy_bias", "chunk_pairs", "noise_size", "save_embeddings",
)  # fmt: skip

#: what BGES adds: β and its schedule, the embedding Φ, the regulariser, the reference set
BEHAVIOUR_KEYS = (
    "beta", "beta_schedule", "beta_decay_iters", "beta_patience", "beta_step", "embedding",
    "regularizer", "gamma", "relative_gamma", "cost", "num_features", "dual_steps",
    "dual_warm_start", "dual_fit_points", "dual_pipeline",
    "dual_pipeline_refine", "num_prev", "expert", "embedding_norm",
)  # fmt: skip

EMBEDDING_NORMS = ("none", "expert", "obs")
OBSERVATION_EMBEDDINGS = ("states", "final_state")  # vectors made of whole observations


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


def check_es(cfg: Config) -> None:
    """The rules of the ES keys and of β and the embedding normalisation under Alg. 7."""
    _check(math.isfinite(cfg.sigma) and cfg.sigma > 0, f"sigma must be > 0, got {cfg.sigma}")
    _check(math.isfinite(cfg.lr) and cfg.lr > 0, f"lr must be > 0, got {cfg.lr}")
    _check(-1.0 <= cfg.beta <= 1.0, f"beta must be in [-1, 1], got {cfg.beta}")
    _check(cfg.l2 >= 0, f"l2 must be >= 0, got {cfg.l2}")
    _check(
        cfg.num_perturbations >= 2 and cfg.num_perturbations % 2 == 0,
        f"num_perturbations must be an even number >= 2 (antithetic pairs), "
        f"got {cfg.num_perturbations}",
    )
    _check(
        cfg.optimizer in OPTIMIZERS,
        f"optimizer must be one of {OPTIMIZERS}, got {cfg.optimizer!r}",
    )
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
    _check(cfg.chunk_pairs >= 0, f"chunk_pairs must be >= 0, got {cfg.chunk_pairs}")
    _check(cfg.noise_size >= 1000, f"noise_size must be >= 1000, got {cfg.noise_size}")
    _check(
        cfg.dual_pipeline_refine >= 0,
        f"dual_pipeline_refine must be >= 0, got {cfg.dual_pipeline_refine}",
    )
    _check(
        not (cfg.dual_pipeline and cfg.regularizer == "wd" and cfg.dual_warm_start == "none"),
        "dual_pipeline scores with the fit's warm start, and dual_warm_start = 'none' has "
        "none: set dual_pipeline = false",
    )


BGES_SETTINGS = AlgorithmSettings(
    name="bges",
    family="es",
    summary="Behavior-Guided ES (Alg. 7): ES whose perturbations also score their behaviour's "
    "WD_γ to the previous policies (β > 0 repels) or to an expert (β < 0 attracts)",
    keys=(*ES_KEYS, *BEHAVIOUR_KEYS),
    defaults={},
    check=check_es,
)

ES_SETTINGS = AlgorithmSettings(
    name="es",
    family="es",
    summary="vanilla ES (Salimans et al. 2017): Alg. 7 with β = 0, BGES's baseline at the same "
    "budget; it tolerates the behaviour keys, so --set algo=es on a BGES config runs its baseline",
    keys=ES_KEYS,
    defaults={},
    check=check_es,
    tolerates=BEHAVIOUR_KEYS,
)
