"""Run configuration: one frozen dataclass, validated once at the edge.

Sources, later ones winning: the defaults below, a TOML file (``--config``: a path, or the
name of a config shipped in ``bges/configs``), then ``--set key=value`` overrides whose
values are parsed as TOML literals (``beta=-0.5``, ``env="bges/Point-v0"`` or plain
``env=bges/Point-v0``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from bges.geometry import COSTS  # noqa: E402
from bges.regularizers import REGULARIZERS  # noqa: E402

PACKAGE_DIR = Path(__file__).resolve().parent  # shipped configs and experts live here
ALGOS = ("bges", "es")
OPTIMIZERS = ("adam", "sgd")
BETA_SCHEDULES = ("constant", "linear", "adaptive")
POLICIES = ("linear", "mlp")
EMBEDDING_NORMS = ("none", "expert", "obs")
OBSERVATION_EMBEDDINGS = ("states", "final_state")  # vectors made of whole observations


class ConfigError(ValueError):
    """A configuration problem, reported to the user as one line."""


@dataclass(frozen=True)
class Config:
    """Hyper-parameters of a run; names follow the paper (Alg. 7, B.2) where it has them."""

    env: str = "Swimmer-v5"
    algo: str = "bges"  # "es" = vanilla ES (β = 0) at the same budget
    beta: float = 0.5  # β of Alg. 7: > 0 repels from previous policies, < 0 attracts
    beta_schedule: str = "constant"  # "linear": β → 0 over beta_decay_iters; "adaptive"
    beta_decay_iters: int = 100  # linear: β_t = β·max(0, 1 − t / beta_decay_iters)
    beta_patience: int = 10  # adaptive: iterations without a new best eval return
    beta_step: float = 0.05  # adaptive: change of β per adjustment
    sigma: float = 0.02  # σ, noise standard deviation
    lr: float = 0.02  # η, step size of the optimizer
    optimizer: str = "adam"
    l2: float = 0.005  # L2 weight decay coefficient
    num_perturbations: int = 80  # n perturbed policies per iteration (antithetic pairs: n/2)
    horizon: int = 1000  # H
    iterations: int = 50  # T
    embedding: str = "reward_to_go"  # a BEM name or "module:function"
    regularizer: str = "wd"
    gamma: float = 1.0  # γ of WD_γ in cost units (paper: 1); see relative_gamma
    relative_gamma: bool = False  # True: γ is a fraction of the mean pairwise cost
    cost: str = "sqeuclidean"
    num_features: int = 1000  # D random features of λ1, λ2
    dual_steps: int = 100  # warm-started Alg. 1 steps per iteration
    num_prev: int = 2  # reference set: embeddings of the previous k policies
    expert: str = ""  # imitation: .npz of expert embeddings used as the reference set
    # "expert": standardise Φ by the expert set's mean and std; "obs": by the running
    # observation mean and std (states / final_state embeddings only)
    embedding_norm: str = "none"
    init: str = ""  # warm start: run dir or checkpoint whose θ and obs statistics start this run
    fitness_shaping: str = "centered_rank"
    policy: str = "linear"
    hidden_sizes: tuple[int, ...] = (64, 64)
    policy_bias: bool = False  # linear policy: add a bias term
    obs_norm: bool = True
    num_workers: int = 2
    cpus_per_worker: float = 1.0
    chunk_pairs: int = 0  # antithetic pairs per worker task; 0 = automatic
    seed: int = 0
    noise_size: int = 25_000_000
    checkpoint_every: int = 10
    save_embeddings: bool = True  # write embeddings.parquet/ (n·k floats per iteration)
    eval_episodes: int = 1

    @property
    def num_pairs(self) -> int:
        return self.num_perturbations // 2

    @property
    def effective_beta(self) -> float:
        return 0.0 if self.algo == "es" else self.beta

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["hidden_sizes"] = list(self.hidden_sizes)
        return d


FIELDS = {f.name: f for f in dataclasses.fields(Config)}


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


def validate(cfg: Config) -> Config:
    """Raise ``ConfigError`` naming the first bad value; return ``cfg`` unchanged."""
    _check(cfg.algo in ALGOS, f"algo must be one of {ALGOS}, got {cfg.algo!r}")
    _check(math.isfinite(cfg.sigma) and cfg.sigma > 0, f"sigma must be > 0, got {cfg.sigma}")
    _check(math.isfinite(cfg.lr) and cfg.lr > 0, f"lr must be > 0, got {cfg.lr}")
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
    _check(cfg.optimizer in OPTIMIZERS, f"optimizer must be one of {OPTIMIZERS}")
    _check(
        cfg.regularizer in REGULARIZERS,
        f"unknown regularizer {cfg.regularizer!r}; expected one of {', '.join(REGULARIZERS)}",
    )
    _check(cfg.cost in COSTS, f"cost must be one of {COSTS}, got {cfg.cost!r}")
    _check(cfg.gamma > 0, f"gamma must be > 0, got {cfg.gamma}")
    _check(cfg.num_features >= 1, f"num_features must be >= 1, got {cfg.num_features}")
    _check(cfg.dual_steps >= 0, f"dual_steps must be >= 0, got {cfg.dual_steps}")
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
    _check(cfg.fitness_shaping in ("centered_rank", "zscore", "none"), "bad fitness_shaping")
    _check(cfg.policy in POLICIES, f"policy must be one of {POLICIES}, got {cfg.policy!r}")
    _check(all(h >= 1 for h in cfg.hidden_sizes), "hidden_sizes must be positive")
    _check(cfg.num_workers >= 1, f"num_workers must be >= 1, got {cfg.num_workers}")
    _check(cfg.cpus_per_worker > 0, f"cpus_per_worker must be > 0, got {cfg.cpus_per_worker}")
    _check(cfg.chunk_pairs >= 0, f"chunk_pairs must be >= 0, got {cfg.chunk_pairs}")
    _check(cfg.noise_size >= 1000, f"noise_size must be >= 1000, got {cfg.noise_size}")
    _check(cfg.checkpoint_every >= 1, "checkpoint_every must be >= 1")
    _check(cfg.eval_episodes >= 1, "eval_episodes must be >= 1")
    _check(cfg.seed >= 0, f"seed must be >= 0, got {cfg.seed}")
    from bges.embeddings import get_embedding  # local: embeddings imports nothing heavy

    try:
        get_embedding(cfg.embedding)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    return cfg


def _coerce(name: str, value: Any) -> Any:
    """Convert a TOML value to the field's type, or raise ConfigError."""
    default = FIELDS[name].default
    if default is dataclasses.MISSING:  # pragma: no cover - every field has a default
        default = FIELDS[name].default_factory()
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
    elif isinstance(default, tuple):
        if isinstance(value, list | tuple) and all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        ):
            return tuple(value)
    raise ConfigError(f"config key {name!r} expects {type(default).__name__}, got {value!r}")


def from_mapping(values: dict[str, Any], base: Config | None = None) -> Config:
    """Apply ``values`` over ``base`` (default: the defaults), rejecting unknown keys."""
    changes = {}
    for key, value in values.items():
        if key not in FIELDS:
            raise ConfigError(f"unknown config key {key!r}")
        changes[key] = _coerce(key, value)
    return dataclasses.replace(base or Config(), **changes)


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


def build_config(config: str | None = None, overrides: list[str] | None = None) -> Config:
    """Defaults ← TOML file ← ``--set`` overrides, validated."""
    cfg = Config()
    if config:
        cfg = from_mapping(load_toml(resolve_config_path(config)), cfg)
    cfg = from_mapping(parse_set(overrides or []), cfg)
    return validate(cfg)


def to_toml(cfg: Config) -> str:
    """The resolved config as TOML (written to the run directory)."""
    lines = []
    for key, value in cfg.to_dict().items():
        if isinstance(value, bool):
            lines.append(f"{key} = {'true' if value else 'false'}")
        elif isinstance(value, str):
            lines.append(f"{key} = {json.dumps(value)}")
        elif isinstance(value, list):
            lines.append(f"{key} = [{', '.join(str(v) for v in value)}]")
        else:
            lines.append(f"{key} = {value!r}")
    return "\n".join(lines) + "\n"
