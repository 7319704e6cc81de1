"""The behavioural regulariser protocol and the one registry of regulariser names.

A regulariser scores perturbed policies by how far their behaviour lies from a reference
set of embeddings (Alg. 7 steps 4–5): the WD of :mod:`bges.behavior.wasserstein` or one of the Fig.
6 divergences of :mod:`bges.behavior.divergences`. Config validation, the strategy and the replay
scripts all take the names from :data:`REGULARIZERS` and build instances with
:func:`regularizer_for` (from a run config) or :func:`make_regularizer` (by keywords).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from bges.behavior.divergences import (
    HellingerRegularizer,
    JensenShannonRegularizer,
    KLRegularizer,
    TVRegularizer,
)
from bges.behavior.wasserstein import WassersteinRegularizer

__all__ = ["REGULARIZERS", "Regularizer", "make_regularizer", "regularizer_for"]


@runtime_checkable
class Regularizer(Protocol):
    """What BGES needs of a behavioural regulariser.

    ``update(x, y)`` fits it to μ's support x (n, d) and the reference y (m, d) and returns a
    set-level estimate; ``scores(x)`` gives one score per row of x, (n,), larger = farther
    from the reference; the state round-trips through arrays and JSON-able values only.
    """

    input_dim: int

    def update(self, x: ArrayLike, y: ArrayLike) -> float: ...

    def scores(self, x: ArrayLike) -> np.ndarray: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


_CLASSES: dict[str, type] = {
    "wd": WassersteinRegularizer,
    "hellinger": HellingerRegularizer,
    "js": JensenShannonRegularizer,
    "kl": KLRegularizer,
    "tv": TVRegularizer,
}
REGULARIZERS = tuple(_CLASSES)


def _check_name(name: str) -> type:
    if name not in _CLASSES:
        raise ValueError(f"unknown regularizer {name!r}; expected one of {REGULARIZERS}")
    return _CLASSES[name]


def make_regularizer(name: str, input_dim: int, **kwargs: Any) -> Regularizer:
    """Build a regulariser by name with its own constructor keywords.

    Args:
        name: one of :data:`REGULARIZERS`.
        input_dim: embedding dimension d.
        **kwargs: keywords of that class's constructor; one it does not take is a TypeError.

    Raises:
        ValueError: unknown name (the message lists the valid ones).
    """
    return _check_name(name)(input_dim, **kwargs)


def regularizer_for(cfg: Any, input_dim: int) -> Regularizer:
    """The regulariser a run of ``cfg`` (a :class:`bges.config.Config`) uses.

    Each class reads the config keys that mean something to it (``from_config``): the WD its
    γ, cost, features and dual steps; the divergences only the seed.
    """
    return _check_name(cfg.regularizer).from_config(cfg, input_dim)
