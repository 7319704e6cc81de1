"""``bges-plot``: output paths it cannot write are one line and exit 2 before any run is read;
the table's "seeds" column says how many runs a group has and which seeds."""

from __future__ import annotations

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from bges.app.cli import plot_main
from bges.config import build_config, to_toml


def _fake_run(run, seed: int) -> str:
    run.mkdir()
    (run / "config.toml").write_text(to_toml(build_config("point", [f"seed={seed}"])))
    rows = [
        {"iteration": i, "timesteps_total": 1000 * i, "wall_s": 0.5 * i, "eval_return": 1.0 * i}
        for i in range(1, 4)
    ]
    pq.write_table(pa.Table.from_pylist(rows), run / "metrics.parquet")
    return str(run)


@pytest.mark.unit
@pytest.mark.parametrize(
    "output, table, needle",
    [
        ("runs/point.txt", None, "-o {tmp}/runs/point.txt: cannot write a .txt figure; give"),
        ("afile.txt/x.png", None, "-o {tmp}/afile.txt/x.png: {tmp}/afile.txt is a file"),
        ("adir.png", None, "-o {tmp}/adir.png is a folder"),
        ("adir", None, "-o {tmp}/adir: give the figure's file name with its suffix"),
        ("plotnoext", None, "-o {tmp}/plotnoext: give the figure's file name with its suffix"),
        ("runs/point.png", None, "-o {tmp}/runs/point.png: no folder {tmp}/runs"),
        ("p.png", "afile.txt/t.md", "--table {tmp}/afile.txt/t.md: {tmp}/afile.txt is a file"),
        ("p.png", "adir.png", "--table {tmp}/adir.png is a folder"),
    ],
)
def test_plot_refuses_an_output_it_cannot_write_before_any_work(
    capsys, tmp_path, monkeypatch, output, table, needle
):
    (tmp_path / "afile.txt").write_text("keep")
    (tmp_path / "adir.png").mkdir()
    run = _fake_run(tmp_path / "run", 0)

    def no_reading(*_):
        raise AssertionError("a run was read before the output was checked")

    monkeypatch.setattr("bges.app.plot.load_run", no_reading)
    args = [run, "-o", str(tmp_path / output)]
    code = plot_main([*args, "--table", str(tmp_path / table)] if table else args)
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("bges-plot: error: ") and needle.format(tmp=tmp_path) in err, err
    assert not (tmp_path / "runs").exists() and not (tmp_path / "p.png").exists()
    assert (tmp_path / "afile.txt").read_text() == "keep"


@pytest.mark.unit
def test_plot_writes_any_figure_format_matplotlib_knows_and_says_where(tmp_path, capsys):
    run = _fake_run(tmp_path / "run", 0)
    (tmp_path / "sub").mkdir()
    for name in ("p.svg", "p.PDF", "sub/p.png"):
        assert plot_main([run, "-o", str(tmp_path / name)]) == 0
        assert (tmp_path / name).stat().st_size > 0
        assert capsys.readouterr().out.splitlines()[-1] == str(tmp_path / name)


@pytest.mark.unit
def test_the_table_says_how_many_seeds_a_group_has_and_which(tmp_path):
    runs = [_fake_run(tmp_path / f"run-s{s}", s) for s in (0, 1, 2, 3, 4)]
    table = tmp_path / "t.md"
    assert plot_main([*runs, "-o", str(tmp_path / "p.png"), "--table", str(table)]) == 0
    assert "| 5 (0–4) |" in table.read_text().splitlines()[2]
    assert plot_main([runs[3], "-o", str(tmp_path / "p.png"), "--table", str(table)]) == 0
    assert "| 1 (3) |" in table.read_text().splitlines()[2]  # one run of seed 3, not 3 seeds


@pytest.mark.unit
def test_seed_list():
    from bges.app.plot import seed_list

    assert seed_list([4, 3, 2, 1, 0]) == "5 (0–4)"
    assert seed_list([0, 1]) == "2 (0, 1)"
    assert seed_list([0, 1, 2, 5, 6, 7, 9]) == "7 (0–2, 5–7, 9)"
    assert seed_list([2, 0, 0]) == "3 (0 ×2, 2)"  # two runs of seed 0 (e.g. other num_workers)
