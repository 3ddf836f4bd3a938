"""The documentation site builds (``mkdocs build --strict``: every link and every API page resolves) (issue 34)."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_docs_site_builds_strictly(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    api = (tmp_path / "site" / "reference" / "api" / "index.html").read_text()
    for name in ("InferRequest", "ScoreRequest", "PrepareRequest", "TrainRequest", "fuse", "score", "prepare", "train"):
        assert name in api
    assert (tmp_path / "site" / "guide" / "infer" / "index.html").exists()


def test_every_page_is_in_the_nav():
    import yaml

    nav = yaml.safe_load((ROOT / "mkdocs.yml").read_text())["nav"]

    def pages(entry):
        if isinstance(entry, str):
            yield entry
        elif isinstance(entry, list):
            for e in entry:
                yield from pages(e)
        elif isinstance(entry, dict):
            for v in entry.values():
                yield from pages(v)

    listed = set(pages(nav))
    on_disk = {str(p.relative_to(ROOT / "docs")) for p in (ROOT / "docs").rglob("*.md")}
    for folder in ("results/benchmarks", "models"):  # generated pages: reached through their index
        generated = {p for p in on_disk if p.startswith(folder + "/") and p != f"{folder}/index.md"}
        index = (ROOT / "docs" / folder / "index.md").read_text()
        assert generated and all(f"]({Path(p).name})" in index for p in generated)
        on_disk -= generated
    assert on_disk == listed
