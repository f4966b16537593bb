"""Ranking the finished training runs of one (training experiment, action space).

The paper picks its robot policies by this rank: "For each action space, we select the top
two policies with the highest final episodic return and report results from the policy with
the best real-world success" (pick); "we select the policy with the highest final episodic
return" (push). ``reproduce --checkpoints DIR`` evaluates the top
``evaluation.top_k_seeds`` by it, ``benchmarks/gpu/ingest.py --ship`` ships the top
``SHIPPED_SEEDS`` of the committed records, and the ``ID-seeds`` table shows it.

A run's *final return* is its final evaluation's mean return (``final_eval.json``, pooled:
deterministic policy, the seed's held-out worlds, free starts, 2 x 1024 episodes on reset
keys no periodic evaluation used). The last periodic evaluation measures the same
quantity (same policy mode, worlds and start distribution) on 1024 episodes, so a run that
has no ``final_eval.json`` (trained before it existed) is scored by that instead
(``eval/episode_reward``, last row of ``metrics.csv``), and a note says so.

Order, best first: runs trained under the task's current revision before runs of an older
one (a pick run from before the guided-start fix never outranks a current one); then the
higher final return; then the higher final success rate (pick; every push episode has none,
so push ranks by return alone); then the lower seed.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Optional

import numpy as np

from actionbench.core.errors import ResultsError
from actionbench.core.results import is_done
from actionbench.plugins.training.final_eval import FILE as FINAL_EVAL

from .results_io import SEED_DIR, display_path, read_manifest, read_metrics, subdirs

RULE = ("final return (the final evaluation's mean return, final_eval.json; the last periodic evaluation's "
        "for a run without one), then the final success rate, then the lower seed; runs of an older task "
        "revision after current ones")


@dataclass(frozen=True)
class SeedScore:
    seed: int
    run_dir: Path
    final_return: float
    success_rate: float  # NaN where not measured (a run scored by its periodic evaluation)
    basis: str  # FINAL_EVAL or "metrics.csv"
    task: Optional[str] = None
    revision: Optional[int] = None  # the task revision the run trained under (None: no manifest)
    current_revision: bool = True

    def describe(self) -> str:
        text = f"return {self.final_return:.3f}"
        if self.basis == FINAL_EVAL and self.task != "PandaPushCuboid":  # push has no success flag
            text += f", success {100 * self.success_rate:.2f} %"
        return text + f" ({self.basis})"


def _number(path: Path, data, keys: tuple[str, ...]) -> float:
    v = data
    for k in keys:
        if not isinstance(v, dict) or k not in v:
            raise ResultsError(f"{path}: field {'.'.join(keys)} is missing (not a final evaluation summary)")
        v = v[k]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ResultsError(f"{path}: field {'.'.join(keys)} is {v!r}, not a finite number")
    return float(v)


def read_final_score(path: Path) -> tuple[float, float]:
    """(mean return, success rate) of a ``final_eval.json``, pooled over its reset keys."""
    try:
        data = json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ResultsError(f"{path}: not valid JSON: {exc}") from None
    return _number(path, data, ("pooled", "metrics", "reward", "mean")), _number(path, data, ("pooled", "success", "rate"))


def last_periodic_return(run_dir: Path) -> float:
    """``eval/episode_reward`` of the last periodic evaluation with a value (NaN if none)."""
    r = read_metrics(Path(run_dir) / "metrics.csv")["eval/episode_reward"]
    r = r[~np.isnan(r)]
    return float(r[-1]) if r.size else math.nan


def _revision(run_dir: Path) -> tuple[Optional[str], Optional[int], bool]:
    """(task, revision it trained under, whether that is the task's current revision); a run
    without a manifest (a hand-made folder) counts as current."""
    path = Path(run_dir) / "manifest.json"
    if not path.is_file():
        return None, None, True
    return manifest_revision(read_manifest(path), path)


def manifest_revision(m: dict, path: Path) -> tuple[Optional[str], int, bool]:
    """(task, revision, whether current) of the run whose manifest ``m`` was read from ``path``
    (named in the error of a malformed ``task_revision``); a manifest without its task counts
    as current."""
    task = ((m.get("config") or {}).get("task") or {}).get("kind")
    rev = m.get("task_revision", 0)  # written since revisions exist; before: revision 0
    if isinstance(rev, bool) or not isinstance(rev, int):
        raise ResultsError(f"{path}: field task_revision is {rev!r}, not an integer")
    if task is None:
        return None, rev, True
    from actionbench.core.registry import get_registry

    return task, rev, rev == get_registry().get("task", task).revision


def score_run(run_dir: Path, seed: int) -> SeedScore:
    run_dir = Path(run_dir)
    task, rev, current = _revision(run_dir)
    if (run_dir / FINAL_EVAL).is_file():
        ret, success = read_final_score(run_dir / FINAL_EVAL)
        return SeedScore(seed, run_dir, ret, success, FINAL_EVAL, task, rev, current)
    return SeedScore(seed, run_dir, last_periodic_return(run_dir), math.nan, "metrics.csv", task, rev, current)


def rank_key(s: SeedScore):
    def desc(v: float) -> float:
        return -v if v == v else math.inf  # NaN last

    return (not s.current_revision, desc(s.final_return), desc(s.success_rate), s.seed)


def rank_dirs(dirs: dict[int, Path], where: str) -> tuple[list[SeedScore], list[str]]:
    """The finished runs among ``dirs`` ({seed: run folder}), best first, and notes on how
    they were scored (``where`` names the action space's folder in them)."""
    ranked = sorted((score_run(d, s) for s, d in dirs.items() if is_done(d)), key=rank_key)
    notes = []
    old = [s.seed for s in ranked if s.basis != FINAL_EVAL]
    if old:
        notes.append(f"{where}: seed{'s' if len(old) > 1 else ''} {', '.join(map(str, old))} "
                     f"{'have' if len(old) > 1 else 'has'} no {FINAL_EVAL} (trained before the final evaluation "
                     f"existed): ranked by the last periodic evaluation's return (eval/episode_reward in metrics.csv)")
    stale = [s for s in ranked if not s.current_revision]
    if stale:
        from actionbench.core.registry import get_registry

        now = get_registry().get("task", stale[0].task).revision
        notes.append(f"{where}: seed{'s' if len(stale) > 1 else ''} {', '.join(str(s.seed) for s in stale)} trained "
                     f"under revision {', '.join(sorted({str(s.revision) for s in stale}))} of {stale[0].task} "
                     f"(now {now}): ranked after every run of the current revision")
    return ranked, notes


def rank_runs(root: Path, training_id: str, space: str, seeds: Optional[Iterable[int]] = None
              ) -> tuple[list[SeedScore], list[str]]:
    """The finished runs of ``space`` under ``root/training_id/train/``, best first (the
    module's rule), with notes; ``seeds``: only these (default: every ``seed<k>`` folder)."""
    base = Path(root) / training_id / "train" / space
    if seeds is None:
        dirs = {int(m.group(1)): d for d in (subdirs(base) if base.is_dir() else []) if (m := SEED_DIR.match(d.name))}
    else:
        dirs = {int(s): base / f"seed{int(s)}" for s in seeds}
    return rank_dirs(dirs, display_path(base))
