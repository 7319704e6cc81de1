"""The docs say what the code does: the generated reference, the CLI's key list, the metrics."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from bges.app.cli import list_keys, train_main
from bges.app.reference import configuration_markdown
from bges.common.records import METRIC_COLUMNS
from bges.config import ALGORITHMS, COMMON_KEYS, FIELDS, algorithm_defaults, build_config

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]


def test_the_committed_reference_is_the_generated_one():
    """docs/configuration.md is made from the config metadata and the records; regenerate it
    with `python -m bges.app.reference > docs/configuration.md` after changing either."""
    assert (ROOT / "docs" / "configuration.md").read_text() == configuration_markdown()


def test_every_key_and_column_is_documented_once_per_algorithm_that_reads_it():
    keys, columns = configuration_markdown().split("## Metrics columns")
    common, *sections = keys.split("\n### `algo = ")
    for name, field in FIELDS.items():
        assert field.metadata.get("doc"), name
        assert keys.count(f"| `{name}` |") >= 1, name
    for name in COMMON_KEYS:
        assert common.count(f"| `{name}` |") == 1, name
    assert [s.split('"')[1] for s in sections] == list(ALGORITHMS)
    for section, settings in zip(sections, ALGORITHMS.values(), strict=True):
        listed = {line.split("`")[1] for line in section.splitlines() if line.startswith("| `")}
        changed = {k for k in COMMON_KEYS if k in settings.defaults}
        assert listed == set(settings.keys) | changed, settings.name
    for column in METRIC_COLUMNS:
        assert columns.count(f"| `{column}` |") == 1, column


def test_list_keys_prints_every_key_with_its_default(capsys):
    assert train_main(["--list-keys"]) == 0
    out = capsys.readouterr().out
    assert out == list_keys() + "\n"
    assert 'env = "Swimmer-v5"' in out and "[" + '"Swimmer-v5"]' not in out
    keys = {line.split()[0] for line in out.splitlines() if line and not line.startswith("#")}
    assert keys == set(FIELDS)
    # one section per algorithm, each a valid TOML document of its keys and defaults
    sections = out.split("\n\n")
    assert [s.split('"')[1] for s in sections[1:]] == list(ALGORITHMS)
    for section, name in zip(sections[1:], ALGORITHMS, strict=True):
        values = tomllib.loads(section)
        defaults = algorithm_defaults(name).to_dict()
        assert values == {k: defaults[k] for k in values}, name
        assert set(ALGORITHMS[name].keys) <= set(values), name


@pytest.mark.parametrize("algo", ["trpo", "bges", "repulsion"])
def test_list_keys_of_one_algorithm_is_its_whole_config_as_toml(capsys, algo):
    """``--list-keys --algo NAME``: the common keys and NAME's with NAME's defaults, plain
    TOML (a file to start a config from)."""
    assert train_main(["--list-keys", "--algo", algo]) == 0
    values = tomllib.loads(capsys.readouterr().out)
    defaults = algorithm_defaults(algo)
    assert values == {k: v for k, v in defaults.to_dict().items() if k in values}
    assert set(values) == set(ALGORITHMS[algo].reads)
    assert build_config(None, [f"algo={algo}"]) == defaults


def test_list_keys_of_trpo_gives_the_trpo_recipe(capsys):
    assert train_main(["--list-keys", "--algo", "trpo"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for line in ("policy_steps = 100 ", 'policy = "mlp" ', "hidden_sizes = [32, 32] "):
        assert any(x.startswith(line) for x in lines), line
    assert not any(x.startswith("sigma") for x in lines)
    assert not any(x.startswith("dual_steps") for x in lines)  # BGES's and BGPG's, not TRPO's
