"""Ctrl-C at any moment of ``bges-train``: one line, exit 130, no traceback, within seconds
(a signal mid-run, which checkpoints the iteration and resumes, is tests/test_failures.py).

Each test runs the ``bges-train`` console script as ``pyproject.toml`` declares it (the
wrapper pip writes: import the entry point, call it) in its own session, on the toy env of
``tests/slow_env.py``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from toy_runs import EXIT_BOUND_S, TOY, toy_env, wait_for

from bges.config import load_toml

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent


def _script(name: str) -> list[str]:
    """The console script ``name`` as pip writes it (run from the checkout's root, which
    ``python -c`` puts on sys.path, so it works before the package is reinstalled)."""
    module, func = load_toml(ROOT / "pyproject.toml")["project"]["scripts"][name].split(":")
    return [sys.executable, "-c", f"import sys; from {module} import {func}; sys.exit({func}())"]


def _start(args: list[str], **env: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*_script("bges-train"), *TOY, *args],
        env=toy_env(**env),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        start_new_session=True,  # a signal to it does not reach pytest
    )


def _interrupt(proc: subprocess.Popen) -> tuple[int, str, float]:
    """SIGINT, then (exit status, stderr, seconds to the exit); kills it past the bound."""
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=3 * EXIT_BOUND_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
    return proc.returncode, err, time.monotonic() - sent


def _interpreter_start_s() -> float:
    """Seconds this machine takes now to start Python and import its site (before any code
    of ours runs, a signal is Python's own business: "Fatal Python error: init_import_site")."""
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-c", "pass"], check=True, cwd=ROOT)
    return time.monotonic() - t0


def _bound(interpreter_start_s: float) -> float:
    """The exit bound on this machine now: :data:`EXIT_BOUND_S`, stretched when the load
    stretches even a bare interpreter's start (50 × it: ≈ 1–2 s on a quiet machine)."""
    return max(EXIT_BOUND_S, 50.0 * interpreter_start_s)


@pytest.mark.e2e
@pytest.mark.parametrize("after_s", [0.3, 1.0, 2.0])  # imports, Ray's import, Ray's start
def test_ctrl_c_in_the_first_seconds_is_one_line_at_once(tmp_path, after_s):
    run = tmp_path / "run"
    start = _interpreter_start_s()
    proc = _start(["--set", "iterations=5", "--out", str(run)])
    time.sleep(start + after_s)  # after_s into our code, on a loaded machine too
    rc, err, took = _interrupt(proc)
    assert rc == 130 and "Traceback" not in err, err
    assert err.count("\n") == 1 and err.startswith("bges-train: interrupted before the"), err
    assert err.endswith("; nothing was written\n"), err
    assert took < _bound(start), f"exited {took:.1f} s after the signal"
    assert not run.exists()


@pytest.mark.e2e
def test_ctrl_c_while_the_workers_start_does_not_wait_for_them(tmp_path):
    """Nothing is written until the workers are up: the start is abandoned at once."""
    run, markers = tmp_path / "run", tmp_path / "markers"
    markers.mkdir()
    proc = _start(
        ["--set", "iterations=5", "--out", str(run)],
        SLOW_ENV_MARKERS=str(markers),
        SLOW_ENV_ACTOR_INIT_S="60",  # each actor takes a minute to build its env
    )
    # a rollout worker (a process other than the driver) is being built: Ray is up
    wait_for(lambda: any(int(p.name) != proc.pid for p in markers.iterdir()), 240, "a worker")
    load = _interpreter_start_s()
    rc, err, took = _interrupt(proc)
    assert rc == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == (
        "bges-train: interrupted before the first iteration; nothing was written"
    )
    assert took < _bound(load), f"exited {took:.1f} s after the signal"
    assert not run.exists()


@pytest.mark.e2e
def test_a_reader_that_leaves_early_is_no_traceback():
    """``bges-train --list-keys | head -1``: the pipe closes under the command."""
    cmd = subprocess.Popen(
        _script("bges-train") + ["--list-keys"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=toy_env(),
    )
    cmd.stdout.close()  # as head does after its lines; here before the first one is written
    _, err = cmd.communicate(timeout=60)
    assert b"Traceback" not in err and b"BrokenPipe" not in err, err.decode()
    assert cmd.returncode == 141
