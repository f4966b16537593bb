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

from actionbench.core.errors import ActionbenchError, ConfigError, ResultsError
from actionbench.core.experiments import load_experiment
from actionbench.core.provenance import atomic_write_json, atomic_write_text, manifest
from actionbench.core.registry import get_registry
from actionbench.core.results import EPISODE_COLUMNS, LATER_EPISODE_COLUMNS, eval_dir, is_done, train_dir, trained_policy_name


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


def final_return(run_dir: Path) -> float:
    """The last deterministic evaluation's return of a training run (the report's reader:
    a missing file, column or value is a ResultsError naming the file)."""
    from .results_io import read_metrics

    return float(read_metrics(run_dir / "metrics.csv")["eval/episode_reward"][-1])


def trained_runs(cfg, checkpoints: str, seeds: Optional[list[int]]) -> tuple[list[PolicyRun], list[str]]:
    """Policy runs for every action space, and notes on what is missing."""
    from actionbench.plugins.training.checkpoints import read_meta, shipped_policy_path

    runs, notes = [], []
    k = cfg.evaluation.top_k_seeds
    for a in cfg.action_spaces:
        space = a.kind
        if checkpoints == "shipped":
            p = shipped_policy_path(cfg.task.kind, space)
            if not p.exists():
                notes.append(f"{space}: no shipped policy for {cfg.task.kind} ({p}); train one with "
                             f"`actionbench reproduce {cfg.id} --train` or pass --checkpoints RESULTS_DIR")
                continue
            seed = read_meta(p).get("source", {}).get("seed")
            runs.append(PolicyRun(trained_policy_name(space, seed if seed is not None else 0), space, seed, p, "checkpoint"))
            continue
        root = Path(checkpoints)
        cand = []
        for s in seeds if seeds is not None else cfg.seeds:
            d = train_dir(root, cfg.training or cfg.id, space, s)
            if is_done(d):
                cand.append((final_return(d), s, d))
        if not cand:
            notes.append(f"{space}: no finished training run under {root / (cfg.training or cfg.id) / 'train' / space}")
            continue
        cand.sort(key=lambda t: (-t[0], t[1]))
        for ret, s, d in cand[:k]:
            runs.append(PolicyRun(trained_policy_name(space, s), space, s, d, "checkpoint"))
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


def protocol_env_spec(cfg, action_space: str, backend: str):
    """The env spec an evaluation runs on ``backend``. The sim backend uses the training
    action spaces unchanged; the twin and the real robot use the evaluation's action scales
    (the paper's "Real" column) and add increments to the measured state, as the
    real-robot code does (spaces without a ``base`` option, joint velocity, need nothing)."""
    from actionbench.plugins.backends.env_spec import find_action_space_params, make_env_spec

    ev = cfg.evaluation
    ee_x_min = ev.ee_x_min.get(action_space)
    if backend == "sim":
        return make_env_spec(cfg, action_space, ee_x_min=ee_x_min)
    params = find_action_space_params(cfg, action_space)
    base = {"base": "measured"} if "base" in type(params).model_fields else None
    return make_env_spec(cfg, action_space, scale=ev.action_scales.get(action_space), ee_x_min=ee_x_min, param_updates=base)


def make_policy(run: PolicyRun, env_spec):
    reg = get_registry()
    if run.policy_kind == "checkpoint":
        cls = reg.get("policy", "checkpoint")
        params = cls.Params(path=str(run.checkpoint))
    else:
        cls = reg.get("policy", run.policy_kind)
        params = run.policy_params or cls.Params()
    return cls(params, task=env_spec.task, action_space=env_spec.action_space)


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
    import shutil

    if not folder.exists():
        return
    try:
        old = json.loads((folder / "manifest.json").read_text()).get("identity")
    except (OSError, ValueError):
        old = None
    if old == ident:
        return
    dest = folder.parent / ".superseded" / f"{folder.name}-{time.strftime('%Y%m%dT%H%M%S')}"
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.move(str(folder), str(dest))
    what = "has no identity record (written by an older actionbench)" if old is None else \
        "holds " + ", ".join(k for k in sorted(set(old) | set(ident)) if old.get(k) != ident.get(k)) + " of another run"
    click.echo(f"note: {folder} {what}: moved to {dest}; evaluating afresh", err=True)


def evaluate_run(cfg, cfg_path, run: PolicyRun, backend, out_root: Path, episodes, bar=None) -> Path:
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
    if todo:
        policy = make_policy(run, spec)
        rows = list(done_rows)
        t0 = time.time()

        def on_episode(rec: dict) -> None:
            rec = {**rec, "experiment": cfg.id, "policy": run.name, "action_space": run.action_space,
                   "seed": "" if run.seed is None else run.seed, "backend": backend.name}
            rows.append(rec)
            rows.sort(key=lambda r: int(r["episode"]))
            write_episodes(ep_file, rows)
            if bar is not None:
                bar.set_postfix_str(f"{run.name} ep {rec['episode']} {'ok' if int(rec['success']) else rec['termination']}")
                bar.update(1)

        backend.run_episodes(spec, policy, todo, on_episode)
        man["wall_s"] = time.time() - t0
        atomic_write_json(folder / "manifest.json", man)
    atomic_write_text(folder / "DONE", time.strftime("%Y-%m-%dT%H:%M:%S\n"))
    return folder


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


def reproduce_command(experiment_id, backend_name, checkpoints, seeds, out, train_first, episodes) -> None:
    from actionbench.core.locks import acquire

    cfg, cfg_path = load_experiment(experiment_id)
    out = Path(out)
    seed_list = parse_seeds(seeds)
    check_episodes(cfg, episodes)
    lock = acquire(out / cfg.id, "evaluate")  # one reproduce/eval per experiment folder; freed on return  # noqa: F841
    if cfg.kind == "evaluation":
        _reproduce_evaluation(cfg, cfg_path, backend_name, checkpoints, seed_list, out, train_first, episodes)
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


def _reproduce_evaluation(cfg, cfg_path, backend_name, checkpoints, seeds, out, train_first, n_episodes) -> None:
    from tqdm import tqdm

    from actionbench.plugins.backends.episode_loop import start_poses

    if train_first and checkpoints == "shipped":
        checkpoints = str(out)
    if train_first:
        tcfg = load_experiment(cfg.training)[0]
        _reproduce_training(tcfg, Path(checkpoints), True, seeds)
    runs, notes = trained_runs(cfg, checkpoints, seeds)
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
    total = len(runs) * len(episodes)
    click.echo(f"{cfg.id}: {len(runs)} policies x {len(episodes)} trials on the {backend.name} backend -> {out / cfg.id}")
    with tqdm(total=total, unit="trial", dynamic_ncols=True) as bar:
        for run in runs:
            evaluate_run(cfg, cfg_path, run, backend, out, episodes, bar)


def eval_command(id_or_file, backend_name, action_space, policy, checkpoint, n_episodes, out, video) -> None:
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
        folder = evaluate_run(cfg, cfg_path, run, backend, Path(out), episodes, bar)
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
