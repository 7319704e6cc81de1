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
    ("bges.algorithms", "bges.policy"),
    ("workers",),
    ("bges.app",),
]


#: the package's face, above every layer: the top-level names and the old module paths
TOP = ("bges", "bges._moved")


def _layer(module: str) -> tuple[int, str] | None:
    if module in TOP:
        return len(LAYERS), "bges"  # one package: its two modules may import each other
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


def _paths() -> list[Path]:
    return sorted([*ROOT.glob("bges/**/*.py"), *ROOT.glob("workers/**/*.py")])


def _module(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")


def _modules():
    for path in _paths():
        yield _module(path), path


def test_every_package_module_is_in_a_layer():
    outside = [_module(p) for p in _paths() if _layer(_module(p)) is None]
    assert not outside, f"modules in no layer of LAYERS (or TOP): {outside}"
    assert len(_paths()) > 50


def test_the_architecture_page_names_every_module_and_no_other():
    """docs/architecture.md's "Every module" list: a bullet per package folder, a sub-bullet
    per module file in it."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    listed, folder = set(), None
    for line in text.split("## Every module", 1)[1].splitlines():
        if line.startswith("- `"):
            folder = line[3:].split("`")[0].rstrip("/")
        elif line.startswith("  - `") and folder:
            listed.add(f"{folder}/{line[5:].split('`')[0]}")
    files = {str(p.relative_to(ROOT)) for p in _paths()}
    assert listed == files, (sorted(files - listed), sorted(listed - files))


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
