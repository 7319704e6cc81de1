"""The ES family's configurations, ``bges`` and ``es``: their keys, defaults and rules (no
JAX, no Ray; :mod:`bges.config` registers them).

BGES (Alg. 7) reads the ES keys (:class:`ESKeys`: the perturbations σ, n, the optimizer,
the fitness shaping, the linear or MLP policy, the noise table) and the behaviour keys: β
and its schedule, the embedding Φ, the regulariser (the WD dual of Alg. 1 or a Fig. 6
divergence) and the reference set. Its declared defaults are the recommended Swimmer setup
(Fig. 6). ``es`` is vanilla ES (Salimans et al. 2017): the same strategy with β = 0, which
reads no behaviour key but tolerates them, so ``--config swimmer --set algo=es`` is the
swimmer config's baseline at the same budget.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from bges.behavior.regularizers import REGULARIZERS
from bges.behavior.settings import BehaviourKeys, BetaScheduleKeys, DualKeys
from bges.common.config import COMMON_KEYS, Config, algorithm
from bges.common.keys import ConfigError, at_least, key, one_of, positive, within
from bges.common.optim import OPTIMIZERS
from bges.es.estimator import SHAPINGS

__all__ = ["BEHAVIOUR_KEYS", "BGESConfig", "ES_KEYS", "ESConfig", "ESKeys"]

EMBEDDING_NORMS = ("none", "expert", "obs")
OBSERVATION_EMBEDDINGS = ("states", "final_state")  # vectors made of whole observations


def _pairs(name: str, value: int) -> None:
    if not (value >= 2 and value % 2 == 0):
        raise ConfigError(f"{name} must be an even number >= 2 (antithetic pairs), got {value}")


def _regularizer(name: str, value: str) -> None:
    if value not in REGULARIZERS:
        raise ConfigError(f"unknown {name} {value!r}; expected one of {', '.join(REGULARIZERS)}")


@dataclass(frozen=True)
class ESKeys(Config):
    """What both ES algorithms read: the perturbations, the update, the policy, the noise
    table."""

    sigma: float = key(0.02, "σ, standard deviation of the parameter noise", check=positive)
    lr: float = key(0.02, "η, step size of the optimizer", check=positive)
    optimizer: str = key("adam", "`adam` or `sgd` (momentum 0.9)", check=one_of(OPTIMIZERS))
    l2: float = key(0.005, "L2 weight decay coefficient", check=at_least(0))
    num_perturbations: int = key(
        80,
        "n perturbed policies per iteration (n/2 antithetic pairs; App. A.1 uses 80)",
        check=_pairs,
    )
    init: str = key(
        "",
        "warm start: a run directory (its latest checkpoint) or a checkpoint directory whose θ "
        "and observation statistics start this run",
    )
    fitness_shaping: str = key(
        "centered_rank",
        "`centered_rank`, `zscore` or `none` (raw R_k − R_t and WD_k)",
        check=one_of(SHAPINGS),
    )
    policy: str = key("linear", "`linear` or `mlp` (tanh)", check=one_of(("linear", "mlp")))
    policy_bias: bool = key(False, "`linear`: add a bias term")
    chunk_pairs: int = key(
        0,
        "antithetic pairs per worker task; 0 = automatic (up to 16 tasks per worker, fewer "
        "when the pool measures that a task's dispatch costs more than the imbalance it saves)",
        check=at_least(0),
        compiled=False,
        resumable=True,
        results=False,
    )
    noise_size: int = key(
        25_000_000,
        "float32 entries of the shared noise table",
        check=at_least(1000),
        compiled=False,
    )
    save_embeddings: bool = key(
        False,
        "write `embeddings.parquet/` (n·k floats per iteration; ≈ 3 MB on Swimmer states)",
        compiled=False,
        resumable=True,
        results=False,
    )

    @property
    def num_pairs(self) -> int:
        return self.num_perturbations // 2


@algorithm(
    "bges",
    family="es",
    summary="Behavior-Guided ES (Alg. 7): ES whose perturbations also score their behaviour's "
    "WD_γ to the previous policies (β > 0 repels) or to an expert (β < 0 attracts)",
)
class BGESConfig(BetaScheduleKeys, BehaviourKeys, DualKeys, ESKeys):
    """BGES's keys (Alg. 7, App. B.2); the defaults are its recipe on Swimmer (Fig. 6)."""

    beta: float = key(
        0.5,
        "β ∈ [−1, 1] of Alg. 7: > 0 repels from the reference set, < 0 attracts (imitation "
        "of `expert`)",
        check=within(-1.0, 1.0),
    )
    beta_patience: int = key(
        10, "`adaptive`: iterations without a new best before β rises", check=at_least(1)
    )
    beta_step: float = key(0.05, "`adaptive`: change of β per adjustment", check=positive)
    regularizer: str = key(
        "wd", "`wd`, or a Fig. 6 baseline: `hellinger`, `js`, `kl`, `tv`", check=_regularizer
    )
    dual_pipeline: bool = key(
        False,
        "WD only: score iteration t's perturbations with the last fit's coefficients in "
        "iteration t's frame (where Alg. 1 starts from) and fit λ_t while iteration t + 1's "
        "rollouts run, off the master's critical path; false fits first, then scores",
        since=False,
    )
    dual_pipeline_refine: int = key(
        0,
        "with `dual_pipeline`: ascent steps of Alg. 1 the master runs from that start on "
        "iteration t's points before it scores them (on the critical path; the whole fit "
        "still runs beside the next rollouts); 0 scores with the start itself",
        check=at_least(0),
        since=0,
    )
    expert: str = key(
        "", "imitation (β < 0): `.npz` path or shipped name whose `embeddings` (m, k) are ν"
    )
    embedding_norm: str = key(
        "none",
        "`expert`: standardise every coordinate of Φ by the expert set's mean and std (needs "
        "`expert`); `obs`: each observation in a `states` / `final_state` embedding by the "
        "running observation mean and std (runs that the replay scripts cannot replay)",
        check=one_of(EMBEDDING_NORMS),
    )

    def check(self) -> None:
        super().check()
        if self.beta_schedule == "adaptive" and not self.beta > 0:
            raise ConfigError("beta_schedule = 'adaptive' needs beta > 0 (its upper bound)")
        if self.embedding_norm == "expert" and not self.expert:
            raise ConfigError("embedding_norm = 'expert' needs an expert (expert = NAME or PATH)")
        if self.embedding_norm == "obs" and self.embedding not in OBSERVATION_EMBEDDINGS:
            raise ConfigError(
                f"embedding_norm = 'obs' needs an embedding made of observations "
                f"({' or '.join(OBSERVATION_EMBEDDINGS)}), got {self.embedding!r}"
            )
        if self.dual_pipeline and self.regularizer == "wd" and self.dual_warm_start == "none":
            raise ConfigError(
                "dual_pipeline scores with the fit's warm start, and dual_warm_start = 'none' "
                "has none: set dual_pipeline = false"
            )


_ES_FIELDS = [f.name for f in dataclasses.fields(ESKeys)]
#: what both ES algorithms read besides the common keys
ES_KEYS = tuple(k for k in _ES_FIELDS if k not in COMMON_KEYS)
#: what BGES adds: β and its schedule, the embedding Φ, the regulariser, the reference set
BEHAVIOUR_KEYS = tuple(f.name for f in dataclasses.fields(BGESConfig) if f.name not in _ES_FIELDS)


@algorithm(
    "es",
    family="es",
    summary="vanilla ES (Salimans et al. 2017): Alg. 7 with β = 0, BGES's baseline at the same "
    "budget; it tolerates the behaviour keys, so --set algo=es on a BGES config runs its "
    "baseline",
    tolerates=BEHAVIOUR_KEYS,
)
class ESConfig(BGESConfig):
    """Vanilla ES: BGES's keys, of which it reads only the ES ones (β = 0)."""

    @property
    def effective_beta(self) -> float:
        return 0.0
