"""The checked-in JSON Schema matches the pydantic models; packaging maps the folders."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

from actionbench.core.config import json_schema
from actionbench.core.registry import builtin_registry

ROOT = Path(__file__).resolve().parents[1]


def test_checked_in_schema_is_current():
    current = json_schema(builtin_registry())
    on_disk = json.loads((ROOT / "schemas" / "experiment.schema.json").read_text())
    assert on_disk == json.loads(json.dumps(current)), (
        "schemas/experiment.schema.json is stale: run `actionbench config schema --builtin-only --out schemas/experiment.schema.json`"
    )


def test_every_package_folder_is_listed_in_pyproject():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    listed = set(cfg["tool"]["setuptools"]["packages"])
    mapping = cfg["tool"]["setuptools"]["package-dir"]
    found = set()
    for pkg, folder in mapping.items():
        # Every folder, code or data: setuptools warns about a data folder (shipped policies,
        # experiment files) that Python could import as a namespace package but `packages` lacks.
        for sub in [ROOT / folder, *(ROOT / folder).rglob("*")]:
            if not sub.is_dir() or sub.name == "__pycache__" or any(part.startswith(".") for part in sub.parts[len(ROOT.parts):]):
                continue
            rel = sub.relative_to(ROOT / folder)
            found.add(".".join([pkg, *rel.parts]) if rel.parts else pkg)
    assert found <= listed, f"packages missing from pyproject: {sorted(found - listed)}"


def test_no_bare_top_level_packages_installed():
    import importlib.util

    for bare in ("core", "tasks", "plugins", "schemas"):
        spec = importlib.util.find_spec(bare)
        assert spec is None or str(ROOT) in str(spec.origin or ""), f"a bare '{bare}' package is importable from site-packages"


def test_citation_names_the_paper_and_the_software():
    text = (ROOT / "CITATION.cff").read_text()
    assert "preferred-citation" in text and "Benchmarking Action Spaces" in text and "version: 0.1.0" in text


def test_atomic_write_leaves_no_temporaries_and_normal_permissions(tmp_path):
    import os

    from actionbench.core.provenance import atomic_write_json

    p = tmp_path / "sub" / "x.json"
    atomic_write_json(p, {"a": 1})
    assert json.loads(p.read_text()) == {"a": 1}
    assert [q.name for q in p.parent.iterdir()] == ["x.json"]
    assert os.stat(p).st_mode & 0o044  # readable by group/others like a plain open() would make it
