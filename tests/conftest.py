"""A real local Ray for the service tests (Ray's old local_mode is gone).

One single-node Ray per test session with 2 CPUs on loopback (see LOOPBACK_NODE_IP);
the tests folder goes on the workers' PYTHONPATH so test-only environments (``nan_env``)
import there too.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent


@pytest.fixture(scope="session")
def ray_session():
    import ray

    from workers.driver import LOOPBACK_NODE_IP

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
    yield ray
    ray.shutdown()
