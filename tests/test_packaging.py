"""The package builds quietly: a regular wheel and an editable one, through the in-tree backend
(pyproject's ``backend-path``), print no setuptools warnings, and both hold the package.

pip shows a build backend's warnings even under ``-q``, so a warning here is what a user sees on
the first screen of ``pip install .`` / ``pip install -e .`` (README's install commands). The
hooks are called as pip calls them (PEP 517/660, in a fresh interpreter in the repo root), with
the installed setuptools and no network.
"""

from __future__ import annotations

import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: how Python prints a warning (``file:line: SetuptoolsDeprecationWarning: ...``, setuptools'
#: ``InformationOnly``) and the ``!!`` frame setuptools draws around its notices
WARNING_LINE = re.compile(r"\b\w*(Warning|InformationOnly): |^\s*!!\s*$")

HOOK = """
import sys, warnings
warnings.simplefilter("default")
sys.path.insert(0, "scripts")
import build_backend
print(getattr(build_backend, sys.argv[1])(sys.argv[2]))
"""


def build(hook: str, out: Path) -> tuple[Path, str]:
    proc = subprocess.run([sys.executable, "-c", HOOK, hook, str(out)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out / proc.stdout.strip().splitlines()[-1], proc.stdout + proc.stderr


@pytest.mark.parametrize("hook", ["build_wheel", "build_editable"])
def test_the_wheel_builds_without_setuptools_warnings(hook, tmp_path):
    wheel, output = build(hook, tmp_path)
    warned = [line for line in output.splitlines() if WARNING_LINE.search(line)]
    assert not warned, "\n".join(warned)
    names = zipfile.ZipFile(wheel).namelist()
    if hook == "build_wheel":
        assert "actionbench/core/action_space.py" in names and "actionbench/schemas/experiments/table-real-pick.toml" in names
    else:  # an editable wheel holds the finder that maps actionbench.* onto the source folders
        finder = next(n for n in names if n.endswith("finder.py"))
        text = zipfile.ZipFile(wheel).read(finder).decode()
        assert str(ROOT / "core") in text and "actionbench.core" in text


def test_the_check_sees_setuptools_editable_notice():
    text = ".../editable_wheel.py:354: InformationOnly: Editable installation.\n!!\n  Please be careful\n!!"
    assert len([line for line in text.splitlines() if WARNING_LINE.search(line)]) == 3


def test_the_backend_only_filters_the_editable_notice():
    """Every other hook is setuptools' own object (nothing else is changed)."""
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import build_backend
        from setuptools import build_meta
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    for hook in ("build_wheel", "build_sdist", "get_requires_for_build_wheel", "prepare_metadata_for_build_wheel"):
        assert getattr(build_backend, hook) is getattr(build_meta, hook)
    assert build_backend.build_editable is not build_meta.build_editable
