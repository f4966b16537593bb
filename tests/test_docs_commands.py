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


def test_ci_runs_the_readme_test_command():
    """The README gives one command for the main job and one for the tests; CI runs the second."""
    readme = (ROOT / "README.md").read_text()
    for command in ("bash scripts/quickstart.sh", "bash scripts/test.sh"):
        assert f"```bash\n{command}\n```" in readme, command
        assert (ROOT / command.split()[1]).exists(), command
    ci = [line for line in (ROOT / ".ci" / "run").read_text().splitlines() if line and not line.startswith("#")]
    assert ci[-1] == "exec bash scripts/test.sh", ci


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


# -- benchmark and probe command lines -------------------------------------------------------
# The same for the scripts under benchmarks/: every command line shown in the docs (fenced or
# inline) and in each script's own docstring parses with that script's argparse parser, which
# is stopped right after parsing (nothing runs). docs/measurements.md is left out: its rows are
# the record of what ran at their commit, flags since renamed included.

SCRIPT_LINE = re.compile(r"^(?:\S+=\S+\s+)*(?:taskset -c \d+\s+)?(?:\.venv/bin/)?python3?\s+(benchmarks/\S+\.py)(.*)$")
SCRIPT_INLINE = re.compile(r"`((?:\S+=\S+ )*(?:taskset -c \d+ )?(?:\.venv/bin/)?python3? benchmarks/[^`]+\.py[^`]*)`")


def script_commands(text: str, fenced_only: bool = False) -> list[tuple[int, str]]:
    """(line number, command line) of each ``python benchmarks/....py ...`` line of ``text``:
    in fenced blocks (every line of a docstring counts as fenced) and in inline code spans."""
    found, in_fence = [], fenced_only
    for no, line in enumerate(text.splitlines(), 1):
        if not fenced_only and FENCE.match(line):
            in_fence = not in_fence
            continue
        if in_fence:
            if SCRIPT_LINE.match(line.strip()):
                found.append((no, line.strip()))
        else:
            found += [(no, m.group(1)) for m in SCRIPT_INLINE.finditer(line)]
    return found


def _script_cases():
    import ast

    cases = []
    for p in DOCS:
        if p.name != "measurements.md":
            cases += [(f"{p.relative_to(ROOT)}:{no}", cmd) for no, cmd in script_commands(p.read_text())]
    for p in sorted((ROOT / "benchmarks").rglob("*.py")):
        doc = ast.get_docstring(ast.parse(p.read_text())) or ""
        cases += [(f"{p.relative_to(ROOT)} docstring:{no}", cmd) for no, cmd in script_commands(doc, fenced_only=True)]
    return cases


SCRIPT_CASES = _script_cases()


class _Parsed(Exception):
    pass


def parse_script(command: str, monkeypatch) -> None:
    """Run the script's ``main(argv)`` up to its argparse parse of ``argv``, then stop."""
    import argparse
    import sys

    from _scripts import load_script

    m = SCRIPT_LINE.match(command)
    assert m, command
    # "[--steps 500]": a usage synopsis's optional part, parsed as given
    argv = [t.strip("[]") for t in shlex.split(m.group(2), comments=True) if t != "..."]
    path, argv = ROOT / m.group(1), [t for t in argv if t]
    assert path.is_file(), f"{path} does not exist"
    original = argparse.ArgumentParser.parse_args

    def parse_then_stop(self, args=None, namespace=None):
        original(self, args, namespace)
        raise _Parsed

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_then_stop)
    monkeypatch.syspath_prepend(str(path.parent))
    mod = load_script(path, f"_docs_{path.stem}")
    try:
        mod.main(argv)
    except _Parsed:
        return
    except SystemExit as exc:  # argparse's error (2) or --help (0)
        assert exc.code == 0, f"`{command}` does not parse (exit {exc.code})"
        return
    finally:
        sys.modules.pop(mod.__name__, None)
    pytest.fail(f"`{command}`: main() returned without parsing its arguments")


def test_the_docs_show_benchmark_commands():
    assert len(SCRIPT_CASES) >= 30, SCRIPT_CASES
    shown = {SCRIPT_LINE.match(c).group(1) for _, c in SCRIPT_CASES}
    assert {"benchmarks/train_throughput.py", "benchmarks/env_throughput.py", "benchmarks/gpu/ingest.py"} <= shown, shown


@pytest.mark.parametrize("where,command", SCRIPT_CASES, ids=[w for w, _ in SCRIPT_CASES])
def test_documented_benchmark_command_parses(where, command, monkeypatch, capsys):
    parse_script(command, monkeypatch)


def test_the_benchmark_checker_refuses_what_argparse_refuses(monkeypatch, capsys):
    parse_script("python benchmarks/env_throughput.py --worlds 2 --steps 3", monkeypatch)
    for bad in ("python benchmarks/env_throughput.py --worlds two", "python benchmarks/env_throughput.py --no-such-flag",
                "python benchmarks/env_throughput.py --actions sideways"):
        with pytest.raises(AssertionError, match="does not parse"):
            parse_script(bad, monkeypatch)
    with pytest.raises(AssertionError, match="does not exist"):
        parse_script("python benchmarks/no_such_script.py", monkeypatch)
