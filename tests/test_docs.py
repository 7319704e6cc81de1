"""The docs say what the code does: the generated reference, the CLI's key list, the metrics."""

from __future__ import annotations

from pathlib import Path

from bges.app.cli import list_keys, train_main
from bges.app.reference import configuration_markdown
from bges.common.records import METRIC_COLUMNS
from bges.config import FIELDS, Config

ROOT = Path(__file__).resolve().parents[1]


def test_the_committed_reference_is_the_generated_one():
    """docs/configuration.md is made from the config metadata and the records; regenerate it
    with `python -m bges.app.reference > docs/configuration.md` after changing either."""
    assert (ROOT / "docs" / "configuration.md").read_text() == configuration_markdown()


def test_every_key_and_column_is_documented_once():
    keys, columns = configuration_markdown().split("## Metrics columns")
    defaults = Config().to_dict()
    for name, field in FIELDS.items():
        assert field.metadata.get("doc"), name
        assert keys.count(f"| `{name}` |") == 1, name
        assert name in defaults
    for column in METRIC_COLUMNS:
        assert columns.count(f"| `{column}` |") == 1, column


def test_list_keys_prints_every_key_with_its_default(capsys):
    assert train_main(["--list-keys"]) == 0
    out = capsys.readouterr().out
    assert out == list_keys() + "\n"
    lines = out.splitlines()
    assert [line.split()[0] for line in lines] == list(FIELDS)
    assert any(line.startswith("dual_steps") and "[1000]" in line for line in lines)
