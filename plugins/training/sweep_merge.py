"""Moving finished run folders between results trees: packed for Ray's transport
(:func:`pack_folder`, :func:`unpack_folder`, installed atomically) and merged from several
trees into one (:func:`merge_results`, ``actionbench merge``), refusing two different
finished runs for the same folder."""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import shutil
import tarfile
import tempfile
import uuid
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from actionbench.core.errors import ResultsError
from actionbench.core.results import is_done

# -- folder transport and merging ------------------------------------------------------


def pack_folder(folder: Path) -> bytes:
    """A run folder as a gzipped tar (paths relative to the folder)."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        for p in sorted(Path(folder).rglob("*")):
            if p.is_file() and not p.is_symlink():
                tar.add(p, arcname=str(p.relative_to(folder)), recursive=False)
    return buf.getvalue()


def unpack_folder(blob: bytes, dst: Path) -> None:
    """Unpack a :func:`pack_folder` archive as ``dst``; it appears whole or not at all."""
    dst = Path(dst)
    tmp = _sibling_tmp(dst)
    try:
        with tarfile.open(fileobj=io.BytesIO(blob), mode="r:gz") as tar:
            tar.extractall(tmp, filter="data")
        _install(tmp, dst)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _sibling_tmp(dst: Path) -> Path:
    dst.parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f".{dst.name}.", suffix=".tmp", dir=dst.parent))


def _install(tmp: Path, dst: Path) -> None:
    """Move the complete folder ``tmp`` to ``dst``, replacing an unfinished ``dst``."""
    if dst.exists():
        if is_done(dst):
            raise ResultsError(f"{dst}: already finished; not replaced")
        old = dst.with_name(f".{dst.name}.unfinished-{uuid.uuid4().hex[:8]}")
        os.replace(dst, old)
        shutil.rmtree(old, ignore_errors=True)
    os.replace(tmp, dst)


def _tree_digest(folder: Path) -> dict[str, str]:
    out = {}
    for p in sorted(Path(folder).rglob("*")):
        if p.is_file():
            h = hashlib.sha256()
            with open(p, "rb") as f:
                for chunk in iter(lambda: f.read(1 << 20), b""):
                    h.update(chunk)
            out[str(p.relative_to(folder))] = h.hexdigest()
    return out


def _manifest(folder: Path) -> dict[str, Any]:
    try:
        return json.loads((Path(folder) / "manifest.json").read_text())
    except (OSError, ValueError):
        return {}


def _describe(folder: Path) -> str:
    m = _manifest(folder)
    bits = [f"config {m['config_hash']}" if m.get("config_hash") else None,
            f"created {m['created']}" if m.get("created") else None,
            f"host {m['device']['platform']}" if isinstance(m.get("device"), dict) and m["device"].get("platform") else None]
    return f"{folder} ({', '.join(b for b in bits if b) or 'no manifest'})"


def finished_runs(root: Path) -> Iterable[tuple[Path, Path]]:
    """``(relative path, folder)`` of every finished run folder under a results root."""
    root = Path(root)
    for done in sorted(root.glob("*/train/*/*/DONE")) + sorted(root.glob("*/eval/*/*/DONE")):
        folder = done.parent
        rel = folder.relative_to(root)
        if not any(part.startswith(".") for part in rel.parts):
            yield rel, folder


def unfinished_runs(root: Path) -> list[Path]:
    root = Path(root)
    return [f.relative_to(root) for f in sorted(root.glob("*/train/*/*")) + sorted(root.glob("*/eval/*/*"))
            if f.is_dir() and not any(p.startswith(".") for p in f.relative_to(root).parts) and not is_done(f)]


@dataclasses.dataclass
class MergeSummary:
    copied: list[str]
    identical: list[str]
    unfinished: list[str]
    warnings: list[str]

    def text(self) -> str:
        lines = [f"merged: {len(self.copied)} run folders copied, {len(self.identical)} already present (identical), "
                 f"{len(self.unfinished)} unfinished folders left out"]
        lines += [f"  copied {c}" for c in self.copied]
        lines += [f"  unfinished (not copied) {u}" for u in self.unfinished]
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def merge_results(src_roots: Sequence[str | Path], dst_root: str | Path, *, echo: Callable[[str], None] | None = None) -> MergeSummary:
    """Copy the finished run folders of ``src_roots`` into ``dst_root``.

    A run folder already finished in ``dst_root`` (or in an earlier source) is left alone
    when its files are identical; if they differ, nothing at all is copied and
    :class:`~actionbench.core.errors.ResultsError` names both folders. Unfinished folders
    (no ``DONE``) are never copied; an unfinished folder in ``dst_root`` is replaced by a
    finished one.
    """
    dst_root = Path(dst_root)
    srcs = [Path(s) for s in src_roots]
    for s in srcs:
        if not s.is_dir():
            raise ResultsError(f"{s}: no such results folder")
        if s.resolve() == dst_root.resolve():
            raise ResultsError(f"{s}: is the destination itself")
    plan: dict[Path, Path] = {}  # rel -> source folder
    digests: dict[Path, dict[str, str]] = {}
    identical: list[str] = []
    unfinished: list[str] = []
    conflicts: list[str] = []

    def digest(folder: Path) -> dict[str, str]:
        if folder not in digests:
            digests[folder] = _tree_digest(folder)
        return digests[folder]

    for s in srcs:
        unfinished += [str(s / u) for u in unfinished_runs(s)]
        for rel, folder in finished_runs(s):
            m = _manifest(folder)
            if m.get("experiment") and m["experiment"] != rel.parts[0]:
                raise ResultsError(f"{folder / 'manifest.json'}: experiment {m['experiment']!r} does not match its folder {rel.parts[0]!r}")
            other = plan.get(rel)
            if other is None and is_done(dst_root / rel):
                other = dst_root / rel
            if other is None:
                plan[rel] = folder
                continue
            if digest(folder) == digest(other):
                identical.append(str(rel))
                continue
            a, b = digest(other), digest(folder)
            diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
            conflicts.append(f"{rel}: {_describe(other)} and {_describe(folder)} are different finished runs "
                             f"(files differ: {', '.join(diff[:5])}{' ...' if len(diff) > 5 else ''})")
    if conflicts:
        raise ResultsError(
            "merge refused, nothing copied: " + "; ".join(conflicts)
            + ". Keep one of each pair (delete or move the other folder) and merge again."
        )
    warnings = _hash_warnings(dst_root, plan)
    copied = []
    for rel, folder in sorted(plan.items()):
        dst = dst_root / rel
        tmp = _sibling_tmp(dst)
        try:
            shutil.rmtree(tmp)
            shutil.copytree(folder, tmp, symlinks=False)
            _install(tmp, dst)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        copied.append(str(rel))
        if echo:
            echo(f"copied {folder} -> {dst}")
    return MergeSummary(copied, sorted(set(identical)), unfinished, warnings)


def _training_config_key(m: dict[str, Any]) -> str | None:
    """A run's config identity, without ``seeds`` (machines often split a sweep by seed)."""
    cfg = m.get("config")
    if isinstance(cfg, dict):
        rest = {k: v for k, v in cfg.items() if k != "seeds"}
        return hashlib.sha256(json.dumps(rest, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:12]
    return m.get("config_hash")


def _hash_warnings(dst_root: Path, plan: dict[Path, Path]) -> list[str]:
    """Runs of one experiment trained under different configs (e.g. different --set),
    seeds aside."""
    hashes: dict[str, dict[str, list[str]]] = {}
    folders = {rel: f for rel, f in finished_runs(dst_root)} | plan
    for rel, folder in folders.items():
        if rel.parts[1] != "train":
            continue
        h = _training_config_key(_manifest(folder))
        if h:
            hashes.setdefault(rel.parts[0], {}).setdefault(h, []).append(str(rel))
    return [f"{exp}: runs from {len(hs)} different configs ({', '.join(f'{h}: {len(v)} runs' for h, v in sorted(hs.items()))})"
            for exp, hs in sorted(hashes.items()) if len(hs) > 1]
