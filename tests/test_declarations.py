"""Each algorithm's configuration is one declaration: a key added to it reaches every part
of the package that reads keys, with no other file touched."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bges.config import ADDED_SINCE, ALGORITHMS, RENAMED, resumable_keys
from bges.pg.learner import NOT_COMPILED

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.unit

# a new TRPO key, written into TRPO's declaration (and nowhere else) in a copy of the package
_NEW_KEY = """
    line_search_ratio: float = key(
        0.5, "a key added for the test: the line search's step ratio", check=within(0.0, 1.0)
    )
"""
_PROBE = r"""
import json, sys
from bges.app.reference import list_keys
from bges.config import ConfigError, build_config, resumable_keys
from bges.pg.learner import compile_key
from bges.pg.trpo import TRPO

out = {"listed": [l for l in list_keys("trpo").splitlines() if "line_search_ratio" in l]}
out["everywhere"] = "line_search_ratio" in list_keys()
out["set"] = build_config("hopper-trpo", ["line_search_ratio=0.25"]).line_search_ratio
for name, sets in {"range": ["line_search_ratio=2.0"], "type": ["line_search_ratio=x"],
                   "ppo": ["algo=ppo", "line_search_ratio=0.25"]}.items():
    try:
        build_config(None if name == "ppo" else "hopper-trpo", sets)
        out[name] = None
    except ConfigError as err:
        out[name] = str(err)
cfg = build_config("hopper-trpo")
out["compiled"] = any(k == "line_search_ratio" for k, _ in compile_key(TRPO, cfg, 3, 1)[3])
out["resumable"] = "line_search_ratio" in resumable_keys("trpo")
print(json.dumps(out))
"""


def test_a_key_added_to_one_declaration_is_listed_validated_and_rejected_elsewhere(tmp_path):
    copy = tmp_path / "bges"
    shutil.copytree(ROOT / "bges", copy, ignore=shutil.ignore_patterns("__pycache__", "experts"))
    settings = copy / "pg" / "settings.py"
    text = settings.read_text()
    anchor = (
        '    """TRPO\'s keys (App. B.1, Fig. 8, 9): the trust region, its bound or penalty."""\n'
    )
    assert text.count(anchor) == 1
    settings.write_text(text.replace(anchor, anchor + _NEW_KEY))
    run = subprocess.run(
        [sys.executable, "-c", _PROBE],
        cwd=tmp_path,
        env={"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin", "JAX_PLATFORMS": "cpu"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["listed"] and out["listed"][0].startswith("line_search_ratio = 0.5")
    assert "step ratio" in out["listed"][0] and out["everywhere"]
    assert out["set"] == 0.25
    assert out["range"] == "line_search_ratio must be in [0, 1], got 2.0"
    assert out["type"] == "config key 'line_search_ratio' expects a number, got 'x'"
    assert out["ppo"].startswith("config key 'line_search_ratio' is not read by algo = 'ppo'")
    assert out["compiled"] and not out["resumable"]  # the metadata's defaults


def test_the_metadata_the_package_reads_is_the_declarations():
    """What resume, old run directories and the JIT cache key read comes from the fields."""
    trpo = ALGORITHMS["trpo"].fields
    assert trpo["policy_steps"].metadata["formerly"] == ("dual_steps",)
    assert RENAMED == {"trpo": {"dual_steps": "policy_steps"}}
    assert ADDED_SINCE["trpo"]["beta_measure"] == "line_searched"
    assert "dual_pipeline" in ADDED_SINCE["bges"] and "dual_pipeline" not in ADDED_SINCE["trpo"]
    assert resumable_keys("bges") >= {"iterations", "chunk_pairs", "save_embeddings"}
    assert "chunk_pairs" not in resumable_keys("trpo") and "chunk_streams" in resumable_keys("trpo")
    assert {k for k, f in trpo.items() if not f.metadata["compiled"]} <= NOT_COMPILED
    assert "max_kl" not in NOT_COMPILED and "wd_states" in NOT_COMPILED
    from bges.app.plot import NOT_GROUPED

    assert NOT_GROUPED == {"seed"} | {
        k for s in ALGORITHMS.values() for k, f in s.fields.items() if not f.metadata["results"]
    }
    assert {"num_workers", "video_every", "jax_cache"} <= NOT_GROUPED and "sigma" not in NOT_GROUPED


def test_beta_has_its_meaning_and_range_per_algorithm():
    from bges.config import ConfigError, build_config

    docs = {name: s.fields["beta"].metadata["doc"] for name, s in ALGORITHMS.items()
            if "beta" in s.fields}  # fmt: skip
    assert len(set(docs.values())) == 4  # es shares BGES's (it tolerates it); ppo has none
    with pytest.raises(ConfigError, match=r"beta must be in \[-1, 1\], got 2.0"):
        build_config("swimmer", ["beta=2.0"])
    assert build_config("multigoal", ["beta=-20.0"]).beta == -20.0  # repulsion: any sign
    with pytest.raises(ConfigError, match="beta must be finite"):
        build_config("hopper-bgpg", ["beta=inf"])


def test_list_keys_of_an_algorithm_is_a_runnable_recipe(tmp_path):
    """``bges-train --list-keys --algo trpo`` is the hopper-trpo recipe: written to a file,
    it resolves to the shipped config's every key (the env and length included)."""
    from bges.app.reference import list_keys
    from bges.config import build_config

    for algo, shipped in (("trpo", "hopper-trpo"), ("ppo", "hopper-ppo"),
                          ("bgpg", "hopper-bgpg"), ("repulsion", "multigoal")):  # fmt: skip
        f = tmp_path / f"{algo}.toml"
        f.write_text(list_keys(algo).replace("  # ", "\n# ") + "\n")
        assert build_config(str(f)) == build_config(shipped), algo
