"""End to end on a real 3-node Ray cluster: ``cluster/start-local.sh``, ``ray job submit``
of ``bges-train``, then the run directory and where the rollouts ran.

The cluster (a head with 0 CPUs and 2 worker nodes with 1 CPU each, all on this machine)
gets its own ports, temp dir and auth token, so it cannot meet another Ray on the machine
(a test session's ``ray.init``, a developer's cluster on the default ports). Everything
is driven through subprocesses with timeouts: this process never joins the cluster, so
it does not disturb the ``ray_session`` fixture of the other tests. The cluster is stopped
with ``cluster/stop-local.sh`` (only its own processes) in the fixture's teardown, also
when the test fails. Skip with ``-m "not cluster"``.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import pytest
from processes import FELT, proc_state, run_logs

pytestmark = pytest.mark.cluster

ROOT = Path(__file__).resolve().parents[1]
START = ROOT / "cluster" / "start-local.sh"
STOP = ROOT / "cluster" / "stop-local.sh"
RUNTIME_ENV = ROOT / "cluster" / "runtime_env.yaml"
BIN = Path(sys.executable).parent  # the venv's bin: ray, bges-train

START_TIMEOUT_S = 150  # start-local.sh itself gives up after 90 s
JOB_TIMEOUT_S = 240  # the job takes ~20 s on 2 cores
CLI_TIMEOUT_S = 60


def _port(preferred: int) -> int:
    """``preferred`` if nothing listens there, else a port the OS picks."""
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", preferred))
            return preferred
        except OSError:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]


def _recorded_sessions(cluster_dir: Path) -> set[int]:
    """Session ids of the cluster's nodes, as start-local.sh records them."""
    try:
        lines = (cluster_dir / "sessions").read_text().splitlines()
        return {int(line.split()[1]) for line in lines if line.strip()}
    except (OSError, ValueError, IndexError):
        return set()


def _session_members(sids: set[int]) -> list[int]:
    """Live (non-zombie) processes in the given sessions, from /proc."""
    pids = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            # after "(comm)": state ppid pgrp session ...
            state, _ppid, _pgrp, session = (proc / "stat").read_text().rsplit(")", 1)[1].split()[:4]
        except (OSError, ValueError):
            continue
        if int(session) in sids and state != "Z":
            pids.append(int(proc.name))
    return pids


class Cluster:
    def __init__(self):
        # short path: Ray puts Unix sockets under its temp dir (limit ~107 characters)
        self.dir = Path(tempfile.mkdtemp(prefix="bges-ct-", dir="/tmp"))
        self.head_port = _port(6391)
        self.dashboard_port = _port(8266)
        self.client_port = _port(23091)
        self.address = f"http://127.0.0.1:{self.dashboard_port}"
        env = {
            k: v
            for k, v in os.environ.items()
            if not k.startswith(("RAY_", "BGES_")) and k != "PYTHONPATH"
        }
        env.update(
            PATH=f"{BIN}{os.pathsep}{env.get('PATH', '')}",
            RAY_USAGE_STATS_ENABLED="0",
            RAY_AUTH_TOKEN_PATH=str(self.dir / "auth_token"),  # start-local.sh creates it
            BGES_HEAD_PORT=str(self.head_port),
            BGES_DASHBOARD_PORT=str(self.dashboard_port),
            BGES_CLIENT_PORT=str(self.client_port),
            BGES_NUM_WORKER_NODES="2",
            BGES_CLUSTER_DIR=str(self.dir),
        )
        self.env = env

    def run(self, args, timeout, check=True) -> subprocess.CompletedProcess:
        proc = subprocess.run(
            [str(a) for a in args],
            cwd=ROOT,
            env=self.env,
            capture_output=True,
            text=True,
            timeout=timeout,
            stdin=subprocess.DEVNULL,
        )
        if check and proc.returncode != 0:
            raise AssertionError(
                f"{' '.join(map(str, args))} -> {proc.returncode}\n"
                f"stdout:\n{proc.stdout[-4000:]}\nstderr:\n{proc.stderr[-4000:]}"
            )
        return proc

    def ray(self, *args, timeout=CLI_TIMEOUT_S, check=True) -> subprocess.CompletedProcess:
        return self.run([BIN / "ray", *args], timeout, check)

    def list(self, kind: str, *filters: str) -> list[dict]:
        """``ray list nodes|jobs`` (the state API) as JSON."""
        args = [a for f in filters for a in ("--filter", f)]
        out = self.ray("list", kind, "--address", self.address, "--format", "json", *args).stdout
        return json.loads(out[out.index("[") :])

    def stop(self) -> None:
        """stop-local.sh; then no process of the cluster may be left (else: SIGKILL, error)."""
        sids = _recorded_sessions(self.dir)
        error = None
        try:
            self.run(["bash", STOP], timeout=90)
        except (AssertionError, subprocess.TimeoutExpired) as err:
            error = f"stop-local.sh failed: {err}"
        left = _session_members(sids)
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        shutil.rmtree(self.dir, ignore_errors=True)
        if left and not error:
            error = f"stop-local.sh left {len(left)} processes of the cluster alive: {left}"
        if error:
            raise AssertionError(error)


@pytest.fixture(scope="module")
def cluster():
    if shutil.which("setsid") is None:
        pytest.skip("setsid (util-linux) is needed by cluster/start-local.sh")
    c = Cluster()
    try:
        c.run(["bash", START], timeout=START_TIMEOUT_S)
        yield c
    finally:
        c.stop()


def test_bges_train_job_on_three_node_cluster(cluster, tmp_path):
    t0 = time.monotonic()
    nodes = cluster.list("nodes", "state=ALIVE")
    assert len(nodes) == 3, nodes
    head = {n["node_id"] for n in nodes if n["is_head_node"]}
    workers = {n["node_id"] for n in nodes if not n["is_head_node"]}
    assert len(head) == 1 and len(workers) == 2, nodes
    assert all(
        n["resources_total"].get("CPU", 0) == (0 if n["is_head_node"] else 1) for n in nodes
    ), nodes

    run_dir = tmp_path / "run"  # absolute: the driver's cwd is Ray's copy of the project
    job_id = f"bges-cluster-test-{uuid.uuid4().hex[:8]}"
    submit = [
        "job", "submit", "--address", cluster.address, "--submission-id", job_id,
        "--runtime-env", RUNTIME_ENV.relative_to(ROOT), "--working-dir", ".", "--",
        "bges-train", "--set", "env=Swimmer-v5", "--set", "horizon=50",
        "--set", "num_perturbations=8", "--set", "iterations=2", "--set", "checkpoint_every=1",
        "--set", "noise_size=100000", "--set", "num_features=100", "--set", "dual_steps=10",
        "--no-progress", "--out", run_dir,
    ]  # fmt: skip
    try:
        job = cluster.ray(*submit, timeout=JOB_TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired:
        cluster.ray("job", "stop", "--address", cluster.address, job_id, check=False)
        logs = cluster.ray("job", "logs", "--address", cluster.address, job_id, check=False)
        pytest.fail(f"job did not finish in {JOB_TIMEOUT_S}s; logs:\n{logs.stdout[-4000:]}")
    status = [j.get("status") for j in cluster.list("jobs", f"submission_id={job_id}")]
    report = f"job {job_id} {status}; output:\n{job.stdout[-6000:]}\n{job.stderr[-3000:]}"
    assert job.returncode == 0 and status == ["SUCCEEDED"], report

    # with --no-progress the job's log has one line per iteration
    assert "it 1/2 eval" in job.stdout and "it 2/2 eval" in job.stdout, report
    # the CLI's last line: {"run_dir", "iteration", "eval_return"}
    lines = [ln for ln in job.stdout.splitlines() if ln.startswith("{") and '"run_dir"' in ln]
    assert lines, report
    result = json.loads(lines[-1])
    assert Path(result["run_dir"]) == run_dir and result["iteration"] == 2, result

    import pyarrow.parquet as pq

    assert pq.read_table(run_dir / "metrics.parquet").num_rows == 2
    assert (run_dir / "checkpoints" / "ckpt-000002" / "meta.json").is_file()

    # placement: the rollouts ran on both worker nodes and never on the head
    summary_path = run_dir / "summary.json"
    assert summary_path.is_file(), f"no {summary_path}; run dir: {sorted(os.listdir(run_dir))}"
    summary = json.loads(summary_path.read_text())
    per_node = summary["episodes_per_node"]
    assert set(per_node) == workers, (per_node, workers, head)
    assert all(n > 0 for n in per_node.values()), per_node
    assert {w["node_id"] for w in summary["worker_locations"]} == workers, summary
    print(f"cluster job + checks took {time.monotonic() - t0:.1f}s")


def test_joining_without_the_auth_token_is_one_line_and_leaves_nothing(cluster, tmp_path):
    """The cluster uses token authentication: a driver without the token is refused in one
    line and a bounded time, before any run directory exists."""
    env = {k: v for k, v in cluster.env.items() if not k.startswith("RAY_AUTH")}
    run_dir = tmp_path / "run"
    start = time.monotonic()
    proc = subprocess.run(
        [str(BIN / "bges-train"), "--address", f"127.0.0.2:{cluster.head_port}",
         "--set", "iterations=1", "--out", str(run_dir)],
        env=env, capture_output=True, text=True, timeout=CLI_TIMEOUT_S * 3,
    )  # fmt: skip
    assert time.monotonic() - start < CLI_TIMEOUT_S * 2
    assert proc.returncode == 2, proc.stderr[-3000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot join the Ray cluster" in lines[0], proc.stderr[-3000:]
    assert not run_dir.exists()


def test_more_workers_than_the_cluster_has_cpus_are_refused_at_once(cluster, tmp_path):
    """The cluster has 2 CPUs (none on the head): 3 workers are refused in one line once
    joined, before any actor or run directory exists (2, "auto", fit: the job test)."""
    env = {**cluster.env, "PYTHONPATH": str(ROOT)}  # this checkout's driver
    run_dir = tmp_path / "run"
    address = f"127.0.0.2:{cluster.head_port}"
    start = time.monotonic()
    proc = subprocess.run(
        [str(BIN / "bges-train"), "--address", address, "--set", "num_workers=3",
         "--set", "iterations=1", "--out", str(run_dir)],
        env=env, capture_output=True, text=True, timeout=CLI_TIMEOUT_S * 3,
    )  # fmt: skip
    assert time.monotonic() - start < CLI_TIMEOUT_S
    assert proc.returncode == 2 and proc.stdout == "", proc.stderr[-3000:]
    assert proc.stderr == (
        "bges-train: error: num_workers = 3 with cpus_per_worker = 1 needs 3 CPUs and the "
        f'cluster at {address} has 2: set num_workers <= 2 (or "auto") or a smaller '
        "cpus_per_worker\n"
    )
    assert not run_dir.exists()


def test_a_sweep_job_on_three_node_cluster_with_a_worker_killed(cluster, tmp_path):
    """``ray job submit -- bges-sweep``: two runs at once, one placement group of one worker
    each (the cluster's 2 CPUs shared); a rollout worker is killed mid-sweep and its run's
    pool re-dispatches; both runs finish, the rollouts on both worker nodes, none on the head."""
    nodes = cluster.list("nodes", "state=ALIVE")
    workers = {n["node_id"] for n in nodes if not n["is_head_node"]}
    out = tmp_path / "sweep"
    job_id = f"bges-sweep-test-{uuid.uuid4().hex[:8]}"
    submit = [
        BIN / "ray", "job", "submit", "--address", cluster.address, "--submission-id", job_id,
        "--runtime-env", RUNTIME_ENV.relative_to(ROOT), "--working-dir", ".", "--",
        "bges-sweep", "--seeds", "0-1", "--set", "env=Swimmer-v5", "--set", "horizon=200",
        "--set", "num_perturbations=8", "--set", "iterations=16", "--set", "checkpoint_every=2",
        "--set", "noise_size=100000", "--set", "num_features=100", "--set", "dual_steps=10",
        "--out", out,
    ]  # fmt: skip
    job = subprocess.Popen(
        [str(a) for a in submit], cwd=ROOT, env=cluster.env, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    killed = []
    try:
        deadline = time.monotonic() + JOB_TIMEOUT_S
        runs = [out / "s0", out / "s1"]
        # kill a running worker once both runs checkpointed iteration 2, and again (at most
        # twice more, four iterations apart) while no run has logged a re-dispatched task: a
        # process on a CPU can be between tasks, and Ray restarts such a worker unseen
        next_kill = 2
        while len(killed) < 3 and job.poll() is None and time.monotonic() < deadline:
            if FELT in run_logs(runs):
                break
            if all((r / "checkpoints" / f"ckpt-{next_kill:06d}").is_dir() for r in runs):
                for pid in _session_members(_recorded_sessions(cluster.dir)):
                    try:
                        title = Path(f"/proc/{pid}/cmdline").read_bytes()
                    except OSError:
                        continue
                    if title.startswith(b"ray::RolloutWorker") and proc_state(pid) == "R":
                        os.kill(pid, signal.SIGKILL)
                        killed.append(pid)
                        next_kill += 4
                        break
            time.sleep(0.05)
        output, _ = job.communicate(timeout=max(1.0, deadline - time.monotonic()))
    except subprocess.TimeoutExpired:
        job.kill()
        cluster.ray("job", "stop", "--address", cluster.address, job_id, check=False)
        pytest.fail(f"sweep job did not finish in {JOB_TIMEOUT_S}s")
    status = [j.get("status") for j in cluster.list("jobs", f"submission_id={job_id}")]
    report = f"job {job_id} {status}, killed {killed}; output:\n{output[-6000:]}"
    assert job.returncode == 0 and status == ["SUCCEEDED"] and killed, report
    assert "finished s0: iteration 16" in output and "finished s1: iteration 16" in output, report
    seen = set()
    for run in runs:
        summary = json.loads((run / "summary.json").read_text())
        assert summary["iteration"] == 16, summary
        # one worker per run (its placement group), on a worker node
        assert len(summary["worker_locations"]) == 1, summary
        seen |= set(summary["episodes_per_node"])
    assert seen == workers, (seen, workers)
    assert FELT in run_logs(runs), report
