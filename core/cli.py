"""The ``actionbench`` command line.

Each subcommand validates its input first and prints user errors as ``error: ...`` on
stderr with exit code 2 (never a traceback). Heavy modules (jax, mujoco, brax) are
imported inside the subcommands that need them.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from .errors import ActionbenchError


class _Group(click.Group):
    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except ActionbenchError as exc:
            click.echo(f"error: {exc}", err=True)
            ctx.exit(2)
        except OSError as exc:  # read-only, permission, no space, name too long: the path and the reason
            where = f"{exc.filename}: " if exc.filename else ""
            click.echo(f"error: {where}{exc.strerror or exc}", err=True)
            ctx.exit(2)
        except KeyboardInterrupt:
            click.echo("interrupted; finished work is saved, rerun the same command to continue", err=True)
            ctx.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="actionbench")
def main() -> None:
    """Benchmark action spaces for vision-based manipulation: train, evaluate, reproduce the paper."""


@main.command()
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
def plugins(as_json: bool) -> None:
    """List every registered plugin: kind, name, distribution, version."""
    from .registry import get_registry

    reg = get_registry()
    rows = [(e.kind, e.name, e.distribution, e.version) for e in reg]
    if as_json:
        click.echo(json.dumps([dict(zip(("kind", "name", "distribution", "version"), r)) for r in rows], indent=2))
        return
    widths = [max(len(str(r[i])) for r in rows + [("kind", "name", "distribution", "version")]) for i in range(4)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    click.echo(fmt.format("kind", "name", "distribution", "version"))
    for r in rows:
        click.echo(fmt.format(*r))
    for label, err in reg.failures:
        click.echo(f"not loaded: {label}: {err}", err=True)


@main.command()
@click.argument("id_or_file")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Override a field, as `train --set` does.")
def validate(id_or_file: str, overrides: tuple[str, ...]) -> None:
    """Check an experiment (ID or config file); print its ID and hash when valid."""
    from .config import config_hash
    from .experiments import load_experiment

    cfg, path = load_experiment(id_or_file, overrides)
    base = f", extends {cfg.extends} (hash {cfg.extends_hash})" if cfg.extends else ""
    click.echo(f"{path}: valid (id {cfg.id}, hash {config_hash(cfg)}{base})")


@main.group()
def config() -> None:
    """Inspect experiment configs."""


@config.command("show")
@click.argument("id_or_file")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Override a field, e.g. ppo.learning_rate=3e-4.")
@click.option("--format", "fmt", type=click.Choice(["toml", "json", "explain"]), default="toml",
              help="'explain' lists every field with its value and description.")
def config_show(id_or_file: str, overrides: tuple[str, ...], fmt: str) -> None:
    """Print the resolved, validated config of an experiment ID or file."""
    from .config import config_hash, explain, to_toml
    from .experiments import load_experiment

    cfg, path = load_experiment(id_or_file, overrides)
    click.echo(f"# {path}\n# config hash {config_hash(cfg)}")
    if cfg.extends:
        click.echo(f"# resolved: {cfg.extends} (config hash {cfg.extends_hash}) with this file's keys merged in")
    if fmt == "explain":
        for key, value, doc in explain(cfg):
            click.echo(f"{key} = {value!r}" + (f"    # {doc}" if doc else ""))
        return
    click.echo(to_toml(cfg) if fmt == "toml" else json.dumps(cfg.model_dump(mode="json"), indent=2))


@config.command("list")
def config_list() -> None:
    """List the experiment IDs."""
    from .experiments import load_experiment
    from .registry import get_registry

    reg = get_registry()
    for name in reg.names("experiment"):
        cfg, _ = load_experiment(name)
        click.echo(f"{name:<22} {cfg.kind:<10} {cfg.paper_ref:<22} {cfg.title}")


@config.command("schema")
@click.option("--out", type=click.Path(path_type=Path), help="Write the JSON Schema here (atomically).")
@click.option("--builtin-only", is_flag=True, help="Only the plugins of actionbench itself (the checked-in schema).")
def config_schema(out: Path | None, builtin_only: bool) -> None:
    """Print (or write) the JSON Schema of experiment configs."""
    from .config import json_schema
    from .provenance import atomic_write_json
    from .registry import builtin_registry

    schema = json_schema(builtin_registry() if builtin_only else None)
    if out:
        atomic_write_json(out, schema)
    else:
        click.echo(json.dumps(schema, indent=2, sort_keys=True))


@main.command()
@click.argument("id_or_file")
@click.option("--action-space", "action_space",
              help="One action space (default: the experiment's, one after another). Any registered one: a space the "
                   "experiment does not list trains with the defaults of its Params model (--set action_spaces.NAME.KEY=V).")
@click.option("--seed", type=click.IntRange(min=0), multiple=True, help="Training seed(s) (default: the config's seeds).")
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Results folder  [default: results; with --smoke: results/smoke]")
@click.option("--smoke", is_flag=True,
              help="A minute-long check on a laptop CPU: 2 worlds, tiny batches, 20 env steps, 2 short evaluations "
                   "(docs/writing-a-plugin.md); seed 0 unless --seed; leaves a checkpoint, policy.npz and manifest.")
@click.option("--num-envs", type=click.IntRange(min=1), help="Override ppo.num_envs.")
@click.option("--steps", type=click.IntRange(min=1), help="Override ppo.num_timesteps.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE")
@click.option("--time-limit", "time_limit", type=float, metavar="SECONDS",
              help="Wall-clock seconds this command may train: each run stops at the last epoch boundary that fits "
                   "(checkpointed, not done); the same command continues it.")
@click.option("--batch-seeds", "batch_seeds", type=click.IntRange(min=1), default=1, show_default=True, metavar="K",
              help="Train K seeds at a time in one process, their worlds batched in one env (K x --num-envs worlds): "
                   "each seed's training and records are the same as its own run's.")
def train(id_or_file, action_space, seed, out, num_envs, steps, overrides, time_limit, batch_seeds, smoke) -> None:
    """Train brax PPO (vision) on the sim backend; resumes from the last checkpoint.

    Ctrl-C or SIGTERM stops it within seconds, the last checkpoint intact; the same command continues."""
    from actionbench.plugins.training.run import train_command

    train_command(id_or_file, action_space, list(seed), out, num_envs, steps, list(overrides), time_limit_s=time_limit,
                  batch_seeds=batch_seeds, smoke=smoke)


@main.command("eval")
@click.argument("id_or_file")
@click.option("--backend", type=click.Choice(["twin", "sim", "real"]), default=None)
@click.option("--action-space", "action_space")
@click.option("--policy", "policy", default=None, help="A registered policy (e.g. scripted_pick) instead of a checkpoint.")
@click.option("--checkpoint", type=click.Path(path_type=Path), default=None)
@click.option("--episodes", type=click.IntRange(min=1), default=None,
              help="The first N of the protocol's trials (1 <= N <= evaluation.trials; default: all).")
@click.option("--out", type=click.Path(path_type=Path), default=Path("results"), show_default=True)
@click.option("--video", type=click.Path(path_type=Path), default=None, help="Write an MP4 of the first episode here.")
@click.option("--jobs", type=click.IntRange(min=1), default=None, metavar="N",
              help="Trials in N worker processes (default: the CPU count; the twin only, the real robot runs serially); "
                   "the same episodes.csv as a serial run.")
def eval_(id_or_file, backend, action_space, policy, checkpoint, episodes, out, video, jobs) -> None:
    """Evaluate one policy on a backend and write its episode table."""
    from actionbench.plugins.report.reproduce import eval_command

    eval_command(id_or_file, backend, action_space, policy, checkpoint, episodes, out, video, jobs=jobs)


@main.command()
@click.argument("experiment_id")
@click.option("--backend", type=click.Choice(["twin", "sim", "real"]), default=None)
@click.option("--checkpoints", default="shipped", show_default=True, help="'shipped' or a results folder of training runs.")
@click.option("--with-shipped", "with_shipped", is_flag=True,
              help="With --checkpoints DIR: action spaces with no finished run in DIR use their shipped policy, so new "
                   "spaces are evaluated beside the paper's in one report.")
@click.option("--seeds", default=None, help="Comma-separated training seeds to consider.")
@click.option("--out", type=click.Path(path_type=Path), default=Path("results"), show_default=True)
@click.option("--train", "train_first", is_flag=True, help="Train missing checkpoints first.")
@click.option("--episodes", type=click.IntRange(min=1), default=None,
              help="Only the first N trials (quick looks; 1 <= N <= evaluation.trials).")
@click.option("--jobs", type=click.IntRange(min=1), default=None, metavar="N",
              help="Trials in N worker processes (default: the CPU count; the twin only, the real robot runs serially); "
                   "the same episodes.csv as a serial run.")
def reproduce(experiment_id, backend, checkpoints, with_shipped, seeds, out, train_first, episodes, jobs) -> None:
    """Rebuild a paper table or figure by its ID or file (runs what is missing, then reports)."""
    from actionbench.plugins.report.reproduce import reproduce_command

    reproduce_command(experiment_id, backend, checkpoints, seeds, out, train_first, episodes, with_shipped=with_shipped,
                      jobs=jobs)


@main.command("final-eval")
@click.argument("experiment_id")
@click.option("--action-space", "action_spaces", multiple=True, help="Only these action spaces (repeatable; default: all).")
@click.option("--policy", type=click.Path(path_type=Path), default=None,
              help="An exported policy, checkpoint or run folder (default: each action space's shipped policy).")
@click.option("--seed", type=click.IntRange(min=0), default=None, help="The policy's training seed (default: read from the policy).")
@click.option("--worlds", type=click.IntRange(min=1), default=None, help="Evaluation worlds per reset key (default: ppo.num_eval_envs, 1024).")
@click.option("--out", type=click.Path(path_type=Path), default=Path("results"), show_default=True)
@click.option("--summaries", "summaries_files", type=click.Path(path_type=Path), multiple=True,
              help="Write the tables from this final-eval.json (measured elsewhere) instead of evaluating; repeatable: "
                   "a later file's rows replace an earlier file's rows of the same action space.")
@click.option("--measured-on", "measured", default=None, metavar="TEXT",
              help="Where the summaries were measured, for the table's title (default: what they record).")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a config field (e.g. ppo.eval_episode_steps for a quick look).")
def final_eval(experiment_id, action_spaces, policy, seed, worlds, out, summaries_files, measured, overrides) -> None:
    """Final deterministic evaluation of trained policies: their seed's held-out worlds, free starts, two reset keys."""
    from actionbench.plugins.report.final_eval_table import final_eval_command

    final_eval_command(experiment_id, action_spaces, policy, seed, worlds, out, summaries_files, overrides, measured)


@main.command()
@click.argument("experiment_id")
@click.option("--action-space", "action_space", required=True, help="The action space whose policy to ablate.")
@click.option("--checkpoint", type=click.Path(path_type=Path), default=None,
              help="A policy file or checkpoint (default: the shipped policy of the task and action space).")
@click.option("--episodes", type=click.IntRange(min=1), default=None, help="The first N start poses (default: all of the protocol's).")
@click.option("--no-sim", is_flag=True, help="Twin variants only (the sim backend compiles MJX first).")
@click.option("--variant", "variants", type=click.IntRange(min=0), multiple=True, metavar="I",
              help="Only this variant, by its 0-based place in the list (repeatable; see docs/findings.md).")
@click.option("--out", type=click.Path(path_type=Path), default=Path("results"), show_default=True)
def ablate(experiment_id, action_space, checkpoint, episodes, no_sim, variants, out) -> None:
    """Where a policy's sim-to-twin gap comes from: the protocol's trials with one difference taken away at a time."""
    from actionbench.plugins.report.ablation import ablate_command

    ablate_command(experiment_id, action_space, checkpoint, episodes, no_sim, variants, out)


@main.command()
@click.argument("experiment_id")
@click.option("--results", type=click.Path(path_type=Path), default=Path("results"), show_default=True)
@click.option("--out", type=click.Path(path_type=Path), default=None, help="Report folder (default: RESULTS/ID/report).")
@click.option("--partial", is_flag=True, help="Include unfinished training runs in learning curves (noted in the report).")
def report(experiment_id, results, out, partial) -> None:
    """Write tables (Markdown, LaTeX, CSV) and figures (PNG, PDF) from results."""
    from actionbench.plugins.report.report import report_command

    report_command(experiment_id, results, out, partial=partial)


@main.command()
@click.argument("experiment_id")
@click.option("--engine", type=click.Choice(["local", "ray"]), default="local", show_default=True)
@click.option("--address", default=None, help="Ray cluster address (default: start a local one).")
@click.option("--out", type=click.Path(path_type=Path), default=Path("results"), show_default=True)
@click.option("--retries", type=click.IntRange(min=0), default=1, show_default=True)
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE")
@click.option("--action-space", "action_spaces", multiple=True, help="Only these action spaces (repeatable).")
@click.option("--cpus-per-run", type=float, default=None, help="Ray: CPUs per run when the cluster has no GPUs.")
@click.option("--worker-out", default=None, help="Ray: results folder on the workers (copied back when the driver cannot see it).")
@click.option("--batch-seeds", "batch_seeds", type=click.IntRange(min=1), default=1, show_default=True, metavar="K",
              help="Local engine: train K seeds of an action space at a time in one process, their worlds in one env.")
def sweep(experiment_id, engine, address, out, retries, overrides, action_spaces, cpus_per_run, worker_out, batch_seeds) -> None:
    """Run every (task, action space, seed) of an experiment, locally or on Ray."""
    from actionbench.plugins.training.sweep import sweep_command

    sweep_command(experiment_id, engine, address, out, retries, list(overrides), action_spaces, cpus_per_run, worker_out,
                  batch_seeds=batch_seeds)


@main.command("render-grid")
@click.argument("task")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--out", type=click.Path(path_type=Path), default=None)
@click.option("--experiment", default=None, help="Experiment whose randomizers to use (default: fig-pick-sim / fig-push-sim).")
def render_grid(task, seed, out, experiment) -> None:
    """Save a PNG grid of 16 domain-randomized wrist-camera images."""
    from actionbench.plugins.randomizers.grid import render_grid_command

    render_grid_command(task, seed, out, experiment)


@main.command()
@click.argument("sources", nargs=-1, required=True, type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--into", type=click.Path(file_okay=False, path_type=Path), default=Path("results"), show_default=True, help="Results tree to merge into.")
def merge(sources, into) -> None:
    """Copy finished runs of several results trees (e.g. one per machine) into one."""
    from actionbench.plugins.training.sweep import merge_command

    merge_command(sources, into)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
