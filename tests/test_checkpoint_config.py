import json
import signal
import subprocess
import sys

import numpy as np
import pytest

from bges.common.checkpoint import (
    CheckpointError,
    latest_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from bges.config import ConfigError, build_config, from_mapping, make_config, to_toml, validate


def _state():
    return {
        "theta": np.arange(4.0),
        "rng": np.random.default_rng(0).bit_generator.state,
        "optimizer": {"m": np.ones(4), "t": 3},
        "reference": [np.zeros((2, 3), np.float32), np.ones((1, 3), np.float32)],
        "regularizer": None,
    }


def test_checkpoint_round_trip_without_pickle(tmp_path):
    path = save_checkpoint(tmp_path, 7, _state(), {"config": {"seed": 1}})
    assert path.name == "ckpt-000007"
    assert sorted(p.name for p in path.iterdir()) == ["meta.json", "state.npz"]
    it, state, meta = load_checkpoint(latest_checkpoint(tmp_path))
    assert it == 7 and meta == {"config": {"seed": 1}}
    np.testing.assert_array_equal(state["theta"], np.arange(4.0))
    assert state["optimizer"]["t"] == 3 and state["regularizer"] is None
    assert state["reference"][1].dtype == np.float32
    rng = np.random.default_rng(5)
    rng.bit_generator.state = state["rng"]
    assert rng.random() == np.random.default_rng(0).random()


_KILLED_WRITER = """
import os, signal, sys
from pathlib import Path
import numpy as np
import bges.common.checkpoint as ck

run, where = Path(sys.argv[1]), sys.argv[2]
real = os.replace
calls = []

def replace(src, dst):  # the writer dies at the chosen point of its renames
    calls.append(dst)
    if where == "between" and len(calls) == 2:  # best moved aside, the new one not in
        os.kill(os.getpid(), signal.SIGKILL)
    real(src, dst)

def fsync(fd):
    if where == "writing":  # inside the new copy's files: half written
        os.kill(os.getpid(), signal.SIGKILL)

ck.os.replace = replace
if where == "writing":
    ck.os.fsync = fsync
ck.save_best(run, 9, {"theta": np.full(3, 9.0), "obs_stat": np.zeros(3)}, 9.0, {})
"""


@pytest.mark.parametrize("where", ["writing", "between"])
def test_a_writer_killed_mid_write_leaves_the_old_best_readable_and_the_next_write_tidies(
    tmp_path, where
):
    """A real process writing ``best/`` is SIGKILLed while it writes the new copy's files,
    or between renaming the old copy aside and the new one in: a reader still loads the
    old best, complete; the next write puts things in order and leaves no ``.tmp-*`` or
    ``.old-*`` behind."""
    from bges.common.checkpoint import best_checkpoint, save_best

    save_best(tmp_path, 3, {"theta": np.full(3, 3.0), "obs_stat": np.zeros(3)}, 3.0, {})
    proc = subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(tmp_path), where],
                          capture_output=True, timeout=120)  # fmt: skip
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    folder = tmp_path / "checkpoints"
    left = sorted(p.name[:5] for p in folder.iterdir() if p.name.startswith("."))
    assert left == ([".tmp-"] if where == "writing" else [".old-", ".tmp-"]), left
    iteration, state, _ = load_checkpoint(best_checkpoint(tmp_path))
    assert iteration == 3 and state["eval_return"] == 3.0
    save_best(tmp_path, 5, {"theta": np.full(3, 5.0), "obs_stat": np.zeros(3)}, 5.0, {})
    assert sorted(p.name for p in folder.iterdir()) == ["best"]
    assert load_checkpoint(best_checkpoint(tmp_path))[0] == 5


def test_latest_checkpoint_ignores_unfinished_writes(tmp_path):
    save_checkpoint(tmp_path, 2, _state(), {})
    (tmp_path / "checkpoints" / ".tmp-abc").mkdir()
    (tmp_path / "checkpoints" / "ckpt-000009").mkdir()  # no meta.json: incomplete
    assert latest_checkpoint(tmp_path).name == "ckpt-000002"
    save_checkpoint(tmp_path, 4, _state(), {})  # the next write removes the half-written one
    assert not (tmp_path / "checkpoints" / ".tmp-abc").exists()
    assert latest_checkpoint(tmp_path).name == "ckpt-000004"


def test_corrupt_and_foreign_checkpoints_give_clear_errors(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint"):
        latest_checkpoint(tmp_path)
    path = save_checkpoint(tmp_path, 1, _state(), {})
    (path / "state.npz").write_bytes(b"not a zip")
    with pytest.raises(CheckpointError, match="corrupt checkpoint"):
        load_checkpoint(path)
    (path / "meta.json").write_text(json.dumps({"format": "other/9"}))
    with pytest.raises(CheckpointError, match="is not a bges-checkpoint/1"):
        load_checkpoint(path)
    (path / "meta.json").write_text("{truncated")
    with pytest.raises(CheckpointError, match="meta.json"):
        load_checkpoint(path)


def test_config_toml_round_trip_and_overrides(tmp_path):
    cfg = build_config(None, ["beta=-0.25", "env=bges/Point-v0", "hidden_sizes=[8, 8]"])
    assert cfg.beta == -0.25 and cfg.env == "bges/Point-v0" and cfg.hidden_sizes == (8, 8)
    f = tmp_path / "c.toml"
    f.write_text(to_toml(cfg))
    assert build_config(str(f)) == cfg
    assert build_config(str(f), ["seed=4"]).seed == 4


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["sigma=0"], "sigma must be > 0"),
        (["beta=1.5"], r"beta must be in \[-1, 1\]"),
        (["num_workers=0"], "num_workers must be >= 1"),
        (["embedding=velocity"], "unknown embedding"),
        (["regularizer=mmd"], "unknown regularizer"),
        (["learning_rate=0.1"], "unknown config key 'learning_rate'"),
        (["iterations=ten"], "'iterations' expects an integer, got 'ten'"),
        (["hidden_sizes=[1.5]"], "expects a list of integers such as"),
        (["env_kwargs=3"], "'env_kwargs' expects a table"),
        (["num_workers=many"], 'expects an integer or "auto"'),
        (["dual_warm_start=hot"], "dual_warm_start must be one of"),
        (["num_perturbations=7"], "even number"),
        (["beta"], "key=value"),
        (["embedding_norm=zscore"], "embedding_norm must be one of"),
        (["embedding_norm=expert"], "embedding_norm = 'expert' needs an expert"),
        (
            ["embedding_norm=obs", "embedding=reward_to_go"],
            "embedding_norm = .obs. needs an embedding made of obs",
        ),
    ],
)
def test_bad_config_values_are_named(overrides, message):
    with pytest.raises(ConfigError, match=message):
        build_config(None, overrides)


def test_malformed_toml_and_missing_config(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("beta = [")
    with pytest.raises(ConfigError, match="malformed TOML"):
        build_config(str(bad))
    with pytest.raises(ConfigError, match="not a file nor a shipped config"):
        build_config("no-such-config")


def test_config_is_frozen_and_es_zeroes_beta():
    cfg = validate(from_mapping({"algo": "es", "beta": 0.7}))
    assert cfg.effective_beta == 0.0
    with pytest.raises(AttributeError):
        cfg.beta = 0.1  # type: ignore[misc]
    assert make_config().effective_beta == 0.5


def test_adaptive_beta_needs_a_positive_bound():
    with pytest.raises(ConfigError, match="needs beta > 0"):
        build_config(None, ["beta_schedule=adaptive", "beta=-0.5"])
    with pytest.raises(ConfigError, match="beta_schedule must be"):
        build_config(None, ["beta_schedule=sometimes"])
    with pytest.raises(ConfigError, match="beta_decay_iters must be >= 1"):
        build_config(None, ["beta_schedule=linear", "beta_decay_iters=0"])
