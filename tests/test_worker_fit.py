"""Rollout workers that cannot all be placed are refused at once, before any actor is made:
one line naming num_workers, cpus_per_worker and the cluster's CPUs, exit 2."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bges.config import make_config

TESTS = Path(__file__).resolve().parent
BGES_TRAIN = str(Path(sys.executable).parent / "bges-train")


@pytest.mark.unit
def test_check_fit_refuses_only_workers_beyond_the_cpus():
    from workers.connect import ConnectError, check_fit

    check_fit(make_config(num_workers="auto"), 2.0)
    check_fit(make_config(num_workers="auto", cpus_per_worker=0.5), 2.0)
    check_fit(make_config(num_workers=4, cpus_per_worker=0.5), 2.0)
    check_fit(make_config(num_workers=16), 16.0)  # a cluster with enough CPUs
    check_fit(make_config(num_workers=2), 32.0)
    with pytest.raises(ConnectError) as err:
        check_fit(make_config(num_workers=1000), 2.0, "this machine")
    assert str(err.value) == (
        "num_workers = 1000 with cpus_per_worker = 1 needs 1000 CPUs and this machine has 2: "
        'set num_workers <= 2 (or "auto") or a smaller cpus_per_worker'
    )
    with pytest.raises(ConnectError, match="needs 4 CPUs and the Ray cluster has 2: set a small"):
        check_fit(make_config(num_workers="auto", cpus_per_worker=4), 2.0)  # auto: at least one


@pytest.mark.service
def test_too_many_workers_for_the_session_are_refused_before_any_actor(ray_session, tmp_path):
    from workers.driver import ConnectError, train

    run = tmp_path / "run"
    free = ray_session.available_resources().get("CPU")
    start = time.monotonic()
    with pytest.raises(ConnectError, match="num_workers = 3 with cpus_per_worker = 1 needs 3"):
        train(make_config(num_workers=3, iterations=1), run, progress=False)
    # refused before any actor: nothing placed, nothing written (what it promises); the time
    # is bounded by the refusal's own work, a generous bound a loaded machine cannot reach
    assert time.monotonic() - start < 60
    assert not run.exists()
    assert ray_session.available_resources().get("CPU") == free  # nothing placed


@pytest.mark.e2e
def test_cli_refuses_a_thousand_workers_on_a_local_ray_at_once(tmp_path):
    run = tmp_path / "run"
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(TESTS), env.get("PYTHONPATH")) if p)
    start = time.monotonic()
    done = subprocess.run(
        [BGES_TRAIN, "--config", "point", "--set", "num_workers=1000", "--out", str(run)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    took = time.monotonic() - start
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert done.returncode == 2 and done.stdout == "", done.stdout + done.stderr
    assert done.stderr == (
        "bges-train: error: num_workers = 1000 with cpus_per_worker = 1 needs 1000 CPUs and "
        f'this machine has {cpus}: set num_workers <= {cpus} (or "auto") or a smaller '
        "cpus_per_worker\n"
    )
    assert took < 30 and not run.exists()
