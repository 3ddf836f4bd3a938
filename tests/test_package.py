"""The package's shape: its modules import each other without cycles, and nothing imports the CLI."""

import ast
from pathlib import Path

import pansharp_cli

PACKAGE = Path(pansharp_cli.__file__).resolve().parent  # the package imported, wherever it is


def _imports() -> dict[str, set[str]]:
    """Module → the package modules it imports (at the top or inside functions)."""
    graph = {}
    for path in PACKAGE.glob("*.py"):
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                if node.module:
                    deps.add(node.module.split(".")[0])
                else:
                    deps |= {a.name for a in node.names}
        graph[path.stem] = deps & {p.stem for p in PACKAGE.glob("*.py")}
    assert {"cli", "infer", "losses", "competitors"} <= graph.keys(), PACKAGE  # never vacuous
    return graph


def test_no_import_cycles():
    graph = _imports()
    state: dict[str, int] = {}

    def visit(m: str, trail: list[str]) -> None:
        if state.get(m) == 1:
            raise AssertionError("import cycle: " + " -> ".join(trail + [m]))
        if state.get(m) == 2:
            return
        state[m] = 1
        for d in sorted(graph[m]):
            visit(d, trail + [m])
        state[m] = 2

    for m in sorted(graph):
        visit(m, [])


def test_nothing_imports_the_cli():
    assert [m for m, deps in _imports().items() if "cli" in deps] == []
