"""Failures that leave nothing behind, with real signals and real kills of real runs.

Each test runs ``bges-train`` in a subprocess (its own local Ray) on a toy env from
``tests/slow_env.py``, bounded by timeouts; the run directories live in ``tmp_path``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from toy_runs import TOY, exit_bound, rows, toy_env, wait_for

pytestmark = pytest.mark.e2e

BGES_TRAIN = str(Path(sys.executable).parent / "bges-train")


def _start(args: list[str], **env: str) -> subprocess.Popen:
    return subprocess.Popen(
        [BGES_TRAIN, *TOY, *args],
        env=toy_env(**env),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # a signal to it does not reach pytest
    )


def _finish(proc: subprocess.Popen, timeout: float = 60) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        raise AssertionError(
            f"bges-train did not stop within {timeout} s:\n{err[-3000:]}"
        ) from None
    return proc.returncode, out, err


@pytest.mark.parametrize(
    "sig, code, pipeline",
    [(signal.SIGINT, 130, True), (signal.SIGTERM, 143, False)],
    ids=["SIGINT-pipelined", "SIGTERM"],
)
def test_a_signal_mid_run_checkpoints_the_last_iteration_and_resume_goes_on(
    tmp_path, sig, code, pipeline
):
    """The SIGINT run is pipelined (``dual_pipeline``: the checkpoint then also holds the fit
    in flight as its job, which the resumed run re-runs); the SIGTERM one synchronous."""
    run = tmp_path / "run"
    proc = _start(
        ["--set", "iterations=500", "--set", "checkpoint_every=1000", "--out", str(run),
         "--set", f"dual_pipeline={str(pipeline).lower()}"],
        SLOW_ENV_STEP_S="0.002",
    )  # fmt: skip
    wait_for(lambda: rows(run) >= 3, 90, "three iterations")
    sent = time.monotonic()
    proc.send_signal(sig)
    rc, _, err = _finish(proc)
    took = time.monotonic() - sent
    done = rows(run)
    assert rc == code and "Traceback" not in err, err
    assert took < exit_bound(run), f"exited {took:.1f} s after the signal"
    assert err.strip().splitlines()[-1] == (
        f"bges-train: interrupted at iteration {done}; continue with bges-train --resume {run}"
    )
    assert (run / "checkpoints" / f"ckpt-{done:06d}" / "meta.json").is_file()
    assert (
        f"stopped by {sig.name} at iteration {done}, checkpointed"
        in (run / "train.log").read_text()
    )  # the run's own log says how it ended
    if sig != signal.SIGINT:
        return  # the checkpoint is the same whichever signal wrote it: one resume suffices
    again = subprocess.run(
        [BGES_TRAIN, "--resume", str(run), "--set", f"iterations={done + 2}", "--no-progress"],
        env=toy_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert again.returncode == 0, again.stderr[-3000:]
    table = pq.read_table(run / "metrics.parquet")
    assert table.column("iteration").to_pylist() == list(range(1, done + 3))


def _master_pids(driver: int) -> list[int]:
    """Processes titled ray::Master whose grandparent (driver → raylet → actor) is ``driver``."""
    found = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmd = (proc / "cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
            parent = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
            grand = int(
                (Path("/proc") / str(parent) / "stat").read_text().rsplit(")", 1)[1].split()[1]
            )
        except (OSError, ValueError, IndexError):
            continue
        if cmd.startswith("ray::Master") and grand == driver:
            found.append(int(proc.name))
    return found


@pytest.mark.parametrize("pipeline", [True], ids=["pipelined"])
def test_a_killed_master_is_restarted_from_its_checkpoint_and_the_run_is_unchanged(
    tmp_path, pipeline
):
    """Pipelined (the restart path is the synchronous one's, plus the checkpoint's fit in
    progress, which the new master hands to a new fitter)."""
    args = ["--set", "iterations=12", "--set", "checkpoint_every=4",
            "--set", f"dual_pipeline={str(pipeline).lower()}"]  # fmt: skip
    reference = subprocess.run(
        [BGES_TRAIN, *TOY, *args, "--out", str(tmp_path / "reference")],
        env=toy_env(),
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert reference.returncode == 0, reference.stderr[-3000:]
    run = tmp_path / "run"
    proc = _start([*args, "--out", str(run)], SLOW_ENV_STEP_S="0.002")
    wait_for(lambda: rows(run) >= 6, 90, "six iterations")
    masters = _master_pids(proc.pid)
    assert len(masters) == 1, masters
    os.kill(masters[0], signal.SIGKILL)
    rc, out, err = _finish(proc, timeout=180)
    assert rc == 0, err[-3000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["master_restarts"] == 1 and summary["iteration"] == 12
    assert "the master actor died" in (run / "train.log").read_text()
    a = pq.read_table(tmp_path / "reference" / "metrics.parquet")
    b = pq.read_table(run / "metrics.parquet")
    assert b.column("iteration").to_pylist() == list(range(1, 13))
    assert b.column("eval_return").to_pylist() == a.column("eval_return").to_pylist()
