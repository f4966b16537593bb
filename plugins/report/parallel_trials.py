"""Protocol trials in worker processes (``reproduce --jobs N`` / ``eval --jobs N``).

The results folder has one writer: the main process. It holds the folder's lock
(:mod:`actionbench.core.locks`), prepares each policy run's folder (stale episodes set
aside, finished trials read back, manifest), hands the trials still to do to ``N``
worker processes, one trial per task, and writes each returned record into the run's
``episodes.csv`` at once (sorted by episode, the whole file each time, as a serial run
does), so a killed run resumes from the trials on file. A run's ``DONE`` is written
when its last trial is in.

Workers are *spawned* (fresh interpreters: no inherited JAX or GL state, and none of the
parent's file descriptors, so the lock's descriptor stays the parent's alone; locks.py
also ignores a lock object in any process but the one that took it). A worker keeps
one env spec, policy and robot per policy run, and a trial's record depends only on
its episode (the twin resets physics, noise seed, controllers and gripper per trial),
so the records are those of a serial run: the same ``episodes.csv``, byte for byte.

Only backends that declare ``parallel_trials = True`` (the twin) run this way; the
real robot is one robot, and runs serially whatever ``--jobs`` says.
"""

from __future__ import annotations

import os
from typing import Any, Optional

#: per-worker cache: run name -> (env spec, policy, backend)
_CACHE: dict = {}


def default_jobs() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _worker_init(env: dict) -> None:
    for k, v in env.items():
        os.environ.setdefault(k, v)


def _config(cfg_json: str, cfg_hash: str):
    """The experiment config in a worker (its pydantic model is built at run time from the
    registry, so it travels as JSON), checked to hash as the parent's."""
    key = ("cfg", cfg_hash)
    if key not in _CACHE:
        from actionbench.core.config import config_hash, experiment_model

        cfg = experiment_model().model_validate_json(cfg_json)
        if config_hash(cfg) != cfg_hash:
            raise RuntimeError("the experiment config changed on its way to a worker process")
        _CACHE[key] = cfg
    return _CACHE[key]


def _run_trial(cfg_json: str, cfg_hash: str, run, backend_kind: str, backend_params, episode) -> dict:
    """One trial in a worker: the record ``backend.run_episodes`` reports."""
    from actionbench.core.registry import get_registry

    from .protocol_env import make_policy, protocol_env_spec

    cfg = _config(cfg_json, cfg_hash)
    key = (run.name, backend_kind)
    if key not in _CACHE:
        backend = get_registry().get("backend", backend_kind)(backend_params)
        spec = protocol_env_spec(cfg, run.action_space, backend.name)
        _CACHE[key] = (spec, make_policy(run, spec), backend)
    spec, policy, backend = _CACHE[key]
    out: list[dict] = []
    keep = getattr(backend, "keep_robot", None)
    if keep is not None:
        keep(True)  # one robot per run and worker, reset per trial
    backend.run_episodes(spec, policy, [episode], out.append)
    if len(out) != 1:
        raise RuntimeError(f"backend {backend.name} reported {len(out)} records for one trial")
    return out[0]


def run_parallel(tasks: list[tuple[Any, Any]], backend, jobs: int, on_record, cfg) -> None:
    """Run ``tasks`` = ``[(run, episode), ...]`` in ``jobs`` spawned processes; call
    ``on_record(run, record)`` in this process as each trial ends (in completion order)."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    env = {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
           # one Mesa (llvmpipe) render thread per worker: N workers already fill N cores
           # (the pixels are the same for any thread count)
           "LP_NUM_THREADS": os.environ.get("LP_NUM_THREADS", "1")}
    ctx = mp.get_context("spawn")
    kind = getattr(backend.params, "kind", None) or backend.name
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_worker_init, initargs=(env,))
    from actionbench.core.config import config_hash

    cfg_json, cfg_hash = cfg.model_dump_json(), config_hash(cfg)
    pending = {}
    try:
        for run, ep in tasks:
            pending[pool.submit(_run_trial, cfg_json, cfg_hash, run, kind, backend.params, ep)] = run
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                run = pending.pop(fut)
                on_record(run, fut.result())
    except BaseException:
        procs = getattr(pool, "_processes", None)
        procs = list(procs.values()) if isinstance(procs, dict) else []
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:  # don't let a worker finish a 30-s trial nobody will record
            if p.is_alive():
                p.terminate()
        raise
    pool.shutdown(wait=True)


def effective_jobs(jobs: Optional[int], backend, n_tasks: int) -> int:
    """Worker processes to use: 1 (serial, in this process) for a backend that cannot run
    trials side by side, else ``jobs`` (default: the usable CPUs), at most one per task."""
    if not getattr(backend, "parallel_trials", False):
        return 1
    n = default_jobs() if jobs is None else int(jobs)
    return max(1, min(n, n_tasks))
