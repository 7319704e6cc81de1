"""Short ES, TRPO, BGPG and repulsion runs give, bit for bit, the metrics the code gave
before the layout and protocol changes of issue 29 (reference rows in ``reference_runs.json``).
Issue 30 rewrote the rows: ``wd`` is now the estimate at the policy an update ended at
(before: at the policy of its last step; for B.1's estimator the exact WD_γ of the samples),
and the runs of the new default estimators (``*-exact``, ``trpo-w2``) were added; every
other column of the 0.2 estimators' runs stayed as it was. Issue 36 (trust regions as
objects) added the ``trpo-kl`` rows, taken before that change, and the column
``update_divergence``; every other column stayed as it was.

Every column of the algorithm's record (:class:`bges.common.records.IterationResult`) is compared;
the service's timings are not. Integers and strings must be equal; floats equal to a relative
1e-5: on the machine that made the rows they are equal bit for bit, but another CPU's BLAS and
XLA kernels (AVX-512 or not) round float32 sums differently in the last bits (≈ 1e-7 relative
after two iterations, measured between an Intel and an AMD machine), which is not a change of
the code; or to an absolute 1e-7 (float32's resolution at O(1)): the debiased WD of BGPG,
≈ 1.6e-3, a difference of O(1) float32 terms, differed by 1.8e-5 relative (3e-8 absolute)
on a third machine. ``python tests/test_reference_runs.py`` rewrites the
reference file — only for a change that is meant to change results.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import tempfile
from pathlib import Path

import pyarrow.parquet as pq
import pytest

REFERENCE = Path(__file__).resolve().parent / "reference_runs.json"

# B.1's estimator as 0.2 shipped it (the defaults since issue 30 are the exact dual)
EXP_DUAL = ["wd_dual=exp", "wd_debias=false", "wd_whiten=false"]

# name: (shipped config, --set overrides); each a few seconds on 2 workers
RUNS = {
    "bges": (
        "swimmer",
        [
            "iterations=3", "num_perturbations=8", "horizon=60", "num_features=50",
            "dual_steps=20", "noise_size=200000", "num_workers=2",
        ],
    ),
    "trpo-wd": (
        "hopper-trpo",
        [
            "iterations=2", "trust_region=wd", "steps_per_iteration=256", "num_streams=4",
            "eval_every=1", "wd_states=32", "policy_steps=10", "num_workers=2", *EXP_DUAL,
            "beta_target=0", "max_wd=0",
        ],
    ),
    "trpo-wd-exact": (
        "hopper-trpo",
        [
            "iterations=2", "trust_region=wd", "steps_per_iteration=256", "num_streams=4",
            "eval_every=1", "wd_states=32", "policy_steps=10", "num_workers=2",
        ],
    ),
    "trpo-kl": (
        "hopper-trpo",
        [
            "iterations=2", "trust_region=kl", "steps_per_iteration=256", "num_streams=4",
            "eval_every=1", "num_workers=2",
        ],
    ),
    "trpo-w2": (
        "hopper-trpo",
        [
            "iterations=2", "trust_region=w2_gaussian", "steps_per_iteration=256",
            "num_streams=4", "eval_every=1", "policy_steps=10", "num_workers=2",
        ],
    ),
    "bgpg-exact": (
        "hopper-bgpg",
        [
            "iterations=2", "steps_per_iteration=256", "num_streams=4", "eval_every=1",
            "wd_states=32", "dual_steps=10", "num_workers=2",
        ],
    ),
    "bgpg": (
        "hopper-bgpg",
        [
            "iterations=2", "steps_per_iteration=256", "num_streams=4", "eval_every=1",
            "wd_states=32", "dual_steps=10", "num_workers=2", *EXP_DUAL,
        ],
    ),
    "repulsion": (
        "multigoal",
        ["iterations=2", "steps_per_iteration=300", "num_streams=2", "num_workers=2"],
    ),
}  # fmt: skip


def _algorithm_columns() -> list[str]:
    from bges.common.records import IterationResult

    return [f.name for f in dataclasses.fields(IterationResult)]


def run_rows(name: str, out: Path) -> list[dict]:
    """The algorithm's columns of a fresh run ``name`` of :data:`RUNS`, one dict a row."""
    from bges.config import build_config
    from workers.driver import train

    config, sets = RUNS[name]
    train(build_config(config, sets), out / name, progress=False)
    table = pq.read_table(out / name / "metrics.parquet")
    return table.select(_algorithm_columns()).to_pylist()


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, float) and isinstance(b, float):
        # relative 1e-5: float32 sums in BLAS/XLA kernels differ between CPUs by ~1e-7; and
        # absolute 1e-7, float32's resolution at O(1): a small difference of O(1) float32
        # terms (the debiased S_γ = WD_γ − ½ self terms, ≈ 1e-3) keeps fewer relative digits
        return math.isclose(a, b, rel_tol=1e-5, abs_tol=1e-7)
    return a == b and type(a) is type(b)


@pytest.mark.service
@pytest.mark.parametrize("name", sorted(RUNS))
def test_a_short_run_has_the_reference_metrics(ray_session, tmp_path, name):
    expected = json.loads(REFERENCE.read_text())[name]
    rows = run_rows(name, tmp_path)
    assert len(rows) == len(expected)
    for got, want in zip(rows, expected, strict=True):
        diff = {k: (got[k], want[k]) for k in want if not _same(got[k], want[k])}
        assert not diff, f"{name} iteration {want['iteration']}: {diff}"


if __name__ == "__main__":  # regenerate the reference rows (with the code they describe)
    import ray

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from workers.connect import LOOPBACK_NODE_IP

    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address=LOOPBACK_NODE_IP)
    with tempfile.TemporaryDirectory() as tmp:
        rows = {name: run_rows(name, Path(tmp)) for name in sorted(RUNS)}
    REFERENCE.write_text(json.dumps(rows, indent=1) + "\n")
    ray.shutdown()
