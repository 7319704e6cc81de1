"""Every name of docs/api.md imports from the path the page gives, and from the module path
bges 0.2 gave it (bges._moved), as the same object."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

API = Path(__file__).resolve().parents[1] / "docs" / "api.md"


def documented_names() -> list[tuple[str, str]]:
    """(module, attribute path) of every name in the first column of the page's tables.

    A row's first dotted name sets the module; bare names after it (``Ask``,
    ``NoiseTable.from_seed``) are attributes of that module.
    """
    out = []
    names_part = API.read_text().split("## Module paths of 0.2")[0]  # the rest is a map
    for line in names_part.splitlines():
        if not line.startswith("| `"):
            continue
        module = None
        for token in re.findall(r"`([^`]+)`", line.split(" | ")[0]):
            token = token.split("(")[0].strip()
            if "/" in token or not token:
                continue  # an env id
            if token.startswith(("bges.", "workers.")):
                module, attr = _split(token)
            elif module is None:
                continue
            else:
                attr = token
            out.append((module, attr))
    return out


def _split(dotted: str) -> tuple[str, str]:
    """The longest importable module prefix of ``dotted`` and the rest."""
    parts = dotted.split(".")
    for i in range(len(parts) - 1, 0, -1):
        module = ".".join(parts[:i])
        try:
            importlib.import_module(module)
        except ImportError:
            continue
        return module, ".".join(parts[i:])
    raise AssertionError(f"no importable module in {dotted!r}")


def _resolve(module: str, attr: str):
    obj = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


NAMES = documented_names()


def test_the_page_names_many_things():
    assert len(NAMES) > 80
    assert ("bges.es.strategy", "BGES") in NAMES and ("bges", "train") in NAMES


@pytest.mark.parametrize(("module", "attr"), NAMES, ids=[f"{m}.{a}" for m, a in NAMES])
def test_a_documented_name_imports_from_its_path(module, attr):
    assert _resolve(module, attr) is not None


def test_the_0_2_module_paths_give_the_same_objects():
    import bges  # noqa: F401  (installs the old paths)
    from bges._moved import MOVED

    checked = 0
    for old, targets in MOVED.items():
        for module, attr in NAMES:
            if module == targets[0]:
                # == for bound methods (NoiseTable.from_seed), made anew at each access
                assert _resolve(old, attr) == _resolve(module, attr), f"{old}.{attr}"
                checked += 1
    assert checked > 60
    from bges.divergences import make_regularizer  # 0.2 re-exported it there
    from bges.regularizers import make_regularizer as registry

    assert make_regularizer is registry
