"""Load a script of the repo that is not part of the package (``benchmarks/*.py``,
``benchmarks/gpu/ingest.py``, a docs example) as a module, by its path."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load_script(path: str | Path, name: str | None = None):
    """The module of the script at ``path`` (relative to the repo root, or absolute), run once
    under ``name`` (default: ``_script_<stem>``)."""
    path = ROOT / path
    spec = importlib.util.spec_from_file_location(name or f"_script_{path.stem}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
