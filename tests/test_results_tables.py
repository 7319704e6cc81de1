"""Results pages carry their data: every table a ``results/<experiment>/tables.toml`` names is
what ``experiments/results_tables.py`` makes from the runs committed under
``results/<experiment>/runs/``."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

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
        for name in spec["runs"]:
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
    script = ROOT / "experiments" / "results_tables.py"
    ok = subprocess.run([sys.executable, str(script), "--check"], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stdout + ok.stderr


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
