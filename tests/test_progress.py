"""What bges-train shows while it runs: a bar that fits 80 columns, or one line per iteration."""

from __future__ import annotations

import io
import re
import time

from rich.console import Console

from bges.config import make_config
from workers.progress import Progress, format_line

ROW = {"iteration": 37, "eval_return": -612.345, "wd_estimate": 1234.5, "steps_per_s": 20512.3}


def test_the_bar_fits_80_columns_with_elapsed_time_and_eta():
    out = io.StringIO()
    console = Console(file=out, width=80, force_terminal=True, color_system=None)
    start = time.monotonic()
    with Progress(make_config(iterations=200), 0, console=console) as bar:
        bar.update(ROW)
        bar.bar.refresh()
    took = time.monotonic() - start  # the elapsed time shown is at most this
    lines = [line for line in out.getvalue().replace("\r", "\n").splitlines() if "it 37" in line]
    assert lines, out.getvalue()
    last = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", lines[-1]).rstrip()  # terminal escapes
    assert len(last) <= 80
    assert "it 37/200" in last and "-612.3" in last and "ETA" in last
    shown = tuple(f"0:00:{k:02d}" for k in range(int(took) + 2))  # however loaded the machine
    assert last.split("ETA")[0].rstrip().endswith(shown)  # elapsed shown


def test_without_a_terminal_every_iteration_is_one_line(capsys):
    console = Console(file=io.StringIO(), force_terminal=False)
    with Progress(make_config(iterations=200), 0, console=console) as bar:
        bar.update(ROW)
        bar.update({**ROW, "iteration": 38})
    err = capsys.readouterr().err.splitlines()
    assert err == [format_line(ROW, 200), format_line({**ROW, "iteration": 38}, 200)]
    assert err[0] == "it 37/200 eval -612.35 wd 1.23e+03 steps/s 20512"
