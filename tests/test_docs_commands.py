"""Every ``actionbench ...`` command line shown in README.md and docs/*.md parses with the CLI's
own click parser (nothing runs), so the documentation cannot drift from the CLI: a renamed
subcommand or option, a dropped flag or a value outside a choice fails here.

Commands are taken from fenced code blocks (a line that starts with ``actionbench``, with
``\\`` continuations and ``# comments``) and from inline code spans (`` `actionbench ...` ``).
A ``...`` token stands for "arguments left out" and is dropped.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import click
import pytest

from actionbench.core.cli import main

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^\s*(```|~~~)")
INLINE = re.compile(r"`(actionbench [^`]+)`")


def doc_commands(path: Path) -> list[tuple[int, str]]:
    """(line number, command line) of every actionbench command shown in ``path``."""
    found: list[tuple[int, str]] = []
    in_fence, pending, start = False, "", 0
    for no, line in enumerate(path.read_text().splitlines(), 1):
        if FENCE.match(line):
            in_fence, pending = not in_fence, ""
            continue
        if in_fence:
            text = line.strip()
            if text.startswith("$ "):
                text = text[2:]
            if pending:
                text, start = pending + " " + text, start
            elif text.startswith("actionbench "):
                start = no
            else:
                continue
            if text.endswith("\\"):
                pending = text[:-1]
                continue
            pending = ""
            found.append((start, text))
        else:
            found += [(no, m.group(1)) for m in INLINE.finditer(line)]
    return found


def parse(args: list[str]) -> None:
    """Parse ``actionbench ARGS`` down to the leaf command, as click does before invoking it.

    Tokens that only name a command (``actionbench train`` in a sentence) resolve the command
    and stop there. A path that must exist (``merge``'s sources) is not looked for: the docs'
    example folders are not in the checkout.
    """
    cmd: click.Command = main
    ctx = main.make_context("actionbench", list(args), resilient_parsing=False)
    while isinstance(cmd, click.Group):
        rest = [*ctx._protected_args, *ctx.args]
        if not rest:
            raise click.UsageError(f"{cmd.name}: a subcommand is missing")
        name, sub, rest = cmd.resolve_command(ctx, rest)
        if not rest and not isinstance(sub, click.Group):
            return  # a mention of the command, not a command line
        must_exist = [p.type for p in sub.params if isinstance(p.type, click.Path) and p.type.exists]
        for t in must_exist:
            t.exists = False
        try:
            ctx = sub.make_context(name, rest, parent=ctx, resilient_parsing=False)
        finally:
            for t in must_exist:
                t.exists = True
        cmd = sub


def _tokens(text: str) -> list[str]:
    toks = shlex.split(text, comments=True)
    assert toks and toks[0] == "actionbench"
    return [t for t in toks[1:] if t != "..."]


CASES = [(f"{p.relative_to(ROOT)}:{no}", cmd) for p in DOCS for no, cmd in doc_commands(p)]


def test_the_docs_show_commands():
    assert len(CASES) >= 20, CASES  # the extraction found the docs' commands
    shown = {_tokens(c)[0] for _, c in CASES if _tokens(c)}
    assert {"train", "reproduce", "report", "ablate", "final-eval"} <= shown, shown


@pytest.mark.parametrize("where,command", CASES, ids=[w for w, _ in CASES])
def test_documented_command_parses(where, command):
    try:
        parse(_tokens(command))
    except click.exceptions.Exit as stop:  # --help / --version
        assert stop.exit_code == 0, f"{where}: {command}"
    except click.UsageError as exc:
        pytest.fail(f"{where}: `{command}` does not parse: {exc.format_message()}")


def test_the_checker_refuses_what_the_cli_refuses():
    parse(["train", "fig-pick-sim", "--action-space", "joint_velocity", "--batch-seeds", "4"])
    parse(["config", "show", "table-real-pick"])
    parse(["train"])  # a mention
    for bad in (["trian", "fig-pick-sim"], ["train", "fig-pick-sim", "--no-such-option"],
                ["eval", "table-real-pick", "--backend", "moon"], ["config"], ["ablate", "table-real-pick"],
                ["train", "--batch-seeds", "K"], ["render-grid", "PandaPickCuboid", "--seed", "x"]):
        with pytest.raises(click.UsageError):
            parse(bad)


def test_commands_are_found_in_fences_and_inline(tmp_path):
    md = tmp_path / "x.md"
    md.write_text("Run `actionbench plugins` or:\n\n```bash\nactionbench train fig-pick-sim \\\n"
                  "  --seed 1   # a comment\npip install x\n```\nnot `pip` here\n")
    assert doc_commands(md) == [(1, "actionbench plugins"), (4, "actionbench train fig-pick-sim  --seed 1   # a comment")]
