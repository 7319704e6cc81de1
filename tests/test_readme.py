"""Every command of README.md runs as written, in a fresh folder, as a new user would.

The ``bash`` blocks run line by line (one shell per block, in order, sharing the folder) and
the ``python`` blocks as scripts. Lines that other parts of CI run instead are left out, each
with its reason (:data:`ELSEWHERE`); no other line may be. The quick start's claims are
checked: the Point run ends past the trap, the plot and the evaluation are written.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent

# line prefix -> where it runs instead
ELSEWHERE = {
    "python3 -m venv": ".ci/run makes the fresh virtual environment",
    "pip install": ".ci/run installs the project",
    "python -m pytest": "it is the command that runs this test",
    "cluster/start-local.sh": "tests/test_cluster.py runs the cluster recipe",
    "export RAY_AUTH_TOKEN_PATH": "tests/test_cluster.py runs the cluster recipe",
    "ray job submit": "tests/test_cluster.py runs the cluster recipe",
    "--working-dir": "(continuation of ray job submit)",
    "cluster/stop-local.sh": "tests/test_cluster.py runs the cluster recipe",
}


def _blocks(lang: str) -> list[str]:
    text = (ROOT / "README.md").read_text()
    return re.findall(rf"^```{lang}\n(.*?)^```", text, flags=re.S | re.M)


def _commands(block: str) -> list[str]:
    lines = [line.strip() for line in block.splitlines()]
    return [line for line in lines if line and not line.startswith("#")]


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    return env


def _run(args: list[str], cwd: Path, timeout: int) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        args, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == 0, f"{args}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


def test_every_left_out_line_is_run_elsewhere():
    for block in _blocks("bash"):
        for line in _commands(block):
            if any(line.startswith(p) for p in ELSEWHERE):
                continue
            assert line.startswith(("bges-", "tensorboard ")), f"unexpected README line: {line}"


@pytest.fixture(scope="module")
def user_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("user")


@pytest.mark.e2e
def test_the_bash_commands_run_as_written(user_dir):
    outputs = []
    for block in _blocks("bash"):
        for line in _commands(block):
            if any(line.startswith(p) for p in ELSEWHERE):
                continue
            outputs.append(_run(["bash", "-c", line], user_dir, timeout=600))
    train = json.loads(outputs[0].stdout.strip().splitlines()[-1])
    assert train["run_dir"] == "runs/point" and train["iteration"] == 200
    assert train["eval_return"] > -700  # the quick start's claim: BGES went around the wall
    assert (user_dir / "runs" / "point.png").stat().st_size > 10_000
    returns = json.loads(outputs[2].stdout)["returns"]
    assert len(returns) == 3
    video = json.loads(outputs[3].stdout)  # the quick start's video: 1 episode of 51 frames
    assert video["video"] == "runs/point.mp4" and video["frames"] == 51
    assert (user_dir / "runs" / "point.mp4").stat().st_size > 10_000
    import imageio.v3 as iio
    from test_video import _agent_x, _wall_columns

    frames = iio.imread(user_dir / "runs" / "point.mp4")  # the trained policy went around:
    left, right = _wall_columns(frames[0])
    assert _agent_x(frames[0]) < left and _agent_x(frames[-1]) > right  # its video shows it


@pytest.mark.e2e
def test_the_python_examples_run_as_written(tmp_path):
    user_dir = tmp_path  # a user's folder of its own: the examples read nothing the others wrote
    blocks = _blocks("python")
    assert len(blocks) == 2
    for i, code in enumerate(blocks):
        script = user_dir / f"example{i}.py"
        script.write_text(code)
        out = _run([sys.executable, str(script)], user_dir, timeout=300).stdout.splitlines()
        assert out, f"example {i} printed nothing"
    assert out[-1].startswith("5 ")  # the ask/tell loop printed its five iterations


@pytest.mark.e2e
def test_the_default_job_starts(tmp_path):
    """The prose's `bges-train --out runs/swimmer` (≈ 6 min) for one iteration: the defaults
    build, start and complete an iteration of the Swimmer recipe."""
    proc = _run(
        [str(BIN / "bges-train"), "--out", "runs/swimmer", "--set", "iterations=1"],
        tmp_path,
        timeout=300,
    )
    assert json.loads(proc.stdout.strip().splitlines()[-1])["iteration"] == 1
