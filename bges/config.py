"""A run's configuration, resolved and validated once at the edge.

Each algorithm declares its configuration as one frozen dataclass next to its family
(:mod:`bges.es.settings`, :mod:`bges.pg.settings`; the common keys are
:class:`~bges.common.config.Config`); :data:`ALGORITHMS` is their registry, and everything
this module knows of a key — its check, whether it may change on resume, the value that
reproduces a run stored before it existed, its older names — is read from the declaration.
:func:`build_config` resolves a run's config: the chosen algorithm's recipe (``algo`` as the
TOML file and ``--set`` give it, the last one winning) ← the TOML file ← ``--set``
overrides. A key the algorithm does not read, given explicitly, is a :class:`ConfigError` of
one line naming the key and the algorithm (``bges-train`` prints it and exits 2), and
:func:`validate` names the first value that breaks a rule. A run directory stores the keys
its algorithm accepts (:func:`stored_dict`, :func:`to_toml`); :func:`stored_config` reads
such a config back, older ones included (0.2's, which hold every key; those written before a
key was added or renamed).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Iterable, Mapping
from typing import Any

from bges.behavior.geometry import COSTS  # noqa: F401  (0.2's bges.validation names)
from bges.behavior.regularizers import REGULARIZERS  # noqa: F401
from bges.behavior.settings import BETA_SCHEDULES  # noqa: F401
from bges.behavior.wasserstein import WARM_STARTS  # noqa: F401
from bges.common.config import (
    COMMON_KEYS,
    PACKAGE_DIR,
    AlgorithmSettings,
    Config,
    ConfigError,
    apply,
    load_toml,
    parse_set,
    resolve_config_path,
    resolve_expert_path,
    shipped_configs,
    validate_keys,
)
from bges.common.config import to_toml as _to_toml
from bges.common.keys import NOT_SINCE
from bges.es.settings import BGESConfig, ESConfig
from bges.pg.settings import BGPGConfig, PPOConfig, RepulsionConfig, TRPOConfig

__all__ = [
    "ADDED_SINCE", "ALGORITHMS", "ALGOS", "COMMON_KEYS", "FIELDS", "PACKAGE_DIR", "PG_ALGOS",
    "RENAMED", "RESUMABLE_KEYS", "AlgorithmSettings", "Config", "ConfigError",
    "algorithm_defaults", "build_config", "from_mapping", "load_toml", "make_config",
    "parse_set", "reject_unread", "renamed", "resolve", "resolve_config_path",
    "resolve_expert_path", "resumable_keys", "settings_of", "shipped_configs",
    "stored_config", "stored_dict", "to_toml", "validate",
]  # fmt: skip

#: every algorithm by its ``algo`` name, in the order the docs list them
ALGORITHMS: dict[str, AlgorithmSettings] = {
    c.settings.name: c.settings
    for c in (BGESConfig, ESConfig, TRPOConfig, PPOConfig, BGPGConfig, RepulsionConfig)
}
ALGOS = tuple(ALGORITHMS)
PG_ALGOS = tuple(name for name, s in ALGORITHMS.items() if s.family == "pg")
DEFAULT_ALGO = "bges"
POLICIES = ("linear", "mlp")

#: every key of any algorithm, by name (the field of the first algorithm declaring it)
FIELDS: dict[str, dataclasses.Field] = {}
for _settings in ALGORITHMS.values():
    for _name, _field in _settings.fields.items():
        FIELDS.setdefault(_name, _field)


def _metadata_map(name: str) -> dict[str, dict[str, Any]]:
    """Per algorithm, its keys whose ``name`` metadata is set."""
    out: dict[str, dict[str, Any]] = {}
    for algo, settings in ALGORITHMS.items():
        for k, f in settings.fields.items():
            value = f.metadata.get(name)
            if value not in (None, (), NOT_SINCE):
                out.setdefault(algo, {})[k] = value
    return out


#: keys added after a run directory may have been written, with the value that reproduces
#: what such a run did (the declarations' ``since``), per algorithm
ADDED_SINCE: dict[str, dict[str, Any]] = _metadata_map("since")
#: keys renamed since, per algorithm: their older names (a run directory or a TOML file
#: written before) → their name now (the declarations' ``formerly``)
RENAMED: dict[str, dict[str, str]] = {
    algo: {old: new for new, olds in keys.items() for old in olds}
    for algo, keys in _metadata_map("formerly").items()
}


def settings_of(algo: str) -> AlgorithmSettings:
    """The settings of ``algo``; ConfigError for an unknown one."""
    if algo not in ALGORITHMS:
        raise ConfigError(f"algo must be one of {ALGOS}, got {algo!r}")
    return ALGORITHMS[algo]


def resumable_keys(algo: str) -> frozenset[str]:
    """The keys of ``algo`` that ``--resume`` may change without changing its results."""
    fields = settings_of(algo).fields
    return frozenset(k for k, f in fields.items() if f.metadata["resumable"])


#: the keys that may change on resume, of any algorithm
RESUMABLE_KEYS = frozenset().union(*(resumable_keys(a) for a in ALGORITHMS))


@functools.cache
def algorithm_defaults(algo: str) -> Config:
    """The config of ``algo`` before any TOML file or ``--set``: its recipe."""
    return settings_of(algo).recipe()


def validate(cfg: Config) -> Config:
    """Raise ``ConfigError`` naming the first bad value among the keys ``cfg.algo`` accepts;
    return ``cfg`` unchanged."""
    settings_of(cfg.algo)
    return validate_keys(cfg)


def _algo_of(values: Mapping[str, Any]) -> str:
    algo = values.get("algo", DEFAULT_ALGO)
    if not isinstance(algo, str):
        raise ConfigError(f"config key 'algo' expects a string, got {algo!r}")
    settings_of(algo)
    return algo


def from_mapping(values: Mapping[str, Any], base: Config | None = None) -> Config:
    """``values`` (TOML values) over ``base`` (default: the recipe of ``values``' ``algo``),
    not validated; a key no algorithm has, or one that ``base``'s does not accept, is a
    ConfigError naming it."""
    unknown = [k for k in values if k not in FIELDS]
    if unknown:
        raise ConfigError(f"unknown config key {unknown[0]!r}")
    if base is None:
        base = algorithm_defaults(_algo_of(values))
    elif "algo" in values and values["algo"] != base.algo:  # base's values, another algorithm
        algo = _algo_of(values)
        accepts = settings_of(algo).accepts
        carried = {k: v for k, v in base.to_dict().items() if k in accepts and k != "algo"}
        base = apply(algorithm_defaults(algo), carried)
    reject_unread(base.algo, values)
    return apply(base, values)


def make_config(**values: Any) -> Config:
    """The config of ``values``' algorithm (default ``bges``) with ``values`` over its
    recipe, not validated: ``make_config(algo="trpo", trust_region="wd")``."""
    return from_mapping(values)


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
    recipe.

    A key that no config has, or (unless ``stored``) one that the algorithm does not
    accept, is a ConfigError naming it. ``stored``: ``values`` come from a run directory,
    where a config written by 0.2 holds every key; those the algorithm does not read are
    dropped (they had no effect on the run), older names are read as the new ones, and a
    key added since (:data:`ADDED_SINCE`) that it lacks takes the value that reproduces the
    run.
    """
    unknown = [k for k in values if k not in FIELDS and not _formerly(k)]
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
        kept = {**ADDED_SINCE.get(algo, {}), **kept}
    return validate(from_mapping(kept, algorithm_defaults(algo)))


def _formerly(key: str) -> bool:
    return any(key in names for names in RENAMED.values())


def build_config(config: str | None = None, overrides: list[str] | None = None) -> Config:
    """The algorithm's recipe ← TOML file ← ``--set`` overrides, validated."""
    values = load_toml(resolve_config_path(config)) if config else {}
    if "sweep" in values:
        raise ConfigError(
            f"{config} has a [sweep] table: run it with bges-sweep (bges-train runs one run)"
        )
    return resolve({**values, **parse_set(overrides or [])})


def stored_dict(cfg: Config) -> dict[str, Any]:
    """What a run directory keeps of a config (its checkpoints' meta, ``config.toml``): the
    keys ``cfg.algo`` accepts, in declaration order."""
    return cfg.to_dict()


def stored_config(values: Mapping[str, Any]) -> Config:
    """The config a run directory stored (:func:`stored_dict`, or 0.2's every key)."""
    return resolve(values, stored=True)


def to_toml(cfg: Config) -> str:
    """The resolved config as TOML, the keys its algorithm accepts (written to the run
    directory; ``--config`` reads it back)."""
    return _to_toml(cfg)
