"""The analysis script in experiments/ (repulsion_vs_return.py) on synthetic run directories."""

import importlib.util
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from bges.config import build_config, to_toml

SCRIPT = Path(__file__).parents[1] / "experiments" / "repulsion_vs_return.py"


def _load_script():
    spec = importlib.util.spec_from_file_location("repulsion_vs_return", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _write_run(run_dir: Path, embed, expert: str = "", iterations: int = 6, pairs: int = 8):
    """A run directory with config.toml and an embeddings.parquet whose embedding is embed(R)."""
    rng = np.random.default_rng(0)
    run_dir.mkdir()
    cfg = build_config(None, ["env=Swimmer-v5", f"expert={expert}", "dual_steps=20"])
    (run_dir / "config.toml").write_text(to_toml(cfg))
    cols = {"iteration": [], "kind": [], "pair": [], "reward": [], "embedding": []}
    for t in range(iterations):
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
