"""``actionbench reproduce ID`` and ``actionbench eval``: run what is missing, then report.

An evaluation experiment (``table-real-*``) is a set of *policy runs*, one per
(action space, training seed) plus the extra policies of the config (the scripted pick),
each evaluated for ``evaluation.trials`` deterministic trials on a backend. Each run's
episodes are written to ``episodes.csv`` as they finish (atomically, the whole file each
time: at most a few dozen rows), so an interrupted reproduce continues where it stopped;
``DONE`` marks a finished run. Then the report is built from the folder.
"""

from __future__ import annotations

import csv
import io
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import click

from actionbench.core.errors import ActionbenchError, CheckpointError, ConfigError, ResultsError
from actionbench.core.experiments import load_experiment
from actionbench.core.provenance import atomic_write_json, atomic_write_text, manifest
from actionbench.core.registry import get_registry
from actionbench.core.results import EPISODE_COLUMNS, LATER_EPISODE_COLUMNS, eval_dir, is_done, train_dir, trained_policy_name

from .protocol_env import make_policy, protocol_env_spec  # noqa: F401  (public here too)


@dataclass
class PolicyRun:
    """One thing to evaluate: a trained checkpoint (action space + seed) or a policy plugin."""

    name: str  # folder name under eval/<backend>/
    action_space: str
    seed: Optional[int]
    checkpoint: Optional[Path]
    policy_kind: str  # "checkpoint" or a policy plugin name
    policy_params: Any = None


# -- finding trained policies ---------------------------------------------------------


def shipped_runs(task: str, space: str) -> list[PolicyRun]:
    """A policy run for each shipped policy of (task, space), best first
    (:func:`~actionbench.plugins.training.checkpoints.shipped_policies`)."""
    from actionbench.plugins.training.checkpoints import read_meta, shipped_policies

    runs: list[PolicyRun] = []
    for p in shipped_policies(task, space):
        seed = read_meta(p).get("source", {}).get("seed")
        name = trained_policy_name(space, seed if seed is not None else 0)
        if any(r.name == name for r in runs):
            raise CheckpointError(f"{p}: holds seed {seed} of {space}, as a better-ranked shipped policy does; "
                                  f"each shipped policy of an action space is another seed")
        runs.append(PolicyRun(name, space, seed, p, "checkpoint"))
    return runs


def trained_runs(cfg, checkpoints: str, seeds: Optional[list[int]], with_shipped: bool = False) -> tuple[list[PolicyRun], list[str]]:
    """Policy runs for every action space, and notes on what is missing. ``checkpoints``:
    "shipped" (every shipped seed of each space, best first) or a results folder, of whose
    finished training runs the top ``evaluation.top_k_seeds`` by final return are taken
    (:mod:`.seed_rank`). ``with_shipped`` (``--checkpoints DIR --with-shipped``): an action
    space with no finished training run in DIR is evaluated with its shipped policies instead
    (a note says which)."""
    from actionbench.plugins.training.checkpoints import shipped_policy_path

    from .seed_rank import rank_runs

    runs, notes = [], []
    k = cfg.evaluation.top_k_seeds
    root = None if checkpoints == "shipped" else Path(checkpoints)
    for a in cfg.action_spaces:
        space = a.kind
        use_shipped = root is None
        if root is not None and with_shipped:
            use_shipped = not any(is_done(train_dir(root, cfg.training or cfg.id, space, s))
                                  for s in (seeds if seeds is not None else cfg.seeds))
            if use_shipped and shipped_policy_path(cfg.task.kind, space).exists():
                notes.append(f"{space}: no finished training run under {root / (cfg.training or cfg.id) / 'train' / space}; "
                             f"evaluating the shipped policies (--with-shipped)")
        if use_shipped:
            shipped = shipped_runs(cfg.task.kind, space)
            if not shipped:
                notes.append(f"{space}: no shipped policy for {cfg.task.kind} ({shipped_policy_path(cfg.task.kind, space)}); "
                             f"train one with `actionbench reproduce {cfg.id} --train` or pass --checkpoints RESULTS_DIR")
            runs += shipped
            continue
        ranked, rank_notes = rank_runs(root, cfg.training or cfg.id, space, seeds if seeds is not None else cfg.seeds)
        notes += rank_notes
        if not ranked:
            notes.append(f"{space}: no finished training run under {root / (cfg.training or cfg.id) / 'train' / space}")
            continue
        for r in ranked[:k]:
            runs.append(PolicyRun(trained_policy_name(space, r.seed), space, r.seed, r.run_dir, "checkpoint"))
    return runs, notes


def extra_runs(cfg) -> list[PolicyRun]:
    out = []
    for p in cfg.evaluation.policies:
        # the scripted pick drives the robot through Cartesian pose increments
        out.append(PolicyRun(p.kind, "ee_pose_increment", None, None, p.kind, p))
    return out


# -- episodes on disk -------------------------------------------------------------------


def read_done_episodes(path: Path) -> list[dict]:
    if not path.exists():
        return []
    text = path.read_text()
    rows = list(csv.DictReader(io.StringIO(text)))
    required = set(EPISODE_COLUMNS) - set(LATER_EPISODE_COLUMNS)
    if rows and not required <= set(rows[0]) <= set(EPISODE_COLUMNS):
        raise ResultsError(f"{path}: columns {sorted(set(rows[0]) ^ set(EPISODE_COLUMNS))} differ from the episode schema")
    # a column added later that these (older) rows lack: not measured then
    return [{**{c: "nan" for c in LATER_EPISODE_COLUMNS}, **r} for r in rows]


def write_episodes(path: Path, rows: list[dict]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(EPISODE_COLUMNS), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _cell(r.get(k)) for k in EPISODE_COLUMNS})
    atomic_write_text(path, buf.getvalue())


def _cell(v):
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.6g}"
    return v


# -- running ----------------------------------------------------------------------------


def backend_for(cfg, name: Optional[str]):
    reg = get_registry()
    chosen = cfg.evaluation.backend
    if name is not None and name != chosen.kind:
        chosen = reg.get("backend", name).Params()
    return reg.get("backend", chosen.kind)(chosen)


def run_identity(cfg, run: PolicyRun, backend) -> dict:
    """What an evaluation folder's episodes depend on: the config (its hash), the backend
    and the policy's content (sha256 of the file the checkpoint policy loads, or the policy
    plugin's params). Not the backend's ``describe()``: the real robot's facts may read
    differently after a reconnect, and an interrupted real evaluation must resume."""
    from actionbench.core.config import config_hash

    ident = {"config_hash": config_hash(cfg), "backend": backend.name, "policy": run.name}
    if run.checkpoint is not None:
        from actionbench.plugins.training.checkpoints import source_sha256

        ident["policy_sha256"] = source_sha256(run.checkpoint)
    else:
        # JSON-mode dump: the same values a manifest read back from disk holds
        ident["policy_params"] = run.policy_params.model_dump(mode="json") if run.policy_params is not None else None
    return ident


def _set_aside_if_stale(folder: Path, ident: dict) -> None:
    """Episodes in ``folder`` from another policy, config or backend (e.g. a retrained
    policy shipped since) are not this run's: move them to ``../.superseded/`` (kept, and
    skipped by the report, which ignores dot folders) so the run starts afresh."""
    import json

    if not folder.exists():
        return
    try:
        old = json.loads((folder / "manifest.json").read_text()).get("identity")
    except (OSError, ValueError):
        old = None
    if old == ident:
        return
    what = "has no identity record (written by an older actionbench)" if old is None else \
        "holds " + ", ".join(k for k in sorted(set(old) | set(ident)) if old.get(k) != ident.get(k)) + " of another run"
    _move_aside(folder, what + "; evaluating afresh")


def _move_aside(folder: Path, why: str) -> None:
    import shutil

    dest = folder.parent / ".superseded" / f"{folder.name}-{time.strftime('%Y%m%dT%H%M%S')}"
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.move(str(folder), str(dest))
    click.echo(f"note: {folder} {why}: moved to {dest}", err=True)


def _current_policy_file(recorded: str) -> Optional[Path]:
    """The file a manifest's ``checkpoint`` names, as it is now: for a shipped policy, the same
    file of this checkout's shipped folder (the manifest may hold another checkout's path, which
    may even exist and hold other policies), else the path itself; None when it does not exist."""
    from actionbench.plugins.training.checkpoints import resolve_source, shipped_counterpart

    path = shipped_counterpart(recorded) or Path(recorded)
    try:
        return resolve_source(path)
    except (OSError, CheckpointError):
        return None


def set_aside_replaced_policies(out_root: Path, cfg, backend, runs: list[PolicyRun]) -> None:
    """Evaluation folders of this experiment and backend that none of ``runs`` writes and whose
    policy file now holds another policy: a shipped ``<space>.npz`` is replaced by a retrained
    seed of another number (its folder is ``<space>-seed<N>``, so :func:`_set_aside_if_stale`
    never sees the old one). Their episodes belong to a policy that no longer exists: set aside
    so the report counts only the policies on disk. A folder whose file is gone is kept (nothing
    says it was replaced)."""
    import json

    from actionbench.plugins.training.checkpoints import source_sha256

    parent = eval_dir(out_root, cfg.id, backend.name, "_").parent
    names = {r.name for r in runs}
    for folder in sorted(parent.iterdir()) if parent.is_dir() else []:
        if folder.name.startswith(".") or folder.name in names or not folder.is_dir():
            continue
        try:
            man = json.loads((folder / "manifest.json").read_text())
        except (OSError, ValueError):
            continue
        sha = (man.get("identity") or {}).get("policy_sha256")
        current = _current_policy_file(man["checkpoint"]) if sha and man.get("checkpoint") else None
        now = source_sha256(current) if current is not None else sha
        if now != sha:
            _move_aside(folder, f"evaluated the policy then at {man['checkpoint']}, which now holds another one "
                                f"(sha256 {sha[:12]} -> {now[:12]})")


class _RunProgress:
    """One policy run's folder while its trials run: the rows on file, the trials to do."""

    def __init__(self, cfg, run: PolicyRun, backend, folder: Path, ep_file: Path, rows: list, todo: list, man: dict, bar):
        self.cfg, self.run, self.backend, self.folder, self.ep_file = cfg, run, backend, folder, ep_file
        self.rows, self.todo, self.man, self.bar = rows, todo, man, bar
        self.left = len(todo)
        self.t0 = time.time()

    def on_episode(self, rec: dict) -> None:
        run = self.run
        rec = {**rec, "experiment": self.cfg.id, "policy": run.name, "action_space": run.action_space,
               "seed": "" if run.seed is None else run.seed, "backend": self.backend.name}
        self.rows.append(rec)
        self.rows.sort(key=lambda r: int(r["episode"]))
        write_episodes(self.ep_file, self.rows)
        self.left -= 1
        if self.bar is not None:
            self.bar.set_postfix_str(f"{run.name} ep {rec['episode']} {'ok' if int(rec['success']) else rec['termination']}")
            self.bar.update(1)

    def finish(self) -> Path:
        if self.todo:
            self.man["wall_s"] = time.time() - self.t0
            atomic_write_json(self.folder / "manifest.json", self.man)
        atomic_write_text(self.folder / "DONE", time.strftime("%Y-%m-%dT%H:%M:%S\n"))
        return self.folder


def _prepare_run(cfg, cfg_path, run: PolicyRun, backend, out_root: Path, episodes, bar):
    """The run's folder made ready (stale episodes set aside, finished trials counted,
    manifest written): a :class:`_RunProgress`, or the folder when nothing is left to do."""
    if run.checkpoint is not None:  # a wrong or corrupted policy fails here, before any env is built
        from actionbench.plugins.training.checkpoints import check_policy_fits

        check_policy_fits(run.checkpoint, cfg, run.action_space)
    folder = eval_dir(out_root, cfg.id, backend.name, run.name)
    ident = run_identity(cfg, run, backend)
    _set_aside_if_stale(folder, ident)
    ep_file = folder / "episodes.csv"
    done_rows = read_done_episodes(ep_file)
    done_idx = {int(r["episode"]) for r in done_rows}
    todo = [e for e in episodes if e.index not in done_idx]
    if bar is not None:
        bar.update(len(episodes) - len(todo))
    if is_done(folder):
        if not todo:
            return folder
        # finished with fewer trials than asked for now (e.g. an earlier --episodes 4):
        # not done for this request; the trials it has are kept and the rest run below
        (folder / "DONE").unlink()
    spec = protocol_env_spec(cfg, run.action_space, backend.name)
    man = manifest(cfg, cfg_path, backend=backend.describe(), policy=run.name, action_space=run.action_space,
                   seed=run.seed, checkpoint=str(run.checkpoint) if run.checkpoint else None,
                   action_scale=spec.action_space.params.scale, identity=ident)
    atomic_write_json(folder / "manifest.json", man)
    state = _RunProgress(cfg, run, backend, folder, ep_file, list(done_rows), todo, man, bar)
    state.spec = spec
    return state


def evaluate_run(cfg, cfg_path, run: PolicyRun, backend, out_root: Path, episodes, bar=None) -> Path:
    """Evaluate one policy run in this process (its missing trials, one after another)."""
    state = _prepare_run(cfg, cfg_path, run, backend, out_root, episodes, bar)
    if isinstance(state, Path):
        return state
    if state.todo:
        policy = make_policy(run, state.spec)
        backend.run_episodes(state.spec, policy, state.todo, state.on_episode)
    return state.finish()


def evaluate_runs(cfg, cfg_path, runs: list[PolicyRun], backend, out_root: Path, episodes, bar=None,
                  jobs: Optional[int] = None) -> list[Path]:
    """Evaluate ``runs``: with ``jobs`` > 1 (default: the CPU count) and a backend that
    allows it, their trials run in worker processes (:mod:`.parallel_trials`), the records
    and files the same as :func:`evaluate_run`'s one run after another; else serially."""
    from .parallel_trials import effective_jobs, run_parallel

    if jobs is not None and int(jobs) < 1:
        raise ConfigError(f"--jobs {jobs}: must be >= 1")
    if effective_jobs(jobs, backend, len(runs) * len(episodes)) <= 1:
        return [evaluate_run(cfg, cfg_path, r, backend, out_root, episodes, bar) for r in runs]
    states = [_prepare_run(cfg, cfg_path, r, backend, out_root, episodes, bar) for r in runs]
    live = [st for st in states if not isinstance(st, Path)]
    tasks = [(st.run, ep) for st in live for ep in st.todo]
    n = effective_jobs(jobs, backend, len(tasks))
    by_name = {st.run.name: st for st in live}
    if n <= 1:
        for st in live:
            if st.todo:
                backend.run_episodes(st.spec, make_policy(st.run, st.spec), st.todo, st.on_episode)
            st.finish()
    else:
        for st in live:
            if not st.todo:  # every trial on file already (stopped before DONE)
                st.finish()

        def on_record(run, rec):
            st = by_name[run.name]
            st.on_episode(rec)
            if st.left == 0:
                st.finish()

        run_parallel(tasks, backend, n, on_record, cfg)
    return [st if isinstance(st, Path) else st.folder for st in states]


def parse_seeds(text: Optional[str]) -> Optional[list[int]]:
    """``--seeds 0,1,2`` as integers >= 0, each once (a ConfigError naming the bad item)."""
    if text is None:
        return None
    out: list[int] = []
    for item in str(text).split(","):
        item = item.strip()
        if not item.isdigit():
            raise ConfigError(f"--seeds {text!r}: {item!r} is not a seed; expected comma-separated integers >= 0, e.g. --seeds 0,1,2")
        if int(item) in out:
            raise ConfigError(f"--seeds {text!r}: seed {int(item)} is given twice")
        out.append(int(item))
    return out


def check_episodes(cfg, n: Optional[int]) -> None:
    """``--episodes N``: an integer with 1 <= N <= the protocol's trials."""
    if n is None:
        return
    trials = cfg.evaluation.trials if cfg.evaluation is not None else None
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ConfigError(f"--episodes {n!r}: must be an integer >= 1")
    if trials is not None and n > trials:
        raise ConfigError(f"--episodes {n}: the protocol of {cfg.id} has {trials} trials (evaluation.trials); pass 1 to {trials}")


def reproduce_command(experiment_id, backend_name, checkpoints, seeds, out, train_first, episodes, with_shipped=False,
                      jobs=None) -> None:
    from actionbench.core.locks import acquire

    cfg, cfg_path = load_experiment(experiment_id)
    if with_shipped and checkpoints == "shipped":
        raise ConfigError("--with-shipped: give the results folder of your training runs too (--checkpoints DIR); "
                          "action spaces with no finished run there then use their shipped policy")
    if with_shipped and cfg.kind != "evaluation":
        raise ConfigError(f"--with-shipped: {cfg.id} is a {cfg.kind} experiment; only evaluations use policies")
    out = Path(out)
    seed_list = parse_seeds(seeds)
    check_episodes(cfg, episodes)
    lock = acquire(out / cfg.id, "evaluate")  # one reproduce/eval per experiment folder; freed on return  # noqa: F841
    if cfg.kind == "evaluation":
        _reproduce_evaluation(cfg, cfg_path, backend_name, checkpoints, seed_list, out, train_first, episodes, with_shipped,
                              jobs=jobs)
    elif cfg.kind == "training":
        _reproduce_training(cfg, out, train_first, seed_list)
    elif cfg.kind == "figure":
        missing = [s for s in cfg.sources if not (out / s / "train").exists()]
        if missing and train_first:
            for s in missing:
                _reproduce_training(load_experiment(s)[0], out, True, seed_list)
        elif missing:
            click.echo(f"{cfg.id} reads the training runs of {', '.join(missing)}, which are not under {out}; "
                       f"run `actionbench reproduce {cfg.id} --train` (GPU recommended) or `actionbench sweep ...`", err=True)
    from .report import build_report

    training_root = Path(checkpoints) if cfg.kind == "evaluation" and checkpoints != "shipped" else None
    written = build_report(cfg, out, None, cfg_path=cfg_path, training_root=training_root)
    index = written.get("index.md")
    click.echo(f"report for {cfg.id}: {len(written)} files, index {index}")
    for name, path in written.items():
        if str(name).endswith(".md") and name != "index.md":
            click.echo(f"--- {path}")
            click.echo(Path(path).read_text())


def _reproduce_training(cfg, out: Path, train_first: bool, seeds) -> None:
    have = (out / cfg.id / "train").exists()
    if not train_first:
        if not have:
            raise ActionbenchError(
                f"{cfg.id} is a training experiment and {out / cfg.id / 'train'} has no runs; rerun with --train "
                f"(or `actionbench sweep {cfg.id}` on a cluster)")
        return
    from actionbench.core.locks import acquire_all, train_keys
    from actionbench.plugins.training.run import run_training

    seeds = seeds if seeds is not None else list(cfg.seeds)
    with acquire_all(out / cfg.id, train_keys([a.kind for a in cfg.action_spaces], seeds)):  # as `actionbench train` does
        for a in cfg.action_spaces:
            for s in seeds:
                run_training(cfg, a.kind, s, out)


def _reproduce_evaluation(cfg, cfg_path, backend_name, checkpoints, seeds, out, train_first, n_episodes, with_shipped=False,
                          jobs=None) -> None:
    from tqdm import tqdm

    from actionbench.plugins.backends.episode_loop import start_poses

    if train_first and checkpoints == "shipped":
        checkpoints = str(out)
    if train_first:
        tcfg = load_experiment(cfg.training)[0]
        _reproduce_training(tcfg, Path(checkpoints), True, seeds)
    runs, notes = trained_runs(cfg, checkpoints, seeds, with_shipped)
    runs += extra_runs(cfg)
    for n in notes:
        click.echo(f"note: {n}", err=True)
    if not runs:
        raise ActionbenchError(
            f"{cfg.id}: nothing to evaluate: no trained policy for any of its action spaces (see the notes above) and no "
            f"extra policies; train with `actionbench reproduce {cfg.id} --train` (GPU recommended) or pass --checkpoints RESULTS_DIR")
    backend = backend_for(cfg, backend_name)
    if backend.name == "sim":
        skipped = [r.name for r in runs if r.policy_kind != "checkpoint"]
        runs = [r for r in runs if r.policy_kind == "checkpoint"]
        for name in skipped:
            click.echo(f"note: {name}: runs on the twin or real backend only (it needs the robot-level interface); skipped on sim", err=True)
    episodes = start_poses(cfg)
    if n_episodes is not None:
        episodes = episodes[:n_episodes]
    set_aside_replaced_policies(out, cfg, backend, runs)
    total = len(runs) * len(episodes)
    click.echo(f"{cfg.id}: {len(runs)} policies x {len(episodes)} trials on the {backend.name} backend -> {out / cfg.id}")
    with tqdm(total=total, unit="trial", dynamic_ncols=True) as bar:
        evaluate_runs(cfg, cfg_path, runs, backend, out, episodes, bar, jobs=jobs)


def eval_command(id_or_file, backend_name, action_space, policy, checkpoint, n_episodes, out, video, jobs=None) -> None:
    from tqdm import tqdm

    from actionbench.plugins.backends.episode_loop import start_poses

    from actionbench.core.locks import acquire

    cfg, cfg_path = load_experiment(id_or_file)
    if cfg.evaluation is None:
        raise ActionbenchError(f"{cfg_path}: evaluation: this experiment has no [evaluation] section")
    check_episodes(cfg, n_episodes)
    names = [a.kind for a in cfg.action_spaces]
    if action_space and not policy and action_space not in names:
        raise ActionbenchError(f"--action-space {action_space!r}: not one of experiment {cfg.id!r}'s action spaces ({', '.join(names)})")
    if policy:
        reg = get_registry()
        cls = reg.get("policy", policy)
        run = PolicyRun(policy, action_space or "ee_pose_increment", None, None, policy, cls.Params())
    else:
        if not action_space:
            raise ActionbenchError("--action-space is required with a checkpoint policy")
        from actionbench.plugins.training.checkpoints import check_policy_fits, read_meta, shipped_policy_path

        ck = Path(checkpoint) if checkpoint else shipped_policy_path(cfg.task.kind, action_space)
        if not ck.exists():
            raise ActionbenchError(f"{ck}: no such checkpoint (train one with `actionbench train`)")
        seed = read_meta(ck).get("source", {}).get("seed") if ck.is_file() else None
        run = PolicyRun(trained_policy_name(action_space, seed or 0), action_space, seed, ck, "checkpoint")
        check_policy_fits(ck, cfg, action_space)  # before the lock and any env: wrong task, action space, shapes
    lock = acquire(Path(out) / cfg.id, "evaluate")  # one reproduce/eval per experiment folder; freed on return  # noqa: F841
    backend = backend_for(cfg, backend_name)
    episodes = start_poses(cfg)[: n_episodes or None]
    with tqdm(total=len(episodes), unit="trial") as bar:
        folder = evaluate_runs(cfg, cfg_path, [run], backend, Path(out), episodes, bar, jobs=jobs)[0]
    click.echo(f"episodes written to {folder / 'episodes.csv'}")
    if video:
        path = record_episode_video(cfg, run, episodes[0], Path(video))
        click.echo(f"video written to {path}")


def record_episode_video(cfg, run, episode, out_path: Path) -> Path:
    """``actionbench eval ... --video``: an MP4 of ``run``'s policy in one protocol episode on
    the twin (:mod:`.video` renders and writes it)."""
    from .video import record_video

    spec = protocol_env_spec(cfg, run.action_space, "twin")
    symbol = getattr(spec.action_space, "symbol", spec.action_space.name)
    return record_video(spec, make_policy(run, spec), episode, out_path,
                        label=f"{cfg.task.kind} | {run.name} ({symbol})", cfg_eval=cfg.evaluation)
