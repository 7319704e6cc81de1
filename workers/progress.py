"""What ``bges-train`` shows while it runs: a progress bar on a terminal, else one line per
iteration (what ``ray job submit`` logs and ``--no-progress`` print)."""

from __future__ import annotations

import sys

from rich.console import Console
from rich.progress import BarColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.progress import Progress as RichProgress

from bges.common.config import Config

__all__ = ["Progress", "format_line"]


def _fields(row: dict) -> tuple[str, str, str]:
    """(eval return, behaviour term's name, its value) of a metrics row, as text."""
    ev = "-" if row.get("eval_return") is None else f"{row['eval_return']:.2f}"
    if row.get("kl") is not None:
        return ev, "kl", f"{row['kl']:.3g}"
    wd = row.get("wd_estimate")
    return ev, "wd", "-" if wd is None else f"{wd:.3g}"


def format_line(row: dict, total: int) -> str:
    """One line for an iteration's metrics row (iterations counted from 1)."""
    ev, name, value = _fields(row)
    return (
        f"it {row['iteration']}/{total} eval {ev} {name} {value} steps/s {row['steps_per_s']:.0f}"
    )


class Progress:
    """A bar that fits 80 columns (iteration, eval return, WD, steps/s, elapsed, ETA) when
    ``enabled`` and stderr is a terminal; otherwise one :func:`format_line` per iteration."""

    def __init__(self, cfg: Config, start: int, enabled: bool = True, console=None):
        self.total = cfg.iterations
        self.console = console or Console(stderr=True)
        self.bar = None
        if enabled and self.console.is_terminal:
            self.bar = RichProgress(
                BarColumn(bar_width=12),
                TextColumn("it {task.completed:.0f}/{task.total:.0f}"),
                TextColumn("eval {task.fields[eval]:>7}"),
                TextColumn("{task.fields[name]} {task.fields[wd]:>7}"),
                TextColumn("{task.fields[sps]:>6} st/s"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=self.console,
            )
            self.task = self.bar.add_task(
                "", total=self.total, completed=start, eval="-", name="WD", wd="-", sps="-"
            )

    def __enter__(self) -> Progress:
        if self.bar is not None:
            self.bar.start()
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.stop()

    def update(self, row: dict) -> None:
        if self.bar is None:
            print(format_line(row, self.total), file=sys.stderr, flush=True)
            return
        ev, name, value = _fields(row)
        self.bar.update(
            self.task,
            completed=row["iteration"],
            eval="-" if row.get("eval_return") is None else f"{row['eval_return']:.1f}",
            name=name.upper() if name == "wd" else name,
            wd=value,
            sps=f"{row['steps_per_s']:.0f}",
        )
