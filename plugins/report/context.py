"""The report context: the experiment, where results are read and written, and what was written."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


from actionbench.core.config import config_hash

from .results_io import display_path

# -- the report context ---------------------------------------------------------------


@dataclass
class Report:
    cfg: Any
    cfg_path: str | None
    results_root: Path
    out_dir: Path
    written: dict[str, Path] = field(default_factory=dict)
    descriptions: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    #: include unfinished training runs in learning curves (marked in the notes)
    allow_partial: bool = False
    sources: list[dict] = field(default_factory=list)
    printed: list[str] = field(default_factory=list)
    extra_manifest: dict = field(default_factory=dict)
    #: where the training runs behind an evaluation live (default: results_root); the
    #: final returns for the top-k check and the seeds table are read from there
    training_root: Path | None = None

    @property
    def hash(self) -> str:
        return config_hash(self.cfg)

    @property
    def manifest_path(self) -> Path:
        return self.out_dir / "manifest.json"

    @property
    def manifest_text(self) -> str:
        return display_path(self.manifest_path)

    def stamp(self) -> str:
        return f"{self.cfg.id} · config {self.hash} · manifest {self.manifest_text}"

    def add(self, paths: dict[str, Path], description: str) -> None:
        for k, p in paths.items():
            self.written[k] = p
            self.descriptions[k] = description

    def source(self, manifest_path: Path, manifest: dict, **info) -> None:
        entry = {"manifest": display_path(manifest_path), "config_hash": manifest.get("config_hash"), **info}
        self.sources.append(entry)


def source_hash_note(rep: Report, manifest: dict, manifest_path: Path, expected_hash: str) -> str | None:
    h = manifest.get("config_hash")
    if h is not None and h != expected_hash:
        return f"⚠ {display_path(manifest_path)} was written under config hash {h}, not {expected_hash}"
    return None


def task_revision_note(manifest: dict, manifest_path: Path, task_cls) -> str | None:
    """A note for a run trained under an earlier revision of its task (``Task.revision``)."""
    r = int(manifest.get("task_revision", 0))
    if r >= task_cls.revision:
        return None
    what = task_cls.revision_history.get(r, "its reward or termination differed")
    return f"⚠ {display_path(manifest_path)}: trained under {task_cls.name} revision {r} (now {task_cls.revision}): {what}"
