"""No function outside the numba kernels is longer than a reader can hold: 80 lines."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
MAX_LINES = 80
PARTS = ("robotd", "drivers", "vision", "fusion", "tools")


def _is_kernel(node: ast.FunctionDef | ast.AsyncFunctionDef, compiled_names: set[str]) -> bool:
    # kernels are compiled by a decorator (njit_cached or an alias of it) or wrapped by name later;
    # splitting them costs speed, so their length is explained in a comment instead
    decorators = [ast.unparse(d) for d in node.decorator_list]
    return any("jit" in d or "kernel" in d for d in decorators) or node.name in compiled_names


def _compiled_names(tree: ast.Module) -> set[str]:
    """Names passed to a call such as ``njit_cached()(scan)``."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Call) and "jit" in ast.unparse(node.func.func):
            names.update(arg.id for arg in node.args if isinstance(arg, ast.Name))
    return names


def test_no_long_functions_outside_kernels() -> None:
    long = []
    for part in PARTS:
        for path in sorted((REPO / part).rglob("*.py")):
            tree = ast.parse(path.read_text(), str(path))
            compiled = _compiled_names(tree)
            for node in ast.walk(tree):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and not _is_kernel(node, compiled):
                    lines = node.end_lineno - node.lineno + 1
                    if lines > MAX_LINES:
                        long.append(f"{path.relative_to(REPO)}:{node.lineno} {node.name} ({lines} lines)")
    assert not long, "functions over 80 lines:\n" + "\n".join(long)
