"""``bges-sweep``: the plan of a sweep (unit) and a sweep end to end on a local Ray with a
rollout worker and a run's driver killed, a Ctrl-C and two reruns (e2e). The sweep on the
local 3-node cluster is in test_cluster.py."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from processes import FELT, proc_state, run_logs

from bges.app.cli import sweep_main, train_main
from bges.app.sweep import load_sweep, parse_grid, parse_seeds, plan_sweep, split_values, sweep_runs
from bges.common.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint
from bges.config import ConfigError, resolve, stored_dict

BIN = Path(sys.executable).parent
SMALL = [
    "env=Swimmer-v5",
    "horizon=50",
    "num_perturbations=8",
    "noise_size=100000",
    "num_features=100",
    "dual_steps=10",
]


@pytest.mark.unit
def test_seeds_ranges_and_lists():
    assert parse_seeds("0-3") == [0, 1, 2, 3]
    assert parse_seeds("0,3,5-7") == [0, 3, 5, 6, 7]
    assert parse_seeds("2,1-3") == [2, 1, 3]  # each once, in the order given
    assert parse_seeds([4, 1]) == [4, 1] and parse_seeds(7) == [7]
    for bad in ("", "a", "3-1", "1-", "-1", "0-999999999", True, [1.5]):
        with pytest.raises(ConfigError, match="seeds"):
            parse_seeds(bad)


@pytest.mark.unit
def test_grid_values_are_set_literals_and_brackets_do_not_split():
    assert split_values("wd,kl, [32,32] ,{a = 1, b = 2},'x,y'") == [
        "wd", "kl", "[32,32]", "{a = 1, b = 2}", "'x,y'",
    ]  # fmt: skip
    grid = parse_grid(["regularizer=wd,kl,tv", "hidden_sizes=[32,32],[64]", "beta=0.5,1"])
    assert grid == {
        "regularizer": ["wd", "kl", "tv"],
        "hidden_sizes": [[32, 32], [64]],
        "beta": [0.5, 1],
    }
    for bad in ("beta", "beta=", "=1,2", "beta=1,,2"):
        with pytest.raises(ConfigError, match="--grid"):
            parse_grid([bad])


@pytest.mark.unit
def test_runs_are_variants_then_grid_then_seeds(tmp_path):
    sweep = load_sweep(
        None,
        tmp_path,
        seeds="0-1",
        grid=["regularizer=wd,kl", "beta=0.5"],
        variants=["bges", "es algo=es"],
        overrides=SMALL,
    )
    names = [r.name for r in sweep_runs(sweep)]
    assert names[:4] == [
        "bges-regularizer=wd-beta=0.5-s0",
        "bges-regularizer=kl-beta=0.5-s0",
        "es-regularizer=wd-beta=0.5-s0",
        "es-regularizer=kl-beta=0.5-s0",
    ]
    assert len(names) == 8 and names[4] == "bges-regularizer=wd-beta=0.5-s1"
    es = sweep_runs(sweep)[2].values
    assert es == {"algo": "es", "regularizer": "wd", "beta": 0.5, "seed": 0}
    plain = load_sweep(None, tmp_path, seeds="3", overrides=SMALL)
    assert [r.name for r in sweep_runs(plain)] == ["s3"]


@pytest.mark.unit
def test_a_variant_may_name_a_config_file_of_its_own(tmp_path):
    """``config=NAME`` in a variant: that file's keys, then the sweep's ``--set``, then the
    variant's own keys, the grid's and the seed."""
    from bges.app.sweep import run_values

    sweep = load_sweep(
        "point",
        tmp_path,
        seeds="1",
        variants=["bges", "hopper-kl config=hopper-trpo trust_region=kl iterations=3"],
        overrides=["iterations=7", "checkpoint_every=5"],
    )
    point, hopper = (run_values(sweep, r) for r in sweep_runs(sweep))
    assert point["env"] == "bges/Point-v0" and point["iterations"] == 7 and point["seed"] == 1
    assert hopper["env"] == "Hopper-v5" and hopper["algo"] == "trpo"
    assert hopper["trust_region"] == "kl" and hopper["iterations"] == 3
    assert hopper["checkpoint_every"] == 5 and "config" not in hopper and hopper["seed"] == 1
    with pytest.raises(ConfigError, match="is not a file nor a shipped config"):
        load_sweep(None, tmp_path, variants=["x config=no-such-file"])


@pytest.mark.unit
def test_a_config_files_sweep_table(tmp_path):
    path = tmp_path / "sw.toml"
    path.write_text(
        'env = "Swimmer-v5"\nhorizon = 50\n[sweep]\nseeds = "0-2"\n'
        '[sweep.grid]\nregularizer = ["wd", "kl"]\n'
        '[sweep.variants]\nbges = {}\nes = { algo = "es" }\n'
    )
    sweep = load_sweep(str(path), tmp_path / "out", grid=["beta=1,2"])
    assert sweep.seeds == [0, 1, 2] and sweep.base == {"env": "Swimmer-v5", "horizon": 50}
    assert sweep.grid == {"regularizer": ["wd", "kl"], "beta": [1, 2]}
    assert len(sweep_runs(sweep)) == 2 * 2 * 2 * 3
    assert load_sweep(str(path), tmp_path, seeds="5").seeds == [5]
    # bges-train runs one run: the file's [sweep] table is named in one line
    with pytest.raises(ConfigError, match=r"\[sweep\] table: run it with bges-sweep"):
        from bges.config import build_config

        build_config(str(path))
    bad = tmp_path / "bad.toml"
    bad.write_text("[sweep]\nseed = 3\n")
    with pytest.raises(ConfigError, match="unknown key 'seed'"):
        load_sweep(str(bad), tmp_path)
    with pytest.raises(ConfigError, match="seed cannot be a grid"):
        load_sweep(None, tmp_path, grid=["seed=1,2"])
    with pytest.raises(ConfigError, match="share the directory"):
        sweep_runs(load_sweep(None, tmp_path, grid=["hidden_sizes=[1, 2],[1,2]"]))


def _fake_run(run_dir: Path, values: dict, iteration: int) -> None:
    """A run directory with a checkpoint at ``iteration`` made with ``values``."""
    cfg = resolve(values)
    run_dir.mkdir(parents=True)
    (run_dir / "config.toml").write_text("")
    meta = {"config": stored_dict(cfg), "written_at": 0.0}
    save_checkpoint(run_dir, iteration, {"theta": np.zeros(3)}, meta)


@pytest.mark.unit
def test_the_plan_skips_finished_runs_resumes_others_and_never_overwrites(tmp_path):
    out = tmp_path / "out"
    sets = [*SMALL, "iterations=4"]
    sweep = load_sweep(None, out, seeds="0-4", overrides=sets)
    values = {**sweep.base}
    _fake_run(out / "s0", {**values, "seed": 0}, 4)  # finished
    _fake_run(out / "s1", {**values, "seed": 1}, 2)  # interrupted
    _fake_run(out / "s2", {**values, "seed": 2, "num_workers": 1}, 4)  # resumable key differs
    (out / "s3").mkdir()
    (out / "s3" / "config.toml").write_text("")  # killed before its first checkpoint
    actions = {p.run.name: p.action for p in plan_sweep(sweep)}
    assert actions == {"s0": "done", "s1": "resume", "s2": "done", "s3": "restart", "s4": "new"}
    resumed = {p.run.name: p for p in plan_sweep(sweep)}["s1"].plan
    assert resumed.start_iteration == 2 and resumed.cfg.iterations == 4
    # more iterations: the finished run is continued
    more = load_sweep(None, out, seeds="0", overrides=[*SMALL, "iterations=6"])
    assert [p.action for p in plan_sweep(more)] == ["resume"]
    # a run of another config in the way: one line, nothing touched
    other = load_sweep(None, out, seeds="0", overrides=[*sets, "sigma=0.5"])
    with pytest.raises(
        ConfigError, match=r"run s0: .*s0 holds a run with sigma = 0\.02, the sweep asks for 0\.5"
    ):
        plan_sweep(other)
    (out / "s4").mkdir()
    (out / "s4" / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="s4 exists and is not a bges run directory"):
        plan_sweep(sweep)
    assert (out / "s4" / "notes.txt").read_text() == "mine" and (out / "s3").is_dir()


@pytest.mark.unit
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    out = tmp_path / "out"
    cases = [
        (["--seeds", "5-1"], "seeds: the range '5-1' is empty"),
        (["--grid", "beta"], "--grid expects key=value1,value2"),
        (["--grid", "no_such_key=1,2"], "unknown config key 'no_such_key'"),
        (["--set", "algo=trpo", "--set", "sigma=0.1"], "'sigma' is not read by algo = 'trpo'"),
        (["--variant", "a=b"], "--variant expects 'NAME [key=value ...]'"),
        (["--max-concurrent", "0"], "--max-concurrent must be >= 1"),
        (["--variant", "es algo=es", "--variant", "es beta=1"], "--variant 'es' is given twice"),
        (["--config", "no-such-config"], "is not a file nor a shipped config"),
    ]
    for args, message in cases:
        assert sweep_main([*args, "--out", str(out)]) == 2, args
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, (args, err)
    assert not out.exists()
    assert (
        sweep_main(
            [
                "--out",
                str(out),
                "--seeds",
                "0-1",
                "--dry-run",
                *sum((["--set", s] for s in SMALL), []),
            ]
        )
        == 0
    )
    assert capsys.readouterr().out.split() == ["new", str(out / "s0"), "new", str(out / "s1")]
    assert not out.exists()
    path = tmp_path / "sw.toml"
    path.write_text("[sweep]\nseeds = [0]\n")
    assert train_main(["--config", str(path), "--out", str(tmp_path / "r")]) == 2
    assert "[sweep] table: run it with bges-sweep" in capsys.readouterr().err


# -- end to end ----------------------------------------------------------------------------


def _descendants(root: int) -> list[int]:
    """Every live process below ``root`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                ppid = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            children.setdefault(ppid, []).append(int(proc.name))
    out, todo = [], [root]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def _kill_one(root: int, title: bytes, busy: bool = False, timeout: float = 30.0) -> int:
    """SIGKILL one process below ``root`` whose command line starts with ``title`` (with
    ``busy``: one that is running, so that a task of it fails rather than a worker between
    tasks being restarted unseen)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for pid in _descendants(root):
            try:
                if Path(f"/proc/{pid}/cmdline").read_bytes().startswith(title):
                    if busy and proc_state(pid) != "R":
                        continue
                    os.kill(pid, signal.SIGKILL)
                    return pid
            except OSError:
                continue
        time.sleep(0.005)
    raise AssertionError(f"no {'running ' if busy else ''}{title.decode()} process below {root}")


def _kill_workers_until_felt(proc: subprocess.Popen, runs: list[Path], tries: int = 3) -> int:
    """SIGKILL running rollout workers until a run logs the re-dispatch of a task; returns the
    iteration it was seen at. A process on a CPU can still be between tasks (serialising a
    result, Ray's own threads), and Ray restarts such a worker unseen, so one kill may not hit
    a task: then a few iterations later another worker is killed."""
    for _ in range(tries):
        _kill_one(proc.pid, b"ray::RolloutWorker", busy=True)
        at = max(map(_iterations, runs))
        _wait(
            lambda at=at: FELT in run_logs(runs) or min(map(_iterations, runs)) >= at + 4,
            90, proc, "the kill felt or four more iterations",
        )  # fmt: skip
        if FELT in run_logs(runs):
            return max(map(_iterations, runs))
    raise AssertionError(f"{tries} killed rollout workers and no run re-dispatched a task")


def _iterations(run_dir: Path) -> int:
    ckpts = sorted((run_dir / "checkpoints").glob("ckpt-*")) if run_dir.is_dir() else []
    return int(ckpts[-1].name.split("-")[1]) if ckpts else 0


def _wait(cond, timeout: float, proc: subprocess.Popen, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if proc.poll() is not None:
            raise AssertionError(f"the sweep ended ({proc.returncode}) before {what}")
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout} s: {what}")
        time.sleep(0.1)


@pytest.mark.e2e
def test_a_sweep_survives_a_killed_worker_and_driver_then_ctrl_c_and_reruns(tmp_path):
    """Two runs whose results are the same by construction (``chunk_pairs`` does not change
    them): a rollout worker is killed, then one run's driver; the other run finishes and the
    sweep exits 1. A rerun skips the finished run and resumes the failed one; Ctrl-C
    checkpoints it (exit 130); a third run finishes it, bit for bit the other's θ."""
    out = tmp_path / "sw"
    total = 36  # the resumed run must still be running when Ctrl-C arrives, under load too
    sets = [*SMALL, "horizon=200", f"iterations={total}", "checkpoint_every=2"]
    cmd = [str(BIN / "bges-sweep"), "--seeds", "0", "--grid", "chunk_pairs=1,2", "--out", str(out)]
    cmd += [a for s in sets for a in ("--set", s)]
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    runs = [out / "chunk_pairs=1-s0", out / "chunk_pairs=2-s0"]

    def start() -> subprocess.Popen:
        return subprocess.Popen(
            cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            stdin=subprocess.DEVNULL, start_new_session=True,
        )  # fmt: skip

    proc = start()
    try:
        _wait(lambda: min(map(_iterations, runs)) >= 4, 120, proc, "both runs at iteration 4")
        felt_at = _kill_workers_until_felt(proc, runs)
        _wait(lambda: max(map(_iterations, runs)) >= felt_at + 4, 60, proc, "a run 4 on")
        _kill_one(proc.pid, b"ray::RunDriver")
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    report = f"stdout:\n{stdout}\nstderr:\n{stderr}"
    assert proc.returncode == 1, report
    assert stdout.count("finished chunk_pairs=") == 1 and stdout.count("FAILED") == 1, report
    assert "its driver died" in stdout and "1 run(s) failed" in stderr, report
    failed = next(r for r in runs if f"FAILED {r.name}" in stdout)
    done = next(r for r in runs if r is not failed)
    assert _iterations(done) == total and 0 < _iterations(failed) < total, report
    status = json.loads((out / "sweep.json").read_text())["runs"]
    assert status[failed.name]["status"] == "failed" and status[done.name]["status"] == "finished"
    done_mtime = (done / "metrics.parquet").stat().st_mtime_ns

    # the rerun resumes the failed run (only it); Ctrl-C checkpoints it where it stands
    before = _iterations(failed)
    proc = start()
    try:
        # Ctrl-C as soon as the resumed run has gone on: the state, not a time
        _wait(lambda: _iterations(failed) > before, 120, proc, "the resumed run going on")
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    report = f"stdout:\n{stdout}\nstderr:\n{stderr}"
    assert proc.returncode == 130, report
    assert f"resuming {failed.name}" in stdout and done.name not in stdout, report
    summary = json.loads((failed / "summary.json").read_text())
    assert 0 < summary["iteration"] == _iterations(failed) < total, (summary, report)
    assert json.loads(stdout.strip().splitlines()[-1])["skipped"] == 1, report

    final = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=180)
    report = f"stdout:\n{final.stdout}\nstderr:\n{final.stderr}"
    assert final.returncode == 0, report
    assert json.loads(final.stdout.strip().splitlines()[-1])["finished"] == 1, report
    assert (done / "metrics.parquet").stat().st_mtime_ns == done_mtime  # never touched
    thetas = [load_checkpoint(latest_checkpoint(r))[1]["theta"] for r in runs]
    assert _iterations(failed) == total and np.array_equal(thetas[0], thetas[1])


def test_bges_sweep_in_a_session_that_has_ray_already(ray_session, tmp_path):
    """``bges.sweep`` joins the Ray this process runs (the test session's: 2 CPUs, so one
    worker per run) and leaves it running; its runs are bit for bit ``bges.train``'s."""
    import bges

    lines = []
    sets = [*SMALL, "iterations=3"]
    status = bges.sweep(None, tmp_path / "sw", seeds=[0, 1], overrides=sets, say=lines.append)
    assert status == {"s0": "finished", "s1": "finished"}, lines
    assert ray_session.is_initialized()
    assert any(line.endswith("starting s0 on 1 worker") for line in lines), lines
    bges.train(None, tmp_path / "one", overrides=[*sets, "seed=1"])
    thetas = [
        load_checkpoint(latest_checkpoint(d))[1]["theta"]
        for d in (tmp_path / "sw" / "s1", tmp_path / "one")
    ]
    assert np.array_equal(*thetas)
    assert bges.sweep(None, tmp_path / "sw", seeds="0-1", overrides=sets) == {
        "s0": "skipped", "s1": "skipped",
    }  # fmt: skip
