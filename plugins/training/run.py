"""One training run per (experiment, action space, seed), resumable, with its results folder.

``results/<experiment>/train/<action_space>/seed<k>/``::

    metrics.csv        one row per evaluation: METRIC_COLUMNS, then extra columns
                       (loss terms ``training/*``, rollout statistics ``train/*`` incl.
                       each reward term per step, every eval metric ``eval/episode_*``)
    events.out.tfevents.*   the same scalars for TensorBoard (tensorboardX)
    manifest.json      core.provenance.manifest + action space, seed, card, wall time
    checkpoints/       ckpt_<epoch>_<env_steps>.npz, atomic, the newest two kept
    policy.npz         exported policy (float16) of the final checkpoint
    DONE               written last; a run folder with DONE is skipped

A run killed at any point (SIGKILL included) and started again with the same command
continues from its newest checkpoint; ``metrics.csv`` is rewritten from the rows stored
in that checkpoint and TensorBoard events after it are purged, and the final params are
bit-identical to an uninterrupted run's on the same machine.
"""

from __future__ import annotations

import csv
import io
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Optional

from actionbench.core.config import config_hash
from actionbench.core.errors import ConfigError
from actionbench.core.provenance import atomic_write_json, atomic_write_text, manifest
from actionbench.core.results import METRIC_COLUMNS, is_done, train_dir

_TRAINERS: dict[tuple, Any] = {}
_MAX_TRAINERS = 1  # each holds its envs (render contexts) and executables on the device


def configure_jax(cache_dir: Optional[str | Path] = None) -> Optional[str]:
    """Persistent XLA compilation cache (``$ACTIONBENCH_JAX_CACHE`` or ``cache_dir``;
    none when neither is set) and no GPU memory preallocation (MJX-Warp allocates its
    own buffers beside XLA's). Call before the first jax computation."""
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    import jax

    d = cache_dir or os.environ.get("ACTIONBENCH_JAX_CACHE")
    if d:
        Path(d).mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", str(d))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return str(d) if d else None


def card_name() -> str:
    import jax

    d = jax.devices()[0]
    return str(getattr(d, "device_kind", d.platform))


def training_hash(cfg, action_space: str) -> str:
    """Hash of what a run's training depends on: task, robot, randomizers, ppo and this
    action space's params (not the seed list, the title or the evaluation section, so a
    run started by ``sweep`` with ``seeds=[3]`` resumes under ``train --seed 3``)."""
    import hashlib
    import json

    from actionbench.core.config import hashable_dump
    from actionbench.plugins.backends.env_spec import find_action_space_params

    # fields added after runs existed enter the hash only when set away from their default
    # (core.config.LATER_FIELDS), so runs started before them keep their hash and resume
    full = hashable_dump(cfg)
    blob = {
        "task": full["task"], "robot": full["robot"], "randomizers": full["randomizers"], "ppo": full["ppo"],
        "action_space": find_action_space_params(cfg, action_space).model_dump(mode="json"),
    }
    return hashlib.sha256(json.dumps(blob, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:12]


#: offset of the evaluation worlds' model-randomization stream from the training seed's,
#: so evaluations run on held-out randomized worlds
EVAL_DR_OFFSET = 1_000_003


def _trainer_key(cfg, action_space: str) -> tuple:
    from actionbench.core.config import result_neutral

    # the result-neutral fields (ppo.pixel_shift) are outside the hash but still build other functions
    return (training_hash(cfg, action_space), action_space, result_neutral(cfg))


def get_trainer(cfg, action_space: str, seed: int = 0):
    """The compiled trainer for (config, action space), built once per process, with
    the worlds of ``seed``.

    Seeds are runtime inputs: the PPO state's keys, and with model-level randomizers the
    randomized worlds, drawn from ``dr_key(seed)`` for training and held-out ones from
    ``dr_key(seed + EVAL_DR_OFFSET)`` for evaluation (the reference used one fixed key for
    every seed). The worlds' fields are arguments of the compiled functions, not
    constants in them (``MJXEnv.set_dr_key``), so every seed of a config reuses the same
    envs (and render contexts) and compiled functions, and a new process finds them in
    the persistent compilation cache."""
    from actionbench.plugins.randomizers.model_dr import dr_key

    key = _trainer_key(cfg, action_space)
    trainer = _TRAINERS.pop(key, None)
    if trainer is None:
        from actionbench.plugins.backends.env_spec import make_env_spec
        from actionbench.plugins.backends.mjx_env import MJXEnv

        from .ppo import PPOTrainer

        while len(_TRAINERS) >= _MAX_TRAINERS:
            _TRAINERS.pop(next(iter(_TRAINERS)))
        c = cfg.ppo
        spec = make_env_spec(cfg, action_space)
        env = MJXEnv(spec, c.num_envs // c.num_devices, dr_key=dr_key(seed))
        eval_env = MJXEnv(spec, c.num_eval_envs, dr_key=dr_key(seed + EVAL_DR_OFFSET))
        trainer = PPOTrainer(env, eval_env, c)
        trainer.spec = spec
        trainer.dr_seed = seed
    elif trainer.dr_seed != seed:
        trainer.env.unwrapped.set_dr_key(dr_key(seed))
        trainer.eval_env.set_dr_key(dr_key(seed + EVAL_DR_OFFSET))
        trainer.dr_seed = seed
    _TRAINERS[key] = trainer  # most recent last
    return trainer


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return repr(v)
    return str(v)


def metrics_csv(rows: list[dict]) -> str:
    extra = sorted({k for r in rows for k in r} - set(METRIC_COLUMNS))
    cols = list(METRIC_COLUMNS) + extra
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_fmt(r.get(c)) for c in cols])
    return buf.getvalue()


def read_metrics_csv(path: str | Path) -> list[dict]:
    with open(path, newline="") as f:
        out = []
        for r in csv.DictReader(f):
            out.append({k: (float(v) if v not in ("", None) else None) for k, v in r.items()})
        return out


def _row(step: int, wall_s: float, train_m: dict, eval_m: dict) -> dict:
    row: dict[str, Any] = {"step": int(step), "wall_s": float(wall_s), "sps": train_m.get("training/sps")}
    row.update({k: float(v) for k, v in train_m.items()})
    row.update({k: float(v) for k, v in eval_m.items()})
    return row


def run_training(cfg, action_space: str, seed: int, out_root, *, progress: bool = True, cfg_path=None,
                 stop_after_epochs: Optional[int] = None, deadline: Optional[float] = None,
                 epoch_estimate_s: Optional[float] = None) -> dict:
    """Train (or resume, or skip when DONE) one run; returns a summary dict.

    ``stop_after_epochs``: for tests, return after this many training epochs in this
    call (checkpointing as usual) as if the process had been killed there: no DONE.
    ``deadline`` (a ``time.perf_counter()`` value, ``--time-limit``): do not start an
    epoch that the last one's duration (training and evaluation) says would end after
    it; checkpoint and return instead (``stopped: "time_limit"``, no DONE), so a job
    with a wall-clock limit loses no partial epoch. Before this call's first epoch the
    duration to go by is ``epoch_estimate_s`` (``train_command`` passes the previous
    run's); without one the first epoch always runs.
    """
    from .checkpoints import (CKPT_DIR, POLICY_FILE, clean_temporaries, export_policy, latest_checkpoint, load_train_state,
                              read_meta, save_train_state)

    run_dir = train_dir(Path(out_root), cfg.id, action_space, seed)
    if is_done(run_dir):
        return {"run_dir": str(run_dir), "skipped": True, "done": True,
                "policy": str(run_dir / POLICY_FILE), **_summary_from_disk(run_dir)}
    from actionbench.plugins.backends.env_spec import find_action_space_params

    find_action_space_params(cfg, action_space)  # ConfigError for an unknown action space
    chash = config_hash(cfg)
    thash = training_hash(cfg, action_space)
    ckpt_dir = run_dir / CKPT_DIR
    last = latest_checkpoint(ckpt_dir)
    if last is not None:  # refuse a foreign checkpoint before building anything
        meta = read_meta(last)
        if meta.get("training_hash") != thash or meta.get("seed") != seed or meta.get("action_space") != action_space:
            raise ConfigError(
                f"{run_dir}: its checkpoint {last.name} was trained with other settings (training hash "
                f"{meta.get('training_hash')}, action space {meta.get('action_space')}, seed {meta.get('seed')}) than this "
                f"run (training hash {thash}): use another --out or remove the folder to start over"
            )
    t_start = time.perf_counter()
    trainer = get_trainer(cfg, action_space, seed)
    t_build = time.perf_counter() - t_start
    run_dir.mkdir(parents=True, exist_ok=True)
    clean_temporaries(ckpt_dir)
    clean_temporaries(run_dir)

    state = trainer.init(seed)
    rows: list[dict] = []
    wall_prev = 0.0
    resumed_from = None
    if last is not None:
        state, meta = load_train_state(last, state)
        rows = list(meta.get("rows", []))
        wall_prev = float(meta.get("wall_s", 0.0))
        resumed_from = last.name

    c = cfg.ppo
    base_meta = {
        "experiment": cfg.id, "config_hash": chash, "training_hash": thash, "task": cfg.task.kind, "action_space": action_space,
        "seed": int(seed), "network": trainer.netcfg,
    }
    card = card_name()
    run_info = {
        "action_space": action_space, "seed": int(seed), "seeds": [int(seed)], "card": card,
        "num_devices": trainer.num_devices, "num_envs": c.num_envs, "num_eval_envs": c.num_eval_envs,
        "env_steps_per_training_step": trainer.env_step_per_training_step,
        "training_steps_per_epoch": trainer.steps_per_epoch, "epochs": trainer.num_epochs,
        "total_env_steps": trainer.total_env_steps, "resumed_from": resumed_from, "training_hash": thash,
        "network": trainer.netcfg,
    }
    atomic_write_json(run_dir / "manifest.json", manifest(cfg, cfg_path, **run_info, status="running"))
    atomic_write_text(run_dir / "metrics.csv", metrics_csv(rows))

    from tensorboardX import SummaryWriter

    writer = SummaryWriter(logdir=str(run_dir), purge_step=(int(rows[-1]["step"]) + 1) if rows else None, flush_secs=30)
    t_session = time.perf_counter()

    def wall() -> float:
        return wall_prev + (time.perf_counter() - t_session)

    def log_row(row: dict) -> None:
        rows.append(row)
        atomic_write_text(run_dir / "metrics.csv", metrics_csv(rows))
        for k, v in row.items():
            if k != "step" and v is not None and not (isinstance(v, float) and math.isnan(v)):
                writer.add_scalar(k, v, int(row["step"]))
        writer.flush()

    saved = [int(state.epoch) if last is not None else -1]

    def checkpoint(force: bool = False) -> None:
        e = int(state.epoch)
        if e == saved[0]:
            return
        if force or e % c.checkpoint_every == 0 or e >= trainer.num_epochs:
            save_train_state(ckpt_dir, state, {**base_meta, "rows": rows, "wall_s": wall()})
            saved[0] = e

    from tqdm.auto import tqdm

    bar = tqdm(total=trainer.total_env_steps, initial=state.env_steps, unit="step", unit_scale=True,
               dynamic_ncols=True, desc=f"{cfg.id} {action_space} seed{seed}", disable=not progress, file=sys.stderr)
    stopped = False
    try:
        if not rows:  # initial evaluation at step 0 (brax: when num_evals > 1)
            em = trainer.evaluate(state)
            log_row(_row(0, wall(), {}, em))
            checkpoint()
        epochs_here = 0
        last_epoch_s = epoch_estimate_s
        while int(state.epoch) < trainer.num_epochs:
            if deadline is not None and last_epoch_s is not None and time.perf_counter() + last_epoch_s > deadline:
                stopped = "time_limit"
                checkpoint(force=True)
                break
            t_epoch = time.perf_counter()
            base = state.env_steps
            last_n = [0]

            def on_step(i, done_steps):
                bar.update(done_steps - last_n[0])
                last_n[0] = done_steps

            state, tm = trainer.run_epoch(state, on_step=on_step if progress else None)
            if not progress:
                bar.update(state.env_steps - base)
            em = trainer.evaluate(state)
            log_row(_row(state.env_steps, wall(), tm, em))
            bar.set_postfix(sps=f"{tm['training/sps']:.0f}", success=f"{em.get('eval/episode_success', float('nan')):.2f}",
                            reward=f"{em.get('eval/episode_reward', float('nan')):.2f}")
            checkpoint()
            epochs_here += 1
            last_epoch_s = time.perf_counter() - t_epoch
            if stop_after_epochs is not None and epochs_here >= stop_after_epochs and int(state.epoch) < trainer.num_epochs:
                stopped = "stop_after_epochs"
                break
    finally:
        bar.close()
        writer.close()

    summary = {
        "run_dir": str(run_dir), "skipped": False, "done": not stopped, "stopped": stopped or None, "resumed_from": resumed_from,
        "env_steps": state.env_steps, "epoch": int(state.epoch), "wall_s": wall(), "build_s": t_build,
        "final": rows[-1] if rows else {}, "card": card, "last_epoch_s": last_epoch_s,
    }
    if stopped:
        return summary
    checkpoint(force=True)
    policy = export_policy(run_dir, run_dir / POLICY_FILE, extra_meta={"card": card})
    summary["policy"] = str(policy)
    atomic_write_json(run_dir / "manifest.json", manifest(
        cfg, cfg_path, **run_info, status="done", wall_time_s=wall(), env_steps=state.env_steps,
        final_metrics=rows[-1] if rows else {}, policy_file=POLICY_FILE,
    ))
    atomic_write_text(run_dir / "DONE", f"{state.env_steps} env steps, {wall():.1f} s wall\n")
    return summary


def _summary_from_disk(run_dir: Path) -> dict:
    out: dict[str, Any] = {}
    try:
        import json

        m = json.loads((run_dir / "manifest.json").read_text())
        out.update(env_steps=m.get("env_steps"), wall_s=m.get("wall_time_s"), final=m.get("final_metrics", {}), card=m.get("card"))
    except (OSError, ValueError):
        pass
    return out


def resolve_train_config(id_or_file, num_envs=None, steps=None, overrides=()):
    """The config ``actionbench train`` runs: ``--num-envs N`` sets ``ppo.num_envs`` and,
    unless ``--set ppo.num_eval_envs=...`` is given, ``ppo.num_eval_envs`` to N as well
    (the paper uses equal counts; a 1024-world eval env beside a 4-world training env
    makes no sense on a small machine); ``--steps`` sets ``ppo.num_timesteps``; ``--set``
    overrides come last and win. Unknown keys and invalid values raise ConfigError."""
    from actionbench.core.experiments import load_experiment

    overrides = list(overrides or [])
    ov: list[str] = []
    if num_envs is not None:
        ov.append(f"ppo.num_envs={int(num_envs)}")
        if not any(o.split("=", 1)[0].strip() == "ppo.num_eval_envs" for o in overrides):
            ov.append(f"ppo.num_eval_envs={int(num_envs)}")
    if steps is not None:
        ov.append(f"ppo.num_timesteps={int(steps)}")
    return load_experiment(str(id_or_file), ov + overrides)


def train_command(id_or_file, action_space, seeds, out, num_envs, steps, overrides,
                  time_limit_s: Optional[float] = None) -> list[dict]:
    """``actionbench train``: resolve the config with ``--num-envs``/``--steps``/``--set``,
    then train each (action space, seed) one after another. ``time_limit_s``
    (``--time-limit``): the seconds the whole command may take; each run stops at the
    last epoch boundary that fits (checkpointed), runs not started by then are left for
    the next call of the same command."""
    import click

    if time_limit_s is not None and not float(time_limit_s) > 0:
        raise ConfigError(f"--time-limit {time_limit_s!r}: must be a positive number of seconds")
    deadline = None if time_limit_s is None else time.perf_counter() + float(time_limit_s)

    configure_jax()  # persistent compilation cache only where $ACTIONBENCH_JAX_CACHE is set
    cfg, path = resolve_train_config(id_or_file, num_envs, steps, overrides)
    names = [a.kind for a in cfg.action_spaces]
    if action_space and action_space not in names:
        raise ConfigError(f"--action-space {action_space!r}: not one of experiment {cfg.id!r}'s action spaces ({', '.join(names)})")
    spaces = [action_space] if action_space else names
    seed_list = [int(s) for s in seeds] if seeds else list(cfg.seeds)
    results = []
    epoch_s = None  # the last epoch's duration, the next run's estimate (same experiment, similar cost)
    for a in spaces:
        for s in seed_list:
            run_dir = train_dir(Path(out), cfg.id, a, s)
            if deadline is not None and time.perf_counter() >= deadline and not is_done(run_dir):
                click.echo(f"{a} seed{s}: not run, --time-limit {time_limit_s:g} s reached (the same command runs it)")
                results.append({"run_dir": str(run_dir), "skipped": False, "done": False, "stopped": "time_limit",
                                "not_started": True})
                continue
            r = run_training(cfg, a, s, Path(out), progress=True, cfg_path=path, deadline=deadline, epoch_estimate_s=epoch_s)
            epoch_s = r.get("last_epoch_s") or epoch_s
            f = r.get("final") or {}
            if r.get("stopped") == "time_limit":
                click.echo(f"{a} seed{s}: stopped by --time-limit at {r['env_steps']} env steps (epoch {r['epoch']}, "
                           f"checkpointed; the same command continues) -> {r['run_dir']}")
            elif r.get("skipped"):
                click.echo(f"{a} seed{s}: already done ({r['run_dir']})")
            else:
                click.echo(
                    f"{a} seed{s}: {r['env_steps']} env steps in {r['wall_s']:.0f} s on {r['card']}; "
                    f"eval success {f.get('eval/episode_success', float('nan')):.3f}, reward {f.get('eval/episode_reward', float('nan')):.3f} "
                    f"-> {r['run_dir']}"
                )
            results.append(r)
    return results
