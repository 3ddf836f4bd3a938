"""The benchmarks' shape (issue 34): one harness, no script importing another, every script runnable."""

import ast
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
