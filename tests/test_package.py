"""The package's shape, read from its imports (function-level ones included): layers that only
look down, no cycles, no pipeline that uses another, nothing that imports the CLI, short modules."""

import ast
from pathlib import Path

import pansharp_cli

PACKAGE = Path(pansharp_cli.__file__).resolve().parent  # the package imported, wherever it is
LOW = ("io", "physics", "transforms", "tiling", "metrics")  # know nothing of learning, methods or jobs
ABOVE_LOW = ("learn", "methods", "pipelines", "cli", "experiments")
# Modules allowed past ~500 lines, each with its reason.
LONG: dict[str, str] = {}


def _name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports() -> dict[str, set[str]]:
    """Module (dotted, under the package; a package by its ``__init__``) → the package modules it
    imports, at the top or inside functions."""
    files = {_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = {}
    for name, path in files.items():
        here = name.split(".") if name else []
        package = here if path.name == "__init__.py" else here[:-1]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.ImportFrom):
                continue
            if node.level == 0:
                if not (node.module or "").startswith("pansharp_cli"):
                    continue
                base = node.module.split(".")[1:]
            else:
                base = package[:len(package) - (node.level - 1)] + (node.module.split(".") if node.module else [])
            target = ".".join(base)
            for alias in node.names:
                sub = f"{target}.{alias.name}" if target else alias.name
                deps.add(sub if sub in files else target)
        graph[name] = {d for d in deps if d in files and d != name}
    assert {"cli", "pipelines.infer", "learn.losses", "io.rasters", "metrics.tiled"} <= graph.keys(), PACKAGE
    return graph


def _room(module: str) -> str:
    return module.split(".")[0]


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


def test_the_low_layers_know_nothing_of_learning_methods_or_jobs():
    bad = {m: sorted(d for d in deps if _room(d) in ABOVE_LOW)
           for m, deps in _imports().items() if _room(m) in LOW}
    assert {m: d for m, d in bad.items() if d} == {}


ORDER = ("experiments", "cli", "pipelines", "methods", "learn", "metrics", "physics", "transforms", "io", "tiling")


def test_each_folder_imports_only_the_folders_below_it():
    """The docs' layout page (docs/reference/layout.md) lists the folders in this order."""
    graph = _imports()
    assert {_room(m) for m in graph if m and not (PACKAGE / f"{m}.py").is_file()} == set(ORDER)
    bad = {m: sorted(d for d in deps if _room(d) in ORDER and ORDER.index(_room(d)) < ORDER.index(_room(m)))
           for m, deps in graph.items() if _room(m) in ORDER}
    assert {m: d for m, d in bad.items() if d} == {}


def test_learning_uses_no_method_or_job_and_methods_no_job():
    graph = _imports()
    bad = {m: sorted(d for d in deps if _room(d) in ("methods", "pipelines", "cli", "experiments"))
           for m, deps in graph.items() if _room(m) == "learn"}
    bad |= {m: sorted(d for d in deps if _room(d) in ("pipelines", "cli", "experiments"))
            for m, deps in graph.items() if _room(m) == "methods"}
    assert {m: d for m, d in bad.items() if d} == {}


def _job(module: str) -> str:
    """``pipelines.infer.request`` → ``pipelines.infer``: a job is a module or package of ``pipelines``."""
    return ".".join(module.split(".")[:2])


def test_no_pipeline_uses_another_and_nothing_imports_the_cli():
    graph = _imports()
    pipelines = {m: sorted(d for d in deps if _room(d) == "pipelines" and d != "pipelines" and _job(d) != _job(m))
                 for m, deps in graph.items() if _room(m) == "pipelines"}
    assert {m: d for m, d in pipelines.items() if d} == {}
    assert sorted(m for m, deps in graph.items() if _room(m) != "cli" and any(_room(d) == "cli" for d in deps)) == []


FACADE = "api"  # the public Python API: the one top-level module over the pipelines (issue 34)


def test_the_top_level_modules_import_only_each_other():
    graph = _imports()
    top = {m for m in graph if "." not in m and (PACKAGE / f"{m}.py").is_file()}
    assert {"errors", "choices", "installed", "signals", FACADE} <= top
    assert {m: sorted(graph[m] - top - {""}) for m in top - {FACADE} if graph[m] - top - {""}} == {}


def test_the_api_is_a_facade_over_the_pipelines():
    graph = _imports()
    assert sorted(d for d in graph[FACADE] if _room(d) != "pipelines" and d not in ("errors", "")) == []


def test_no_module_past_about_500_lines_without_a_reason():
    lines = {_name(p): len(p.read_text().splitlines()) for p in PACKAGE.rglob("*.py")}
    assert sorted(m for m, n in lines.items() if n > 520 and m not in LONG) == []
    assert sorted(m for m in LONG if lines.get(m, 0) <= 520) == []  # a reason that no longer applies goes


def test_the_cli_imports_the_pipelines_only():
    """A command parses, builds one request, calls one pipeline (through the public API, the same
    functions a script calls) and maps errors: it needs nothing else of the library but its errors,
    option names and signals (issue 19)."""
    graph = _imports()
    allowed = {"", "errors", "choices", "signals", FACADE}
    bad = {m: sorted(d for d in deps if _room(d) not in ("cli", "pipelines") and d not in allowed)
           for m, deps in graph.items() if _room(m) == "cli"}
    assert {m: d for m, d in bad.items() if d} == {}
