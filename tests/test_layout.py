"""The house rules, read from the code: the layers import only downward, no import circle, no long
function. Read as text (ast), so they hold for the installed package and the source tree alike."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FOLDERS = {"racer5": "racer5", "sim": "racer5.sim", "acquisition": "racer5.acquisition", "learn": "racer5.learn",
           "models": "racer5.models", "assets": "racer5.assets"}  # fmt: skip
# The layers, bottom up: a module may import its own layer and the ones below.
BASE = {"racer5.config", "racer5.errors", "racer5.jsonio", "racer5.lazy", "racer5.workers", "racer5"}
LAYERS = {"base": 0, "racer5.assets": 1, "racer5.sim": 2, "racer5.acquisition": 3, "racer5.models": 3,
          "racer5.learn": 4, "commands": 5}  # fmt: skip
MAX_LINES = 60


def _modules() -> dict[str, Path]:
    if not (REPO / "sim").is_dir():
        pytest.skip("the source tree is not beside the tests")
    out = {}
    for folder, package in FOLDERS.items():
        for path in sorted((REPO / folder).rglob("*.py")):
            rel = path.relative_to(REPO / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out[".".join([package, *parts])] = path
    return out


def _layer(module: str) -> int:
    if module in BASE:
        return LAYERS["base"]
    for prefix, layer in LAYERS.items():
        if module == prefix or module.startswith(prefix + "."):
            return layer
    return LAYERS["commands"]  # racer5.cli, racer5.api, racer5.demo, racer5.commands.*


def _runtime_imports(tree: ast.AST) -> set[str]:
    """Every racer5 module imported outside ``if TYPE_CHECKING:`` (at any depth)."""
    skipped: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skipped |= {id(n) for b in node.body for n in ast.walk(b)}
    out = set()
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("racer5"):
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}  # `from racer5 import api`
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("racer5")}
    return out


def test_the_layers_import_only_downward_and_in_no_circle() -> None:
    modules = _modules()
    graph = {m: {i for i in _runtime_imports(ast.parse(p.read_text())) if i in modules and i != m}
             for m, p in modules.items()}  # fmt: skip
    upward = [(m, i) for m, deps in graph.items() for i in deps if _layer(i) > _layer(m)]
    assert not upward, upward

    # a circle among modules (packages' __init__ that re-export their own modules do not count)
    def reach(start: str) -> set[str]:
        seen, todo = set(), [start]
        while todo:
            for n in graph[todo.pop()]:
                if n not in seen and not start.startswith(n + ".") and n != start.rsplit(".", 1)[0]:
                    seen.add(n)
                    todo.append(n)
        return seen

    circles = sorted(m for m in graph if m in reach(m) and modules[m].name != "__init__.py")
    assert not circles, circles


def test_no_function_is_longer_than_a_screen() -> None:
    long = []
    for folder in FOLDERS:
        for path in sorted((REPO / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    span = (node.end_lineno or node.lineno) - node.lineno + 1
                    name = f"{path.relative_to(REPO)}:{node.name}"
                    if span > MAX_LINES:
                        long.append((name, span))
    assert not long, long
