"""The run configuration's keys: one frozen dataclass, their meanings, and TOML in and out.

Sources, later ones winning: the chosen algorithm's defaults, a TOML file (``--config``: a
path, or the name of a config shipped in ``bges/configs``), then ``--set key=value``
overrides whose values are parsed as TOML literals (``beta=-0.5``, ``env="bges/Point-v0"``
or plain ``env=bges/Point-v0``). Each algorithm declares the keys it reads and its own
defaults as an :class:`AlgorithmSettings` next to its family (:mod:`bges.es.settings`,
:mod:`bges.pg.settings`); :mod:`bges.config` composes them, resolves and validates a run's
config.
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

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

PACKAGE_DIR = Path(__file__).resolve().parent.parent  # shipped configs and experts live here


class ConfigError(ValueError):
    """A configuration problem, reported to the user as one line."""


def _key(default: Any, doc: str, *, factory: bool = False) -> Any:
    """A config field with its meaning; ``doc`` is the one description of the key (``bges-train
    --list-keys`` and ``docs/configuration.md`` are made from it)."""
    if factory:
        return dataclasses.field(default_factory=default, metadata={"doc": doc})
    return dataclasses.field(default=default, metadata={"doc": doc})


@dataclass(frozen=True)
class Config:
    """Hyper-parameters of a run; names follow the paper (Alg. 7, B.2) where it has them.

    Every run carries all keys; an algorithm reads the common ones (:data:`COMMON_KEYS`) and
    those its :class:`AlgorithmSettings` names. The field defaults are the recommended BGES
    setup of the Swimmer experiment (Fig. 6; see ``results/swimmer``); each other algorithm
    changes some of them (``bges.config.algorithm_defaults``), and the shipped configs in
    ``bges/configs`` set what differs per environment.
    """

    env: str = _key(
        "Swimmer-v5",
        "gymnasium id; `bges/Point-v0`, `bges/Quadruped-v0`, `bges/Multigoal-v0` are "
        "registered by `import bges`; "
        "`module:EnvId` imports `module` first",
    )
    env_kwargs: dict = _key(
        dict, "keyword arguments for `gymnasium.make` (a TOML table)", factory=True
    )
    algo: str = _key(
        "bges",
        "`bges`, or `es`: vanilla ES (β = 0) at the same budget; `trpo`, `ppo`: policy "
        "gradients; `bgpg`: behaviour-guided policy gradients (Alg. 5, 6); `repulsion`: two "
        "policies that repel or attract (Alg. 8)",
    )
    beta: float = _key(
        0.5,
        "β ∈ [−1, 1] of Alg. 7: > 0 repels from the reference set, < 0 attracts; `trpo` `wd`: "
        "the WD penalty (> 0); `bgpg`: any sign (< 0: a trust region, > 0: repulsion from the "
        "previous `num_prev` policies); `repulsion`: any sign, > 0 repels the two policies",
    )
    beta_schedule: str = _key(
        "linear",
        "`constant`; `linear`: β_t = β·max(0, 1 − t/`beta_decay_iters`); `adaptive`: β ∈ [0, β] "
        "up by `beta_step` after `beta_patience` iterations without a new best eval return, "
        "down at each new best (NSRA-ES style)",
    )
    beta_decay_iters: int = _key(100, "`linear`: iterations over which β falls to 0")
    beta_patience: int = _key(10, "`adaptive`: iterations without a new best before β rises")
    beta_step: float = _key(0.05, "`adaptive`: change of β per adjustment")
    sigma: float = _key(0.02, "σ, standard deviation of the parameter noise")
    lr: float = _key(0.02, "η, step size of the optimizer")
    optimizer: str = _key("adam", "`adam` or `sgd` (momentum 0.9)")
    l2: float = _key(0.005, "L2 weight decay coefficient")
    num_perturbations: int = _key(
        80, "n perturbed policies per iteration (n/2 antithetic pairs; App. A.1 uses 80)"
    )
    horizon: int = _key(1000, "H, the episode length limit")
    iterations: int = _key(100, "T, iterations of the run")
    embedding: str = _key(
        "states",
        "behavioural embedding Φ(τ): `states` (s_1 … s_H), `final_state`, `reward_to_go`, "
        "`actions`, `positions` (the body's (x, y) at t = 1 … H), `x_displacement`, or "
        "`module:function` taking `(Trajectory, horizon)`",
    )
    regularizer: str = _key("wd", "`wd`, or a Fig. 6 baseline: `hellinger`, `js`, `kl`, `tv`")
    gamma: float = _key(
        1.0, "γ of WD_γ, in cost units (a fraction of the mean pairwise cost with `relative_gamma`)"
    )
    relative_gamma: bool = _key(False, "γ in units of the mean pairwise cost")
    cost: str = _key("sqeuclidean", "ground cost of the WD: `sqeuclidean`, `l1`, `l2`")
    num_features: int = _key(1000, "D random features of λ1, λ2 (B.2: 1000)")
    dual_steps: int = _key(
        1000,
        "BGES, repulsion: warm-started Alg. 1 steps per iteration (B.2: 100); `bgpg`: its L "
        "alternating steps of the dual and the policy",
    )
    policy_steps: int = _key(
        100, "`trpo` penalties: Adam steps of θ on L − β·D per update (App. B.1's T)"
    )
    dual_warm_start: str = _key(
        "relative",
        "how Alg. 1 starts each iteration: `relative` (the previous coefficients in a frame "
        "refitted to the new data: λ moves with the data), `function` (the previous λ1, λ2 "
        "as the same functions of the embedding), `none` (from 0)",
    )
    dual_fit_points: int = _key(
        1000,
        "most embeddings of each side (μ, ν) Alg. 1 is fitted on: a larger side is "
        "subsampled uniformly each iteration (so the fit stays on the full product of pairs "
        "up to 1000 × 1000), every perturbation still scored; 0 = all",
    )
    dual_pipeline: bool = _key(
        False,
        "WD only: score iteration t's perturbations with the last fit's coefficients in "
        "iteration t's frame (where Alg. 1 starts from) and fit λ_t while iteration t + 1's "
        "rollouts run, off the master's critical path; false fits first, then scores",
    )
    dual_pipeline_refine: int = _key(
        0,
        "with `dual_pipeline`: ascent steps of Alg. 1 the master runs from that start on "
        "iteration t's points before it scores them (on the critical path; the whole fit "
        "still runs beside the next rollouts); 0 scores with the start itself",
    )
    num_prev: int = _key(2, "reference set: embeddings of the previous k policies (B.2: 2)")
    expert: str = _key(
        "", "imitation (β < 0): `.npz` path or shipped name whose `embeddings` (m, k) are ν"
    )
    embedding_norm: str = _key(
        "none",
        "`expert`: standardise every coordinate of Φ by the expert set's mean and std (needs "
        "`expert`); `obs`: each observation in a `states` / `final_state` embedding by the "
        "running observation mean and std (runs that the replay scripts cannot replay)",
    )
    trust_region: str = _key(
        "kl",
        "`trpo`, constrained (the natural step: CG on the divergence's Hessian at θ_old, a "
        "line search): `kl` (KL ≤ `max_kl`), `w2_natural` (the Gaussians' closed-form W2² ≤ "
        "`wd_step`, Gauss–Newton metric), `wd_natural` (the sampled actions' S_γ or WD_γ ≤ "
        "`wd_step`); penalties (surrogate − β·D by `dual_steps` Adam steps): `wd` (WD_γ of the "
        "sampled actions, `ao_steps` test-function steps each), `w2_gaussian` (closed-form "
        "W2²), `kl_penalty` (the KL, PPO's adaptive-KL form), `wd_particles` (WD_γ by "
        "Sinkhorn on `wd_action_samples` particles per state, Fig. 9), `none` (surrogate "
        "ascent). Of the Wasserstein ones `w2_natural` (whitened) matched or beat `kl` on "
        "Hopper, HalfCheetah and Walker2d and the sampled-action ones did not "
        "(results/trpo); `wd` is the sampled-action WD penalty at its best settings found",
    )
    steps_per_iteration: int = _key(1024, "policy gradients: timesteps per iteration (all streams)")
    num_streams: int = _key(
        8, "policy gradients: environment streams the batch is split into (each its own episode)"
    )
    discount: float = _key(0.99, "`trpo`, `ppo`, `bgpg`: γ of the returns")
    gae_lambda: float = _key(0.98, "`trpo`, `ppo`, `bgpg`: λ of GAE")
    max_kl: float = _key(0.01, "`trpo` `kl`: trust-region bound on the mean KL")
    cg_iters: int = _key(10, "`trpo` `kl`: conjugate-gradient iterations")
    cg_damping: float = _key(0.1, "`trpo` `kl`: damping added to the Fisher-vector products")
    line_search_steps: int = _key(10, "`trpo` `kl`: halvings of the backtracking line search")
    vf_epochs: int = _key(5, "`trpo`, `bgpg`: epochs of the value-network fit per iteration")
    vf_lr: float = _key(1e-3, "`trpo`, `bgpg`: Adam step of the value network")
    vf_batch_size: int = _key(64, "`trpo`, `bgpg`: minibatch of the value-network fit")
    policy_lr: float = _key(
        3e-4,
        "policy gradients: Adam step of the policy (`trpo`: with `wd` or `none`; `ppo`: its start)",
    )
    dual_lr: float = _key(
        0.01, "`trpo` `wd`, `bgpg`: ascent step of the test functions (B.1: 0.01)"
    )
    wd_action_samples: int = _key(
        10, "`trpo` `wd`: actions sampled per state and policy (the embedding, B.1: 10)"
    )
    wd_states: int = _key(
        0,
        "`trpo` `wd`, `bgpg` `off_policy`: states per iteration the WD term compares (0 = every "
        "state)",
    )
    ao_steps: int = _key(
        1,
        "`trpo` `wd`, `bgpg`: test-function steps per policy step (Fig. 9's T ∈ {1, 5, 10}): "
        "Adam steps (`exp`) or Sinkhorn iterations (`log_partition`)",
    )
    sinkhorn_iters: int = _key(
        50,
        "`trpo` `wd_particles`: Sinkhorn iterations per policy step; `wd_dual = log_partition`: "
        "at each iteration's start and in the line search",
    )
    max_wd: float = _key(
        0.0,
        "`trpo` penalties: if > 0, a backtracking line search halves the update until "
        "D(π_old, π_new) − D(π_old, π_old) ≤ `max_wd` and the surrogate improves (for "
        "`kl_penalty` D is the KL)",
    )
    wd_step: float = _key(
        0.02,
        "`trpo` `w2_natural`, `wd_natural`: the natural step's size, ½ sᵀHs = `wd_step`; the "
        "line search rejects D above 1.5 · `wd_step` (whitened, W2² 0.02 is a mean move of KL "
        "0.01)",
    )
    wd_dual: str = _key(
        "exp",
        "`trpo` `wd`, `bgpg`: the WD_γ estimator: `log_partition` (λ1 on μ's samples by "
        "warm-started Sinkhorn, `sinkhorn_iters` at each iteration's start and `ao_steps` per "
        "policy step, λ2 its soft c-transform: the exact WD_γ of the samples) or `exp` (B.1's "
        "random-feature test functions on the exp form, `ao_steps` Adam steps per policy step, "
        "from 0 every iteration)",
    )
    wd_debias: bool = _key(
        False,
        "`trpo` `wd`, `bgpg` (`wd_dual = log_partition`): the Sinkhorn divergence "
        "S_γ = WD_γ(μ, ν) − ½ WD_γ(μ, μ) − ½ WD_γ(ν, ν) instead of WD_γ (0 at π_new = π_old)",
    )
    wd_whiten: bool = _key(
        False,
        "`trpo` `wd`, `w2_gaussian`, `bgpg` `off_policy`: measure actions in π_old's standard "
        "deviations (one β means the same at every policy width)",
    )
    beta_target: float = _key(
        0.0,
        "`trpo` penalties: if > 0, β adapts as PPO's KL penalty: ×2 after an update whose "
        "divergence (`beta_target_on`, read as `beta_measure` says) exceeds 1.5 · target, ÷2 "
        "below target / 1.5",
    )
    beta_target_on: str = _key(
        "kl",
        "what `beta_target` bounds: `kl` or `wd` (the penalty's D) of π_new from π_old "
        "(`kl_penalty`: the KL either way)",
    )
    beta_measure: str = _key(
        "update",
        "`trpo` penalties: the update β's rule reads: `update` (the penalised update, before "
        "the line search) or `line_searched` (after it, as 0.3 did: `max_wd` at or below 1.5 · "
        "`beta_target` then lets β only fall)",
    )
    policy_opt_carry: bool = _key(
        True,
        "`trpo` penalties: the policy's Adam state carries across iterations (true) or starts "
        "fresh at every update (false)",
    )
    wd_kernel_width: float = _key(
        0.1, "`trpo` `wd`, `bgpg`: σ of the RBF kernel exp(−‖x − y‖²/σ²) of the test functions"
    )
    ppo_epochs: int = _key(10, "`ppo`: epochs over the batch per iteration")
    ppo_minibatches: int = _key(32, "`ppo`: minibatches per epoch")
    clip_coef: float = _key(0.2, "`ppo`: clip range of the probability ratio (and the value)")
    vf_coef: float = _key(0.5, "`ppo`: weight of the value loss in the joint loss")
    ent_coef: float = _key(0.0, "`ppo`: weight of the entropy bonus")
    max_grad_norm: float = _key(0.5, "`ppo`: global gradient-norm clip")
    anneal_lr: bool = _key(True, "`ppo`: the step size falls linearly to 0 over the run")
    reward_scaling: bool = _key(
        False, "`ppo`: divide rewards by the running std of the discounted return"
    )
    obs_clip: float = _key(0.0, "policy gradients: clip normalised observations (0 = off)")
    policy_init: str = _key(
        "glorot", "`trpo`, `ppo`, `bgpg`: `glorot` or `orthogonal` (gain √2) initial weights"
    )
    bgpg_embedding: str = _key(
        "off_policy",
        "`bgpg`: `off_policy` (Alg. 6: (state, action) pairs at the batch's states, "
        "reparameterised) or `on_policy` (Alg. 5: `embedding` of the batch's trajectories, "
        "importance-weighted)",
    )
    bgpg_fresh: int = _key(
        0,
        "`bgpg` `on_policy`: fresh rollouts of π_θ per iteration (Alg. 5 step a): the "
        "`dual_steps` policy steps in `bgpg_fresh` + 1 blocks, each block's μ_θ the "
        "trajectories of the policy it started from (the first block's: the batch), "
        "importance-weighted within the block; each costs `steps_per_iteration` steps",
    )
    action_noise: float = _key(
        0.3,
        "`repulsion`: fixed std of the Gaussian noise added to the mean velocity (App. B.4 "
        "gives none)",
    )
    activation: str = _key(
        "tanh", "`repulsion`: hidden units of the policies' mean networks, `tanh` or `relu`"
    )
    init: str = _key(
        "",
        "warm start: a run directory (its latest checkpoint) or a checkpoint directory whose θ "
        "and observation statistics start this run",
    )
    fitness_shaping: str = _key(
        "centered_rank", "`centered_rank`, `zscore` or `none` (raw R_k − R_t and WD_k)"
    )
    policy: str = _key(
        "linear", "`linear` or `mlp` (tanh); the policy gradients take `mlp` (a Gaussian MLP)"
    )
    hidden_sizes: tuple[int, ...] = _key((64, 64), "`mlp`: hidden layer sizes")
    policy_bias: bool = _key(False, "`linear`: add a bias term")
    obs_norm: bool = _key(True, "running observation normalisation, merged exactly from workers")
    num_workers: int | str = _key(
        "auto", "rollout worker actors; `auto`: the CPUs Ray reports ÷ `cpus_per_worker`"
    )
    cpus_per_worker: float = _key(1.0, "CPUs each rollout worker reserves")
    chunk_pairs: int = _key(
        0,
        "antithetic pairs per worker task; 0 = automatic (up to 16 tasks per worker, fewer "
        "when the pool measures that a task's dispatch costs more than the imbalance it saves)",
    )
    learner_threads: int = _key(
        1,
        "CPU threads of the policy-gradient learner's XLA runtime (0: one per core); its "
        "small operations lose more to hand-offs between threads than they gain",
    )
    jax_cache: bool = _key(
        True,
        "keep the policy-gradient learner's compiled JAX programs in "
        "`$XDG_CACHE_HOME/bges/jax` (default `~/.cache/bges/jax`): a later run skips compiling",
    )
    chunk_streams: int = _key(
        0,
        "policy-gradient streams per worker task; 0 = automatic (two tasks per worker, or one "
        "when the pool measures that dispatch outweighs the imbalance)",
    )
    seed: int = _key(0, "seed of every random draw of the run")
    noise_size: int = _key(25_000_000, "float32 entries of the shared noise table")
    checkpoint_every: int = _key(10, "iterations between checkpoints (and at the end)")
    save_embeddings: bool = _key(
        False, "write `embeddings.parquet/` (n·k floats per iteration; ≈ 3 MB on Swimmer states)"
    )
    eval_episodes: int = _key(1, "episodes of the unperturbed θ_t per iteration (eval_return)")
    eval_every: int = _key(
        1,
        "policy gradients: iterations between eval episodes (and at the last); ES evaluates "
        "every one",
    )
    video_every: int = _key(
        0,
        "iterations between videos of the unperturbed (ES) or mean-action policy, one episode "
        "each, in `videos/iter-NNNNNN.mp4` and TensorBoard (0 = none; `pip install "
        "'bges[video]'`); it changes no result",
    )

    @property
    def num_pairs(self) -> int:
        return self.num_perturbations // 2

    @property
    def effective_beta(self) -> float:
        return 0.0 if self.algo == "es" else self.beta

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


FIELDS = {f.name: f for f in dataclasses.fields(Config)}

#: keys every algorithm reads: the env and episode length, the run's length, seed and
#: checkpoints, the workers, the eval episodes, the observation normalisation and the
#: policy's hidden layers
COMMON_KEYS = (
    "env", "env_kwargs", "algo", "horizon", "iterations", "hidden_sizes", "obs_norm",
    "num_workers", "cpus_per_worker", "seed", "checkpoint_every", "eval_episodes",
    "video_every",
)  # fmt: skip


@dataclass(frozen=True)
class AlgorithmSettings:
    """What one algorithm (``cfg.algo = name``) reads of a :class:`Config`, and its recipe.

    Attributes:
        name: the value of ``algo``.
        family: ``"es"`` (the ask/tell ES strategy) or ``"pg"`` (the JAX learners).
        summary: one line for ``--help``, ``--list-keys`` and docs/configuration.md.
        keys: the keys it reads besides :data:`COMMON_KEYS`, in the order they are listed.
        defaults: its own defaults, where they differ from the keys' field defaults (the
            recipe; a shipped config then sets only what depends on the environment).
        tolerates: keys it accepts without reading them. ``es`` is BGES's baseline at β = 0,
            so a BGES config (its β, embedding and dual) runs as its ES baseline with
            ``--set algo=es``; no other algorithm tolerates any key.
        check: the algorithm's validation rules beyond the single keys' ones; raises
            :class:`ConfigError` naming the first bad value.
    """

    name: str
    family: str
    summary: str
    keys: tuple[str, ...]
    defaults: Mapping[str, Any]
    check: Callable[[Config], None]
    tolerates: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        names = (*self.keys, *self.tolerates, *self.defaults)
        unknown = sorted(set(names) - set(FIELDS))
        if unknown:
            raise ValueError(f"algorithm {self.name!r} names unknown keys {unknown}")
        if set(COMMON_KEYS) & set(self.keys) or set(self.keys) & set(self.tolerates):
            raise ValueError(f"algorithm {self.name!r} lists a key twice")

    @property
    def reads(self) -> tuple[str, ...]:
        """Every key the algorithm reads: the common ones, then its own."""
        return (*COMMON_KEYS, *self.keys)

    @property
    def accepts(self) -> frozenset[str]:
        """The keys a config of this algorithm may set: those it reads and tolerates."""
        return frozenset((*self.reads, *self.tolerates))


def key_docs() -> list[tuple[str, str, str]]:
    """(key, default as TOML, meaning) of every config key, in declaration order."""
    defaults = Config().to_dict()
    return [(name, toml_value(defaults[name]), f.metadata["doc"]) for name, f in FIELDS.items()]


_TOML_TYPES = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def _coerce(name: str, value: Any) -> Any:
    """Convert a TOML value to the field's type, or raise ConfigError naming what it expects."""
    default = Config().to_dict()[name]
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
    elif isinstance(default, list):  # hidden_sizes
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


def from_mapping(values: dict[str, Any], base: Config | None = None) -> Config:
    """Apply ``values`` over ``base`` (default: the defaults), rejecting unknown keys."""
    changes = {}
    for key, value in values.items():
        if key not in FIELDS:
            raise ConfigError(f"unknown config key {key!r}")
        changes[key] = _coerce(key, value)
    if base is not None and not changes:
        return base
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
