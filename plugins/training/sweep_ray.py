"""The ``ray`` engine of :func:`~actionbench.plugins.training.sweep.sweep`: one Ray task per run,
GPUs or CPUs per task, finished folders copied back to the driver (``actionbench[ray]``)."""

from __future__ import annotations

import os
import time
import traceback
from pathlib import Path
from typing import Any

from actionbench.core.errors import ActionbenchError, ConfigError, ResultsError
from actionbench.core.results import is_done
from .sweep_runs import RAY_MISSING, RunSpec, resolve_run_fn, _run_fn_ref, _short_error, _attempt, RunRecord, _retry_after_failure
from .sweep_merge import pack_folder, unpack_folder

# -- ray -------------------------------------------------------------------------------


def _import_ray():
    try:
        import ray
    except ImportError:
        raise ActionbenchError(RAY_MISSING) from None
    return ray


def _ray_run(cfg_json: dict, cfg_hash: str, cfg_path: str | None, action_space: str, seed: int,
             out_root: str, run_fn_ref) -> dict[str, Any]:
    """Body of the Ray task: rebuild the config on the worker, run once."""
    from actionbench.core.config import config_hash, validate_dict

    import ray

    node = ray.get_runtime_context().get_node_id()
    try:
        cfg = validate_dict(cfg_json, cfg_path or cfg_json.get("id", "config"))
        if config_hash(cfg) != cfg_hash:
            raise ConfigError(
                f"config hash on the worker {config_hash(cfg)} != driver's {cfg_hash}: the nodes run different actionbench versions"
            )
        fn = resolve_run_fn(run_fn_ref)
    except Exception as exc:  # noqa: BLE001
        return {"ok": False, "error": _short_error(exc), "traceback": traceback.format_exc(limit=20), "wall_s": 0.0,
                "result": None, "host": os.uname().nodename, "node_id": node}
    spec = RunSpec(cfg.id, cfg.task.kind, action_space, seed)
    rec = _attempt(fn, cfg, cfg_path, spec, Path(out_root), False)
    rec["node_id"] = node
    return rec


def _ray_pack(folder: str) -> bytes | None:
    """Body of the Ray task that sends a finished run folder back to the driver."""
    return pack_folder(Path(folder)) if is_done(Path(folder)) else None


def _gpu_plan(ray, gpus_per_run, by_exp) -> dict[str, float]:
    """GPUs per run for each training experiment (0 on a CPU cluster)."""
    total = ray.cluster_resources().get("GPU", 0)
    if gpus_per_run is not None:
        plan = {e: float(gpus_per_run) for e in by_exp}
    elif total > 0:
        plan = {e: float(ts.cfg.ppo.num_devices) for e, ts in by_exp.items()}
    else:
        plan = {e: 0.0 for e in by_exp}
    per_node = max([n.get("Resources", {}).get("GPU", 0) for n in ray.nodes() if n.get("Alive", True)] or [0])
    for e, g in plan.items():
        if g > per_node:
            raise ConfigError(
                f"{e}: a run needs {g:g} GPUs on one node (ppo.num_devices) but the largest node of the cluster has {per_node:g}"
            )
    return plan


def _run_ray(todo, by_exp, out, retries, run_fn, address, worker_out, cpus_per_run, gpus_per_run,
             fresh_workers, say, update, summary):
    t_start = time.perf_counter()
    ray = _import_ray()
    from actionbench.core.config import config_hash

    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address)
        else:
            ray.init()
        started = True
    try:
        summary.startup_s = time.perf_counter() - t_start
        gpus = _gpu_plan(ray, gpus_per_run, by_exp)
        wout = str(Path(worker_out).absolute() if worker_out else out)
        ref = _run_fn_ref(run_fn)
        # max_calls=1: a fresh worker process per run, so a run's GPU memory is freed
        run_task = ray.remote(max_calls=1)(_ray_run) if fresh_workers else ray.remote(_ray_run)
        pack_task = ray.remote(_ray_pack)
        payload = {e: (ts.cfg.model_dump(mode="json"), config_hash(ts.cfg), str(ts.cfg_path)) for e, ts in by_exp.items()}
        put = {e: ray.put(p[0]) for e, p in payload.items()}
        pending: dict[Any, RunRecord] = {}

        def submit(r: RunRecord):
            e = r.spec.experiment
            opts: dict[str, Any] = {"num_cpus": cpus_per_run, "num_gpus": gpus[e], "max_retries": 0}
            r.status, r.attempts = "running", r.attempts + 1
            fut = run_task.options(**opts).remote(put[e], payload[e][1], payload[e][2], r.spec.action_space,
                                                  r.spec.seed, wout, ref)
            pending[fut] = r

        for r in todo:
            submit(r)
        res = ray.cluster_resources()
        say(f"ray: {len(todo)} tasks submitted to a cluster of {len(ray.nodes())} node(s), {res.get('CPU', 0):g} CPUs, "
            f"{res.get('GPU', 0):g} GPUs; GPUs per run: {', '.join(f'{e} {g:g}' for e, g in gpus.items())}")
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                fut = ready[0]
                r = pending.pop(fut)
                try:
                    rec = ray.get(fut)
                except Exception as exc:  # noqa: BLE001 - worker died, node lost, ...
                    rec = {"ok": False, "error": _short_error(exc), "traceback": None, "wall_s": 0.0, "host": None,
                           "node_id": None}
                r.wall_s += rec.get("wall_s") or 0.0
                r.host = rec.get("host")
                if rec["ok"]:
                    err = _collect(ray, pack_task, r.spec, out, wout, rec.get("node_id"))
                    if err is None:
                        r.status, r.error = "done", None
                        say(f"{r.spec.name}: done on {r.host} ({r.wall_s:.1f} s, attempt {r.attempts})")
                        update()
                        continue
                    rec = {**rec, "ok": False, "error": err}
                if _retry_after_failure(r, rec, retries, say):
                    submit(r)
                update()
        except BaseException:
            for fut in pending:
                ray.cancel(fut, force=True)
            raise
    finally:
        if started:
            ray.shutdown()


def _collect(ray, pack_task, spec: RunSpec, out: Path, wout: str, node_id: str | None) -> str | None:
    """Make a finished run visible under the driver's ``out``; an error message or None."""
    dst = spec.folder(out)
    same_path = Path(wout) == Path(out)
    for _ in range(3 if same_path else 1):  # a shared file system may show DONE a little late
        if is_done(dst):
            return None
        if same_path:
            time.sleep(1.0)
    src = spec.folder(wout)
    opts: dict[str, Any] = {"num_cpus": 0, "max_retries": 2}
    if node_id:
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        opts["scheduling_strategy"] = NodeAffinitySchedulingStrategy(node_id=node_id, soft=False)
    try:
        blob = ray.get(pack_task.options(**opts).remote(str(src)))
    except Exception as exc:  # noqa: BLE001
        return f"finished on the worker but could not be copied back: {_short_error(exc)}"
    if blob is None:
        return f"finished on the worker but {src} has no DONE there"
    if is_done(dst):  # appeared meanwhile (shared file system): never replace a finished run
        return None
    try:
        unpack_folder(blob, dst)
    except ResultsError:
        if not is_done(dst):
            raise
    return None
