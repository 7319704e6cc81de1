"""A run's configuration, resolved and validated once at the edge.

Each algorithm declares the keys it reads and its own defaults in one
:class:`~bges.common.config.AlgorithmSettings` next to its family (:mod:`bges.es.settings`,
:mod:`bges.pg.settings`); :data:`ALGORITHMS` is their registry. :func:`build_config`
resolves a run's config: the chosen algorithm's defaults (``algo`` as the TOML file and
``--set`` give it, the last one winning) ← the TOML file ← ``--set`` overrides. A key the
algorithm does not read, given explicitly, is a :class:`ConfigError` of one line naming the
key and the algorithm (``bges-train`` prints it and exits 2), and :func:`validate` names the
first value that breaks a rule. A run directory stores the keys its algorithm accepts
(:func:`stored_dict`, :func:`to_toml`); :func:`stored_config` reads such a config back, and
one written by 0.2, which holds every key, by dropping the keys the algorithm does not read.
The keys, their meanings and the TOML loading are :mod:`bges.common.config` (re-exported
here).
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Mapping
from typing import Any

from bges.behavior.geometry import COSTS
from bges.behavior.regularizers import REGULARIZERS
from bges.behavior.wasserstein import WARM_STARTS
from bges.common.config import (
    COMMON_KEYS,
    FIELDS,
    PACKAGE_DIR,
    AlgorithmSettings,
    Config,
    ConfigError,
    from_mapping,
    key_docs,
    load_toml,
    parse_set,
    resolve_config_path,
    resolve_expert_path,
    shipped_configs,
)
from bges.common.config import to_toml as _to_toml
from bges.es.settings import BGES_SETTINGS, ES_SETTINGS
from bges.pg.settings import BGPG_SETTINGS, PPO_SETTINGS, REPULSION_SETTINGS, TRPO_SETTINGS

__all__ = [
    "ALGORITHMS", "ALGOS", "COMMON_KEYS", "FIELDS", "PACKAGE_DIR", "PG_ALGOS",
    "AlgorithmSettings", "Config", "ConfigError", "algorithm_defaults", "build_config",
    "from_mapping", "key_docs", "load_toml", "parse_set", "reject_unread", "resolve",
    "resolve_config_path", "resolve_expert_path", "settings_of", "shipped_configs",
    "stored_config", "stored_dict", "to_toml", "validate",
]  # fmt: skip

#: every algorithm by its ``algo`` name, in the order the docs list them
ALGORITHMS: dict[str, AlgorithmSettings] = {
    s.name: s
    for s in (
        BGES_SETTINGS, ES_SETTINGS, TRPO_SETTINGS, PPO_SETTINGS, BGPG_SETTINGS,
        REPULSION_SETTINGS,
    )
}  # fmt: skip
ALGOS = tuple(ALGORITHMS)
PG_ALGOS = tuple(name for name, s in ALGORITHMS.items() if s.family == "pg")
DEFAULT_ALGO = Config().algo
BETA_SCHEDULES = ("constant", "linear", "adaptive")
POLICIES = ("linear", "mlp")


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


def settings_of(algo: str) -> AlgorithmSettings:
    """The settings of ``algo``; ConfigError for an unknown one."""
    if algo not in ALGORITHMS:
        raise ConfigError(f"algo must be one of {ALGOS}, got {algo!r}")
    return ALGORITHMS[algo]


@functools.cache
def algorithm_defaults(algo: str) -> Config:
    """The config of ``algo`` before any TOML file or ``--set``: its recipe."""
    settings = settings_of(algo)
    return from_mapping({**settings.defaults, "algo": algo})


def _check_common(cfg: Config) -> None:
    """The rules of :data:`COMMON_KEYS`."""
    _check(cfg.horizon >= 1, f"horizon must be >= 1, got {cfg.horizon}")
    _check(cfg.iterations >= 1, f"iterations must be >= 1, got {cfg.iterations}")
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
    _check(cfg.checkpoint_every >= 1, "checkpoint_every must be >= 1")
    _check(cfg.eval_episodes >= 1, "eval_episodes must be >= 1")
    _check(cfg.video_every >= 0, f"video_every must be >= 0, got {cfg.video_every}")
    _check(cfg.seed >= 0, f"seed must be >= 0, got {cfg.seed}")


def _check_shared(cfg: Config, keys: frozenset[str]) -> None:
    """The rules of the keys that algorithms of both families read (β's schedule, the WD
    dual, the reference set, the embedding, the policy), for those among ``keys``."""
    if "beta_schedule" in keys:
        _check(
            cfg.beta_schedule in BETA_SCHEDULES,
            f"beta_schedule must be one of {BETA_SCHEDULES}, got {cfg.beta_schedule!r}",
        )
        _check(
            cfg.beta_schedule != "adaptive" or cfg.beta > 0,
            "beta_schedule = 'adaptive' needs beta > 0 (its upper bound)",
        )
    if "beta_decay_iters" in keys:
        _check(
            cfg.beta_decay_iters >= 1, f"beta_decay_iters must be >= 1, got {cfg.beta_decay_iters}"
        )
    if "beta_patience" in keys:
        _check(cfg.beta_patience >= 1, f"beta_patience must be >= 1, got {cfg.beta_patience}")
        _check(cfg.beta_step > 0, f"beta_step must be > 0, got {cfg.beta_step}")
    if "regularizer" in keys:
        _check(
            cfg.regularizer in REGULARIZERS,
            f"unknown regularizer {cfg.regularizer!r}; expected one of {', '.join(REGULARIZERS)}",
        )
    if "cost" in keys:
        _check(cfg.cost in COSTS, f"cost must be one of {COSTS}, got {cfg.cost!r}")
        _check(
            cfg.dual_warm_start in WARM_STARTS,
            f"dual_warm_start must be one of {WARM_STARTS}, got {cfg.dual_warm_start!r}",
        )
    if "gamma" in keys:
        _check(cfg.gamma > 0, f"gamma must be > 0, got {cfg.gamma}")
        _check(cfg.num_features >= 1, f"num_features must be >= 1, got {cfg.num_features}")
    if "dual_steps" in keys:
        _check(cfg.dual_steps >= 0, f"dual_steps must be >= 0, got {cfg.dual_steps}")
    if "policy_steps" in keys:
        _check(cfg.policy_steps >= 0, f"policy_steps must be >= 0, got {cfg.policy_steps}")
    if "dual_fit_points" in keys:
        _check(cfg.dual_fit_points >= 0, f"dual_fit_points must be >= 0, got {cfg.dual_fit_points}")
    if "num_prev" in keys:
        _check(cfg.num_prev >= 1, f"num_prev must be >= 1, got {cfg.num_prev}")
    if "policy" in keys:
        _check(cfg.policy in POLICIES, f"policy must be one of {POLICIES}, got {cfg.policy!r}")
    if "embedding" in keys:
        from bges.behavior.embeddings import get_embedding  # imports nothing heavy

        try:
            get_embedding(cfg.embedding)
        except ValueError as err:
            raise ConfigError(str(err)) from None


def validate(cfg: Config) -> Config:
    """Raise ``ConfigError`` naming the first bad value among the keys ``cfg.algo`` accepts;
    return ``cfg`` unchanged."""
    settings = settings_of(cfg.algo)
    _check_common(cfg)
    _check_shared(cfg, settings.accepts)
    settings.check(cfg)
    return cfg


def _algo_of(values: Mapping[str, Any]) -> str:
    if "algo" not in values:
        return DEFAULT_ALGO
    return from_mapping({"algo": values["algo"]}).algo


def reject_unread(algo: str, keys: Iterable[str]) -> None:
    """ConfigError naming the first of ``keys`` that ``algo`` does not accept."""
    accepts = settings_of(algo).accepts
    for key in keys:
        if key in RENAMED.get(algo, {}):
            raise ConfigError(
                f"config key {key!r} of algo = {algo!r} is now {RENAMED[algo][key]!r}"
            )
        if key not in accepts:
            raise ConfigError(
                f"config key {key!r} is not read by algo = {algo!r} "
                f"(bges-train --list-keys --algo {algo} lists its keys)"
            )


#: keys added after a run directory may have been written, with the value that reproduces
#: what such a run did (issue 30's estimators; their defaults now differ)
ADDED_SINCE = {
    "wd_dual": "exp",
    "wd_debias": False,
    "wd_whiten": False,
    "beta_target": 0.0,
    "beta_target_on": "kl",
    "bgpg_fresh": 0,
    "beta_measure": "line_searched",
    "policy_opt_carry": True,
    "dual_fit_points": 0,
    "dual_pipeline": False,
    "dual_pipeline_refine": 0,
}


#: keys renamed since, per algorithm: what a run directory (or a TOML file) written before
#: calls them, and their name now (issue 38: one name per idea)
RENAMED = {"trpo": {"dual_steps": "policy_steps"}}


def renamed(values: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` with the old names of its algorithm's renamed keys (:data:`RENAMED`) replaced
    by the new ones; a value under both names is a ConfigError."""
    names = RENAMED.get(_algo_of(values), {})
    out = dict(values)
    for old, new in names.items():
        if old in out:
            if new in out:
                raise ConfigError(f"{old!r} is the old name of {new!r}: give one of them")
            out[new] = out.pop(old)
    return out


def resolve(values: Mapping[str, Any], *, stored: bool = False) -> Config:
    """The validated config of the explicitly given ``values`` over their algorithm's
    defaults.

    A key that no config has, or (unless ``stored``) one that the algorithm does not
    accept, is a ConfigError naming it. ``stored``: ``values`` come from a run directory,
    where a config written by 0.2 holds every key; those the algorithm does not read are
    dropped (they had no effect on the run), and a key added since (:data:`ADDED_SINCE`)
    that it lacks takes the value that reproduces the run.
    """
    unknown = [k for k in values if k not in FIELDS]
    if unknown:
        raise ConfigError(f"unknown config key {unknown[0]!r}")
    if stored:
        values = renamed(values)
    algo = _algo_of(values)
    accepts = settings_of(algo).accepts
    if not stored:
        reject_unread(algo, values)
    kept = {k: v for k, v in values.items() if k in accepts}
    if stored:
        kept = {**{k: v for k, v in ADDED_SINCE.items() if k in accepts}, **kept}
    return validate(from_mapping(kept, algorithm_defaults(algo)))


def build_config(config: str | None = None, overrides: list[str] | None = None) -> Config:
    """The algorithm's defaults ← TOML file ← ``--set`` overrides, validated."""
    values = load_toml(resolve_config_path(config)) if config else {}
    if "sweep" in values:
        raise ConfigError(
            f"{config} has a [sweep] table: run it with bges-sweep (bges-train runs one run)"
        )
    return resolve({**values, **parse_set(overrides or [])})


def stored_dict(cfg: Config) -> dict[str, Any]:
    """What a run directory keeps of a config (its checkpoints' meta, ``config.toml``): the
    keys ``cfg.algo`` accepts, in declaration order."""
    accepts = settings_of(cfg.algo).accepts
    return {k: v for k, v in cfg.to_dict().items() if k in accepts}


def stored_config(values: Mapping[str, Any]) -> Config:
    """The config a run directory stored (:func:`stored_dict`, or 0.2's every key)."""
    return resolve(values, stored=True)


def to_toml(cfg: Config) -> str:
    """The resolved config as TOML, the keys its algorithm accepts (written to the run
    directory; ``--config`` reads it back)."""
    return _to_toml(cfg, settings_of(cfg.algo).accepts)
