"""Results pages carry their data: every table a ``results/<experiment>/tables.toml`` names is
what ``experiments/results_tables.py`` makes from the runs committed under
``results/<experiment>/runs/``."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import results_tables  # noqa: E402

pytestmark = pytest.mark.unit


def test_every_committed_table_is_what_its_committed_runs_give():
    assert list(results_tables.tables()), "no results page names its tables"
    assert results_tables.check() == []


def test_a_committed_run_keeps_its_config_summary_and_metrics_and_no_checkpoint():
    for experiment, spec in results_tables.tables():
        for name in results_tables.run_names(experiment, spec):
            kept = sorted(p.name for p in (experiment / "runs" / name).iterdir())
            assert kept == sorted(results_tables.DATA), (experiment, name)


def _copy(tmp_path: Path) -> tuple[Path, dict]:
    experiment, spec = next(iter(results_tables.tables()))
    results = tmp_path / "results"
    shutil.copytree(experiment, results / experiment.name)
    return results, spec


def test_the_check_names_a_table_edited_by_hand(tmp_path):
    results, spec = _copy(tmp_path)
    page, _, name = spec["output"].partition("#")
    out = results / next(iter(results.iterdir())).name / page
    text = out.read_text()
    start = text.index(f"<!-- table {name} -->") if name else 0
    out.write_text(text[:start] + text[start:].replace(" |\n", "  |\n", 1))
    label = str(out.relative_to(results.parent)) + (f"#{name}" if name else "")
    assert label in results_tables.check(results)


def test_the_check_names_a_table_whose_run_changed(tmp_path):
    results, spec = _copy(tmp_path)
    run = next(iter(results.iterdir())) / "runs" / spec["runs"][0] / "metrics.parquet"
    table = pq.read_table(run)
    column = table.column("reward_mean").to_pylist()
    column[-1] = (column[-1] or 0.0) + 1000.0
    index = table.schema.get_field_index("reward_mean")
    pq.write_table(table.set_column(index, "reward_mean", pa.array(column)), run)
    assert len(results_tables.check(results)) >= 1


def test_the_command_checks_and_exits_1_on_a_stale_table(tmp_path):
    """``--check`` exits 0 on the committed tree, and 1 naming the table on a copy of the
    project whose table was edited by hand."""
    script = ROOT / "experiments" / "results_tables.py"
    ok = subprocess.run([sys.executable, str(script), "--check"], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    copy = tmp_path / "project"
    shutil.copytree(ROOT / "experiments", copy / "experiments")
    shutil.copytree(ROOT / "results", copy / "results")
    experiment, spec = next(iter(results_tables.tables()))
    page, _ = results_tables._place(copy / "results" / experiment.name, spec["output"])
    page.write_text(page.read_text().replace("|---|", "|--|", 1))
    stale = subprocess.run([sys.executable, str(copy / "experiments" / "results_tables.py"),
                            "--check"], capture_output=True, text=True)  # fmt: skip
    assert stale.returncode == 1, stale.stdout + stale.stderr
    assert "differs from its runs" in stale.stdout


def test_the_performance_page_s_fit_table_is_what_its_json_gives():
    """results/performance.md's ``dual_fit_points`` table is made from
    results/dual_fit_points.json by ``experiments/dual_fit_points.py --table``."""
    import json

    import dual_fit_points

    page = (ROOT / "results" / "performance.md").read_text()
    start = page.index("<!-- table dual_fit_points -->\n") + len("<!-- table dual_fit_points -->\n")
    block = page[start : page.index("<!-- /table -->", start)]
    rows = json.loads((ROOT / "results" / "dual_fit_points.json").read_text())["rows"]
    assert block.strip() == dual_fit_points.table(rows).strip()


def test_the_interval_statistics_are_the_rliable_ones():
    """IQM = the mean of the middle half; P(X > Y) counts ties as ½; each bootstrap interval
    holds its statistic, is the same at every call and narrows when the runs agree."""
    import intervals

    x = np.array([1.0, 2.0, 3.0, 4.0, 100.0])
    assert intervals.iqm(x) == pytest.approx(3.0)  # 1 and 100 trimmed
    assert intervals.prob_improvement(np.array([2.0, 3.0]), np.array([1.0, 3.0])) == 0.625
    lo, hi = intervals.iqm_interval(x)
    assert lo <= intervals.iqm(x) <= hi and (lo, hi) == intervals.iqm_interval(x)
    tight = intervals.iqm_interval(np.array([2.9, 3.0, 3.0, 3.1, 3.0]))
    assert tight[1] - tight[0] < 0.1 * (hi - lo)
    p_lo, p_hi = intervals.prob_interval(x + 0.5, x)
    assert p_lo <= intervals.prob_improvement(x + 0.5, x) <= p_hi < 1.0


def test_the_interval_table_compares_each_variant_with_the_reference(tmp_path):
    """Rows per (env, variant) with their run count; the reference's row has no ratio; a
    variant better on every seed has P(> reference) = 1 and a ratio above 1."""
    import intervals

    dirs = []
    for variant, level in (("kl", 100.0), ("better", 200.0)):
        for seed in range(3):
            run = tmp_path / f"hopper-{variant}-s{seed}"
            run.mkdir()
            rewards = [level + seed] * 60
            pq.write_table(pa.table({"reward_mean": rewards, "eval_return": rewards}),
                           run / "metrics.parquet")  # fmt: skip
            dirs.append(str(run))
    rows = intervals.table(dirs, "kl", rewards=50).splitlines()[2:]
    assert rows[0].startswith("| hopper | kl | 3 | 101 [") and "] |  |  |" in rows[0]
    assert rows[1].startswith("| hopper | better | 3 | 201 [")
    assert "| 1.99 | 1.00 [1.00, 1.00] |" in rows[1]
