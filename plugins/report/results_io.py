"""Reading a results tree as :mod:`actionbench.core.results` lays it out: ``episodes.csv``,
``metrics.csv``, ``manifest.json`` and ``DONE``; every problem a :class:`ResultsError` naming the file."""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from actionbench.core.errors import ResultsError
from actionbench.core.results import EPISODE_COLUMNS, LATER_EPISODE_COLUMNS, METRIC_COLUMNS, is_done


# -- reading results ------------------------------------------------------------------

_TEXT_COLUMNS = {"experiment", "task", "backend", "policy", "action_space", "termination"}
_MISSING = {"", "nan", "none", "null", "na"}
_TRUE = {"1", "1.0", "true", "yes"}
_FALSE = {"0", "0.0", "false", "no"}


def _read_csv(path: Path, required: tuple[str, ...], what: str) -> tuple[list[str], list[list[str]]]:
    path = Path(path)
    if not path.is_file():
        raise ResultsError(f"{path}: missing: the {what} is not there")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise ResultsError(f"{path}: not a text CSV file") from None
    rows = list(csv.reader(text.splitlines()))
    rows = [r for r in rows if r]  # blank lines
    if not rows:
        raise ResultsError(f"{path}: empty file (no header, no rows)")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in required if c not in header]
    if missing:
        raise ResultsError(f"{path}: missing column(s) {', '.join(missing)}")
    body = rows[1:]
    if not body:
        raise ResultsError(f"{path}: no rows: the {what} is empty")
    for i, r in enumerate(body, start=2):
        if len(r) != len(header):
            raise ResultsError(f"{path}: line {i}: {len(r)} fields, the header has {len(header)}")
    return header, body


def _parse_float(path: Path, line: int, column: str, raw: str) -> float:
    s = raw.strip()
    if s.lower() in _MISSING:
        return math.nan
    try:
        return float(s)
    except ValueError:
        raise ResultsError(f"{path}: line {line}: column {column}: cannot read {raw!r} as a number") from None


def read_episodes(path: Path) -> dict[str, Any]:
    """episodes.csv -> {column: array} (text columns as lists, ``success`` as 0/1 floats)."""
    path = Path(path)
    required = tuple(c for c in EPISODE_COLUMNS if c not in LATER_EPISODE_COLUMNS)
    header, body = _read_csv(path, required, "episode table")
    idx = {c: header.index(c) for c in header}
    # a column added later that this (older) table lacks reads as "not measured"
    out: dict[str, Any] = {c: np.full(len(body), math.nan) for c in LATER_EPISODE_COLUMNS if c not in header}
    for c in header:
        col = [r[idx[c]] for r in body]
        if c in _TEXT_COLUMNS:
            out[c] = col
        elif c == "success":
            vals = []
            for i, raw in enumerate(col, start=2):
                s = raw.strip().lower()
                if s in _TRUE:
                    vals.append(1.0)
                elif s in _FALSE:
                    vals.append(0.0)
                else:
                    raise ResultsError(f"{path}: line {i}: column success: cannot read {raw!r} as 0/1 or true/false")
            out[c] = np.asarray(vals)
        elif c in EPISODE_COLUMNS:
            out[c] = np.asarray([_parse_float(path, i, c, raw) for i, raw in enumerate(col, start=2)])
        else:  # extra columns are kept but not checked
            out[c] = col
    return out


def read_metrics(path: Path) -> dict[str, np.ndarray]:
    """A training run's metrics.csv -> {column: float array}, sorted by step."""
    path = Path(path)
    header, body = _read_csv(path, METRIC_COLUMNS, "training metrics table")
    out = {}
    for j, c in enumerate(header):
        if c in METRIC_COLUMNS:
            out[c] = np.asarray([_parse_float(path, i, c, r[j]) for i, r in enumerate(body, start=2)])
    if np.isnan(out["step"]).any():
        raise ResultsError(f"{path}: column step: every row needs a step")
    order = np.argsort(out["step"], kind="stable")
    return {c: v[order] for c, v in out.items()}


def read_manifest(path: Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ResultsError(f"{path}: missing: every finished run has a manifest")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ResultsError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ResultsError(f"{path}: not a JSON object")
    return data


def require_done(folder: Path, experiment: str) -> None:
    if not is_done(folder):
        raise ResultsError(
            f"{Path(folder) / 'DONE'}: missing: the run in {folder} is unfinished or was interrupted; "
            f"rerun `actionbench reproduce {experiment}` to finish it (or remove the folder)"
        )


SEED_DIR = re.compile(r"^seed(\d+)$")
POLICY_DIR = re.compile(r"^(?P<space>.+)-seed(?P<seed>\d+)$")


def subdirs(folder: Path) -> list[Path]:
    return sorted(p for p in Path(folder).iterdir() if p.is_dir() and not p.name.startswith("."))


def display_path(path: Path, base: Path | None = None) -> str:
    """``path`` relative to ``base`` (default: the working directory) where it lies inside it,
    else as given: printed and committed paths should not carry one machine's absolute paths."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(Path(base or Path.cwd()).resolve()))
    except ValueError:
        return str(p)
