"""The module paths of bges 0.2, kept importable after the modules moved into subpackages.

``bges.strategy``, ``bges.trpo``, ``bges.wasserstein``, … (the paths ``docs/api.md`` of 0.2
named) resolve to a module that reads every attribute from where the code lives now
(:data:`MOVED`); ``import bges`` installs the finder. Nothing here imports the modules
themselves until an old path is used.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types

# old path → the modules its names now live in, searched in order
MOVED: dict[str, tuple[str, ...]] = {
    "bges.records": ("bges.common.records",),
    "bges.checkpoint": ("bges.common.checkpoint",),
    "bges.optim": ("bges.common.optim",),
    "bges.schedules": ("bges.common.schedules",),
    "bges.metrics": ("bges.common.metrics",),
    "bges.validation": ("bges.config",),
    "bges.embeddings": ("bges.behavior.embeddings",),
    "bges.features": ("bges.behavior.features",),
    "bges.geometry": ("bges.behavior.geometry",),
    "bges.dual": ("bges.behavior.dual", "bges.behavior.ascent"),
    "bges.exp_dual": ("bges.behavior.dual",),
    "bges.jax_dual": ("bges.behavior.jax_dual",),
    "bges.divergences": ("bges.behavior.divergences", "bges.behavior.regularizers"),
    "bges.regularizers": ("bges.behavior.regularizers",),
    "bges.wasserstein": ("bges.behavior.wasserstein",),
    "bges.noise": ("bges.es.noise",),
    "bges.strategy": ("bges.es.strategy",),
    "bges.policies": ("bges.es.policies",),
    "bges.rollout": ("bges.es.rollout",),
    "bges.gaussian": ("bges.pg.gaussian",),
    "bges.streams": ("bges.pg.streams",),
    "bges.trpo": ("bges.pg.trpo",),
    "bges.ppo": ("bges.pg.ppo",),
    "bges.bgpg": ("bges.pg.bgpg",),
    "bges.repulsion": ("bges.pg.repulsion",),
    "bges.jax_threads": ("bges.pg.jax_runtime",),
    "bges.trust_regions": ("bges.pg.trust_regions",),
    "bges.cli": ("bges.app.cli",),
    "bges.training": ("bges.app.training",),
    "bges.trained": ("bges.app.trained",),
    "bges.plot": ("bges.app.plot",),
    "bges.plot_multigoal": ("bges.app.plot_multigoal",),
    "bges.bench_core": ("workers.bench.core",),
    "bges.bench_wd": ("workers.bench.wd_trust",),
    "bges.reference": ("bges.app.reference",),
}


class _MovedModule(types.ModuleType):
    """An old path: each attribute comes from the first of its new modules that has it."""

    def __init__(self, name: str, targets: tuple[str, ...]):
        super().__init__(name, f"Moved: the names of {name} now live in {', '.join(targets)}.")
        self._targets = targets

    def __getattr__(self, attr: str):
        if attr.startswith("__"):
            raise AttributeError(attr)
        for target in self._targets:
            module = importlib.import_module(target)
            if hasattr(module, attr):
                return getattr(module, attr)
        raise AttributeError(f"module {self.__name__!r} has no attribute {attr!r}")

    def __dir__(self) -> list[str]:
        names: set[str] = set()
        for target in self._targets:
            names.update(n for n in dir(importlib.import_module(target)) if not n.startswith("_"))
        return sorted(names)


class _MovedFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def find_spec(self, fullname, path=None, target=None):
        if fullname in MOVED:
            return importlib.machinery.ModuleSpec(fullname, self)
        return None

    def create_module(self, spec):
        return _MovedModule(spec.name, MOVED[spec.name])

    def exec_module(self, module) -> None:
        pass


def install() -> None:
    """Make the old paths importable (once a process)."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(_MovedFinder())
