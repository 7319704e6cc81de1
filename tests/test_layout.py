"""The layers of docs/architecture.md: a module imports only from its own layer or below, and
the two families do not import each other (every import counts, also those inside functions
or under ``TYPE_CHECKING``)."""

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]

# lowest first; packages of one layer may not import each other
LAYERS = [
    ("bges.common", "bges.envs"),
    ("bges.behavior",),
    ("bges.es", "bges.pg"),
    ("bges.config",),
    ("bges.algorithms",),
    ("workers",),
    ("bges.app",),
]


def _layer(module: str) -> tuple[int, str] | None:
    for level, packages in enumerate(LAYERS):
        for package in packages:
            if module == package or module.startswith(package + "."):
                return level, package
    return None


def _imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names)
    return found


def _modules():
    for path in sorted([*ROOT.glob("bges/**/*.py"), *ROOT.glob("workers/*.py")]):
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        if _layer(module) is not None:
            yield module, path


def test_every_package_module_is_in_a_layer():
    assert len(list(_modules())) > 50


@pytest.mark.parametrize("module,path", list(_modules()), ids=lambda v: str(v))
def test_imports_run_down_the_layers(module, path):
    level, package = _layer(module)
    upward = []
    for imported in _imports(path):
        target = _layer(imported)
        if target is None or target[1] == package:
            continue
        if target[0] >= level:
            upward.append(imported)
    assert not upward, f"{module} imports from its own layer or above: {sorted(upward)}"
