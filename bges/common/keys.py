"""A config key's declaration: its default, meaning, check and metadata, in one field.

Each algorithm's configuration is a frozen dataclass (:mod:`bges.common.config` holds the
common keys, :mod:`bges.es.settings` and :mod:`bges.pg.settings` the algorithms'); every
field is made by :func:`key`, which keeps on the field what the rest of the package reads
from it: ``bges-train --list-keys`` and docs/configuration.md (``doc``), validation
(``check``), the JIT cache key of the policy-gradient learners (``compiled``), what a resumed
run may change (``resumable``), whether the results depend on it (``results``: ``bges-plot``
groups runs by the rest), the value that reproduces a run directory written before the key
existed (``since``) and the names it had before (``formerly``).

A check is ``check(name, value)`` that raises :class:`ConfigError` naming the key; the
helpers here make the common ones (:func:`at_least`, :func:`positive`, :func:`one_of`,
:func:`within`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Collection
from typing import Any

__all__ = [
    "Check", "ConfigError", "NOT_SINCE", "at_least", "key", "one_of", "positive", "within",
]  # fmt: skip


class ConfigError(ValueError):
    """A configuration problem, reported to the user as one line."""


Check = Callable[[str, Any], None]
NOT_SINCE = object()  # ``since`` of a key that every stored run directory holds


def key(
    default: Any,
    doc: str,
    *,
    check: Check | None = None,
    compiled: bool = True,
    resumable: bool = False,
    results: bool = True,
    since: Any = NOT_SINCE,
    formerly: Collection[str] = (),
    factory: bool = False,
) -> Any:
    """A config field.

    Args:
        default: the value before any recipe, TOML file or ``--set`` (an algorithm's recipe
            may change it); with ``factory`` a callable that makes it.
        doc: the one description of the key.
        check: the key's own rule, ``check(name, value)`` raising :class:`ConfigError`.
        compiled: the policy-gradient learners' compiled JAX programs depend on it (part of
            their cache key; :func:`bges.pg.learner.compile_key`).
        resumable: ``--resume`` may change it without changing the run's results.
        results: the run's results depend on it (false: where and how it runs, what it
            writes; ``bges-plot`` does not tell runs apart by it).
        since: the value that reproduces a run directory stored before the key was added.
        formerly: the key's older names, which a stored run directory may hold.
    """
    metadata = {
        "doc": doc,
        "check": check,
        "compiled": compiled,
        "resumable": resumable,
        "results": results,
        "since": since,
        "formerly": tuple(formerly),
    }
    if factory:
        return dataclasses.field(default_factory=default, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def _fail(message: str) -> None:
    raise ConfigError(message)


def at_least(bound: int | float) -> Check:
    """``value >= bound``."""

    def check(name: str, value: Any) -> None:
        if not value >= bound:
            _fail(f"{name} must be >= {bound}, got {value}")

    return check


def positive(name: str, value: Any) -> None:
    """A finite ``value > 0``."""
    if not (math.isfinite(value) and value > 0):
        _fail(f"{name} must be > 0, got {value}")


def one_of(choices: Collection[Any]) -> Check:
    """``value`` among ``choices``."""
    choices = tuple(choices)

    def check(name: str, value: Any) -> None:
        if value not in choices:
            _fail(f"{name} must be one of {choices}, got {value!r}")

    return check


def within(low: float, high: float, *, open_low: bool = False) -> Check:
    """``low <= value <= high`` (``low < value`` with ``open_low``)."""
    bracket = "(" if open_low else "["

    def check(name: str, value: Any) -> None:
        above = value > low if open_low else value >= low
        if not (above and value <= high):
            _fail(f"{name} must be in {bracket}{low:g}, {high:g}], got {value}")

    return check
