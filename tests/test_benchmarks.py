"""The benchmarks' shape (issue 34): one harness, no script importing another, every script runnable."""

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
SCRIPTS = sorted(p for p in BENCH.glob("*.py") if p.name != "harness.py")


def _imported(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
        elif isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
    return names


def test_no_benchmark_imports_another():
    stems = {p.stem for p in SCRIPTS}
    assert {p.name: sorted(_imported(p) & stems) for p in SCRIPTS if _imported(p) & stems} == {}


def test_the_shared_helpers_live_in_the_harness_alone():
    shared = {"cpu", "cpus", "_cpus", "commit", "run", "reduced_pair", "spacenet_tiles", "score_files", "make_scene",
              "source_arrays", "mirror_tile", "adapt_library", "reference"}
    harness = {n.name for n in ast.parse((BENCH / "harness.py").read_text()).body if isinstance(n, ast.FunctionDef)}
    assert shared - {"_cpus"} <= harness
    again = {p.name: sorted(n.name for n in ast.parse(p.read_text()).body
                            if isinstance(n, ast.FunctionDef) and n.name in shared and n.name != "spacenet_tiles")
             for p in SCRIPTS}
    assert {k: v for k, v in again.items() if v} == {}


def test_the_shipped_model_alone_is_asked_for_in_one_place():
    # A plain `infer` of a real pair learns first (issue 33): three benchmarks kept timing that as
    # "the shipped model" until each spelt the arguments itself again (4d27401). They take them
    # from the harness now; a script that spells `--method model` out would drift from it.
    spelt = {p.name for p in SCRIPTS
             if any(isinstance(n, (ast.List, ast.Tuple)) and
                    [getattr(e, "value", None) for e in n.elts[:2]] == ["--method", "model"]
                    for n in ast.walk(ast.parse(p.read_text())))}
    assert spelt == set()
    assert "SHIPPED_ALONE" in (BENCH / "harness.py").read_text()


def test_a_record_says_where_it_was_measured():
    sys.path.insert(0, str(BENCH))
    try:
        import harness
    finally:
        sys.path.remove(str(BENCH))
    rec = harness.record(x=1)
    assert {"commit", "dirty", "cpu", "threads", "cpus", "torch", "command", "date"} <= rec.keys() and rec["x"] == 1
    assert "(" in rec["cpu"] and rec["commit"] != "" and isinstance(rec["dirty"], bool)


@pytest.mark.parametrize("script", SCRIPTS, ids=[p.name for p in SCRIPTS])
def test_each_benchmark_parses_its_options(script):
    proc = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "usage" in proc.stdout.lower(), proc.stderr[-2000:]


def test_the_writer_puts_the_record_on_every_line(tmp_path):
    import json

    sys.path.insert(0, str(BENCH))
    try:
        import harness
    finally:
        sys.path.remove(str(BENCH))
    harness.write(tmp_path / "out", "x", [{"a": 1}, {"a": 2, "date": "kept"}], ["# x", "body"])
    rows = [json.loads(line) for line in (tmp_path / "out" / "x.jsonl").read_text().splitlines()]
    assert [r["a"] for r in rows] == [1, 2] and all("commit" in r and "cpu" in r for r in rows)
    assert rows[1]["date"] == "kept"  # a row's own field wins over the record's
    assert (tmp_path / "out" / "x.md").read_text() == "# x\nbody\n"


def test_the_docs_results_pages_are_the_result_files_regenerated(tmp_path):
    """`benchmarks/pages.py` on the committed result files writes exactly the committed pages."""
    out = tmp_path / "pages"
    proc = subprocess.run([sys.executable, str(BENCH / "pages.py"), "--out", str(out), "--cards", str(tmp_path / "cards")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    docs = BENCH.parent / "docs"
    for made_in, committed, source in ((out, docs / "results" / "benchmarks", BENCH / "results"),
                                       (tmp_path / "cards", docs / "models", BENCH.parent / "models")):
        made = {p.name: p.read_text() for p in made_in.glob("*.md")}
        assert made == {p.name: p.read_text() for p in committed.glob("*.md")}
        assert set(made) == {p.name for p in source.glob("*.md")} | {"index.md"}


def test_a_results_page_keeps_its_file_and_says_where_it_came_from(tmp_path):
    sys.path.insert(0, str(BENCH))
    try:
        import pages
    finally:
        sys.path.remove(str(BENCH))
    res = tmp_path / "results"
    res.mkdir()
    (res / "a.md").write_text("# A run (2026-01-02)\n\n| x |\n|---|\n| 1.5 |\n")
    (res / "a.jsonl").write_text('{"commit": "abc1234", "dirty": true, "date": "2026-01-03", "x": 1.5}\n')
    (res / "b.md").write_text("no title, 2.5\n")
    made = pages.pages(res)
    assert made["a.md"].startswith("# A run (2026-01-02)\n\n*Generated by") and made["a.md"].endswith("| 1.5 |\n")
    assert made["b.md"].startswith("# b\n") and "no title, 2.5" in made["b.md"]
    assert "| [A run (2026-01-02)](a.md) | 2026-01-03 | abc1234-dirty |" in made["index.md"]
    assert "| [b](b.md) | — | — |" in made["index.md"]


def test_every_result_row_records_its_commit():
    """Each row of each committed result file records the commit it ran at (the harness's record)."""
    missing = [f"{path.name}:{k + 1}" for path in sorted((BENCH / "results").glob("*.jsonl"))
               for k, line in enumerate(path.read_text().splitlines())
               if line.strip() and "commit" not in json.loads(line)]
    assert not missing, missing
