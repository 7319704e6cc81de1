"""bges: Behavior-Guided Reinforcement Learning (Pacchiano et al., ICML 2020) on Ray.

``import bges`` registers the package's environments with gymnasium (``bges/Point-v0``,
``bges/Quadruped-v0``, ``bges/Multigoal-v0``) and gives the library entry points:

- :func:`bges.train` — train a policy on Ray, as ``bges-train`` does;
- :func:`bges.sweep` — many runs of a config (seeds × variants × grid) as one Ray job, as
  ``bges-sweep`` does;
- :func:`bges.load_policy` — a trained policy from a run directory, callable on
  observations.

The algorithm itself is plain NumPy with no Ray import (:class:`bges.es.strategy.BGES`, an
ask/tell object); ``workers`` holds the Ray actors that move data. The stable public API is
listed in ``docs/api.md``.
"""

import importlib

from bges import _moved
from bges import envs as _envs  # noqa: F401  (registers the environments with gymnasium)

_moved.install()  # the module paths of 0.2 (bges.strategy, bges.trpo, …) stay importable

__version__ = "0.2.0"

#: the library entry points, imported on first use (PEP 562): a worker that imports
#: ``bges.common.tasks`` does not load the command layer (``bges.app``)
_LAZY = {
    "TrainedPolicy": "bges.app.trained",
    "load_policy": "bges.app.trained",
    "sweep": "bges.app.sweep",
    "train": "bges.app.training",
}

__all__ = ["TrainedPolicy", "__version__", "load_policy", "sweep", "train"]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value  # later lookups skip this function
        return value
    raise AttributeError(f"module 'bges' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})
