"""The README's commands name only subcommands and options the CLI has (issue 34).

Every ``pansharp ...`` command in README.md, in a code block (with its ``\\`` continuations) or an
inline code span, is checked against the Typer app itself: its subcommand exists and each
``--option`` / ``-o`` it names is one of that subcommand's (or, before the subcommand, the app's).
A renamed or removed option then fails here rather than in a user's shell.
"""

import re
import shlex
from pathlib import Path

import pytest
import typer

from pansharp_cli.cli import app

README = Path(__file__).resolve().parents[1] / "README.md"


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
    assert len(readme_commands(README.read_text())) >= 30


@pytest.mark.parametrize("line", readme_commands(README.read_text()))
def test_each_readme_command_names_a_subcommand_and_options_it_has(line):
    assert problems(line) == [], line
