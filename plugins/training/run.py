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
from typing import Any, Optional, Sequence

import numpy as np

from actionbench.core.config import config_hash
from actionbench.core.errors import ConfigError
from actionbench.core.provenance import atomic_write_json, atomic_write_text, git_sha, manifest, utc_now
from actionbench.core.registry import get_registry
from actionbench.core.results import METRIC_COLUMNS, is_done, train_dir

from .interrupt import LAST_CHECKPOINT, WRITE_LOCK, stop_on_signals
from .rollout import EVAL_DR_OFFSET  # noqa: F401  (public here too: the trainer's held-out worlds)

#: ``actionbench train --smoke``: the overrides of a run that checks a setup end to end in
#: about a minute on a 2-core laptop CPU (2 worlds, tiny batches, 20 env steps, the step-0
#: evaluation and one more, 10-step evaluation episodes) and still leaves everything a real
#: run leaves: checkpoints, ``policy.npz``, ``final_eval.json``, ``manifest.json``, DONE.
#: The policy it exports has the paper's network and has barely trained; it is for checking
#: that a new action space trains, exports and evaluates, not for results. ``--num-envs``,
#: ``--steps`` and ``--set`` given beside ``--smoke`` win over these.
SMOKE_OVERRIDES: tuple[str, ...] = (
    "ppo.num_envs=2", "ppo.num_eval_envs=2", "ppo.batch_size=2", "ppo.num_minibatches=1", "ppo.unroll_length=5",
    "ppo.num_updates_per_batch=1", "ppo.num_evals=2", "ppo.eval_episode_steps=10", "ppo.num_timesteps=20",
)
#: where ``train --smoke`` writes when no ``--out`` is given: apart from real results, so a smoke
#: run (DONE after 20 steps) never stands in for a real run of the same action space and seed
SMOKE_OUT = Path("results") / "smoke"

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
    # a task whose reward or termination changed meaning (Task.revision) trains other runs
    revision = get_registry().get("task", cfg.task.kind).revision
    if revision:
        blob["task_revision"] = revision
    return hashlib.sha256(json.dumps(blob, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:12]




def _trainer_key(cfg, action_space: str, num_seeds: int = 1) -> tuple:
    from actionbench.core.config import result_neutral

    # the result-neutral fields (ppo.pixel_shift) are outside the hash but still build other functions
    return (training_hash(cfg, action_space), action_space, result_neutral(cfg), int(num_seeds))


def get_trainer(cfg, action_space: str, seed: int | Sequence[int] = 0):
    """The compiled trainer for (config, action space), built once per process, with
    the worlds of ``seed`` (or of each seed of a list: batched seeds, their worlds side
    by side in one env, ``PPOTrainer(num_seeds=...)``).

    Seeds are runtime inputs: the PPO state's keys, and with model-level randomizers the
    randomized worlds, drawn from ``dr_key(seed)`` for training and held-out ones from
    ``dr_key(seed + EVAL_DR_OFFSET)`` for evaluation (the reference used one fixed key for
    every seed). The worlds' fields are arguments of the compiled functions, not
    constants in them (``MJXEnv.set_dr_key``), so every seed of a config reuses the same
    envs (and render contexts) and compiled functions, and a new process finds them in
    the persistent compilation cache. With batched seeds, ``trainer.eval_fields`` holds
    each seed's held-out worlds for :meth:`PPOTrainer.evaluate_seeds`."""
    from actionbench.plugins.randomizers.model_dr import dr_key, randomized_fields

    seeds = tuple(int(s) for s in ([seed] if isinstance(seed, (int, np.integer)) else seed))
    if not seeds:
        raise ValueError("get_trainer: no seed given")
    key = _trainer_key(cfg, action_space, len(seeds))
    trainer = _TRAINERS.pop(key, None)
    eval_keys = [dr_key(s + EVAL_DR_OFFSET) for s in seeds]
    changed = trainer is None or trainer.dr_seeds != seeds
    if trainer is None:
        from actionbench.plugins.backends.env_spec import make_env_spec
        from actionbench.plugins.backends.mjx_env import MJXEnv

        from .ppo import PPOTrainer

        while len(_TRAINERS) >= _MAX_TRAINERS:
            _TRAINERS.pop(next(iter(_TRAINERS)))
        c = cfg.ppo
        spec = make_env_spec(cfg, action_space)
        env = MJXEnv(spec, c.num_envs // c.num_devices * len(seeds), dr_keys=[dr_key(s) for s in seeds])
        # evaluations measure the task: no guided starts unless the config asks (Task.for_evaluation)
        eval_env = MJXEnv(spec.for_evaluation(), c.num_eval_envs, dr_key=eval_keys[0])
        trainer = PPOTrainer(env, eval_env, c, num_seeds=len(seeds))
        trainer.spec = spec
    elif trainer.dr_seeds != seeds:
        trainer.env.unwrapped.set_dr_keys([dr_key(s) for s in seeds])
        trainer.eval_env.set_dr_key(eval_keys[0])
    if changed:
        # a single seed evaluates in the eval env's own draw, which is the first seed's
        e = trainer.eval_env
        trainer.eval_fields = None if len(seeds) == 1 else [e.model_fields] + [
            randomized_fields(e._mj, e._base_mx, e.spec.randomizers, k, e.num_worlds) for k in eval_keys[1:]]
        trainer.dr_seeds = seeds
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
    return run_training_seeds(cfg, action_space, [seed], out_root, progress=progress, cfg_path=cfg_path,
                              stop_after_epochs=stop_after_epochs, deadline=deadline, epoch_estimate_s=epoch_estimate_s)[0]


def run_training_seeds(cfg, action_space: str, seeds: Sequence[int], out_root, *, progress: bool = True, cfg_path=None,
                       stop_after_epochs: Optional[int] = None, deadline: Optional[float] = None,
                       epoch_estimate_s: Optional[float] = None, manifest_extra: Optional[dict] = None) -> list[dict]:
    """:func:`run_training` of several seeds of one (experiment, action space) together:
    batched seeds, their worlds in one env (``PPOTrainer(num_seeds=...)``), each seed's
    results folder, checkpoints and records the same as its own run's (so a run started
    batched resumes alone and the other way round). Seeds already DONE are skipped;
    seeds that resume do so together from the newest epoch they all have a checkpoint of
    (a batched run killed between its seeds' checkpoint writes loses at most that epoch
    for the seeds written first); seeds with no checkpoint of it train as a group of
    their own. Returns one summary per seed, in ``seeds``' order.

    SIGINT (Ctrl-C) and SIGTERM end the process within seconds, the newest checkpoint
    intact (:mod:`.interrupt`); the same call continues from it. ``manifest_extra``: more
    keys for each run's ``manifest.json`` (``train --smoke`` records ``preset``)."""
    # every engine's runs come through here (train, the local and Ray sweeps, Python
    # callers), so each gets the persistent cache of $ACTIONBENCH_JAX_CACHE and no GPU
    # preallocation, not only the processes that `actionbench train` starts (idempotent)
    configure_jax()
    with stop_on_signals():
        return _run_training_seeds(cfg, action_space, seeds, out_root, progress=progress, cfg_path=cfg_path,
                                   stop_after_epochs=stop_after_epochs, deadline=deadline,
                                   epoch_estimate_s=epoch_estimate_s, manifest_extra=manifest_extra)


def _run_training_seeds(cfg, action_space, seeds, out_root, *, progress, cfg_path, stop_after_epochs, deadline,
                        epoch_estimate_s, manifest_extra) -> list[dict]:
    from actionbench.plugins.backends.env_spec import find_action_space_params

    from .checkpoints import CKPT_DIR, POLICY_FILE, latest_checkpoint, read_meta

    seeds = [int(s) for s in seeds]
    if len(set(seeds)) != len(seeds) or not seeds:
        raise ConfigError(f"seeds {seeds}: give each seed once")
    out_root = Path(out_root)
    summaries: dict[int, dict] = {}
    ckpt_dirs: dict[int, Path] = {}
    for s in seeds:
        run_dir = train_dir(out_root, cfg.id, action_space, s)
        if is_done(run_dir):
            summaries[s] = {"run_dir": str(run_dir), "seed": s, "skipped": True, "done": True,
                            "policy": str(run_dir / POLICY_FILE), **_summary_from_disk(run_dir)}
        else:
            ckpt_dirs[s] = run_dir / CKPT_DIR
    if not ckpt_dirs:
        return [summaries[s] for s in seeds]
    find_action_space_params(cfg, action_space)  # ConfigError for an unknown action space
    thash = training_hash(cfg, action_space)
    groups = resume_groups(ckpt_dirs)
    for s, start in (pair for g in groups for pair in g):  # refuse a foreign checkpoint before building anything
        for ckpt in {latest_checkpoint(ckpt_dirs[s]), start} - {None}:
            meta = read_meta(ckpt)
            if meta.get("training_hash") != thash or meta.get("seed") != s or meta.get("action_space") != action_space:
                raise ConfigError(
                    f"{ckpt_dirs[s].parent}: its checkpoint {ckpt.name} was trained with other settings (training hash "
                    f"{meta.get('training_hash')}, action space {meta.get('action_space')}, seed {meta.get('seed')}) than "
                    f"this run (training hash {thash}): use another --out or remove the folder to start over"
                )
    estimate = epoch_estimate_s
    for group in groups:
        for r in _train_group(cfg, action_space, group, out_root, progress=progress, cfg_path=cfg_path,
                              stop_after_epochs=stop_after_epochs, deadline=deadline, epoch_estimate_s=estimate,
                              manifest_extra=manifest_extra):
            summaries[r["seed"]] = r
            estimate = r.get("last_epoch_s") or estimate
    return [summaries[s] for s in seeds]


def resume_groups(ckpt_dirs: dict[int, Path]) -> list[list[tuple[int, Optional[Path]]]]:
    """Seeds that can train together, each with the checkpoint it starts from (None:
    fresh): the seeds at the lowest newest epoch, with every other seed that still holds
    a checkpoint of that epoch, then the same for the seeds left."""
    from .checkpoints import checkpoint_epoch, list_checkpoints

    held = {s: {checkpoint_epoch(p): p for p in list_checkpoints(d)} for s, d in ckpt_dirs.items()}
    left = list(ckpt_dirs)
    groups = []
    while left:
        common = min(max(held[s], default=-1) for s in left)
        group = [(s, held[s].get(common)) for s in left if (common in held[s]) or (common == -1 and not held[s])]
        taken = {s for s, _ in group}
        left = [s for s in left if s not in taken]
        groups.append(group)
    return groups


class _RunRecord:
    """One seed's results folder while it trains: metric rows (``metrics.csv``, TensorBoard),
    manifest, checkpoints, and at the end the exported policy and DONE."""

    def __init__(self, cfg, action_space: str, seed: int, out_root: Path, start, trainer, cfg_path, seed_batch,
                 manifest_extra=None):
        with WRITE_LOCK:
            self._init(cfg, action_space, seed, out_root, start, trainer, cfg_path, seed_batch, manifest_extra)

    def _init(self, cfg, action_space, seed, out_root, start, trainer, cfg_path, seed_batch, manifest_extra):
        from .checkpoints import CKPT_DIR, clean_temporaries, load_train_state

        self.cfg, self.action_space, self.seed, self.trainer = cfg, action_space, int(seed), trainer
        self.run_dir = train_dir(out_root, cfg.id, action_space, seed)
        self.ckpt_dir = self.run_dir / CKPT_DIR
        self.run_dir.mkdir(parents=True, exist_ok=True)
        clean_temporaries(self.ckpt_dir)
        clean_temporaries(self.run_dir)
        self.state = trainer.init(seed)
        self.rows: list[dict] = []
        self.wall_prev = 0.0
        self.resumed_from = None
        # One entry per process that trained this run (a run cut by a time limit or a lost machine
        # resumes elsewhere): which card and commit trained it from which env step on, so a manifest
        # never credits the whole run to the card of its last stretch.
        self.segments: list[dict] = []
        if start is not None:
            self.state, meta = load_train_state(start, self.state)
            self.rows = list(meta.get("rows", []))
            self.wall_prev = float(meta.get("wall_s", 0.0))
            self.resumed_from = start.name
            self.segments = list(meta.get("segments") or [{"from_env_step": 0, "card": None, "git_sha": None,
                                                             "note": "checkpoint written before segments were kept"}])
            if any("seed_batch" not in seg for seg in self.segments):
                # a checkpoint from before segments kept their seed batch: the batch its run's manifest names
                before = _manifest_seed_batch(self.run_dir, self.seed)
                self.segments = [seg if "seed_batch" in seg else {**seg, "seed_batch": before} for seg in self.segments]
        thash = training_hash(cfg, action_space)
        self.base_meta = {
            "experiment": cfg.id, "config_hash": config_hash(cfg), "training_hash": thash, "task": cfg.task.kind,
            "action_space": action_space, "seed": self.seed, "network": trainer.netcfg,
        }
        c = cfg.ppo
        self.cfg_path = cfg_path
        self.card = card_name()
        # the seeds this process trains together, the run's wall time when it began and the date:
        # a ledger counts each batch's device time once, also where a resumed run joined another
        # batch, and dates each process
        segment = {"from_env_step": int(self.state.env_steps), "card": self.card, "git_sha": git_sha(),
                   "seed_batch": [int(s) for s in seed_batch], "from_wall_s": round(self.wall_prev, 3),
                   "started": utc_now()}
        graph_mode = getattr(getattr(trainer.env, "unwrapped", trainer.env), "graph_mode", None)
        if graph_mode is not None:  # MJX-Warp's calls launched another way than MJX's default
            segment["mjx_graph_mode"] = graph_mode
        self.segments.append(segment)
        self.run_info = {
            "action_space": action_space, "seed": self.seed, "seeds": [self.seed], "card": self.card,
            "num_devices": trainer.num_devices, "num_envs": c.num_envs, "num_eval_envs": c.num_eval_envs,
            "env_steps_per_training_step": trainer.env_step_per_training_step,
            "training_steps_per_epoch": trainer.steps_per_epoch, "epochs": trainer.num_epochs,
            "total_env_steps": trainer.total_env_steps, "resumed_from": self.resumed_from, "training_hash": thash,
            "network": trainer.netcfg, "segments": self.segments,
            "task_revision": get_registry().get("task", cfg.task.kind).revision,
        }
        batch = training_seed_batch(self.segments, trainer.total_env_steps)
        if len(batch) > 1:  # trained together with these seeds, their worlds in one env
            self.run_info["seed_batch"] = batch
        self.run_info.update(manifest_extra or {})
        if start is not None:
            LAST_CHECKPOINT["path"] = start
        atomic_write_json(self.run_dir / "manifest.json", manifest(cfg, cfg_path, **self.run_info, status="running"))
        atomic_write_text(self.run_dir / "metrics.csv", metrics_csv(self.rows))
        from tensorboardX import SummaryWriter

        self.writer = SummaryWriter(logdir=str(self.run_dir), flush_secs=30,
                                    purge_step=(int(self.rows[-1]["step"]) + 1) if self.rows else None)
        self.saved = int(self.state.epoch) if start is not None else -1

    def log_row(self, row: dict) -> None:
        with WRITE_LOCK:
            self._log_row(row)

    def _log_row(self, row: dict) -> None:
        self.rows.append(row)
        atomic_write_text(self.run_dir / "metrics.csv", metrics_csv(self.rows))
        for k, v in row.items():
            if k != "step" and v is not None and not (isinstance(v, float) and math.isnan(v)):
                self.writer.add_scalar(k, v, int(row["step"]))
        self.writer.flush()

    def checkpoint(self, wall_s: float, force: bool = False) -> None:
        from .checkpoints import save_train_state

        e = int(self.state.epoch)
        if e == self.saved:
            return
        if force or e % self.cfg.ppo.checkpoint_every == 0 or e >= self.trainer.num_epochs:
            with WRITE_LOCK:
                path = save_train_state(self.ckpt_dir, self.state, {**self.base_meta, "rows": self.rows, "wall_s": wall_s,
                                                                        "segments": self.segments})
                LAST_CHECKPOINT["path"] = path
            self.saved = e

    def finish(self, wall_s: float, final_eval: dict) -> str:
        with WRITE_LOCK:
            return self._finish(wall_s, final_eval)

    def _finish(self, wall_s: float, final_eval: dict) -> str:
        from .checkpoints import POLICY_FILE, export_policy
        from .final_eval import FILE

        self.checkpoint(wall_s, force=True)
        policy = export_policy(self.run_dir, self.run_dir / POLICY_FILE, extra_meta={"card": self.card})
        atomic_write_json(self.run_dir / FILE, final_eval)
        pooled = final_eval["pooled"]
        atomic_write_json(self.run_dir / "manifest.json", manifest(
            self.cfg, self.cfg_path, **self.run_info, status="done", wall_time_s=wall_s, env_steps=self.state.env_steps,
            final_metrics=self.rows[-1] if self.rows else {}, policy_file=POLICY_FILE,
            final_evaluation={"file": FILE, "episodes": pooled["episodes"], "success_rate": pooled["success"]["rate"],
                              "return_mean": pooled["metrics"]["reward"]["mean"]},
        ))
        atomic_write_text(self.run_dir / "DONE", f"{self.state.env_steps} env steps, {wall_s:.1f} s wall\n")
        return str(policy)


def _train_group(cfg, action_space: str, group, out_root: Path, *, progress, cfg_path, stop_after_epochs, deadline,
                 epoch_estimate_s, manifest_extra=None) -> list[dict]:
    """Train seeds that start from the same epoch (:func:`resume_groups`) together."""
    seeds = [s for s, _ in group]
    t_start = time.perf_counter()
    trainer = get_trainer(cfg, action_space, seeds if len(seeds) > 1 else seeds[0])
    t_build = time.perf_counter() - t_start
    runs = [_RunRecord(cfg, action_space, s, out_root, start, trainer, cfg_path, seeds, manifest_extra) for s, start in group]
    state = trainer.stack_states([r.state for r in runs])
    t_session = time.perf_counter()

    def wall(r: _RunRecord) -> float:
        return r.wall_prev + (time.perf_counter() - t_session)

    def take(state) -> None:
        for i, r in enumerate(runs):
            r.state = trainer.seed_state(state, i)

    def evaluate_and_log(train_metrics: list[dict]) -> list[dict]:
        evals = trainer.evaluate_seeds(state, trainer.eval_fields)
        for r, tm, em in zip(runs, train_metrics, evals):
            r.log_row(_row(r.state.env_steps, wall(r), tm, em))
        return evals

    from tqdm.auto import tqdm

    desc = f"{cfg.id} {action_space} seed{seeds[0]}" if len(seeds) == 1 else \
        f"{cfg.id} {action_space} seeds {','.join(map(str, seeds))}"
    bar = tqdm(total=trainer.total_env_steps * len(seeds), initial=sum(r.state.env_steps for r in runs), unit="step",
               unit_scale=True, dynamic_ncols=True, desc=desc, disable=not progress, file=sys.stderr)
    stopped = False
    last_epoch_s = epoch_estimate_s
    try:
        trainer.trace_evaluation(state, trainer.eval_fields)  # a resumed process's programs as a fresh one's
        if not runs[0].rows:  # initial evaluation at step 0 (brax: when num_evals > 1)
            evaluate_and_log([{}] * len(runs))
            for r in runs:
                r.checkpoint(wall(r))
        epochs_here = 0
        while int(runs[0].state.epoch) < trainer.num_epochs:
            if deadline is not None and last_epoch_s is not None and time.perf_counter() + last_epoch_s > deadline:
                stopped = "time_limit"
                for r in runs:
                    r.checkpoint(wall(r), force=True)
                break
            t_epoch = time.perf_counter()
            last_n = [0]

            def on_step(i, done_steps):
                bar.update((done_steps - last_n[0]) * len(seeds))
                last_n[0] = done_steps

            state, tm = trainer.run_epoch(state, on_step=on_step if progress else None)
            if not progress:
                bar.update(trainer.steps_per_epoch * trainer.env_step_per_training_step * len(seeds))
            tms = [tm] if len(seeds) == 1 else tm
            take(state)
            evals = evaluate_and_log(tms)
            bar.set_postfix(sps=f"{tms[0].get('training/sps_process', tms[0]['training/sps']):.0f}",
                            success=",".join(f"{e.get('eval/episode_success', float('nan')):.2f}" for e in evals),
                            reward=",".join(f"{e.get('eval/episode_reward', float('nan')):.2f}" for e in evals))
            for r in runs:
                r.checkpoint(wall(r))
            epochs_here += 1
            last_epoch_s = time.perf_counter() - t_epoch
            if stop_after_epochs is not None and epochs_here >= stop_after_epochs and int(runs[0].state.epoch) < trainer.num_epochs:
                stopped = "stop_after_epochs"
                break
    finally:
        bar.close()
        for r in runs:
            r.writer.close()

    out = []
    for i, r in enumerate(runs):
        summary = {
            "run_dir": str(r.run_dir), "seed": r.seed, "skipped": False, "done": not stopped, "stopped": stopped or None,
            "resumed_from": r.resumed_from, "env_steps": r.state.env_steps, "epoch": int(r.state.epoch), "wall_s": wall(r),
            "build_s": t_build, "final": r.rows[-1] if r.rows else {}, "card": r.card, "last_epoch_s": last_epoch_s,
            "seed_batch": seeds,
        }
        if not stopped:
            summary["final_eval"] = _final_eval(trainer, r, trainer.eval_fields[i] if trainer.eval_fields else None)
            summary["policy"] = r.finish(wall(r), summary["final_eval"])
            summary["wall_s"] = wall(r)
        out.append(summary)
    return out


def _final_eval(trainer, r: _RunRecord, model_fields) -> dict:
    from .final_eval import evaluate_trainer_state

    return evaluate_trainer_state(trainer, r.state, model_fields, r.cfg.robot.ctrl_dt, experiment=r.cfg.id,
                                  action_space=r.action_space, seed=r.seed, env_steps=int(r.state.env_steps))


def _manifest_seed_batch(run_dir: Path, seed: int) -> list[int]:
    """The ``seed_batch`` that ``run_dir``'s manifest names (``[seed]`` where it names none)."""
    import json

    try:
        batch = json.loads((run_dir / "manifest.json").read_text()).get("seed_batch")
    except (OSError, ValueError):
        batch = None
    return [int(s) for s in batch] if batch else [int(seed)]


def training_seed_batch(segments: Sequence[dict], total_env_steps: int) -> list[int]:
    """The seed batch of the segment that trained the most env steps (the earliest of equals):
    a run resumed only for its final evaluation, in a batch of other seeds, keeps the batch it
    trained in. Segments without ``seed_batch`` are skipped; ``[]`` if none has one."""
    from .checkpoints import segment_spans

    spans = [(stop - start, -i, [int(s) for s in seg["seed_batch"]])
             for i, (seg, (start, stop)) in enumerate(zip(segments, segment_spans(segments, "from_env_step", total_env_steps)))
             if seg.get("seed_batch")]
    return max(spans)[2] if spans else []


def _summary_from_disk(run_dir: Path) -> dict:
    out: dict[str, Any] = {}
    try:
        import json

        m = json.loads((run_dir / "manifest.json").read_text())
        out.update(env_steps=m.get("env_steps"), wall_s=m.get("wall_time_s"), final=m.get("final_metrics", {}), card=m.get("card"))
    except (OSError, ValueError):
        pass
    return out


def resolve_train_config(id_or_file, num_envs=None, steps=None, overrides=(), *, smoke: bool = False,
                         action_space: Optional[str] = None):
    """The config ``actionbench train`` runs: ``--smoke`` starts from :data:`SMOKE_OVERRIDES`;
    ``--num-envs N`` sets ``ppo.num_envs`` and, unless ``--set ppo.num_eval_envs=...`` is
    given, ``ppo.num_eval_envs`` to N as well (the paper uses equal counts; a 1024-world eval
    env beside a 4-world training env makes no sense on a small machine); ``--steps`` sets
    ``ppo.num_timesteps``; ``--set`` overrides come last and win. ``action_space``: a
    registered action space the experiment does not list is added to it with the defaults
    of its Params model (before ``--set``, so ``--set action_spaces.NAME.scale=...`` reaches
    it). Unknown keys and invalid values raise ConfigError."""
    from actionbench.core.experiments import load_experiment

    overrides = list(overrides or [])
    ov: list[str] = list(SMOKE_OVERRIDES) if smoke else []
    if num_envs is not None:
        ov.append(f"ppo.num_envs={int(num_envs)}")
        if not any(o.split("=", 1)[0].strip() == "ppo.num_eval_envs" for o in overrides):
            ov.append(f"ppo.num_eval_envs={int(num_envs)}")
    if steps is not None:
        ov.append(f"ppo.num_timesteps={int(steps)}")
    return load_experiment(str(id_or_file), ov + overrides, extra_action_spaces=[action_space] if action_space else ())


def train_command(id_or_file, action_space, seeds, out, num_envs, steps, overrides,
                  time_limit_s: Optional[float] = None, batch_seeds: int = 1, smoke: bool = False) -> list[dict]:
    """``actionbench train``: resolve the config with ``--num-envs``/``--steps``/``--set``,
    then train each (action space, seed) one after another. ``time_limit_s``
    (``--time-limit``): the seconds the whole command may take; each run stops at the
    last epoch boundary that fits (checkpointed), runs not started by then are left for
    the next call of the same command. ``batch_seeds`` (``--batch-seeds K``): train the
    seeds not yet done K at a time, batched in one env (:func:`run_training_seeds`).
    ``smoke`` (``--smoke``): :data:`SMOKE_OVERRIDES`, seed 0 unless ``--seed`` is given, and
    ``out`` :data:`SMOKE_OUT` unless given (``out=None``). ``action_space`` may be any
    registered action space (:func:`resolve_train_config`)."""
    import click

    if time_limit_s is not None and not float(time_limit_s) > 0:
        raise ConfigError(f"--time-limit {time_limit_s!r}: must be a positive number of seconds")
    if int(batch_seeds) < 1:
        raise ConfigError(f"--batch-seeds {batch_seeds!r}: must be at least 1")
    deadline = None if time_limit_s is None else time.perf_counter() + float(time_limit_s)

    cfg, path = resolve_train_config(id_or_file, num_envs, steps, overrides, smoke=smoke, action_space=action_space)
    if cfg.kind == "evaluation":  # its table's policies come from its training experiment (randomized, sim gripper rule)
        hint = f"actionbench train {cfg.training}" + (f" --action-space {action_space}" if action_space else "") + \
            (" --smoke" if smoke else "") if cfg.training else None
        raise ConfigError(f"{path}: kind = 'evaluation': its policies are trained by its training experiment "
                          f"({cfg.training or 'none named'}), not by it" + (f"; run `{hint}`" if hint else ""))
    if out is None:
        out = SMOKE_OUT if smoke else Path("results")
    names = [a.kind for a in cfg.action_spaces]
    spaces = [action_space] if action_space else names
    seed_list = [int(s) for s in seeds] if seeds else ([0] if smoke else list(cfg.seeds))
    extra = {"preset": "smoke", "preset_overrides": list(SMOKE_OVERRIDES)} if smoke else None
    if smoke:
        click.echo(f"smoke run ({' '.join(SMOKE_OVERRIDES)}) -> {Path(out) / cfg.id}; not for results", err=True)
    from actionbench.core.locks import acquire_all, train_keys

    # one writer per run folder; freed when this returns (explicitly: a frame kept alive by a traceback or the
    # compiler must not keep another command in this process, a test say, off these runs)
    with acquire_all(Path(out) / cfg.id, train_keys(spaces, seed_list)):
        return _train_spaces(cfg, path, spaces, seed_list, out, deadline, time_limit_s, batch_seeds, extra)


def _train_spaces(cfg, path, spaces, seed_list, out, deadline, time_limit_s, batch_seeds, extra) -> list[dict]:
    import click

    results = []
    epoch_s = None  # the last epoch's duration, the next run's estimate (same experiment, similar cost)
    for a in spaces:
        done = [s for s in seed_list if is_done(train_dir(Path(out), cfg.id, a, s))]
        pending = [s for s in seed_list if s not in done]
        # done seeds report first, then the pending ones K at a time
        chunks = [[s] for s in done] + [pending[i:i + int(batch_seeds)] for i in range(0, len(pending), int(batch_seeds))]
        for chunk in chunks:
            if deadline is not None and time.perf_counter() >= deadline and chunk[0] not in done:
                for s in chunk:
                    run_dir = train_dir(Path(out), cfg.id, a, s)
                    click.echo(f"{a} seed{s}: not run, --time-limit {time_limit_s:g} s reached (the same command runs it)")
                    results.append({"run_dir": str(run_dir), "seed": s, "skipped": False, "done": False,
                                    "stopped": "time_limit", "not_started": True})
                continue
            rs = run_training_seeds(cfg, a, chunk, Path(out), progress=True, cfg_path=path, deadline=deadline,
                                    epoch_estimate_s=epoch_s, manifest_extra=extra)
            for r in rs:
                s = r["seed"]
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
                        f"eval success {f.get('eval/episode_success', float('nan')):.3f}, reward "
                        f"{f.get('eval/episode_reward', float('nan')):.3f} -> {r['run_dir']}"
                    )
                results.append(r)
    return results
