"""``actionbench final-eval``: the final evaluation of trained policies as one table.

For each action space of an experiment, its policy (the shipped one unless ``--policy``
names another) runs the protocol of ``plugins/training/final_eval.py`` (deterministic,
the training seed's held-out worlds, free starts, 1024 worlds x 2 reset keys). Writes
``<out>/final-eval.json`` (every summary) and the table ``final-eval.{md,tex,csv}``.
"""

from __future__ import annotations

import json
from pathlib import Path

from actionbench.core.errors import ActionbenchError
from actionbench.core.provenance import atomic_write_text, utc_now

from .labels import row_label
from .tables import Cell, Column, Table, write_table

#: (metric, header, digits) of the metric columns, by task: pick measures the task's success;
#: PandaPushCuboid has no success flag and every push episode runs the evaluation's full length,
#: so its table leaves success, guided starts and episode length out and leads with the return
#: and the pushed distance (the paper's push figure shows the return)
PICK_COLUMNS = (("time_to_success_s", "Time to success [s]", 2), ("episode_length", "Episode length [steps]", 1),
                ("floor_collision", "Floor collision [steps]", 3), ("cube_collision", "Cuboid collision [steps]", 2),
                ("jerk_per_step", "Jerk [rad/s³]", 1), ("reward", "Return", 1))
PUSH_COLUMNS = (("reward", "Return", 1), ("pushed_distance", "Pushed distance [m]", 3),
                ("floor_collision", "Floor collision [steps]", 2), ("cube_collision", "Cuboid collision [steps]", 2),
                ("jerk_per_step", "Jerk [rad/s³]", 1))


#: metrics that cannot be negative: their normal interval is cut at 0 (a rare count such as the
#: pick policies' floor collisions, a few in 2048 episodes, would otherwise show "[-0.001, ...]")
NONNEGATIVE = {"time_to_success_s", "episode_length", "floor_collision", "cube_collision", "jerk_per_step",
               "pushed_distance"}


def _ci_cell(m: dict | None, digits: int, metric: str = "") -> Cell:
    if not m:
        return Cell("–")
    lo, hi = m["ci95"]
    if metric in NONNEGATIVE:
        lo = max(lo, 0.0)
    return Cell(f"{m['mean']:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]",
                {"mean": m["mean"], "std": m["std"], "ci_low": lo, "ci_high": hi, "n": m["n"]})


def final_eval_table(cfg, summaries: list[dict], *, title: str, manifest: str, name: str = "final-eval") -> Table:
    from actionbench.core.config import config_hash

    push = cfg.task.kind == "PandaPushCuboid"
    metric_cols = PUSH_COLUMNS if push else PICK_COLUMNS
    cols = [Column("action_space", "Action space", align="l"), Column("seed", "Seed"), Column("env_steps", "Env steps")]
    if not push:
        cols += [Column("success", "Success [%] (95 % CI)", numbers=("rate", "k", "n", "ci_low", "ci_high")),
                 Column("per_key", "Success per reset key [%]"), Column("guided", "Guided starts")]
    cols += [Column(k, h, numbers=("mean", "std", "ci_low", "ci_high", "n")) for k, h, _ in metric_cols]
    rows = []
    for s in summaries:
        p, sk = s["pooled"], s["pooled"]["success"]
        lo, hi = sk["ci95"]
        row = {"action_space": Cell(row_label(s["action_space"]), latex=row_label(s["action_space"], latex=True)),
               "seed": str(s["seed"]), "env_steps": f"{s['env_steps']:,}" if s.get("env_steps") else "–",
               "success": Cell(f"{100 * sk['rate']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]",
                               {"rate": sk["rate"], "k": sk["k"], "n": sk["n"], "ci_low": lo, "ci_high": hi}),
               "per_key": " / ".join(f"{100 * k['success']['rate']:.1f}" for k in s["per_key"]),
               "guided": str(p["guided_starts"])}
        for k, _, digits in metric_cols:
            row[k] = _ci_cell(p["metrics"].get(k), digits, k)
        rows.append(row)
    notes = []
    if summaries:
        notes.append(f"{summaries[0]['worlds']} held-out randomized worlds of the policy's training seed, one episode each "
                     f"for each of {len(summaries[0]['per_key'])} reset keys, deterministic actions, free starts only; "
                     "metrics: mean per episode with a normal 95 % interval (cut at 0 for those that cannot be negative)"
                     + ("; time to success over the successful episodes" if not push else ""))
        if push:
            lengths = sorted({round(s["pooled"]["metrics"]["episode_length"]["mean"], 1) for s in summaries
                              if "episode_length" in s["pooled"]["metrics"]})
            notes.append("PandaPushCuboid has no success flag: every episode runs "
                         + (f"the evaluation's {lengths[0]:g} steps" if len(lengths) == 1 else "to its end")
                         + " unless the cuboid leaves the table")
    notes += replaced_policy_notes(cfg, summaries)
    return Table(name, title, cols, rows, config_hash(cfg), manifest, notes)


def replaced_policy_notes(cfg, summaries: list[dict]) -> list[str]:
    """A warning for each row that measured a shipped policy the shipped folder has since
    replaced: another seed in its file, or other content where the summary records the file's
    sha256 (a retrained seed of the same number). Such a row stays until the new policy is
    measured; the note says so, so the table never passes one policy's numbers off as another's."""
    from actionbench.plugins.training.checkpoints import read_meta, shipped_counterpart, source_sha256

    from .results_io import display_path

    notes = []
    for s in summaries:
        current = shipped_counterpart(s.get("policy") or "")
        if current is None:  # a policy outside the shipped folder (--policy): nothing to compare with
            continue
        what = f"⚠ {row_label(s['action_space'])} (seed {s['seed']}) measured the policy then in {display_path(current)}"
        redo = (f"`actionbench final-eval {cfg.id} --action-space {s['action_space']}` measures the new one "
                "and `--summaries` merges its row")
        if not current.is_file():
            notes.append(f"{what}, which is no longer shipped")
            continue
        now_seed = (read_meta(current).get("source") or {}).get("seed")
        sha = s.get("policy_sha256")
        if sha and source_sha256(current) != sha:
            notes.append(f"{what}; the file now holds another policy (seed {now_seed}): {redo}")
        elif not sha and now_seed is not None and now_seed != s["seed"]:
            notes.append(f"{what}; the file now holds seed {now_seed}: {redo}")
    return notes


def measured_on(summaries: list[dict]) -> str | None:
    """"<card>, <date>, commit <sha>" when every summary was measured on one card at one commit
    (``final_eval_command`` records it in each summary's ``measured``), else None."""
    got = {(m.get("device"), (m.get("date") or "")[:10], (m.get("git_sha") or "")[:7])
           for m in (s.get("measured") or {} for s in summaries)}
    if len(got) != 1 or not all(next(iter(got))):
        return None
    device, date, sha = next(iter(got))
    return f"{device}, {date}, commit {sha}"


def render_tables(cfg, summaries: list[dict], out: Path, *, measured: str | None = None) -> Path:
    """Write ``final-eval.json`` and the table ``final-eval.{md,tex,csv}`` into ``out``; the title
    names where it was measured (``measured``, else what the summaries record)."""
    out = Path(out)
    where = measured or measured_on(summaries)
    atomic_write_text(out / "final-eval.json", json.dumps(summaries, indent=1) + "\n")
    title = f"{cfg.id}: final evaluation" + (f" ({where})" if where else "")
    write_table(final_eval_table(cfg, summaries, title=title, manifest=str(out / "final-eval.json")), out)
    return out / "final-eval.md"


def read_summaries(files) -> list[dict]:
    """The final-evaluation summaries of ``files`` (each a final-eval.json), merged in order: a
    later file's summary of an action space replaces an earlier one's, in the earlier one's place
    (so one space re-evaluated elsewhere updates its row of a committed table)."""
    merged: dict[str, dict] = {}
    for f in files:
        try:
            summaries = json.loads(Path(f).read_text())
            if not isinstance(summaries, list) or not all(isinstance(x, dict) and "pooled" in x for x in summaries):
                raise ValueError("not a list of final-evaluation summaries")
            for x in summaries:
                if not isinstance(x.get("action_space"), str):
                    raise ValueError(f"a summary without an action_space (action_space = {x.get('action_space')!r})")
                merged[x["action_space"]] = x
        except (OSError, ValueError) as exc:
            raise ActionbenchError(f"{f}: {exc}") from None
    return list(merged.values())


def final_eval_command(experiment_id: str, action_spaces, policy: Path | None, seed: int | None,
                       worlds: int | None, out: Path, summaries_files=(), overrides=(),
                       measured: str | None = None) -> list[dict]:
    import click

    from actionbench.core.experiments import load_experiment
    from actionbench.core.provenance import git_sha
    from actionbench.plugins.training.checkpoints import read_meta, shipped_policy_path
    from actionbench.plugins.training.final_eval import evaluate_policy_file
    from actionbench.plugins.training.run import card_name

    cfg, _ = load_experiment(experiment_id, list(overrides))
    if summaries_files:  # tables again from final-eval.json files measured elsewhere (a GPU host)
        summaries = read_summaries(summaries_files)
        click.echo(render_tables(cfg, summaries, out, measured=measured).read_text())
        return summaries
    spaces = list(action_spaces) or [a.kind for a in cfg.action_spaces]
    if policy is not None and len(spaces) != 1:
        raise ActionbenchError("--policy: name the policy's action space with one --action-space")
    summaries = []
    for space in spaces:
        path = Path(policy) if policy is not None else shipped_policy_path(cfg.task.kind, space)
        if not path.exists():
            raise ActionbenchError(f"{path}: no such policy (for {cfg.task.kind} {space})")
        s = seed if seed is not None else (read_meta(path).get("source") or {}).get("seed")
        if s is None:
            raise ActionbenchError(f"{path}: the policy does not name its training seed; pass --seed")
        click.echo(f"final evaluation: {experiment_id} {space} seed {s} ({path})", err=True)
        summary = evaluate_policy_file(cfg, space, path, int(s), num_worlds=worlds,
                                       progress=lambda line: click.echo(line, err=True))
        summary["measured"] = {"device": card_name(), "git_sha": git_sha(),
                               "date": utc_now()}
        summaries.append(summary)
    click.echo(render_tables(cfg, summaries, out, measured=measured).read_text())
    return summaries
