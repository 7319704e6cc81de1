"""Test tiers, a real local Ray for the service tests, and a private JAX compilation cache.

Tiers (``python -m pytest -m unit -q`` while coding; ``python -m pytest -q`` runs all):

- ``unit``: no Ray, nothing that runs (or compiles) for more than a few seconds;
- ``service``: work on the session's local Ray (the ``ray_session`` fixture), or a
  policy-gradient learner's update in one process (its JAX functions compile for seconds);
- ``e2e``: the README's commands, training runs through ``bges-train`` subprocesses, real
  signals, the local 3-node cluster (``cluster`` tests are ``e2e``).

A test's tier is its ``unit`` / ``service`` / ``e2e`` mark (on the test, or ``pytestmark`` of
its module), else ``service`` when it uses ``ray_session`` and ``unit`` otherwise; two tiers,
or ``unit`` with ``ray_session``, fail the collection.

One single-node Ray per test session with 2 CPUs on loopback (see LOOPBACK_NODE_IP);
the tests folder goes on the workers' PYTHONPATH so test-only environments (``nan_env``)
import there too. The learners' compiled programs go to a temporary cache folder of the
session (``XDG_CACHE_HOME``, which the subprocesses inherit), never the user's ``~/.cache``;
this process uses it from the start, so a program compiles once per session.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
TIERS = ("unit", "service", "e2e")


def pytest_configure(config):
    cache = tempfile.mkdtemp(prefix="bges-test-cache-")
    os.environ["XDG_CACHE_HOME"] = cache
    config.add_cleanup(lambda: shutil.rmtree(cache, ignore_errors=True))
    from bges.pg.jax_runtime import use_compilation_cache

    use_compilation_cache(True)


# modules whose tests share a module-scoped fixture (a cluster, a run that later tests
# read): pytest-xdist keeps each on one worker (``--dist loadgroup``); every other test goes
# to whichever worker is free
ONE_WORKER = {"test_cluster", "test_pg_service"}


@pytest.hookimpl(tryfirst=True)  # before ``-m`` selects by the marks
def pytest_collection_modifyitems(config, items):
    errors = []
    for item in items:
        module = item.module.__name__.rpartition(".")[2]
        if module in ONE_WORKER:
            item.add_marker(pytest.mark.xdist_group(module))
        tiers = {m.name for m in item.iter_markers() if m.name in TIERS}
        if item.get_closest_marker("cluster") is not None:
            tiers.add("e2e")
        uses_ray = "ray_session" in item.fixturenames
        if not tiers:
            tiers.add("service" if uses_ray else "unit")
        if len(tiers) > 1:
            errors.append(f"{item.nodeid}: more than one tier: {sorted(tiers)}")
        elif tiers == {"unit"} and uses_ray:
            errors.append(f"{item.nodeid}: a unit test may not use ray_session")
        for tier in tiers:
            if item.get_closest_marker(tier) is None:
                item.add_marker(tier)
    if errors:
        raise pytest.UsageError("test tiers:\n" + "\n".join(errors))


_RAY_STARTED = False


def _start_ray():
    """The session's single-node Ray (idempotent)."""
    global _RAY_STARTED
    import ray

    from workers.connect import LOOPBACK_NODE_IP

    if not _RAY_STARTED:
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        path = os.pathsep.join(p for p in (str(TESTS), os.environ.get("PYTHONPATH", "")) if p)
        ray.init(
            num_cpus=2,
            include_dashboard=False,
            _node_ip_address=LOOPBACK_NODE_IP,
            log_to_driver=False,
            configure_logging=False,
            runtime_env={"env_vars": {"PYTHONPATH": path}},
        )
        _RAY_STARTED = True
    return ray


def pytest_collection_finish(session):
    """Start the session's Ray before any test runs when a selected test needs it: Ray's
    start forks its processes, and a fork after JAX has started its threads (a unit test of
    a learner, earlier in the same worker) is what JAX warns may deadlock."""
    if any("ray_session" in getattr(item, "fixturenames", ()) for item in session.items):
        _start_ray()


def pytest_sessionfinish(session):
    if _RAY_STARTED:
        import ray

        ray.shutdown()


@pytest.fixture(scope="session")
def ray_session():
    return _start_ray()
