"""One training run of a sweep, as both engines run it: its spec, its run function, one
attempt of it and its record.

Shared by the local engine (:mod:`.sweep`) and Ray's (:mod:`.sweep_ray`), which both import
it; it imports neither, so the sweep modules' dependencies go one way.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import os
import time
import traceback
from pathlib import Path
from typing import Any, Callable

from actionbench.core.errors import ConfigError
from actionbench.core.results import is_done, train_dir

#: the run function used unless another is given: ``fn(cfg, action_space, seed, out_root,
#: *, progress, cfg_path) -> dict``; it writes the run folder and ``DONE`` last.
DEFAULT_RUN_FN = "actionbench.plugins.training.run:run_training"
#: the run function of batched seeds: ``fn(cfg, action_space, seeds, out_root, *, progress,
#: cfg_path) -> list``; it writes each seed's run folder and its ``DONE`` last.
DEFAULT_BATCH_RUN_FN = "actionbench.plugins.training.run:run_training_seeds"

RAY_MISSING = "the ray engine needs Ray: pip install 'actionbench[ray]'"


RunFn = Callable[..., Any]


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One training run: a training experiment's action space and seed."""

    experiment: str
    task: str
    action_space: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.experiment}/{self.action_space}/seed{self.seed}"

    def folder(self, root: str | Path) -> Path:
        return train_dir(Path(root), self.experiment, self.action_space, self.seed)


# -- run functions ---------------------------------------------------------------------


def resolve_run_fn(fn: RunFn | str | None) -> RunFn:
    """A callable, or ``"module:function"``; ``None`` is :data:`DEFAULT_RUN_FN`."""
    if fn is None:
        fn = DEFAULT_RUN_FN
    if callable(fn):
        return fn
    if not isinstance(fn, str) or ":" not in fn:
        raise ConfigError(f"run function {fn!r}: expected 'module:function'")
    mod_name, qual = fn.split(":", 1)
    try:
        obj: Any = importlib.import_module(mod_name)
    except ImportError as exc:
        raise ConfigError(f"run function {fn!r}: cannot import {mod_name}: {exc}") from None
    for part in qual.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ConfigError(f"run function {fn!r}: {mod_name} has no {qual}") from None
    if not callable(obj):
        raise ConfigError(f"run function {fn!r}: not callable")
    return obj


def _run_fn_ref(fn: RunFn | str | None) -> RunFn | str:
    """What to ship to a Ray worker: an importable reference when there is one."""
    if fn is None or isinstance(fn, str):
        return fn or DEFAULT_RUN_FN
    mod, qual = getattr(fn, "__module__", None), getattr(fn, "__qualname__", "")
    if mod and mod != "__main__" and "<" not in qual:
        try:
            if resolve_run_fn(f"{mod}:{qual}") is fn:
                return f"{mod}:{qual}"
        except ConfigError:
            pass
    return fn  # closures and __main__ functions travel by value (cloudpickle)


def _short_error(exc: BaseException) -> str:
    # Ray wraps task errors; its cause holds the run's own exception
    cause = getattr(exc, "cause", None)
    if isinstance(cause, BaseException):
        exc = cause
    msg = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {msg[-1] if msg else ''}"[:500]


def _guarded_call(call: Callable[[], Any]) -> tuple[Any, str | None, str | None, float]:
    """``call()`` as an attempt: (result, error, traceback, wall seconds); an ordinary
    exception becomes the error, it does not propagate."""
    t0 = time.perf_counter()
    try:
        return call(), None, None, time.perf_counter() - t0
    except Exception as exc:  # noqa: BLE001 - one run's failure must not stop the others
        return None, _short_error(exc), traceback.format_exc(limit=20), time.perf_counter() - t0


def _missing_done(spec: RunSpec, out_root: Path) -> str:
    return f"run returned without writing {spec.folder(out_root) / 'DONE'}"


def _attempt(run_fn: RunFn, cfg, cfg_path, spec: RunSpec, out_root: Path, progress: bool) -> dict[str, Any]:
    """Run once; return a JSON-able record (never raises an ordinary exception)."""
    result, error, tb, wall_s = _guarded_call(
        lambda: run_fn(cfg, spec.action_space, spec.seed, Path(out_root), progress=progress, cfg_path=cfg_path))
    ok = is_done(spec.folder(out_root))
    return {
        "ok": ok,
        "error": None if ok else (error or _missing_done(spec, out_root)),
        "traceback": tb,
        "wall_s": wall_s,
        "result": _jsonable(result),
        "host": os.uname().nodename,
    }


def _attempt_batch(run_fn: RunFn, cfg, cfg_path, specs: list[RunSpec], out_root: Path, progress: bool) -> dict[str, Any]:
    """:func:`_attempt` of seeds of one (experiment, action space) trained together:
    ``ok`` and ``errors`` per seed, in ``specs``' order."""
    result, error, tb, wall_s = _guarded_call(
        lambda: run_fn(cfg, specs[0].action_space, [sp.seed for sp in specs], Path(out_root), progress=progress,
                       cfg_path=cfg_path))
    ok = [is_done(sp.folder(out_root)) for sp in specs]
    return {
        "ok": ok,
        "errors": [None if k else (error or _missing_done(sp, out_root)) for k, sp in zip(ok, specs)],
        "traceback": tb,
        "wall_s": wall_s,
        "result": _jsonable(result),
        "host": os.uname().nodename,
    }


def _jsonable(obj: Any) -> Any:
    try:
        return json.loads(json.dumps(obj, default=str))
    except (TypeError, ValueError):
        return str(obj)


@dataclasses.dataclass
class RunRecord:
    spec: RunSpec
    status: str = "pending"  # pending | running | done | skipped | failed | interrupted
    attempts: int = 0
    wall_s: float = 0.0  # sum over attempts of the run function's own time
    error: str | None = None
    host: str | None = None

    def row(self) -> dict[str, Any]:
        return {
            "run": self.spec.name,
            **dataclasses.asdict(self.spec),
            "status": self.status,
            "attempts": self.attempts,
            "wall_s": round(self.wall_s, 3),
            "error": self.error,
            "host": self.host,
        }


def _retry_after_failure(r, rec: dict, retries: int, say) -> bool:
    """Record a failed attempt on ``r``; True if it is to be retried, else mark it failed.
    One rule for both engines."""
    r.error = rec["error"]
    if r.attempts > retries:
        r.status = "failed"
        say(f"{r.spec.name}: failed after {r.attempts} attempt(s): {r.error}")
        if rec.get("traceback"):
            say(rec["traceback"].rstrip())
        return False
    say(f"{r.spec.name}: attempt {r.attempts} failed ({r.error}); retrying")
    return True
