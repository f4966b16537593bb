"""Cheap stand-ins for ``run_training`` used by tests/test_sweep.py and benchmarks.

Module-level so that Ray workers import them by name (the test puts this folder on the
workers' PYTHONPATH). Each writes a run folder the way core/results.py describes:
``metrics.csv`` (METRIC_COLUMNS, one row per evaluation), ``manifest.json``, ``DONE`` last.
"""

from __future__ import annotations

import csv
import datetime as _dt
import functools
import io
import os
import time
from pathlib import Path

from actionbench.core.config import config_hash
from actionbench.core.provenance import atomic_write_json, atomic_write_text
from actionbench.core.results import METRIC_COLUMNS, is_done, train_dir


def expected_reward(action_space: str, seed: int, step_index: int) -> float:
    """Deterministic fake learning curve, so merged results can be checked exactly."""
    return round(10.0 * step_index + seed + 0.1 * len(action_space), 6)


def write_run_folder(cfg, action_space: str, seed: int, out_root, cfg_path=None, *, tag: str = "") -> Path:
    folder = train_dir(Path(out_root), cfg.id, action_space, seed)
    if is_done(folder):
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    n = cfg.ppo.num_evals
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(METRIC_COLUMNS)
    for i in range(n):
        step = i * cfg.ppo.num_timesteps // max(n - 1, 1)
        row = {c: 0.0 for c in METRIC_COLUMNS}
        row.update({"step": step, "wall_s": 0.01 * i, "sps": 1000.0,
                    "eval/episode_reward": expected_reward(action_space, seed, i),
                    "eval/episode_success": min(1.0, 0.1 * i), "eval/episode_length": 200})
        w.writerow([row[c] for c in METRIC_COLUMNS])
    atomic_write_text(folder / "metrics.csv", buf.getvalue())
    atomic_write_json(folder / "manifest.json", {
        "experiment": cfg.id,
        "config_hash": config_hash(cfg),
        "config_path": str(cfg_path) if cfg_path else None,
        "config": cfg.model_dump(mode="json"),
        "task": cfg.task.kind,
        "action_space": action_space,
        "seed": seed,
        "device": {"platform": os.uname().nodename, "pid": os.getpid()},
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "tag": tag,
    })
    atomic_write_text(folder / "DONE", "")
    return folder


def fake_run(cfg, action_space, seed, out_root, *, progress=True, cfg_path=None):
    folder = write_run_folder(cfg, action_space, seed, out_root, cfg_path)
    return {"folder": str(folder), "final_reward": expected_reward(action_space, seed, cfg.ppo.num_evals - 1)}


def _bump(counter_dir: str, key: str) -> int:
    """Count calls across processes: one file per call."""
    d = Path(counter_dir)
    d.mkdir(parents=True, exist_ok=True)
    (d / f"{key}.{os.getpid()}.{time.monotonic_ns()}").touch()
    return len(list(d.glob(f"{key}.*")))


def flaky_run(cfg, action_space, seed, out_root, *, progress=True, cfg_path=None,
              counter_dir: str, fail_first: dict | None = None, no_done: tuple = (), sleep_s: float = 0.0,
              crash_first: dict | None = None):
    """``fail_first["action_space/seed"] = k``: the first k calls of that run raise
    (k < 0: always); ``crash_first`` likewise kills the worker process (os._exit);
    runs in ``no_done`` return without writing DONE."""
    key = f"{action_space}-seed{seed}"
    calls = _bump(counter_dir, key)
    if sleep_s:
        time.sleep(sleep_s)
    if calls <= (crash_first or {}).get(f"{action_space}/{seed}", 0):
        os._exit(3)  # a dying worker (segfault, OOM kill) rather than an exception
    k = (fail_first or {}).get(f"{action_space}/{seed}", 0)
    if k < 0 or calls <= k:
        raise RuntimeError(f"injected failure of {key} (call {calls})")
    if f"{action_space}/{seed}" in no_done:
        return {"folder": None}
    return fake_run(cfg, action_space, seed, out_root, progress=progress, cfg_path=cfg_path)


def make_flaky(counter_dir, fail_first=None, no_done=(), sleep_s=0.0, crash_first=None):
    return functools.partial(flaky_run, counter_dir=str(counter_dir), fail_first=dict(fail_first or {}),
                             no_done=tuple(no_done), sleep_s=sleep_s, crash_first=dict(crash_first or {}))


def sleep_run(cfg, action_space, seed, out_root, *, progress=True, cfg_path=None, sleep_s: float = 0.5):
    """A run that takes ``sleep_s`` seconds (for the overhead benchmark)."""
    time.sleep(sleep_s)
    return fake_run(cfg, action_space, seed, out_root, progress=progress, cfg_path=cfg_path)


def calls(counter_dir, action_space: str, seed: int) -> int:
    return len(list(Path(counter_dir).glob(f"{action_space}-seed{seed}.*")))


def flaky_batch_run(cfg, action_space, seeds, out_root, *, progress=True, cfg_path=None, counter_dir: str,
                    no_done: tuple = (), fail_first: dict | None = None):
    """A batch run function (``run_training_seeds``' signature): records the group it was
    given (one file per call), writes each seed's folder except, on that seed's first call,
    those in ``no_done``; ``fail_first[action_space] = k``: its first k groups raise."""
    key = f"batch-{action_space}-" + "_".join(str(s) for s in seeds)
    _bump(counter_dir, key)
    group_calls = len(list(Path(counter_dir).glob(f"batch-{action_space}-*")))
    if group_calls <= (fail_first or {}).get(action_space, 0):
        raise RuntimeError(f"injected failure of {key}")
    firsts = {s: _bump(counter_dir, f"seed-{action_space}-{s}") == 1 for s in seeds}
    return [fake_run(cfg, action_space, s, out_root, cfg_path=cfg_path)
            for s in seeds if not (firsts[s] and f"{action_space}/{s}" in no_done)]


def batch_groups(counter_dir, action_space: str) -> list[list[int]]:
    """The seed groups a batch run function was called with for ``action_space``, in order."""
    files = sorted(Path(counter_dir).glob(f"batch-{action_space}-*"), key=lambda p: int(p.name.rsplit(".", 1)[1]))
    return [[int(x) for x in p.name.split(".")[0].rsplit("-", 1)[1].split("_")] for p in files]
