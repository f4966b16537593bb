"""Experiment IDs: a paper result named by an ID and backed by a shipped config file."""

from __future__ import annotations

from pathlib import Path

from .config import load_config
from .errors import ConfigError
from .registry import Registry, get_registry


def resolve_path(id_or_path: str, reg: Registry | None = None) -> Path:
    """An experiment ID registered by a plugin, or a path to a TOML file."""
    reg = reg or get_registry()
    if id_or_path in reg.entries["experiment"]:
        return Path(reg.get("experiment", id_or_path))
    p = Path(id_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    raise ConfigError(reg.unknown_message("experiment", id_or_path).replace("unknown experiment", "unknown experiment ID"))


def load_experiment(id_or_path: str, overrides=(), reg: Registry | None = None, extra_action_spaces=()):
    """The validated config of an experiment ID or file (its ``extends`` resolved, then
    ``extra_action_spaces`` added, then the ``--set`` overrides: ``core.config.load_config``)
    and the file it came from."""
    path = resolve_path(id_or_path, reg)
    cfg = load_config(path, overrides, reg, extra_action_spaces=extra_action_spaces)
    if id_or_path in (reg or get_registry()).entries["experiment"] and cfg.id != id_or_path:
        raise ConfigError(f"{path}: id: file registered as {id_or_path!r} declares id {cfg.id!r}")
    return cfg, path
