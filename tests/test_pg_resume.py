"""A policy-gradient learner resumed from its checkpoint, written to disk and read back, goes
on bit for bit as the one that wrote it: the TRPO trust regions the service tests do not
resume through `bges-train --resume` (tests/test_pg_service.py: `kl`), and BGPG off-policy
(tests/test_bgpg.py resumes on-policy through the service). In one process."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

from bges.algorithms import make_algorithm
from bges.common.checkpoint import load_checkpoint, save_checkpoint
from bges.common.tasks import iterate
from bges.config import build_config
from bges.pg.streams import collect_ask

pytestmark = pytest.mark.unit

_BATCH = ["steps_per_iteration=128", "num_streams=2", "wd_states=16", "eval_every=1"]
CASES = {
    "trpo-w2_gaussian": ("hopper-trpo", ["trust_region=w2_gaussian", "policy_steps=4"]),
    "trpo-wd_particles": ("hopper-trpo", ["trust_region=wd_particles", "policy_steps=3",
                                          "sinkhorn_iters=5", "wd_action_samples=4"]),
    "trpo-kl_penalty": ("hopper-trpo", ["trust_region=kl_penalty", "policy_steps=4"]),
    "trpo-wd": ("hopper-trpo", ["trust_region=wd", "policy_steps=4", "max_wd=1.0"]),
    "trpo-wd_natural": ("hopper-trpo", ["trust_region=wd_natural"]),
    "bgpg-off_policy": ("hopper-bgpg", ["bgpg_embedding=off_policy", "dual_steps=4",
                                        "num_prev=2"]),
}  # fmt: skip


def _rows(learner, env, cfg, n: int) -> list[dict]:
    rows = []
    for _ in range(n):
        record, _ = iterate(learner, lambda ask: collect_ask(env, ask, cfg.horizon))
        rows.append(dataclasses.asdict(record))
    return rows


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_resumed_learner_is_the_uninterrupted_one_bit_for_bit(case, tmp_path):
    config, sets = CASES[case]
    cfg = build_config(config, [*_BATCH, *sets])
    a, _ = make_algorithm(cfg)
    env = gym.make(cfg.env)
    first = _rows(a, env, cfg, 2)
    save_checkpoint(tmp_path, 2, a.state_dict(), {"config": {}})
    after = _rows(a, env, cfg, 2)
    iteration, state, _ = load_checkpoint(tmp_path / "checkpoints" / "ckpt-000002")
    b, _ = make_algorithm(cfg)
    b.load_state_dict(state)
    resumed = _rows(b, gym.make(cfg.env), cfg, 2)
    assert iteration == 2 and [r["iteration"] for r in resumed] == [3, 4]
    assert resumed == after  # every column, floats exactly
    np.testing.assert_equal(a.state_dict()["policy"], b.state_dict()["policy"])
    assert first != after  # the learner moved: the comparison is not of two constants
    for key in ("policy_loss", "kl"):
        values = [r[key] for r in after]
        assert all(v is not None and np.isfinite(v) for v in values), key
