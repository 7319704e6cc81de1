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

from bges import _moved
from bges import envs as _envs  # noqa: F401  (registers the environments with gymnasium)
from bges.app.sweep import sweep
from bges.app.trained import TrainedPolicy, load_policy
from bges.app.training import train

_moved.install()  # the module paths of 0.2 (bges.strategy, bges.trpo, …) stay importable

__version__ = "0.2.0"

__all__ = ["TrainedPolicy", "__version__", "load_policy", "sweep", "train"]
