"""The analysis scripts in experiments/ (repulsion_vs_return.py, dual_steps.py) on synthetic
run directories, and :func:`bges.common.metrics.read_embeddings` that both use."""

import importlib.util
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from bges.common.metrics import read_embeddings
from bges.config import build_config, to_toml

EXPERIMENTS = Path(__file__).parents[1] / "experiments"


def _load_script(name: str = "repulsion_vs_return"):
    spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _write_run(
    run_dir: Path,
    embed,
    expert: str = "",
    iterations: int = 6,
    pairs: int = 8,
    sets: tuple[str, ...] = ("dual_steps=20",),
    first: int = 0,
):
    """A run directory with config.toml and an embeddings.parquet whose embedding is embed(R)."""
    rng = np.random.default_rng(0)
    run_dir.mkdir()
    cfg = build_config(None, ["env=Swimmer-v5", f"expert={expert}", *sets])
    (run_dir / "config.toml").write_text(to_toml(cfg))
    cols = {"iteration": [], "kind": [], "pair": [], "reward": [], "embedding": []}
    for t in range(first, first + iterations):
        for kind in ("center", "+", "-"):
            for p in range(1 if kind == "center" else pairs):
                r = float(rng.uniform(0.0, 100.0))
                cols["iteration"].append(t)
                cols["kind"].append(kind)
                cols["pair"].append(p)
                cols["reward"].append(r)
                cols["embedding"].append(embed(r, rng).astype(np.float32).tolist())
    pq.write_table(pa.table(cols), run_dir / "embeddings.parquet")


def test_imitation_scores_that_only_see_the_return_rank_like_the_reward(tmp_path):
    """Embeddings that are a function of the return (like reward-to-go on Swimmer): the
    distance to an expert of higher return and the WD scores both fall as R rises."""
    expert = tmp_path / "expert.npz"
    np.savez(expert, embeddings=np.full((4, 5), 360.0), returns=np.full(4, 360.0))
    _write_run(tmp_path / "run", lambda r, rng: np.full(5, r), expert=str(expert))
    rows = _load_script().correlations(str(tmp_path / "run"), every=1)
    assert [row[0] for row in rows] == list(range(6))  # every iteration, from 0 with an expert
    for _, c_dist, c_abs, c_score in rows:
        assert c_dist < -0.99 and c_abs > 0.99 and c_score < -0.9


def test_behaviour_unrelated_to_the_return_gives_weak_correlations(tmp_path):
    """Random embeddings, reference = the two previous iterations: no link to the return."""
    _write_run(tmp_path / "run", lambda r, rng: rng.normal(size=5), iterations=40, pairs=20)
    rows = _load_script().correlations(str(tmp_path / "run"), every=1)
    assert rows[0][0] == 2  # the first iteration with two previous ones
    medians = np.median(np.abs(np.array([row[1:] for row in rows])), axis=0)
    assert (medians < 0.3).all()


def test_read_embeddings_returns_the_rollouts_as_arrays(tmp_path):
    _write_run(tmp_path / "run", lambda r, rng: np.full(5, r), iterations=3, pairs=4)
    data = read_embeddings(tmp_path / "run")
    assert data["embedding"].shape == (3 * 9, 5) and data["embedding"].dtype == np.float32
    assert list(data["iteration"]) == [t for t in range(3) for _ in range(9)]
    assert sorted(set(data["kind"])) == ["+", "-", "center"]
    np.testing.assert_allclose(data["embedding"][:, 0], data["reward"], rtol=1e-6)
    with pytest.raises(FileNotFoundError, match="save_embeddings"):
        read_embeddings(tmp_path / "missing")


def test_dual_steps_replay_matches_a_cold_fit_where_they_are_the_same_computation(tmp_path):
    """At t = 0 the run's chain starts cold, so with --steps = dual_steps it is the reference."""
    _write_run(tmp_path / "run", lambda r, rng: rng.normal(size=5), iterations=3, pairs=10)
    rows = _load_script("dual_steps").convergence(str(tmp_path / "run"), every=1, steps=20)
    assert [row[0] for row in rows] == [0, 1, 2]
    t0, est, conv, rho, kept = rows[0]
    assert est == conv and rho == pytest.approx(1.0) and kept == "ascent"


def test_replays_read_runs_numbered_from_one(tmp_path):
    """Runs of bges 0.2 number iterations from 1 (those before from 0); both replay."""
    _write_run(tmp_path / "run", lambda r, rng: rng.normal(size=5), iterations=4, first=1)
    rows = _load_script("dual_steps").convergence(str(tmp_path / "run"), every=1, steps=20)
    assert [row[0] for row in rows] == [1, 2, 3, 4]
    assert [row[0] for row in _load_script().correlations(str(tmp_path / "run"), every=1)] == [3, 4]


def test_dual_steps_grid_compares_warm_and_cold_chains(tmp_path):
    """A cold fit with as many steps as the reference is the reference (Spearman 1); every
    chain of a 1-step grid point falls short of it."""
    _write_run(
        tmp_path / "run", lambda r, rng: rng.normal(size=5) + r / 50.0, iterations=6, pairs=10
    )
    script = _load_script("dual_steps")
    rows = script.warm_versus_cold(str(tmp_path / "run"), [1, 200], every=2, steps=200)
    assert [row[0] for row in rows] == [1, 200]
    (_, one, _), (_, full, _) = rows
    assert set(one) == {"function", "relative", "none"}
    assert full["none"] == pytest.approx(1.0)
    assert max(one.values()) < 0.99


def test_dual_steps_finds_an_under_converged_chain(tmp_path):
    """One dual step per iteration on moving point sets: the cold 400-step fit bounds WD_γ
    from below more tightly, and orders the policies differently."""
    _write_run(
        tmp_path / "run",
        lambda r, rng: rng.normal(size=5) + r / 50.0,
        iterations=8,
        pairs=10,
        sets=("dual_steps=1",),
    )
    rows = _load_script("dual_steps").convergence(str(tmp_path / "run"), every=1, steps=400)
    est, conv, rho = np.array([row[1:4] for row in rows]).T
    assert (conv > est).all()
    assert np.median(rho) < 0.95


def test_replays_see_embeddings_as_training_does_with_expert_standardisation(tmp_path):
    """embedding_norm = "expert": both scripts standardise by the expert, so changing the
    units of one embedding coordinate (in the run and the expert alike) changes nothing."""
    rows = {}
    for name, scale in (("one", 1.0), ("thousand", 1000.0)):
        units = np.array([1.0, scale, 1.0])
        expert = tmp_path / f"expert-{name}.npz"
        rng = np.random.default_rng(5)
        np.savez(expert, embeddings=rng.normal(3.0, 1.0, (6, 3)) * units, returns=np.ones(6))
        run = tmp_path / name
        _write_run(
            run,
            lambda r, rng, units=units: (rng.normal(size=3) + r / 50.0) * units,
            expert=str(expert),
            sets=("dual_steps=20", "embedding_norm=expert"),
        )
        rows[name] = (
            _load_script("dual_steps").convergence(str(run), every=2, steps=40),
            [row[3] for row in _load_script().correlations(str(run), every=2)],
        )
    numbers = {name: [row[:4] for row in rows[name][0]] for name in rows}
    np.testing.assert_allclose(numbers["thousand"], numbers["one"], rtol=1e-5)
    np.testing.assert_allclose(rows["thousand"][1], rows["one"][1], atol=1e-9)


def test_dual_steps_refuses_a_regularizer_without_a_dual(tmp_path):
    _write_run(tmp_path / "run", lambda r, rng: rng.normal(size=5), sets=("regularizer=kl",))
    with pytest.raises(ValueError, match="'kl'"):
        _load_script("dual_steps").convergence(str(tmp_path / "run"))


def _point_state(bias_x: float, bias_y: float = 0.0) -> tuple:
    """A Point config and a strategy state whose linear policy thrusts at a constant action."""
    cfg = build_config("point", [])
    theta = np.zeros(2 * 6 + 2)
    theta[-2:] = bias_x, bias_y
    return cfg, {"theta": theta, "obs_stat": np.zeros(2 * 6 + 1)}


def test_trap_escape_knows_where_each_maze_ends():
    trap = _load_script("trap_escape")
    assert trap.trap_far_x("bges/Quadruped-v0") == pytest.approx(5.3)  # back wall x 5 ± 0.3
    assert 0.0 < trap.trap_far_x("bges/Point-v0") < 25.0  # between the start and the goal


def test_trap_escape_a_straight_push_ends_in_front_of_the_trap():
    trap = _load_script("trap_escape")
    cfg, state = _point_state(1.0)
    returns, pos, far = trap.escape(cfg, state, episodes=2)
    assert returns.shape == (2,) and pos.shape == (2, 2)
    assert (pos[:, 0] > 5.0).all() and (pos[:, 0] < far).all()  # moved, but not past it
    _, still, _ = trap.escape(*_point_state(0.0), episodes=1)
    assert abs(still[0, 0]) < 0.5  # no thrust: stays at the start


def test_replays_refuse_runs_whose_embedding_map_moved_with_the_observations(tmp_path):
    _write_run(
        tmp_path / "run",
        lambda r, rng: rng.normal(size=8),
        sets=("embedding=states", "embedding_norm=obs"),
    )
    scripts = [_load_script().correlations, _load_script("dual_steps").convergence]
    for replay in scripts:
        with pytest.raises(ValueError, match="embedding_norm = 'obs' runs cannot be replayed"):
            replay(str(tmp_path / "run"), every=1)


def test_trpo_beta_picks_the_run_with_the_best_final_eval_returns(tmp_path, capsys):
    """experiments/trpo_beta.py: the β of the run whose last 10 % of evals is best."""
    import sys

    runs = []
    for beta, curve in ((0.1, [1.0, 50.0, 10.0]), (1.0, [1.0, 2.0, 30.0]), (10.0, [5.0, 6.0, 7.0])):
        run = tmp_path / f"b{beta}"
        run.mkdir()
        cfg = build_config("hopper-trpo", ["trust_region=wd", f"beta={beta}"])
        (run / "config.toml").write_text(to_toml(cfg))
        rows = [{"iteration": i + 1, "eval_return": v} for i, v in enumerate([None, *curve])]
        pq.write_table(pa.Table.from_pylist(rows), run / "metrics.parquet")
        runs.append(str(run))
    script = _load_script("trpo_beta")
    assert script.final_return(runs[0]) == 10.0  # the last of three evals
    argv = sys.argv
    try:
        sys.argv = ["trpo_beta.py", *runs]
        script.main()
    finally:
        sys.argv = argv
    assert capsys.readouterr().out.strip() == "1"


def test_seed_table_reports_final_evals_or_the_last_training_returns(tmp_path):
    """experiments/seed_table.py: one row per variant, one column per seed; the final eval
    by default, the mean reward_mean of the last N iterations with rewards=N."""
    for name, rewards, evals in (
        ("kl-s0", [10.0, 20.0, 30.0, 50.0], [None, 5.0, None, 7.0]),
        ("kl-s1", [1.0, 2.0, 3.0, 4.0], [None, 9.0, None, 3.0]),
        ("none-s0", [0.0, float("nan"), 6.0, 8.0], [None, 1.0, None, 2.0]),
    ):
        rows = [
            {"iteration": i + 1, "reward_mean": r, "eval_return": e}
            for i, (r, e) in enumerate(zip(rewards, evals, strict=True))
        ]
        (tmp_path / name).mkdir()
        pq.write_table(pa.Table.from_pylist(rows), tmp_path / name / "metrics.parquet")
    runs = [str(tmp_path / n) for n in ("kl-s0", "kl-s1", "none-s0")]
    script = _load_script("seed_table")
    evals = script.table(runs, threshold=5.0).splitlines()
    assert evals[0].startswith("| variant | s0 | s1 | median | ≥ 5 |")
    assert evals[2].startswith("| kl | 7.0 | 3.0 | 5.0 | 1/2 |")
    last2 = script.table(runs, rewards=2).splitlines()
    assert last2[2].startswith("| kl | 40.0 | 3.5 | 21.8 |")
    assert last2[3].startswith("| none | 7.0 |  | 7.0 |")  # NaN iterations are skipped


def test_pg_stats_quotes_the_last_returns_and_median_kl_and_times(tmp_path):
    """experiments/pg_stats.py: a run's row from its metrics (missing values skipped)."""
    rows = [
        {"iteration": i + 1, "reward_mean": r, "eval_return": e, "kl": k, "entropy": h,
         "rollout_s": 0.1 * (i + 1), "update_s": 0.02}
        for i, (r, e, k, h) in enumerate(
            [(1.0, None, 0.5, 2.0), (3.0, 10.0, 0.01, 1.0), (None, None, 0.03, 0.5),
             (5.0, 20.0, 0.02, 0.25)]
        )
    ]  # fmt: skip
    (tmp_path / "kl-s0").mkdir()
    pq.write_table(pa.Table.from_pylist(rows), tmp_path / "kl-s0" / "metrics.parquet")
    script = _load_script("pg_stats")
    cells = script.row(tmp_path / "kl-s0", rewards=3)
    assert cells == ["kl-s0", "4", "4", "15", "0.025", "0.25", "0.25", "0.02"]
    with pytest.raises(OSError):
        script.row(tmp_path / "missing")


@pytest.mark.service
def test_bgpg_probe_weights_are_even_only_at_the_old_policy():
    """experiments/bgpg_one_update.py's weight spread on a real Hopper batch: at π_old (δ = 0)
    every piece weighs the same (ESS = number of pieces, padding weighs nothing), any log-std
    shift or the β = 0 update's mean makes them uneven."""
    probe = _load_script("bgpg_one_update")
    pieces, spread = probe.weight_spread(warmup=0)
    at_old = spread["old"][probe.DELTAS.index(0.0)]
    assert pieces > 1
    assert at_old == pytest.approx(pieces, rel=1e-4)
    assert max(spread["old"]) == at_old
    assert sorted(spread["old"]).count(at_old) == 1
    assert max(spread["moved"]) < pieces
