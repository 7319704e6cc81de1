"""The run configuration: the common keys, how an algorithm declares its own, and TOML in
and out.

Every algorithm's configuration is one typed, frozen dataclass declared next to the
algorithm (:mod:`bges.es.settings`, :mod:`bges.pg.settings`): it derives from
:class:`Config`, which holds the keys every algorithm reads, and from the key groups it
shares with others (:mod:`bges.behavior.settings`), adds its own keys by
:func:`~bges.common.keys.key` — each with its meaning, default, check and metadata — and is
registered by :func:`algorithm` with its recipe (the defaults it changes). Nothing else
names a key: ``--list-keys``, docs/configuration.md, validation, resume and the learners'
JIT cache key are made from the declarations.

Sources, later ones winning: the chosen algorithm's recipe, a TOML file (``--config``: a
path, or the name of a config shipped in ``bges/configs``), then ``--set key=value``
overrides whose values are parsed as TOML literals (``beta=-0.5``, ``env="bges/Point-v0"``
or plain ``env=bges/Point-v0``). The TOML files keep flat keys. :mod:`bges.config` holds the
registry of algorithms and resolves a run's config.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bges.common.keys import ConfigError, at_least, key, positive

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "COMMON_KEYS", "PACKAGE_DIR", "AlgorithmSettings", "Config", "ConfigError", "algorithm",
    "apply", "load_toml", "parse_set", "resolve_config_path",
    "resolve_expert_path", "shipped_configs", "to_toml", "toml_value", "validate_keys",
]  # fmt: skip

PACKAGE_DIR = Path(__file__).resolve().parent.parent  # shipped configs and experts live here


def _workers(name: str, value: Any) -> None:
    if not (value == "auto" or (isinstance(value, int) and value >= 1)):
        raise ConfigError(f'{name} must be >= 1 or "auto", got {value!r}')


def _hidden(name: str, value: Any) -> None:
    if not all(h >= 1 for h in value):
        raise ConfigError(f"{name} must be positive, got {list(value)}")


def _table(name: str, value: Any) -> None:
    if not all(isinstance(k, str) for k in value):
        raise ConfigError(f"{name} must be a table of keyword arguments")


@dataclass(frozen=True)
class Config:
    """The keys every algorithm reads: the env and episode length, the run's length, seed and
    checkpoints, the workers, the eval episodes, the observation normalisation and the
    policy's hidden layers.

    An algorithm's config derives from this class (:func:`algorithm`); a ``Config`` itself is
    made only as the base of one (:func:`bges.config.make_config` picks the class by
    ``algo``).
    """

    env: str = key(
        "Swimmer-v5",
        "gymnasium id; `bges/Point-v0`, `bges/Quadruped-v0`, `bges/Multigoal-v0` are "
        "registered by `import bges`; `module:EnvId` imports `module` first",
    )
    env_kwargs: dict = key(
        dict, "keyword arguments for `gymnasium.make` (a TOML table)", factory=True, check=_table
    )
    algo: str = key(
        "bges",
        "`bges`, or `es`: vanilla ES (β = 0) at the same budget; `trpo`, `ppo`: policy "
        "gradients; `bgpg`: behaviour-guided policy gradients (Alg. 5, 6); `repulsion`: two "
        "policies that repel or attract (Alg. 8)",
    )
    horizon: int = key(1000, "H, the episode length limit", check=at_least(1), compiled=False)
    iterations: int = key(100, "T, iterations of the run", check=at_least(1), resumable=True)
    hidden_sizes: tuple[int, ...] = key((64, 64), "`mlp`: hidden layer sizes", check=_hidden)
    obs_norm: bool = key(
        True, "running observation normalisation, merged exactly from workers", compiled=False
    )
    num_workers: int | str = key(
        "auto",
        "rollout worker actors; `auto`: the CPUs Ray reports ÷ `cpus_per_worker`",
        check=_workers,
        compiled=False,
        resumable=True,
        results=False,
    )
    cpus_per_worker: float = key(
        1.0,
        "CPUs each rollout worker reserves",
        check=positive,
        compiled=False,
        resumable=True,
        results=False,
    )
    seed: int = key(0, "seed of every random draw of the run", check=at_least(0))
    checkpoint_every: int = key(
        10,
        "iterations between checkpoints (and at the end)",
        check=at_least(1),
        compiled=False,
        resumable=True,
        results=False,
    )
    eval_episodes: int = key(
        1,
        "episodes of the unperturbed θ_t per iteration (eval_return)",
        check=at_least(1),
        compiled=False,
    )
    video_every: int = key(
        0,
        "iterations between videos of the unperturbed (ES) or mean-action policy, one episode "
        "each, in `videos/iter-NNNNNN.mp4` and TensorBoard (0 = none; `pip install "
        "'bges[video]'`); it changes no result",
        check=at_least(0),
        compiled=False,
        resumable=True,
        results=False,
    )

    def __post_init__(self) -> None:
        settings = getattr(type(self), "settings", None)
        if settings is None:
            raise TypeError(
                "Config holds the common keys only: make an algorithm's config "
                "(bges.config.make_config)"
            )
        name = settings.name
        if self.algo != name:
            raise ConfigError(f"a {type(self).__name__} has algo = {name!r}, got {self.algo!r}")

    def check(self) -> None:
        """The rules that tie keys together, beyond each key's own (an algorithm's config
        adds its own and calls ``super().check()``); raises :class:`ConfigError`."""

    def worker_count(self, cpus: float | None = None) -> int:
        """Rollout workers: ``num_workers``, or for ``"auto"`` ``cpus`` (default: this
        machine's) ÷ ``cpus_per_worker``, at least 1."""
        if self.num_workers != "auto":
            return int(self.num_workers)
        if cpus is None:
            cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
            cpus = cpus or os.cpu_count() or 1
        return max(1, int(cpus // self.cpus_per_worker))

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["hidden_sizes"] = list(self.hidden_sizes)
        return d


#: the keys every algorithm reads, in the order they are listed
COMMON_KEYS = tuple(f.name for f in dataclasses.fields(Config))


@dataclass(frozen=True)
class AlgorithmSettings:
    """What :func:`algorithm` derives from one algorithm's config class (``algo = name``).

    Attributes:
        name: the value of ``algo``.
        family: ``"es"`` (the ask/tell ES strategy) or ``"pg"`` (the JAX learners).
        summary: one line for ``--help``, ``--list-keys`` and docs/configuration.md.
        config: the algorithm's config class.
        keys: the keys it reads besides :data:`COMMON_KEYS`, in declaration order.
        defaults: its recipe: the defaults it changes (a shipped config then sets only
            what depends on the environment).
        tolerates: keys it accepts without reading them. ``es`` is BGES's baseline at β = 0,
            so a BGES config (its β, embedding and dual) runs as its ES baseline with
            ``--set algo=es``; no other algorithm tolerates any key.
    """

    name: str
    family: str
    summary: str
    config: type
    keys: tuple[str, ...]
    defaults: Mapping[str, Any]
    tolerates: tuple[str, ...] = ()

    @property
    def fields(self) -> dict[str, dataclasses.Field]:
        """The config class's fields by name, in declaration order."""
        return {f.name: f for f in dataclasses.fields(self.config)}

    @property
    def reads(self) -> tuple[str, ...]:
        """Every key the algorithm reads: the common ones, then its own."""
        return (*COMMON_KEYS, *self.keys)

    @property
    def accepts(self) -> frozenset[str]:
        """The keys a config of this algorithm may set: those it reads and tolerates."""
        return frozenset(self.fields)

    def recipe(self) -> Config:
        """The config before any TOML file or ``--set``."""
        return self.config()


def algorithm(
    name: str,
    *,
    family: str,
    summary: str,
    defaults: Mapping[str, Any] | None = None,
    tolerates: Collection[str] = (),
) -> Callable[[type], type]:
    """Class decorator: the frozen config dataclass of algorithm ``name``, whose recipe
    ``defaults`` replace the declared defaults of the keys it names (their meaning, check and
    metadata stay as declared); its :class:`AlgorithmSettings` becomes ``cls.settings``."""
    recipe = {"algo": name, **(defaults or {})}

    def wrap(cls: type) -> type:
        inherited = {  # the bases' fields
            f.name: f
            for base in reversed(cls.__mro__[1:])
            for f in getattr(base, "__dataclass_fields__", {}).values()
        }
        annotations = cls.__dict__.get("__annotations__", {})
        cls.__annotations__ = annotations
        for k, value in recipe.items():
            own = cls.__dict__.get(k)
            field = own if isinstance(own, dataclasses.Field) else inherited.get(k)
            if field is None:
                raise ValueError(f"algorithm {name!r} sets a default of undeclared key {k!r}")
            if isinstance(value, dict):
                made = dataclasses.field(default_factory=lambda v=value: dict(v))
            else:
                made = dataclasses.field(default=value)
            made.metadata = field.metadata
            setattr(cls, k, made)
            annotations.setdefault(k, field.type)
        cls = dataclass(frozen=True)(cls)
        fields = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(tolerates) - set(fields))
        if unknown:
            raise ValueError(f"algorithm {name!r} tolerates undeclared keys {unknown}")
        cls.settings = AlgorithmSettings(
            name=name,
            family=family,
            summary=summary,
            config=cls,
            keys=tuple(k for k in fields if k not in COMMON_KEYS and k not in tolerates),
            defaults={k: v for k, v in recipe.items() if k != "algo"},
            tolerates=tuple(k for k in fields if k in tolerates),
        )
        return cls

    return wrap


def validate_keys(cfg: Config) -> Config:
    """Raise :class:`ConfigError` naming the first value that breaks its key's check, in
    declaration order, then the first broken rule of :meth:`Config.check`; return ``cfg``."""
    for field in dataclasses.fields(cfg):
        check = field.metadata.get("check")
        if check is not None:
            check(field.name, getattr(cfg, field.name))
    cfg.check()
    return cfg


_TOML_TYPES = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def _coerce(cfg: Config, name: str, value: Any) -> Any:
    """Convert a TOML value to the type of ``cfg``'s field ``name``, or raise ConfigError
    naming what it expects."""
    default = getattr(cfg, name)
    if name == "num_workers":
        if value == "auto" or (isinstance(value, int) and not isinstance(value, bool)):
            return value
        raise ConfigError(f'config key {name!r} expects an integer or "auto", got {value!r}')
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
    elif isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
    elif isinstance(default, float):
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    elif isinstance(default, str):
        if isinstance(value, str):
            return value
    elif isinstance(default, tuple):  # hidden_sizes
        if isinstance(value, list | tuple) and all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        ):
            return tuple(value)
        raise ConfigError(
            f"config key {name!r} expects a list of integers such as [64, 64], got {value!r}"
        )
    elif isinstance(default, dict):  # env_kwargs
        if isinstance(value, dict):
            return dict(value)
        raise ConfigError(
            f"config key {name!r} expects a table such as {{goal = [20.0, 0.0]}}, got {value!r}"
        )
    expected = _TOML_TYPES[type(default)]
    raise ConfigError(f"config key {name!r} expects {expected}, got {value!r}")


def apply(base: Config, values: Mapping[str, Any]) -> Config:
    """``values`` (TOML values, keys of ``base``'s class) over ``base``, converted to the
    keys' types; a key the class does not declare is a ConfigError naming it."""
    names = {f.name for f in dataclasses.fields(base)}
    changes = {}
    for name, value in values.items():
        if name not in names:
            raise ConfigError(f"config key {name!r} is not read by algo = {base.algo!r}")
        changes[name] = _coerce(base, name, value)
    return dataclasses.replace(base, **changes) if changes else base


def shipped_configs() -> list[str]:
    """Names of the TOML configs shipped in ``bges/configs``."""
    folder = PACKAGE_DIR / "configs"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def _file_or_shipped(spec: str, folder: str, suffix: str) -> Path | None:
    """``spec`` if it is a file, else the package's ``folder/spec+suffix`` if that is one."""
    path = Path(spec)
    if path.is_file():
        return path
    shipped = PACKAGE_DIR / folder / f"{spec.removesuffix(suffix)}{suffix}"
    return shipped if shipped.is_file() else None


def resolve_config_path(spec: str) -> Path:
    """A path to a TOML file, or the name of a shipped config (``point`` → point.toml)."""
    path = _file_or_shipped(spec, "configs", ".toml")
    if path is not None:
        return path
    names = ", ".join(shipped_configs())
    raise ConfigError(f"config {spec!r} is not a file nor a shipped config ({names})")


def resolve_expert_path(spec: str) -> Path:
    """A path to an expert .npz, or the name of a shipped expert (``swimmer`` → swimmer.npz)."""
    path = _file_or_shipped(spec, "experts", ".npz")
    if path is not None:
        return path
    raise ConfigError(f"expert {spec!r} is not a file nor a shipped expert")


def load_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"malformed TOML in {path}: {err}") from None
    except OSError as err:
        raise ConfigError(f"cannot read config {path}: {err.strerror}") from None


def parse_set(items: list[str]) -> dict[str, Any]:
    """``["beta=0.5", "env=Swimmer-v5"]`` → values; a value that is not TOML is a string."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"--set expects key=value, got {item!r}")
        try:
            out[key] = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            out[key] = raw.strip()
    return out


def toml_value(value: Any) -> str:
    """One value as a TOML literal (bool, number, string, list or inline table)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        items = ", ".join(f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in value.items())
        return "{" + items + "}" if items else "{}"
    return repr(value)


def to_toml(cfg: Config, keys: Collection[str] | None = None) -> str:
    """The config as TOML, one ``key = value`` line per key of ``keys`` (default: all), in
    declaration order."""
    items = cfg.to_dict().items()
    return "".join(f"{k} = {toml_value(v)}\n" for k, v in items if keys is None or k in keys)
