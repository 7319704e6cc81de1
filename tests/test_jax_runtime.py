"""How the learners compile: jitted functions shared by learners of one setting
(bges.pg.learner.shared_jit), and the persistent compilation cache (bges.pg.jax_runtime) in
fresh processes whose ``XDG_CACHE_HOME`` is a temporary folder; the thread pool is tested in
tests/test_trpo.py."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from bges.config import FIELDS, build_config
from bges.pg.learner import NOT_COMPILED
from bges.pg.trpo import TRPO

# one learner made as the master makes it, one update on a tiny Pendulum batch; prints the
# persistent-cache hits and the update's KL
PROBE = """
import sys
import gymnasium as gym
import jax.monitoring
hits = []
jax.monitoring.register_event_listener(
    lambda name, **kw: hits.append(name) if name.endswith("/cache_hits") else None
)
from bges.algorithms import make_algorithm
from bges.config import build_config
from bges.pg.streams import collect_ask
cfg = build_config("hopper-trpo", ["env=Pendulum-v1", "hidden_sizes=[4]", "horizon=200",
    "steps_per_iteration=64", "num_streams=2", "trust_region=none", "jax_cache=" + sys.argv[1]])
learner, _ = make_algorithm(cfg)
ask = learner.ask()
result = learner.tell(ask, collect_ask(gym.make(cfg.env), ask, cfg.horizon))
print(len(hits), repr(result.kl))
"""


def _probe(cache_home, jax_cache: str) -> tuple[int, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env["XDG_CACHE_HOME"] = str(cache_home)
    out = subprocess.run([sys.executable, "-c", PROBE, jax_cache], env=env, capture_output=True,
                         text=True, timeout=300, check=True)  # fmt: skip
    hits, kl = out.stdout.split()
    return int(hits), kl


def _entries(cache_home) -> set[str]:
    folder = cache_home / "bges" / "jax"
    return set(os.listdir(folder)) if folder.exists() else set()


@pytest.mark.e2e
def test_a_second_process_reads_the_compiled_learner_from_the_cache_and_off_writes_nothing(
    tmp_path,
):
    hits, kl_off = _probe(tmp_path, "false")
    assert hits == 0 and _entries(tmp_path) == set()  # off: nothing written
    hits, kl_first = _probe(tmp_path, "true")
    written = _entries(tmp_path)
    assert hits == 0 and written  # the first process compiles and writes
    hits, kl_second = _probe(tmp_path, "true")
    assert hits > 0 and _entries(tmp_path) == written  # read, nothing new compiled
    assert kl_off == kl_first == kl_second  # the same programs: the same update, bit for bit


def test_learners_of_one_setting_share_their_compiled_functions():
    """A second learner of the same compiled settings reuses the first one's jitted functions
    (no second compilation); a service-side key does not matter, a compiled one does."""

    def learner(*sets: str) -> TRPO:
        return TRPO(build_config("hopper-trpo", ["trust_region=wd", *sets]), 11, 3)

    first = learner()
    assert learner()._penalised_update is first._penalised_update
    same = learner("num_workers=7", "max_wd=0.5", "wd_states=8", "beta_measure=line_searched")
    assert same._penalised_update is first._penalised_update
    assert learner("beta=2")._penalised_update is not first._penalised_update  # β is compiled in
    assert learner("policy_lr=1e-3")._penalised_update is not first._penalised_update
    assert TRPO(first.cfg, 11, 2)._value is not first._value  # another env's sizes
    assert NOT_COMPILED <= set(FIELDS)
