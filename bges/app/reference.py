"""The configuration and metrics reference (``docs/configuration.md``), made from the code.

Every config key's meaning, which keys each algorithm reads and its defaults come from the
algorithm's config declaration (:data:`bges.config.ALGORITHMS`: the common keys of
:class:`~bges.common.config.Config`, the algorithm's own), every metrics column's from
:mod:`bges.common.records`. :func:`algorithm_keys` groups the keys as
``bges-train --list-keys`` prints them; ``python -m bges.app.reference >
docs/configuration.md`` rewrites the page, and a test checks that the committed page is what
the code says.
"""

from __future__ import annotations

from bges.common.config import toml_value
from bges.common.records import metric_docs
from bges.config import ALGORITHMS, COMMON_KEYS, Config, algorithm_defaults, shipped_configs

__all__ = ["algorithm_keys", "common_keys", "configuration_markdown", "list_keys"]

Row = tuple[str, str, str]  # (key, default as TOML, meaning)


def _row(cfg: Config, key: str) -> Row:
    doc = type(cfg).settings.fields[key].metadata["doc"]
    return key, toml_value(cfg.to_dict()[key]), doc


def common_keys(algo: str | None = None) -> list[Row]:
    """The keys every algorithm reads, with ``algo``'s defaults (default: as declared, which
    are BGES's)."""
    cfg = algorithm_defaults(algo or "bges")
    return [_row(cfg, k) for k in COMMON_KEYS]


def algorithm_keys(algo: str, with_common: bool = False) -> list[Row]:
    """The keys ``algo`` reads besides the common ones, with its defaults; first, unless
    ``with_common`` lists all of those, the common keys whose default it changes."""
    settings, cfg = ALGORITHMS[algo], algorithm_defaults(algo)
    changed = [] if with_common else [k for k in COMMON_KEYS if k in settings.defaults]
    return [_row(cfg, k) for k in changed + list(settings.keys)]


def _plain_lines(rows: list[Row]) -> list[str]:
    width = max(len(f"{k} = {d}") for k, d, _ in rows)
    return [f"{f'{k} = {d}':<{width}}  # {doc}" for k, d, doc in rows]


def _tolerated_note(algo: str, quote: str = "") -> str | None:
    """The line naming the keys an algorithm tolerates (:attr:`AlgorithmSettings.tolerates`),
    or None."""
    tolerated = ALGORITHMS[algo].tolerates
    if not tolerated:
        return None
    return "also accepted, without effect: " + ", ".join(f"{quote}{k}{quote}" for k in tolerated)


def list_keys(algo: str | None = None) -> str:
    """The keys as ``bges-train --list-keys [--algo NAME]`` prints them: ``key = default``
    as TOML, then ``# meaning``; the common keys, then each algorithm's (or only ``algo``'s,
    with its defaults of the common keys)."""
    lines = ["# common keys, read by every algorithm", *_plain_lines(common_keys(algo))]
    for name in [algo] if algo else ALGORITHMS:
        lines += ["", f'# algo = "{name}": {ALGORITHMS[name].summary}']
        lines += _plain_lines(algorithm_keys(name, with_common=bool(algo)))
        note = _tolerated_note(name)
        if note:
            lines.append(f"# {note}")
    return "\n".join(lines)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _table(rows: list[Row]) -> list[str]:
    return [
        "| key | default | meaning |",
        "|---|---|---|",
        *[f"| `{k}` | `{_cell(d)}` | {_cell(doc)} |" for k, d, doc in rows],
    ]


def configuration_markdown() -> str:
    """The whole reference page."""
    lines = [
        "# Configuration and metrics reference",
        "",
        "Generated from the code by `python -m bges.app.reference > docs/configuration.md`;",
        "`bges-train --list-keys [--algo NAME]` prints the same keys. Do not edit by hand.",
        "",
        "## Config keys",
        "",
        "Set them in a TOML file (`bges-train --config FILE.toml`) or on the command line",
        "(`--set key=value`, values parsed as TOML literals). Later sources win: the chosen",
        "algorithm's defaults (`algo` as the file and `--set` give it), then the TOML file, then",
        "`--set`. Every algorithm reads the common keys and its own; a key that the chosen",
        "algorithm does not read is an error. A run directory's `config.toml` holds the keys",
        "its algorithm reads. Shipped configs (`--config NAME`): "
        + ", ".join(f"`{n}`" for n in shipped_configs())
        + ".",
        "",
        "### Common keys",
        "",
        "Read by every algorithm; an algorithm's section lists the ones whose default it",
        "changes.",
        "",
        *_table(common_keys()),
    ]
    for name, settings in ALGORITHMS.items():
        summary = settings.summary[0].upper() + settings.summary[1:]
        lines += ["", f'### `algo = "{name}"`', "", f"{summary}.", ""]
        lines += _table(algorithm_keys(name))
        note = _tolerated_note(name, quote="`")
        if note:
            lines += ["", f"{note[0].upper()}{note[1:]}."]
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
