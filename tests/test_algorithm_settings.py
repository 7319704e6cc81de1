"""Each algorithm's settings (bges.es.settings, bges.pg.settings) say what the code reads,
resolve every shipped config as before, and keep 0.2's run directories loadable."""

from __future__ import annotations

import contextlib
import dataclasses
import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from bges.common.config import Config, toml_value
from bges.config import (
    ADDED_SINCE,
    ALGORITHMS,
    FIELDS,
    RENAMED,
    ConfigError,
    algorithm_defaults,
    build_config,
    shipped_configs,
    stored_config,
    stored_dict,
    to_toml,
)

TESTS = Path(__file__).resolve().parent
REFERENCE = json.loads((TESTS / "reference_configs.json").read_text())
#: keys added since 0.2: its stored configs lack them, and they load at their defaults
SINCE_02 = frozenset(
    {"jax_cache", "wd_dual", "wd_debias", "wd_whiten", "beta_target", "beta_target_on",
     "bgpg_fresh", "dual_fit_points", "beta_measure", "wd_step", "policy_opt_carry",
     "video_every", "dual_pipeline",
     "dual_pipeline_refine", "policy_steps"}
)  # fmt: skip
# defaults changed on purpose since (issue 30: the WD trust region's line search is on;
# issue 36: its cap above the β rule's doubling threshold)
CHANGED = {"trpo": {"max_wd": 0.04}}

# -- the declaration against the code ------------------------------------------------------

_READS: set[str] = set()


def _noting(self, name: str):
    if name in FIELDS:
        _READS.add(name)
    return object.__getattribute__(self, name)


def _recording(cfg: Config) -> Config:
    """``cfg`` as an instance of a subclass of its class that notes every key read from it
    (in :data:`_READS`)."""
    recording = type(f"Recording{type(cfg).__name__}", (type(cfg),), {"__getattribute__": _noting})
    return recording(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)})


_PG_BATCH = ["steps_per_iteration=64", "num_streams=2", "eval_every=1"]
# (algorithm, config, --set): one short iteration each, together taking every branch
# that reads keys of its own (the trust regions, BGPG's two embeddings)
_ONE_ITERATION = [
    ("bges", "swimmer", ["horizon=20", "num_perturbations=4", "noise_size=100000",
                         "num_features=20", "dual_steps=3"]),
    ("es", "swimmer", ["algo=es", "horizon=20", "num_perturbations=4", "noise_size=100000"]),
    ("trpo", "hopper-trpo", ["trust_region=kl", "policy_steps=2", *_PG_BATCH]),
    ("trpo", "hopper-trpo", ["trust_region=wd", "max_wd=1.0", "wd_states=16", "policy_steps=2",
                             *_PG_BATCH]),
    ("trpo", "hopper-trpo", ["trust_region=wd_particles", "wd_states=16", "policy_steps=2",
                             *_PG_BATCH]),
    ("ppo", "hopper-ppo", ["ppo_minibatches=2", "ppo_epochs=1", *_PG_BATCH]),
    ("bgpg", "hopper-bgpg", ["wd_states=16", "dual_steps=2", *_PG_BATCH]),
    ("bgpg", "point-bgpg", ["steps_per_iteration=100", "num_streams=2", "dual_steps=2",
                            "eval_every=1"]),
    ("repulsion", "multigoal", ["steps_per_iteration=120", "num_streams=2", "dual_steps=2"]),
]  # fmt: skip


def _keys_read(config: str, sets: list[str], run_dir: Path) -> set[str]:
    """Every key one iteration of ``algo`` reads, in one process: the checks before Ray, the
    algorithm's construction, ask, the workers' rollouts and task split, tell, and its
    checkpoint state."""

    cfg = _recording(build_config(config, sets))
    _READS.clear()
    with _eager():
        _one_iteration(cfg, run_dir)
    return set(_READS)


@contextlib.contextmanager
def _eager():
    """``jax.jit`` that traces without compiling: a compiled function's reads of the config
    happen when it is traced, and XLA's compiles of the learners' updates would take most
    of a minute. Its outputs are zeros of the traced shapes."""
    import jax
    import jax.numpy as jnp

    def trace_only(fn, *_, **__):
        def call(*args, **kwargs):
            shapes = jax.eval_shape(fn, *args, **kwargs)
            return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

        return call

    jit, jax.jit = jax.jit, trace_only
    try:
        yield
    finally:
        jax.jit = jit


def _one_iteration(cfg: Config, run_dir: Path) -> None:
    from bges.algorithms import make_algorithm
    from bges.app.training import prepare
    from bges.behavior.embeddings import get_embedding
    from bges.envs.make import run_env
    from bges.es.noise import NoiseTable
    from bges.es.rollout import build_policy, rollout_ask
    from bges.pg.streams import collect_ask

    plan = prepare(cfg, run_dir)
    algorithm, noise = make_algorithm(plan.cfg, plan.expert, plan.init)
    env = run_env(cfg)
    ask = algorithm.ask()
    if noise is not None:
        policy = build_policy(cfg)
        table = NoiseTable(noise, policy.num_params)
        results = rollout_ask(env, policy, table, ask, cfg.horizon, get_embedding(cfg.embedding))
    else:
        results = collect_ask(env, ask, cfg.horizon)
    ask.tasks(2)  # the split into worker tasks reads the config too
    algorithm.tell(ask, results)
    algorithm.load_state_dict(algorithm.state_dict())


@pytest.mark.unit
@pytest.mark.parametrize(
    "algo, config, sets", _ONE_ITERATION, ids=[f"{a}-{c}-{s[0]}" for a, c, s in _ONE_ITERATION]
)
def test_every_key_an_algorithm_reads_is_declared(algo, config, sets, tmp_path):
    """The keys one iteration reads are among those the algorithm's settings name (for
    ``es``: or tolerate); a key read but not declared would be rejected when set."""
    assert build_config(config, sets).algo == algo
    read = _keys_read(config, sets, tmp_path / "run")
    settings = ALGORITHMS[algo]
    assert read - settings.accepts == set(), f"{algo} reads undeclared keys"
    assert set(settings.keys) & read, algo  # the recording saw the algorithm's own keys


@pytest.mark.unit
def test_each_algorithm_has_one_declaration_of_valid_defaults():
    for name, settings in ALGORITHMS.items():
        assert settings.name == name and settings.family in ("es", "pg")
        assert set(settings.defaults) <= set(settings.reads), name
        assert algorithm_defaults(name).algo == name
        assert build_config(None, [f"algo={name}"]) == algorithm_defaults(name)
    assert algorithm_defaults("bges") == ALGORITHMS["bges"].config()  # declared: BGES's recipe


# -- resolution ------------------------------------------------------------------------------


@pytest.mark.unit
@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_every_shipped_config_resolves_as_before_for_every_key_it_reads(name):
    """tests/reference_configs.json holds every shipped config's values before the settings
    were split by algorithm."""
    assert sorted(REFERENCE) == shipped_configs()
    cfg = build_config(name)
    got, want = cfg.to_dict(), REFERENCE[name]
    keys = ALGORITHMS[cfg.algo].accepts - SINCE_02
    want = {**want, **CHANGED.get(cfg.algo, {})}
    for before, now in RENAMED.get(cfg.algo, {}).items():  # the same value under its new name
        want[now] = want[before]
    diff = {k: (got[k], want[k]) for k in keys if got[k] != want[k]}
    assert diff == {}


@pytest.mark.unit
def test_a_policy_gradient_algorithm_alone_gets_its_recipe():
    trpo = build_config(None, ["algo=trpo", "env=Hopper-v5"])
    hopper = build_config("hopper-trpo")
    for key in ALGORITHMS["trpo"].keys:
        assert getattr(trpo, key) == getattr(hopper, key), key
    assert (trpo.policy, trpo.hidden_sizes, trpo.num_features, trpo.wd_states) == (
        "mlp", (32, 32), 100, 64,
    )  # fmt: skip
    ppo = build_config(None, ["algo=ppo"])
    assert (ppo.steps_per_iteration, ppo.policy_init, ppo.reward_scaling) == (
        2048, "orthogonal", True,
    )  # fmt: skip
    assert build_config(None, ["algo=bgpg"]).beta_schedule == "constant"
    assert build_config(None, ["algo=repulsion"]).activation == "relu"


@pytest.mark.unit
def test_the_last_algo_wins_and_its_defaults_are_the_base(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('algo = "trpo"\nenv = "Hopper-v5"\nnum_features = 50\n')
    cfg = build_config(str(f), ["algo=bgpg"])
    assert cfg.algo == "bgpg" and cfg.num_features == 50 and cfg.wd_kernel_width == 1.0
    with pytest.raises(ConfigError, match="'max_kl' is not read by algo = 'bgpg'"):
        build_config(str(f), ["algo=bgpg", "max_kl=0.02"])
    with pytest.raises(ConfigError, match="'sigma' is not read by algo = 'trpo'"):
        build_config(None, ["algo=trpo", "sigma=0.1"])


@pytest.mark.unit
def test_a_key_the_algorithm_does_not_read_in_a_toml_file_is_one_line(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('algo = "ppo"\ntrust_region = "wd"\n')
    with pytest.raises(ConfigError) as err:
        build_config(str(f))
    assert str(err.value).count("\n") == 0
    assert "'trust_region' is not read by algo = 'ppo'" in str(err.value)


@pytest.mark.unit
def test_es_runs_a_bges_config_as_its_baseline():
    es = build_config("imitation", ["algo=es"])
    assert es.expert == "swimmer" and es.effective_beta == 0.0
    with pytest.raises(ConfigError, match="'trust_region' is not read by algo = 'es'"):
        build_config("imitation", ["algo=es", "trust_region=wd"])


# -- run directories -------------------------------------------------------------------------


@pytest.mark.unit
@pytest.mark.parametrize("name", ["hopper-trpo", "multigoal", "imitation", "hopper-ppo"])
def test_a_run_directory_stores_the_keys_its_algorithm_reads_and_reads_them_back(name, tmp_path):
    cfg = build_config(name, ["seed=3"])
    f = tmp_path / "config.toml"
    f.write_text(to_toml(cfg))
    assert build_config(str(f)) == cfg  # --config takes a run's config.toml
    assert stored_config(stored_dict(cfg)) == cfg
    assert set(stored_dict(cfg)) == ALGORITHMS[cfg.algo].accepts


def _config_02(name: str, **changes) -> dict:
    """A config as 0.2 stored it: every key (tests/reference_configs.json's rows)."""
    return {**REFERENCE[name], **changes}


def _toml(v) -> str:
    return str(v).lower() if isinstance(v, bool) else repr(v) if isinstance(v, str) else str(v)


@pytest.mark.unit
@pytest.mark.parametrize("name", ["hopper-trpo", "hopper-ppo", "multigoal", "swimmer"])
def test_a_full_02_config_loads_with_the_keys_its_algorithm_does_not_read_dropped(name):
    old = _config_02(name)
    assert set(old) == set(FIELDS) - SINCE_02
    cfg = stored_config(old)
    added = ADDED_SINCE.get(cfg.algo, {})
    # a key added since takes the value that reproduces the run; the rest are the shipped
    assert cfg == build_config(
        name,
        [
            f"{k}={_toml(v)}"
            for k, v in {**added, **{k: old[k] for k in CHANGED.get(cfg.algo, {})}}.items()
        ],
    )
    unread = {"trust_region": "wd", "num_streams": 3} if cfg.algo == "bges" else {"sigma": 0.5}
    assert not set(unread) & ALGORITHMS[cfg.algo].accepts
    assert stored_config(_config_02(name, **unread)) == cfg  # what the run did not read


# -- end to end ------------------------------------------------------------------------------


def _summary(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.mark.e2e
@pytest.mark.parametrize(
    "algo, env, want",
    [
        ("trpo", "Hopper-v5", {"steps_per_iteration": 1024, "hidden_sizes": [32, 32]}),
        ("ppo", "Walker2d-v5", {"steps_per_iteration": 2048, "policy_init": "orthogonal"}),
    ],
)
def test_a_policy_gradient_algorithm_trains_from_its_own_defaults(
    ray_session, capsys, tmp_path, algo, env, want
):
    """``bges-train --set algo=NAME --set env=ENV``: the algorithm's recipe, no other key."""
    from bges.app.cli import train_main
    from bges.config import load_toml

    run = tmp_path / algo
    args = ["--set", f"algo={algo}", "--set", f"env={env}", "--set", "iterations=2"]
    assert train_main([*args, "--set", "num_workers=2", "--no-progress", "--out", str(run)]) == 0
    assert _summary(capsys)["iteration"] == 2
    stored = load_toml(run / "config.toml")
    assert stored["policy"] == "mlp" and "sigma" not in stored
    assert {k: stored[k] for k in want} == want
    rows = pq.read_table(run / "metrics.parquet").to_pylist()
    assert [r["timesteps"] for r in rows][0] >= want["steps_per_iteration"]


def _as_02(run: Path) -> None:
    """Rewrite a run directory's config as 0.2 wrote it: every key, in config.toml and in
    each checkpoint's meta."""
    from bges.config import load_toml

    cfg = stored_config(load_toml(run / "config.toml"))
    others = {k: v for s in ALGORITHMS.values() for k, v in s.recipe().to_dict().items()}
    every = {**others, **cfg.to_dict()}
    (run / "config.toml").write_text("".join(f"{k} = {toml_value(v)}\n" for k, v in every.items()))
    for meta_path in (run / "checkpoints").glob("*/meta.json"):
        doc = json.loads(meta_path.read_text())
        assert set(doc["meta"]["config"]) == ALGORITHMS[cfg.algo].accepts
        doc["meta"]["config"] = every
        meta_path.write_text(json.dumps(doc))


@pytest.mark.e2e
def test_a_run_directory_written_by_02_resumes_evaluates_plots_and_loads(
    ray_session, capsys, tmp_path
):
    from bges import load_policy
    from bges.app.cli import eval_main, plot_main, train_main

    run = tmp_path / "run"
    tiny = ["horizon=30", "num_perturbations=4", "iterations=2", "noise_size=50000",
            "num_features=20", "dual_steps=3", "checkpoint_every=1", "num_workers=2"]  # fmt: skip
    sets = [arg for item in tiny for arg in ("--set", item)]
    assert train_main(["--config", "point", *sets, "--no-progress", "--out", str(run)]) == 0
    capsys.readouterr()
    _as_02(run)
    assert "trust_region" in (run / "config.toml").read_text()
    assert eval_main([str(run), "--episodes", "1"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 1
    assert load_policy(run).config == build_config("point", tiny)
    assert plot_main([str(run), "-o", str(tmp_path / "p.png"), "--trajectories"]) == 0
    assert train_main(["--resume", str(run), "--set", "iterations=3", "--no-progress"]) == 0
    assert _summary(capsys)["iteration"] == 3
    assert "trust_region" not in (run / "config.toml").read_text()  # now the keys it reads


@pytest.mark.unit
def test_trpo_calls_its_policy_steps_policy_steps_and_old_run_directories_still_resolve():
    """`dual_steps` meant θ's Adam steps in TRPO and Alg. 1's steps in BGES: TRPO's is now
    `policy_steps`. A stored TRPO config with the old name resolves to the new one; a TOML or
    --set with the old name names the new one; both at once is an error; BGPG keeps its own."""
    old = {"algo": "trpo", "env": "Hopper-v5", "trust_region": "wd", "dual_steps": 37}
    assert stored_config(old).policy_steps == 37
    with pytest.raises(ConfigError, match="'dual_steps' of algo = 'trpo' is now 'policy_steps'"):
        build_config("hopper-trpo", ["dual_steps=37"])
    with pytest.raises(ConfigError, match="old name of 'policy_steps'"):
        stored_config({**old, "policy_steps": 5})
    assert build_config("hopper-trpo", ["policy_steps=37"]).policy_steps == 37
    assert build_config("hopper-bgpg", ["dual_steps=37"]).dual_steps == 37
    assert "policy_steps" not in ALGORITHMS["bgpg"].accepts


@pytest.mark.unit
def test_every_committed_run_directory_config_still_resolves():
    """The runs the results pages quote (results/*/runs/*/config.toml), written by every
    version since 0.2: each resolves, TRPO's old `dual_steps` as its `policy_steps`."""
    from bges.config import load_toml

    paths = sorted((TESTS.parent / "results").glob("*/runs/*/config.toml"))
    assert len(paths) > 200
    renamed = 0
    for path in paths:
        values = load_toml(path)
        cfg = stored_config(values)
        if values.get("algo") == "trpo" and "dual_steps" in values:
            assert cfg.policy_steps == values["dual_steps"], path
            renamed += 1
    assert renamed > 50


def test_every_committed_run_directory_loads_for_plotting_and_each_experiment_plots(tmp_path):
    """What bges-plot reads of a run directory (its config resolved, its metrics) for every
    committed run, and one curve per results page drawn from them. (Their checkpoints are
    not committed, so eval and resume are tested on fresh runs of every algorithm.)"""
    from bges.app.cli import plot_main
    from bges.app.plot import ignored_keys, load_run

    runs = sorted(p.parent for p in (TESTS.parent / "results").glob("*/runs/*/config.toml"))
    first: dict[str, Path] = {}
    for run in runs:
        cfg, columns = load_run(run)
        assert cfg["algo"] in ALGORITHMS and "iteration" in columns, run
        assert "seed" in ignored_keys(cfg)
        first.setdefault(run.parent.parent.name, run)
    assert len(first) >= 4
    out = tmp_path / "curves.png"
    assert plot_main([*map(str, first.values()), "-o", str(out)]) == 0
    assert out.stat().st_size > 10_000
