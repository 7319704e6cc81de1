"""experiments/*.sh: the bges-sweep each script runs, as its runs (directory and config keys).

A stub ``bges-sweep`` on PATH records its arguments, so these tests run no training; the
real sweep planner (:mod:`bges.app.sweep`) turns them into runs.
"""

import os
import subprocess
from pathlib import Path

import pytest

COMMON = Path(__file__).parents[1] / "experiments" / "common.sh"


@pytest.fixture
def stub_path(tmp_path):
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    stub = bin_dir / "bges-train"
    stub.write_text('#!/usr/bin/env bash\necho "$@" >> "$STUB_LOG"\n')
    stub.chmod(0o755)
    return bin_dir


def _stub_env(stub_path: Path, log: Path, **extra: str) -> dict[str, str]:
    """The environment that puts the stub bges-train first on PATH, logging to ``log``."""
    return {
        **os.environ,
        "PATH": f"{stub_path}:{os.environ['PATH']}",
        "STUB_LOG": str(log),
        **extra,
    }


def _copy_script(tmp_path, name: str) -> Path:
    """experiments/NAME and common.sh copied under tmp_path (so no real run directory is
    touched); the copy's path."""
    copy = tmp_path / "project" / "experiments"
    copy.mkdir(parents=True)
    for script in (name, "common.sh"):
        (copy / script).write_text((COMMON.parent / script).read_text())
    return copy / name


def test_swimmer_variants_map_to_their_settings(tmp_path, stub_path):
    variants = (
        "bges es kl beta25 kl-beta25 b3steps es-b3steps hellinger-b3steps obsnorm kl-obsnorm "
        "function cold"
    )
    runs = _sweep_runs(tmp_path, stub_path, "swimmer.sh", variants, "3")
    steps = "--set sigma=0.01 --set lr=0.1"
    norm = "--set embedding_norm=obs"
    tail = "--no-progress"
    calls = [
        f"--config swimmer --set seed=3 --out runs/swimmer/bges-s3 {tail}",
        f"--config swimmer --set seed=3 --set algo=es --out runs/swimmer/es-s3 {tail}",
        f"--config swimmer --set seed=3 --set regularizer=kl --out runs/swimmer/kl-s3 {tail}",
        f"--config swimmer --set seed=3 --set beta=0.25 --out runs/swimmer/beta25-s3 {tail}",
        f"--config swimmer --set seed=3 --set regularizer=kl --set beta=0.25 "
        f"--out runs/swimmer/kl-beta25-s3 {tail}",
        f"--config swimmer --set seed=3 {steps} --out runs/swimmer/b3steps-s3 {tail}",
        f"--config swimmer --set seed=3 --set algo=es {steps} "
        f"--out runs/swimmer/es-b3steps-s3 {tail}",
        f"--config swimmer --set seed=3 --set regularizer=hellinger {steps} "
        f"--out runs/swimmer/hellinger-b3steps-s3 {tail}",
        f"--config swimmer --set seed=3 {norm} --out runs/swimmer/obsnorm-s3 {tail}",
        f"--config swimmer --set seed=3 --set regularizer=kl {norm} "
        f"--out runs/swimmer/kl-obsnorm-s3 {tail}",
        f"--config swimmer --set seed=3 --set dual_warm_start=function "
        f"--out runs/swimmer/function-s3 {tail}",
        f"--config swimmer --set seed=3 --set dual_warm_start=none "
        f"--out runs/swimmer/cold-s3 {tail}",
    ]
    assert list(runs.items()) == [_train_call_values(c) for c in calls]


def test_imitation_variants_map_to_their_settings(tmp_path, stub_path):
    runs = _sweep_runs(
        tmp_path, stub_path, "imitation.sh", "es states steps02 steps02-es states-steps02", "2"
    )
    steps = "--set sigma=0.02 --set lr=0.02"
    tail = "--no-progress"
    calls = [
        f"--config imitation --set seed=2 --set algo=es --out runs/imitation/es-s2 {tail}",
        f"--config imitation-states --set seed=2 --out runs/imitation/states-s2 {tail}",
        f"--config imitation --set seed=2 {steps} --out runs/imitation/steps02-s2 {tail}",
        f"--config imitation --set seed=2 {steps} --set algo=es "
        f"--out runs/imitation/steps02-es-s2 {tail}",
        f"--config imitation-states --set seed=2 {steps} "
        f"--out runs/imitation/states-steps02-s2 {tail}",
    ]
    assert list(runs.items()) == [_train_call_values(c) for c in calls]


def test_bgpg_variants_map_to_their_settings(tmp_path, stub_path):
    runs = _sweep_runs(tmp_path, stub_path, "bgpg.sh", "off on ppo off-b-10 off-b-0.1", "1")
    expected = []
    for env in ("hopper", "halfcheetah", "walker2d"):
        for variant, sets in (
            ("off", ""),
            ("on", " --set bgpg_embedding=on_policy --set bgpg_fresh=0"),
            ("ppo", ""),
            ("off-b-10", " --set beta=-10"),
            ("off-b-0.1", " --set beta=-0.1"),
        ):
            config = f"{env}-ppo" if variant == "ppo" else f"{env}-bgpg"
            expected.append(
                f"--config {config} --set seed=1{sets} "
                f"--out runs/bgpg/{env}-{variant}-s1 --no-progress"
            )
    assert list(runs.items()) == [_train_call_values(c) for c in expected]


def _sweep_runs(tmp_path, stub_path, name: str, variants: str, *args: str) -> dict[str, dict]:
    """Run experiments/NAME from a copy with a stub bges-sweep; the runs of the sweep it
    asked for, as bges-sweep plans them: run directory -> config keys."""
    stub = stub_path / "bges-sweep"
    stub.write_text('#!/usr/bin/env bash\nfor a in "$@"; do echo "$a"; done >> "$STUB_LOG"\n')
    stub.chmod(0o755)
    script = _copy_script(tmp_path, name)
    log = tmp_path / "calls.log"
    env = _stub_env(stub_path, log, VARIANTS=variants)
    subprocess.run(["bash", str(script), *args], check=True, env=env, timeout=30)
    words = log.read_text().splitlines()
    given: dict[str, list[str]] = {"--seeds": [], "--variant": [], "--set": [], "--out": []}
    for flag, value in zip(words[::2], words[1::2], strict=True):
        given[flag].append(value)
    from bges.app.sweep import load_sweep, run_values, sweep_runs

    [seeds], [out] = given["--seeds"], given["--out"]
    sweep = load_sweep(
        None, out, seeds=seeds, variants=given["--variant"], overrides=given["--set"]
    )
    return {f"{out}/{r.name}": run_values(sweep, r) for r in sweep_runs(sweep)}


def _train_call_values(call: str) -> tuple[str, dict]:
    """The run directory and config keys of a ``bges-train --config C --set ... --out D``
    command line (what the script ran before it was a sweep), as a sweep's run has them."""
    from bges.app.sweep import config_file_values
    from bges.config import parse_set

    words = call.split()
    sets = [words[i + 1] for i, w in enumerate(words) if w == "--set"]
    config = words[words.index("--config") + 1]
    return words[words.index("--out") + 1], {**config_file_values(config), **parse_set(sets)}


def _keys(values: dict, expected: dict) -> dict:
    return {k: values.get(k) for k in expected}


ENV_IDS = {"hopper": "Hopper-v5", "halfcheetah": "HalfCheetah-v5", "walker2d": "Walker2d-v5"}


def test_trpo_exact_variants_map_to_their_settings(tmp_path, stub_path):
    runs = _sweep_runs(tmp_path, stub_path, "trpo_exact.sh", "kl wd-b1 wdnew w2 exact", "2")
    exact = {"trust_region": "wd", "beta_target": 0, "max_wd": 0}
    keys = {
        "kl": {"trust_region": "kl"},
        "wd-b1": {**exact, "wd_dual": "exp", "wd_debias": False, "wd_whiten": False},
        "wdnew": {"trust_region": "wd"},
        "w2": {"trust_region": "w2_gaussian"},
        "exact": {**exact, "wd_debias": False, "wd_whiten": False},
    }
    names = [f"runs/trpo/{e}-{v}-s2" for e in ("hopper", "halfcheetah", "walker2d") for v in keys]
    assert list(runs) == names
    for env in ENV_IDS:
        for v, expected in keys.items():
            values = runs[f"runs/trpo/{env}-{v}-s2"]
            assert _keys(values, expected) == expected, (env, v)
            assert values["env"] == ENV_IDS[env] and values["seed"] == 2
            assert values["algo"] == "trpo"


def test_trpo_fair_variants_map_to_their_settings(tmp_path, stub_path):
    variants = "w2n w2n-raw wdn klp w2p wdp kl3"
    runs = _sweep_runs(tmp_path, stub_path, "trpo_fair.sh", variants, "4")
    keys = {
        "w2n": {"trust_region": "w2_natural", "wd_whiten": True, "wd_step": 0.02},
        "w2n-raw": {"trust_region": "w2_natural", "wd_whiten": False, "wd_step": 0.02},
        "wdn": {"trust_region": "wd_natural", "wd_step": 0.02},
        "klp": {"trust_region": "kl_penalty", "beta_target": 0.01, "max_wd": 0.02},
        "w2p": {"trust_region": "w2_gaussian", "beta_target": 0.02, "max_wd": 0.04},
        "wdp": {"trust_region": "wd", "beta_target": 0.02, "max_wd": 0.04},
        "kl3": {"trust_region": "kl", "max_kl": 0.03},
    }
    names = [f"runs/trpo/{e}-{v}-s4" for e in ("hopper", "halfcheetah", "walker2d") for v in keys]
    assert list(runs) == names
    for env in ENV_IDS:
        for v, expected in keys.items():
            values = runs[f"runs/trpo/{env}-{v}-s4"]
            assert _keys(values, expected) == expected, (env, v)
            assert values["env"] == ENV_IDS[env] and values["algo"] == "trpo"


def test_bgpg_exact_variants_map_to_their_settings(tmp_path, stub_path):
    runs = _sweep_runs(tmp_path, stub_path, "bgpg_exact.sh", "off on onrw", "1", "--", "sigma=1")
    keys = {
        "off": {"bgpg_embedding": "off_policy"},
        "on": {"bgpg_embedding": "on_policy", "iterations": 489},
        "onrw": {"bgpg_embedding": "on_policy", "bgpg_fresh": 0},
    }
    assert list(runs) == [
        "runs/bgpg/hopper-off-s1", "runs/bgpg/hopper-on-s1", "runs/bgpg/hopper-onrw-s1",
        "runs/bgpg/walker2d-off-s1",
    ]  # fmt: skip
    for name, values in runs.items():
        env, v = Path(name).name.split("-")[:2]
        assert values["env"] == ENV_IDS[env] and values["algo"] == "bgpg"
        assert _keys(values, keys[v]) == keys[v] and values["sigma"] == 1, name


def test_fig9_runs_both_methods_at_one_budget(tmp_path, stub_path):
    runs = _sweep_runs(tmp_path, stub_path, "fig9.sh", "", "3", "4")
    assert list(runs) == [f"runs/fig9/{m}-s{s}" for s in (3, 4) for m in ("ao5", "particles")]
    budget = {"max_wd": 0.01, "beta": 1, "wd_states": 128, "iterations": 150}
    for name, values in runs.items():
        assert _keys(values, budget) == budget and values["env"] == "Hopper-v5", name
    assert runs["runs/fig9/ao5-s3"]["trust_region"] == "wd"
    assert runs["runs/fig9/ao5-s3"]["ao_steps"] == 5
    assert runs["runs/fig9/particles-s4"]["trust_region"] == "wd_particles"


@pytest.mark.parametrize(
    "script, known",
    [
        ("bgpg.sh", "off-b-10"),
        ("bgpg_exact.sh", "onrw"),
        ("trpo_exact.sh", "wdnew"),
        ("trpo_fair.sh", "wdn"),
        ("imitation.sh", "states"),
        ("multigoal.sh", "repel"),
        ("point.sh", "cold"),
        ("quadruped.sh", "positions"),
        ("swimmer.sh", "tv-obsnorm"),
    ],
)
def test_an_unknown_variant_stops_a_script_before_any_run(tmp_path, stub_path, script, known):
    """A misspelt variant after a good one is refused up front (exit 2, one line naming it)
    instead of being run under another variant's settings or failing hours later."""
    log = tmp_path / "calls.log"
    env = _stub_env(stub_path, log, VARIANTS=f"{known} misspelt")
    copy = _copy_script(tmp_path, script)
    out = subprocess.run(
        ["bash", str(copy), "1"], env=env, capture_output=True, text=True, timeout=30
    )
    assert out.returncode == 2
    assert out.stderr.startswith(f"{script}: unknown variant 'misspelt' (known: ")
    assert len(out.stderr.splitlines()) == 1
    assert not log.exists()


def test_point_runs_its_variants_as_one_sweep(tmp_path, stub_path):
    """experiments/point.sh is one bges-sweep call (a stub records it); its runs, as the
    sweep plans them, are the page's runs/point/<variant>-s<seed> with each variant's keys."""
    stub = stub_path / "bges-sweep"
    stub.write_text('#!/usr/bin/env bash\nfor a in "$@"; do echo "$a"; done >> "$STUB_LOG"\n')
    stub.chmod(0o755)
    script = _copy_script(tmp_path, "point.sh")
    log = tmp_path / "calls.log"
    env = _stub_env(stub_path, log, VARIANTS="es bges prev5")
    subprocess.run(
        ["bash", str(script), "3", "7", "--", "iterations=50"], check=True, env=env, timeout=30
    )
    args = log.read_text().splitlines()
    assert args == [
        "--config", "point", "--seeds", "3,7", "--variant", "es algo=es", "--variant", "bges ",
        "--variant", "prev5 num_prev=5", "--set", "iterations=50", "--out", "runs/point",
    ]  # fmt: skip
    from bges.app.sweep import load_sweep, sweep_runs

    sweep = load_sweep("point", "runs/point", seeds="3,7", variants=args[5:10:2])
    runs = {r.name: r.values for r in sweep_runs(sweep)}
    assert list(runs) == ["es-s3", "bges-s3", "prev5-s3", "es-s7", "bges-s7", "prev5-s7"]
    assert runs["es-s7"] == {"algo": "es", "seed": 7} and runs["bges-s3"] == {"seed": 3}
    # no argument: BGES against ES on seeds 0-29
    log.unlink()
    subprocess.run(["bash", str(script)], check=True, env={**env, "VARIANTS": ""}, timeout=30)
    args = log.read_text().splitlines()
    assert args[:4] == ["--config", "point", "--seeds", ",".join(map(str, range(30)))]
    assert args[4:8] == ["--variant", "bges ", "--variant", "es algo=es"]
