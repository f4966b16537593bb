"""Every name the package's code uses is defined where it is used (pyflakes' undefined-name check).

A name that a function uses but no longer imports (a lazy ``import jax.numpy as jnp`` moved
out of the function in a refactor) only fails when that line runs, which may be one branch
deep in a long test. The static check finds it in a second, for every module at once.
"""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("core", "plugins", "tasks", "schemas", "benchmarks", "examples", "scripts", "tests")

pyflakes_api = pytest.importorskip("pyflakes.api")
from pyflakes import messages  # noqa: E402

#: the messages that are errors at run time; the style ones (unused imports) are not checked
RUNTIME_ERRORS = (messages.UndefinedName, messages.UndefinedLocal, messages.UndefinedExport)


class _Collect:
    def __init__(self):
        self.found: list[str] = []

    def flake(self, msg):
        if isinstance(msg, RUNTIME_ERRORS):
            self.found.append(str(msg))

    def unexpectedError(self, filename, msg):  # noqa: N802 (pyflakes' reporter interface)
        self.found.append(f"{filename}: {msg}")

    def syntaxError(self, filename, msg, lineno, offset, text):  # noqa: N802
        self.found.append(f"{filename}:{lineno}: syntax error: {msg}")


def python_files() -> list[Path]:
    return sorted(p for f in FOLDERS if (ROOT / f).is_dir() for p in (ROOT / f).rglob("*.py"))


def test_no_undefined_names_in_the_source():
    files = python_files()
    assert len(files) > 50  # the folders exist and hold the package
    report = _Collect()
    for path in files:
        pyflakes_api.check(path.read_text(), str(path.relative_to(ROOT)), report)
    assert not report.found, "\n".join(report.found)


def test_the_check_finds_a_name_a_function_no_longer_imports():
    report = _Collect()
    pyflakes_api.check("def f(v):\n    return jnp.asarray(v)\n", "example.py", report)
    assert report.found and "jnp" in report.found[0]
