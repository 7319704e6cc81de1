"""Test helpers that look at processes through /proc and at run directories' logs: the
worker-kill tests (``test_sweep``, ``test_cluster``) find a rollout worker on a CPU and check
that its run's pool re-dispatched a task."""

from __future__ import annotations

from pathlib import Path

#: what ``workers.driver`` logs for an iteration whose pool re-dispatched a dead worker's tasks
FELT = "worker failure(s), tasks re-dispatched"


def proc_state(pid: int) -> str:
    """The process's state letter (R running, S sleeping, ...), from /proc; "" if gone."""
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return ""


def run_logs(runs: list[Path]) -> str:
    """The ``train.log`` of every run directory in ``runs`` that has one, joined."""
    return "".join((r / "train.log").read_text() for r in runs if (r / "train.log").is_file())
