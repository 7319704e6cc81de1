"""The configuration and metrics reference (``docs/configuration.md``), made from the code.

Every config key's default and meaning come from the field metadata of
:class:`bges.config.Config`, every metrics column's from :mod:`bges.common.records`; this module
renders them as Markdown. ``python -m bges.app.reference > docs/configuration.md`` rewrites the
page, and a test checks that the committed page is what the code says.
"""

from __future__ import annotations

from bges.common.records import metric_docs
from bges.config import key_docs, shipped_configs

__all__ = ["configuration_markdown"]


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def configuration_markdown() -> str:
    """The whole reference page."""
    lines = [
        "# Configuration and metrics reference",
        "",
        "Generated from the code by `python -m bges.app.reference > docs/configuration.md`;",
        "`bges-train --list-keys` prints the same keys. Do not edit by hand.",
        "",
        "## Config keys",
        "",
        "Set them in a TOML file (`bges-train --config FILE.toml`) or on the command line",
        "(`--set key=value`, values parsed as TOML literals). Later sources win: the defaults",
        "below, then the TOML file, then `--set`. Shipped configs (`--config NAME`): "
        + ", ".join(f"`{n}`" for n in shipped_configs())
        + ".",
        "",
        "| key | default | meaning |",
        "|---|---|---|",
    ]
    lines += [f"| `{k}` | `{_cell(d)}` | {_cell(doc)} |" for k, d, doc in key_docs()]
    lines += [
        "",
        "## Metrics columns",
        "",
        "One row per iteration in `metrics.parquet`; the same names are the TensorBoard tags",
        "(against `timesteps_total`).",
        "",
        "| column | meaning |",
        "|---|---|",
    ]
    lines += [f"| `{k}` | {_cell(doc)} |" for k, doc in metric_docs()]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":  # pragma: no cover
    print(configuration_markdown(), end="")
