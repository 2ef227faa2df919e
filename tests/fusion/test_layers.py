"""The bottom of the layering (docs/architecture.md): what vision, fusion and the shared leaves import."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
LEAVES = {"robotd.errors", "robotd.angles", "robotd.yamlfile"}
ALLOWED = {
    # vision and fusion import neither each other nor anything above, except the shared leaves;
    # fusion's kernels go through vision's one numba set-up
    "vision": LEAVES,
    "fusion": LEAVES | {"robotd.vision.jit"},
}


def robotd_imports(path: Path) -> set[str]:
    """Absolute ``robotd...`` modules a file imports (``from robotd import x`` counts as robotd.x)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name.split(".")[0] == "robotd")
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "robotd":
                found.update(f"robotd.{alias.name}" for alias in node.names)
            elif node.module.split(".")[0] == "robotd":
                found.add(node.module)
    return found


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_only_itself_and_the_shared_leaves(package):
    wrong = []
    for path in sorted((REPO / package).rglob("*.py")):
        for module in sorted(robotd_imports(path)):
            if not (module.startswith(f"robotd.{package}.") or module in ALLOWED[package]):
                wrong.append(f"{path.relative_to(REPO)} imports {module}")
    assert not wrong, "\n".join(wrong)


def test_the_leaves_import_nothing_of_robotd_but_each_other():
    for module in sorted(LEAVES):
        path = REPO / (module.replace("robotd.", "robotd/") + ".py")
        assert robotd_imports(path) <= LEAVES - {module}, path


def test_numba_is_imported_only_through_vision_jit():
    # the cache directory must be set before numba is imported (vision/jit.py)
    wrong = []
    for part in ("robotd", "drivers", "vision", "fusion", "tools"):
        for path in sorted((REPO / part).rglob("*.py")):
            tree = ast.parse(path.read_text(), str(path))
            for node in ast.walk(tree):
                names = ([alias.name for alias in node.names] if isinstance(node, ast.Import)
                         else [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else [])
                if any(name.split(".")[0] == "numba" for name in names) and path != REPO / "vision" / "jit.py":
                    wrong.append(str(path.relative_to(REPO)))
    assert not wrong, wrong
