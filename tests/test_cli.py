"""The command line: bad input is one line on stderr and exit code 2; good input runs."""

from __future__ import annotations

import json
import shutil
import subprocess
import time

import numpy as np
import pyarrow.parquet as pq
import pytest

from bges.app.cli import eval_main, train_main

TINY = [
    "--set", "embedding=reward_to_go", "--set", "save_embeddings=true",
    "--set", "beta_schedule=constant", "--set", "horizon=30",
    "--set", "num_perturbations=4", "--set", "iterations=2",
    "--set", "noise_size=50000", "--set", "num_features=50", "--set", "dual_steps=5",
    "--set", "checkpoint_every=1", "--no-progress",
]  # fmt: skip


def _one_line_error(capsys, code, needle):
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert needle in err, err


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--set", "env=NoSuchEnv-v0"], "unknown env id 'NoSuchEnv-v0'"),
        (["--set", "sigma=-1"], "sigma must be > 0"),
        (["--set", "beta=2"], "beta must be in [-1, 1]"),
        (["--set", "num_workers=0"], "num_workers must be >= 1"),
        (["--set", "embedding=nope"], "unknown embedding 'nope'"),
        (["--set", "regularizer=nope"], "unknown regularizer 'nope'"),
        (["--set", "colour=red"], "unknown config key 'colour'"),
        (["--frobnicate"], "unrecognized arguments"),
        (["--set", "expert=missing.npz", "--set", "beta=-0.5"], "expert 'missing.npz'"),
        (
            ["--set", "init=no-such-run"],
            "init 'no-such-run': run directory no-such-run does not exist",
        ),
        (["--set", "algo=trpo", "--set", "sigma=0.1"], "'sigma' is not read by algo = 'trpo'"),
        (["--set", "algo=ppo", "--set", "vf_lr=0.1"], "'vf_lr' is not read by algo = 'ppo'"),
        (["--config", "hopper-trpo", "--set", "algo=bges"], "'trust_region' is not read by"),
        (["--set", "algo=nope"], "algo must be one of"),
        (["--algo", "trpo"], "--algo goes with --list-keys"),
        (
            ["--set", "env=dm_control/cheetah-run-v0"],
            "(a DeepMind Control task is env = 'shimmy:dm_control/cheetah-run-v0')",
        ),
    ],
)
def test_bad_input_is_one_line_and_exit_2(capsys, tmp_path, args, needle):
    out = tmp_path / "run"
    _one_line_error(capsys, train_main([*args, "--out", str(out)]), needle)
    assert not out.exists()  # nothing created


def test_bad_runs_are_refused_before_ray_starts_and_leave_nothing(capsys, tmp_path):
    """A discrete env, an --out that is a file or inside one, an unreachable cluster: one
    line, exit 2, nothing created (and, for the address, within a bounded time)."""
    afile = tmp_path / "afile"
    afile.write_text("keep")
    cases = [
        (["--set", "env=CartPole-v1", "--out", str(tmp_path / "c")], "continuous (Box) action"),
        (["--out", str(afile)], "is a file; give --out a folder"),
        (["--out", ""], "--out is empty; give a run directory"),
        (["--resume", " "], "--resume is empty; give a run directory"),
        (["--out", str(afile / "run")], f"{afile} is a file"),
        (["--address", "127.0.0.1:9", *TINY, "--out", str(tmp_path / "a")], "cannot reach"),
    ]
    for args, needle in cases:
        start = time.monotonic()
        _one_line_error(capsys, train_main(args), needle)
        assert time.monotonic() - start < 30
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]
    assert afile.read_text() == "keep"


def test_env_kwargs_reach_gymnasium_make(ray_session, capsys, tmp_path):
    """A goal moved by env_kwargs changes the Point return; a keyword the env does not take
    is one line before anything starts."""
    returns = {}
    for goal in ("[25.0, 0.0]", "[5.0, 0.0]"):
        run = tmp_path / f"goal{goal[1:3].strip('.')}"
        args = ["--config", "point", *TINY, "--set", f"env_kwargs={{goal = {goal}}}"]
        assert train_main([*args, "--out", str(run)]) == 0
        returns[goal] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["eval_return"]
        assert f'env_kwargs = {{"goal" = {goal}}}' in (run / "config.toml").read_text()
    assert returns["[5.0, 0.0]"] > returns["[25.0, 0.0]"]  # the start is nearer to that goal
    bad = ["--config", "point", "--set", "env_kwargs={colour = 1}", "--out", str(tmp_path / "x")]
    _one_line_error(capsys, train_main(bad), "rejects env_kwargs")
    assert not (tmp_path / "x").exists()


def test_malformed_toml(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("sigma = = 1")
    _one_line_error(capsys, train_main(["--config", str(bad)]), "malformed TOML")


def test_existing_run_dir_is_not_overwritten(capsys, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "notes.txt").write_text("precious")
    _one_line_error(capsys, train_main(["--out", str(run)]), "exists and is not empty")
    assert (run / "notes.txt").read_text() == "precious"
    assert sorted(p.name for p in run.iterdir()) == ["notes.txt"]


def test_resume_without_checkpoint_and_eval_without_run(capsys, tmp_path):
    (tmp_path / "empty").mkdir()
    _one_line_error(capsys, train_main(["--resume", str(tmp_path / "empty")]), "no checkpoint")
    missing = tmp_path / "nothing"
    gone = f"run directory {missing} does not exist"
    _one_line_error(capsys, train_main(["--resume", str(missing)]), gone)
    _one_line_error(capsys, eval_main([str(missing)]), gone)
    assert not missing.exists()


def _help(main, capsys) -> str:
    with pytest.raises(SystemExit) as done:
        main(["--help"])
    assert done.value.code == 0
    return " ".join(capsys.readouterr().out.split())  # argparse's line breaks undone


def test_train_help_describes_every_algorithm_the_set_option_and_the_shipped_configs(capsys):
    from bges.config import ALGORITHMS, shipped_configs

    text = _help(train_main, capsys)
    for name, settings in ALGORITHMS.items():
        assert f"{name} {' '.join(settings.summary.split())}" in text, name
    assert all(name in text for name in shipped_configs())
    assert "--set KEY=VALUE set one config key" in text and "TOML literal" in text
    assert "--algo" in text and "--list-keys" in text


def test_bench_help_explains_each_benchmark(capsys):
    from bges.app.cli import BENCHMARKS, bench_main

    text = _help(bench_main, capsys)
    assert list(BENCHMARKS) == ["core", "service", "pg", "wd-trust", "fit", "scale", "all"]
    for name, doc in BENCHMARKS.items():
        assert f"{name} {' '.join(doc.split())}" in text, name
    assert "--set KEY=VALUE override a key of the benchmarked run's config" in text


def test_bench_out_writes_a_new_file_only(tmp_path, capsys, monkeypatch):
    import workers.bench.core
    from bges.app.cli import bench_main

    monkeypatch.setattr(workers.bench.core, "bench_core", lambda: {"iteration_ms": 1.0})
    out = tmp_path / "bench.json"
    assert bench_main(["core", "--out", str(out)]) == 0
    assert json.loads(out.read_text()) == {"core": {"iteration_ms": 1.0}}
    assert capsys.readouterr().out.strip() == str(out)
    assert bench_main(["core", "--out", str(out)]) == 2  # never overwritten
    err = capsys.readouterr().err
    assert err == f"bges-bench: error: --out {out} exists; not overwriting it\n"
    assert bench_main(["core", "--out", str(tmp_path / "no" / "b.json")]) == 2
    assert "no folder" in capsys.readouterr().err


def test_installed_script_exit_code():
    exe = shutil.which("bges-train")
    assert exe, "bges-train is not installed"
    proc = subprocess.run(
        [exe, "--set", "beta=9"], capture_output=True, text=True, timeout=120
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.strip() == "bges-train: error: beta must be in [-1, 1], got 9.0"


def test_train_resume_extend_and_eval(ray_session, capsys, tmp_path):
    run = tmp_path / "run"
    assert train_main([*TINY, "--out", str(run)]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["iteration"] == 2
    # finished: resuming needs more iterations; other keys cannot change
    _one_line_error(capsys, train_main(["--resume", str(run)]), "already has 2 iterations")
    _one_line_error(
        capsys, train_main(["--resume", str(run), "--set", "beta=0.1"]), "cannot change beta"
    )
    episodes = sum(json.loads((run / "summary.json").read_text())["episodes_per_node"].values())
    assert train_main(["--resume", str(run), "--set", "iterations=3", "--no-progress"]) == 0
    capsys.readouterr()
    assert pq.read_table(run / "metrics.parquet").num_rows == 3
    # the summary's counters go on from the run it continues (episodes: 2 iterations, then 1)
    after = json.loads((run / "summary.json").read_text())
    assert sum(after["episodes_per_node"].values()) > episodes > 0
    import numpy

    platform = after["platform"]  # what a bit-for-bit comparison depends on
    assert platform["packages"]["numpy"] == numpy.__version__ and platform["cpu"]
    assert {b["library"] for b in platform["blas"]} and platform["python"].count(".") == 2
    assert eval_main([str(run), "--episodes", "2"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["checkpoint"].endswith("ckpt-000003") and len(result["returns"]) == 2


def test_iterations_whose_behaviour_scores_tie_are_logged(ray_session, capsys, tmp_path):
    """No dual steps: λ1 stays 0, every WD score ties; the metrics, train.log and the summary
    say so for every iteration."""
    run = tmp_path / "run"
    assert train_main([*TINY, "--set", "dual_steps=0", "--out", str(run)]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert pq.read_table(run / "metrics.parquet").column("wd_flat").to_pylist() == [1, 1]
    assert summary["wd_flat_iterations"] == 2
    assert (run / "train.log").read_text().count("every behaviour score tied") == 2


def test_eval_saves_an_expert_file_that_training_accepts(ray_session, capsys, tmp_path):
    run, expert = tmp_path / "run", tmp_path / "expert.npz"
    assert train_main([*TINY, "--set", "iterations=1", "--out", str(run)]) == 0
    assert eval_main([str(run), "--episodes", "3", "--save-expert", str(expert)]) == 0
    capsys.readouterr()
    import numpy as np

    with np.load(expert) as npz:
        assert npz["embeddings"].shape == (3, 30) and npz["returns"].shape == (3,)
    _one_line_error(capsys, eval_main([str(run), "--save-expert", str(expert)]), "not overwriting")
    capsys.readouterr()
    # a wrong horizon gives embeddings of another length: refused before training
    bad = ["--set", f"expert={expert}", "--set", "beta=-0.5", "--set", "horizon=31"]
    _one_line_error(capsys, train_main([*bad, "--out", str(tmp_path / "x")]), "dimension 30")
    imitation = [*TINY, "--set", f"expert={expert}", "--set", "beta=-0.5"]
    assert train_main([*imitation, "--out", str(tmp_path / "imitation")]) == 0


def test_init_warm_starts_theta_and_observation_statistics(ray_session, capsys, tmp_path):
    import numpy as np

    from bges.common.checkpoint import checkpoint_dir, load_checkpoint

    source = tmp_path / "source"
    assert train_main([*TINY, "--set", "lr=0.5", "--out", str(source)]) == 0
    _, src, _ = load_checkpoint(checkpoint_dir(source, 2))
    assert np.abs(src["theta"]).max() > 0.1  # far from any fresh θ_0
    tuned = tmp_path / "tuned"
    args = [*TINY, "--set", "lr=0.001", "--set", "iterations=1", "--set", "seed=7"]
    assert train_main([*args, "--set", f"init={source}", "--out", str(tuned)]) == 0
    _, new, _ = load_checkpoint(checkpoint_dir(tuned, 1))
    # one Adam step of size ≤ lr from the source's θ, not from a fresh start
    assert np.abs(new["theta"] - src["theta"]).max() <= 0.0011
    # observation statistics continue from the source's: its count plus this run's steps
    assert new["obs_stat"][0] > src["obs_stat"][0] > 0
    # a checkpoint directory works too; another env's policy is refused in one line
    ckpt, lean = checkpoint_dir(source, 1), tmp_path / "lean"
    no_emb = ["--set", "save_embeddings=false"]
    assert train_main([*args, *no_emb, "--set", f"init={ckpt}", "--out", str(lean)]) == 0
    capsys.readouterr()
    assert pq.read_table(lean / "metrics.parquet").num_rows == 1
    assert (source / "embeddings.parquet").is_dir() and not (lean / "embeddings.parquet").exists()
    other = [*args, "--set", "env=bges/Point-v0", "--set", f"init={source}"]
    code = train_main([*other, "--out", str(tmp_path / "point")])
    _one_line_error(capsys, code, "was trained with env = 'Swimmer-v5'")
    assert not (tmp_path / "point").exists()


def test_plot_curves_trajectories_and_table(ray_session, capsys, tmp_path):
    from bges.app.cli import plot_main

    runs = []
    for seed in (0, 1):
        run = tmp_path / f"point-s{seed}"
        args = ["--config", "point", *TINY, "--set", f"seed={seed}", "--out", str(run)]
        assert train_main(args) == 0
        runs.append(str(run))
    png, table = tmp_path / "p.png", tmp_path / "t.md"
    assert plot_main([*runs, "-o", str(png), "--trajectories", "--table", str(table)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    rows = table.read_text().splitlines()
    assert len(rows) == 3 and "| 2 (0, 1) |" in rows[2]  # one group, both seeds
    # runs of two envs: a curves panel for each, paths for the maze only (three panels)
    swimmer = tmp_path / "swimmer"
    assert train_main([*TINY, "--out", str(swimmer)]) == 0
    both = tmp_path / "both.png"
    assert plot_main([*runs, str(swimmer), "-o", str(both), "--trajectories"]) == 0
    import matplotlib.pyplot as plt

    height, width = plt.imread(both).shape[:2]
    assert height > 1.6 * width  # two panels would be about 1.2
    capsys.readouterr()
    _one_line_error(capsys, plot_main([str(tmp_path), "-o", str(png)]), "not a run directory")


def test_plot_groups_es_runs_whatever_their_bges_only_settings():
    from bges.app.plot import group_runs
    from bges.config import make_config

    base = make_config().to_dict()

    def run(seed, **kw):
        return (f"run{seed}", {**base, "seed": seed, **kw}, {})

    runs = [
        run(0, algo="es", embedding="states", beta_schedule="linear", save_embeddings=False),
        run(1, algo="es"),
        run(0, embedding="states", save_embeddings=False),
        run(1, embedding="states"),
        run(0, embedding="reward_to_go"),
    ]
    groups = group_runs(runs)
    assert {k: len(v) for k, v in groups.items()} == {
        "algo=es": 2,
        "algo=bges embedding=states": 2,
        "algo=bges embedding=reward_to_go": 1,
    }


def test_plot_names_a_copy_of_a_shipped_expert_by_its_name(tmp_path):
    from bges.app.plot import shipped_expert_name
    from bges.config import PACKAGE_DIR

    copy = tmp_path / "copy.npz"
    copy.write_bytes((PACKAGE_DIR / "experts" / "swimmer-states.npz").read_bytes())
    assert shipped_expert_name(str(copy)) == "swimmer-states"
    assert shipped_expert_name("swimmer") == "swimmer"
    other = tmp_path / "other.npz"
    np.savez(other, embeddings=np.zeros((2, 3)))
    assert shipped_expert_name(str(other)) == str(other)
    assert shipped_expert_name("") == "" and shipped_expert_name("missing.npz") == "missing.npz"


def test_plot_groups_divergence_runs_whatever_their_wd_only_settings():
    from bges.app.plot import group_runs
    from bges.config import make_config

    base = make_config().to_dict()
    runs = [
        ("kl0", {**base, "regularizer": "kl", "dual_steps": 100}, {}),
        ("kl1", {**base, "regularizer": "kl", "dual_steps": 1000, "seed": 1}, {}),
        ("wd0", {**base, "dual_steps": 1000}, {}),
        ("wd1", {**base, "dual_steps": 100}, {}),
    ]
    groups = group_runs(runs)
    assert {k: [r[0] for r in v] for k, v in groups.items()} == {
        "dual_steps=1000 regularizer=wd": ["wd0"],
        "dual_steps=100 regularizer=wd": ["wd1"],
        "regularizer=kl": ["kl0", "kl1"],
    }


def test_expert_return_for_the_plot_line(tmp_path):
    """bges-plot draws the imitated expert's level from the returns stored with it."""
    from bges.app.plot import expert_return

    assert 360.0 < expert_return("swimmer") < 362.0  # the shipped expert (360.8)
    np.savez(tmp_path / "bare.npz", embeddings=np.zeros((2, 3)))
    assert expert_return(str(tmp_path / "bare.npz")) is None  # no returns stored
    assert expert_return(str(tmp_path / "missing.npz")) is None


def test_one_plot_line_per_expert_level(tmp_path):
    """The two files of the shipped expert share one line; another expert gets its own."""
    from bges.app.plot import expert_levels

    np.savez(tmp_path / "other.npz", embeddings=np.zeros((2, 3)), returns=np.array([10.0, 20.0]))
    np.savez(tmp_path / "bare.npz", embeddings=np.zeros((2, 3)))
    specs = ["swimmer", "", "swimmer-states", "swimmer", str(tmp_path / "other.npz")]
    levels = expert_levels([*specs, str(tmp_path / "bare.npz")])
    assert sorted(levels) == [15.0, 360.8]
    assert levels[360.8] == ["swimmer", "swimmer-states"] and levels[15.0] == ["other"]


def test_plot_curves_skip_iterations_without_a_value(tmp_path, capsys):
    """Policy-gradient runs evaluate every eval_every iterations: the curve is drawn through
    the evaluated ones (not lost to the gaps); --metric reward_mean draws the training
    returns; a run with no value at all is one line and exit 2."""
    import pyarrow as pa

    from bges.app.cli import plot_main
    from bges.app.plot import load_run, metric_curve
    from bges.config import build_config, to_toml

    run = tmp_path / "run"
    run.mkdir()
    (run / "config.toml").write_text(to_toml(build_config("hopper-trpo", [])))
    rows = [
        {
            "iteration": i,
            "timesteps_total": 1024 * i,
            "wall_s": 0.5 * i,
            "eval_return": float(10 * i) if i % 3 == 0 else None,
            "reward_mean": float("nan") if i == 2 else float(i),
        }
        for i in range(1, 10)
    ]
    pq.write_table(pa.Table.from_pylist(rows), run / "metrics.parquet")
    _, metrics = load_run(run)
    x, y = metric_curve(run, metrics, "eval_return")
    assert x.tolist() == [3072, 6144, 9216] and y.tolist() == [30.0, 60.0, 90.0]
    assert metric_curve(run, metrics, "reward_mean")[1].tolist() == [1, 3, 4, 5, 6, 7, 8, 9]
    assert (
        plot_main([str(run), "-o", str(tmp_path / "a.png"), "--table", str(tmp_path / "t.md")]) == 0
    )
    assert "| 90.0 |" in (tmp_path / "t.md").read_text()  # the last evaluated iteration's
    assert plot_main([str(run), "-o", str(tmp_path / "b.png"), "--metric", "reward_mean"]) == 0
    assert (tmp_path / "a.png").stat().st_size > 0 and (tmp_path / "b.png").stat().st_size > 0
    pq.write_table(
        pa.Table.from_pylist([{**r, "eval_return": None} for r in rows]), run / "metrics.parquet"
    )
    capsys.readouterr()
    assert plot_main([str(run), "-o", str(tmp_path / "c.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "has no values of eval_return" in err


def test_plot_names_groups_of_very_different_configs_by_their_run_directories():
    """PPO, TRPO and BGPG runs differ in many keys: their groups are named by the run
    directories less the seed suffix, not by a line of every differing key."""
    from bges.app.plot import group_runs
    from bges.config import build_config

    def run(name, config, *sets):
        return (f"runs/{name}", build_config(config, list(sets)).to_dict(), {})

    runs = [
        run("hopper-ppo-s0", "hopper-ppo"),
        run("hopper-ppo-s1", "hopper-ppo", "seed=1"),
        run("hopper-kl-s0", "hopper-trpo"),
        run("hopper-on-s0", "hopper-bgpg", "bgpg_embedding=on_policy"),
        run("hopper-on-s1", "hopper-bgpg", "bgpg_embedding=on_policy", "seed=1"),
    ]
    groups = group_runs(runs)
    assert {k: len(v) for k, v in groups.items()} == {
        "hopper-ppo": 2,
        "hopper-kl": 1,
        "hopper-on": 2,
    }
    # configs that differ in one key keep the key=value label
    assert set(group_runs(runs[3:] + [run("x-s0", "hopper-bgpg")])) == {
        "bgpg_embedding=on_policy",
        "bgpg_embedding=off_policy",
    }
