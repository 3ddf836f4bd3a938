"""The README's and the docs' commands name only subcommands and options the CLI has (issue 34).

Every ``pansharp ...`` command in README.md and in the pages of ``docs/``, in a code block (with its ``\\`` continuations) or an
inline code span, is checked against the Typer app itself: its subcommand exists and each
``--option`` / ``-o`` it names is one of that subcommand's (or, before the subcommand, the app's).
A renamed or removed option then fails here rather than in a user's shell.
"""

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import typer

from pansharp_cli.cli import app

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").rglob("*.md"))


def readme_commands(text: str) -> list[str]:
    """``pansharp`` command lines of a Markdown text: code-block lines joined across ``\\``,
    comments dropped, and inline code spans that start with ``pansharp ``."""
    out, blocks = [], re.findall(r"^```[^\n]*\n(.*?)^```", text, flags=re.M | re.S)
    for block in blocks:
        for line in re.sub(r"\\\n\s*", " ", block).splitlines():
            line = " ".join(line.split(" #")[0].strip().lstrip("$ ").split())
            if line.startswith("pansharp "):
                out.append(line)
    outside = re.sub(r"^```[^\n]*\n.*?^```", "", text, flags=re.M | re.S)
    out += [m.strip() for m in re.findall(r"`(pansharp [^`]+)`", outside)]
    return out


def _options(command) -> set[str]:
    return {o for p in command.params for o in (*p.opts, *getattr(p, "secondary_opts", []))} | {"--help"}


def _tokens(line: str) -> list[str]:
    line = line.split("|")[0].split(">")[0].split("&&")[0]  # the pansharp part of a pipeline
    try:
        return shlex.split(line)
    except ValueError:  # an unbalanced quote in prose: the words are still the words
        return line.split()


def problems(line: str) -> list[str]:
    """What in one ``pansharp`` command line the CLI does not have (empty when all is there)."""
    group = typer.main.get_command(app)
    words, found = _tokens(line)[1:], []
    top = _options(group)
    while words and words[0].startswith("-"):
        w = words.pop(0).split("=")[0]
        if w not in top:
            found.append(f"{w} is not an option of `pansharp`")
    if not words:
        return found
    sub = words.pop(0)
    if sub not in group.commands:
        return found + [f"{sub!r} is not a subcommand"]
    allowed = _options(group.commands[sub])
    return found + [f"{w} is not an option of `pansharp {sub}`" for w in words
                    if re.fullmatch(r"--?[A-Za-z][\w-]*(=.*)?", w) and w.split("=")[0] not in allowed]


def test_the_check_finds_what_is_not_there():
    text = ("Run `pansharp infer a.tif -o b.tif --no-such-option` or\n```\npansharp fuse a.tif \\\n"
            "  -o b.tif\npansharp score a.tif --format=json --tiles t/  # fine\n```\n")
    lines = readme_commands(text)
    assert lines == ["pansharp fuse a.tif -o b.tif", "pansharp score a.tif --format=json --tiles t/",
                     "pansharp infer a.tif -o b.tif --no-such-option"]
    assert [problems(x) for x in lines] == [["'fuse' is not a subcommand"], [],
                                            ["--no-such-option is not an option of `pansharp infer`"]]


def test_the_readme_names_commands_at_all():
    assert len(readme_commands(README.read_text())) >= 10


@pytest.mark.parametrize("line", readme_commands(README.read_text()))
def test_each_readme_command_names_a_subcommand_and_options_it_has(line):
    assert problems(line) == [], line


def test_the_docs_name_commands_at_all():
    assert len(DOCS) >= 10 and sum(len(readme_commands(p.read_text())) for p in DOCS) >= 30


@pytest.mark.parametrize("line", sorted({x for p in DOCS for x in readme_commands(p.read_text())}))
def test_each_docs_command_names_a_subcommand_and_options_it_has(line):
    assert problems(line) == [], line


# ---------------------------------------------------------------- the README's commands, run as written

SHARED = ROOT.parent / "shared"
LEARNS = ("pansharp train", "--resume")  # seconds to minutes of learning: the slow test below


def runnable(text: str) -> list[str]:
    """The README's code-block command lines that run on the shared data alone, in order: those on
    ``../shared/data`` or on what an earlier one wrote (``out.tif``, ``tiles/``); not the folder
    examples (``deliveries/``) nor a pipeline."""
    out = []
    for block in re.findall(r"^```[^\n]*\n(.*?)^```", text, flags=re.M | re.S):
        for line in re.sub(r"\\\n\s*", " ", block).splitlines():
            line = " ".join(line.split(" #")[0].strip().split())
            if line.startswith("pansharp ") and "|" not in line and "deliveries/" not in line:
                out.append(line)
    return out


def _run_as_written(lines: list[str], tmp_path) -> None:
    """Each line in a folder beside a link to ``../shared`` (so that its relative paths hold), as a
    fresh ``pansharp`` process; the first failure names its line."""
    work = tmp_path / "work"
    work.mkdir()
    (tmp_path / "shared").symlink_to(SHARED)
    cli = [sys.executable, "-m", "pansharp_cli.cli"]
    for line in lines:
        proc = subprocess.run([*cli, *shlex.split(line)[1:]], cwd=work, capture_output=True, text=True, timeout=900)
        assert proc.returncode == 0, f"{line}\n{proc.stderr[-2000:]}"


def _is_default_infer(line: str) -> bool:
    return line.startswith("pansharp infer") and not any(o in line for o in ("--fast", "--method", "--model"))


@pytest.mark.skipif(not (SHARED / "data" / "osman-urban").is_dir(), reason="../shared/data is absent")
def test_the_readmes_quick_commands_run_as_written(tmp_path):
    lines = [x for x in runnable(README.read_text()) if not _is_default_infer(x) and not any(w in x for w in LEARNS)]
    assert any(x.startswith("pansharp info") for x in lines) and any("--fast" in x for x in lines)
    fast = next(x for x in lines if "--fast" in x)
    # `score out.tif` scores what the default wrote: here the --fast fusion, written as out.tif first.
    _run_as_written([fast.replace("-o fast.tif", "-o out.tif")] + lines, tmp_path)
    assert (tmp_path / "work" / "tiles" / "manifest.json").is_file()


@pytest.mark.slow
@pytest.mark.skipif(not (SHARED / "data" / "osman-urban").is_dir(), reason="../shared/data is absent")
def test_the_readmes_learning_commands_run_as_written(tmp_path):
    lines = runnable(README.read_text())
    _run_as_written([x for x in lines if x.startswith("pansharp prepare")]
                    + [x for x in lines if _is_default_infer(x) or any(w in x for w in LEARNS)], tmp_path)
