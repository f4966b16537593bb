"""``actionbench ablate``: where one policy's sim-to-twin gap comes from.

The protocol's trials, rerun with one difference between the sim backend and the twin taken
away at a time, all on the same start poses with the same policy:

    actionbench ablate table-real-pick --action-space ee_pose_velocity
    actionbench ablate table-real-push --action-space joint_velocity --episodes 4 --no-sim

The reproduce tables run a policy on the sim backend with its *training* action space, and
on the twin (and the real robot) with the *evaluation's* action scale (the paper's "Real"
column, e.g. xdot 0.05 -> 0.01) and increments added to the *measured* pose, as the paper's
robot code does; the twin also adds a command latency, a camera latency and its own
controllers. So a policy that works on one and not the other may fail for any of those
reasons. The variants (:data:`TWIN_VARIANTS`, :data:`SIM_VARIANTS`):

  twin (protocol)                      the table's row
  twin, training scale                 the training action scale, still the measured base
  twin, training scale and base        ... and the training base (the integrated target), where the space has one
  twin, training action space, no latencies   ... and command_latency_s = camera_latency_s = 0
  twin, ..., sim's actuators           ... and the twin's joint controllers given the sim's
                                       actuator gains (position kp/kv, velocity kv) with the
                                       model's passive joint damping left on (40 N m s/rad on
                                       joints 1-4, 2 on 5-7): the sim's actuator dynamics
  twin (protocol), sim's actuators     the protocol with only the actuators changed
  twin, training action space, sim's actuators   ... with the latencies kept
  sim, protocol action space           the sim backend with the twin's action scale and base
  sim (training action space)          the ``--backend sim`` row

Why the actuators: in the reference's sim model a joint velocity command meets the velocity
actuator's gain and the joint's passive damping, so it settles at kv / (kv + d) of its target
(1/3 on joints 1-2, 1/11 on joints 3-4, 1/2 on 5-7); the twin, like the robot's own
controller, tracks the target (docs/deviations.md). What stays different in the last twin row
is the twin itself (1 kHz controllers evaluated in Python, a 640x480 camera image resized by
the real pipeline instead of the 64x64 batch render, MuJoCo C instead of MJX-Warp, blocking
gripper calls, torque clipping).

Writes ``<out>/<ID>/report/ablation-<action space>.{md,tex,csv}`` (one row per variant) and
``ablation-<action space>.json`` (each variant's summary and trials, the policy's sha256,
provenance). CPU: ~10 s per twin trial, ~15 s per sim trial (2 cores). Findings it backs:
docs/findings.md, "Where the sim-to-twin gap comes from".
"""

from __future__ import annotations

import collections
import contextlib
import json
import statistics
import time
from pathlib import Path

from actionbench.core.errors import ActionbenchError

NO_LATENCY = ["evaluation.backend.command_latency_s=0.0", "evaluation.backend.camera_latency_s=0.0"]
#: (name, backend, action space taken from: "protocol" | "scale" | "training", no latencies, sim's actuators)
TWIN_VARIANTS = [
    ("twin (protocol)", "twin", "protocol", False, False),
    ("twin, training scale", "twin", "scale", False, False),
    ("twin, training scale and base", "twin", "training", False, False),
    ("twin, training action space, no latencies", "twin", "training", True, False),
    ("twin, training action space, no latencies, sim's actuators", "twin", "training", True, True),
    # the sim's actuators with the protocol's action space, and with the training one but the latencies kept
    ("twin (protocol), sim's actuators", "twin", "protocol", False, True),
    ("twin, training action space, sim's actuators", "twin", "training", False, True),
]
SIM_VARIANTS = [
    ("sim, protocol action space", "sim", "protocol", False, False),
    ("sim (training action space)", "sim", "training", False, False),
]
ALL_VARIANTS = TWIN_VARIANTS + SIM_VARIANTS


def sim_actuator_overrides(cfg) -> list[str]:
    """The twin's joint controllers with the sim actuators' gains (``robot.*_actuator``)."""
    def tup(v):
        return "[" + ", ".join(f"{x:g}" for x in v) + "]"

    pos, vel = cfg.robot.position_actuator, cfg.robot.velocity_actuator
    return [f"evaluation.backend.impedance_k={tup(pos.kp)}", f"evaluation.backend.impedance_d={tup(pos.kv)}",
            f"evaluation.backend.velocity_kv={tup(vel.kv)}"]


@contextlib.contextmanager
def passive_joint_damping(keep: bool):
    """Leave the model's passive arm joint damping on in the twin (it removes it, as the
    robot's controller compensates its friction) while the block runs."""
    from actionbench.plugins.backends.twin_io import TwinRobotIO

    old = TwinRobotIO.arm_passive_damping
    TwinRobotIO.arm_passive_damping = None if keep else old
    try:
        yield
    finally:
        TwinRobotIO.arm_passive_damping = old


def variant_spec(cfg, space: str, which: str):
    """The env spec of one variant: the protocol's (evaluation scale + measured base:
    ``protocol_env_spec`` for the twin), the training one (``protocol_env_spec`` for the sim
    backend), or the protocol's without its evaluation scale for ``space`` (the training
    scale with the measured base)."""
    from .reproduce import protocol_env_spec

    if which == "scale":
        ev = cfg.evaluation
        scales = {k: v for k, v in ev.action_scales.items() if k != space}
        cfg = cfg.model_copy(update={"evaluation": ev.model_copy(update={"action_scales": scales})})
    elif which not in ("protocol", "training"):
        raise ValueError(f"unknown action space variant {which!r}")
    return protocol_env_spec(cfg, space, "sim" if which == "training" else "twin")


def summarize(rows: list[dict], task_kind: str) -> dict:
    """One variant's trials: their count, endings, and median and mean of each metric."""
    def col(name):
        return [float(r[name]) for r in rows if r.get(name) not in (None, "")]

    out = {"trials": len(rows), "terminations": dict(collections.Counter(r["termination"] for r in rows))}
    for name in ("success", "pushed_distance_m", "net_displacement_m", "cube_collision_steps", "failed_grasps", "jerk_mean"):
        vals = col(name)
        if vals:
            out[f"{name}_median"] = statistics.median(vals)
            out[f"{name}_mean"] = statistics.fmean(vals)
    out["headline"] = "success_mean" if task_kind == "PandaPickCuboid" else "pushed_distance_m_median"
    return out


def select_variants(indices=None, no_sim: bool = False) -> list[tuple]:
    """The variants to run: all, the twin ones only (``no_sim``), or those at ``indices``
    (0-based places in :data:`ALL_VARIANTS`)."""
    if indices:
        bad = [i for i in indices if not 0 <= i < len(ALL_VARIANTS)]
        if bad:
            raise ActionbenchError(f"--variant {bad[0]}: there are {len(ALL_VARIANTS)} variants, 0-{len(ALL_VARIANTS) - 1}")
        return [v for i, v in enumerate(ALL_VARIANTS) if i in set(indices)]
    return TWIN_VARIANTS + ([] if no_sim else SIM_VARIANTS)


def run_ablation(cfg, cfg_path, run, variants, episodes, say=print) -> list[dict]:
    """Each variant's protocol trials of ``run``'s policy: ``[{"summary", "episodes"}]``."""
    from actionbench.core.config import load_config

    from .reproduce import backend_for, make_policy

    space = run.action_space
    results = []
    for name, backend_name, which, no_latency, sim_actuators in variants:
        overrides = (NO_LATENCY if no_latency else []) + (sim_actuator_overrides(cfg) if sim_actuators else [])
        vcfg = load_config(cfg_path, overrides) if overrides else cfg
        spec = variant_spec(vcfg, space, which)
        backend = backend_for(vcfg, backend_name)
        policy = make_policy(run, spec)
        rows, t0 = [], time.perf_counter()
        with passive_joint_damping(keep=sim_actuators):
            backend.run_episodes(spec, policy, episodes, rows.append)
        s = summarize(rows, cfg.task.kind)
        s.update(variant=name, backend=backend_name, action_space_from=which, overrides=overrides,
                 passive_joint_damping="removed" if backend_name == "twin" and not sim_actuators else "model's",
                 scale=spec.action_space.params.scale, base=getattr(spec.action_space.params, "base", None),
                 wall_s=time.perf_counter() - t0)
        results.append({"summary": s, "episodes": rows})
        say(f"{name}: {s['headline']} = {s.get(s['headline'], float('nan')):.3f} ({len(rows)} trials, {s['wall_s']:.0f} s)")
    return results


def ablation_table(cfg, space: str, summaries: list[dict], *, manifest: str):
    """The variants as one report table (Markdown, LaTeX, CSV)."""
    from actionbench.core.config import config_hash

    from .labels import row_label
    from .tables import Cell, Column, Table

    pick = cfg.task.kind == "PandaPickCuboid"
    cols = [Column("variant", "Variant", align="l"), Column("scale", "Action scale"), Column("base", "Base"),
            Column("trials", "Trials")]
    if pick:
        cols.append(Column("success", "Success [%]", numbers=("mean",)))
    else:
        cols += [Column("path", "Cuboid path [m] (median)", numbers=("median",)),
                 Column("net", "Net displacement [m] (median)", numbers=("median",))]
    cols += [Column("contact", "Cuboid contact [steps] (median)", numbers=("median",)),
             Column("grasps", "Failed grasps (mean)", numbers=("mean",)),
             Column("jerk", "Jerk [rad/s³] (median)", numbers=("median",)),
             Column("endings", "Endings", align="l")]

    def num(s, key, fmt, field):
        v = s.get(key)
        return Cell("–") if v is None else Cell(format(v, fmt), {field: v})

    rows = []
    for s in summaries:
        row = {"variant": s["variant"], "scale": f"{s['scale']:g}", "base": str(s["base"] or "–"), "trials": str(s["trials"])}
        if pick:
            v = s.get("success_mean")
            row["success"] = Cell("–") if v is None else Cell(f"{100 * v:.1f}", {"mean": v})
        else:
            row["path"] = num(s, "pushed_distance_m_median", ".3f", "median")
            row["net"] = num(s, "net_displacement_m_median", ".3f", "median")
        row["contact"] = num(s, "cube_collision_steps_median", ".1f", "median")
        row["grasps"] = num(s, "failed_grasps_mean", ".2f", "mean")
        row["jerk"] = num(s, "jerk_mean_median", ".1f", "median")
        row["endings"] = ", ".join(f"{k} {n}" for k, n in sorted(s["terminations"].items()))
        rows.append(row)
    notes = [f"{row_label(space)} policy, the protocol's start poses; one difference between the sim backend and "
             "the twin taken away per row (docs/findings.md, 'Where the sim-to-twin gap comes from')."]
    return Table(f"ablation-{space}", f"{cfg.id}: sim-to-twin gap of {row_label(space)}, one difference at a time",
                 cols, rows, config_hash(cfg), manifest, notes)


def ablate_command(experiment_id: str, action_space: str, checkpoint: Path | None, episodes: int | None,
                   no_sim: bool, variant_indices, out: Path) -> Path:
    """Run the ablation and write its table and JSON into ``<out>/<ID>/report/``; returns the
    Markdown table's path."""
    import click

    from actionbench.core.experiments import load_experiment
    from actionbench.core.provenance import atomic_write_text, manifest
    from actionbench.plugins.backends.episode_loop import start_poses
    from actionbench.plugins.training.checkpoints import resolve_source, source_sha256

    from .reproduce import PolicyRun, trained_runs
    from .results_io import display_path
    from .tables import write_table

    cfg, cfg_path = load_experiment(experiment_id)
    if cfg.evaluation is None:
        raise ActionbenchError(f"{experiment_id}: not an evaluation experiment (try table-real-pick or table-real-push)")
    if checkpoint is not None:
        if not Path(checkpoint).exists():
            raise ActionbenchError(f"{checkpoint}: no such policy file")
        run = PolicyRun(f"{action_space}-file", action_space, None, Path(checkpoint), "checkpoint")
    else:
        shipped = [r for r in trained_runs(cfg, "shipped", None)[0] if r.action_space == action_space]
        if not shipped:
            raise ActionbenchError(f"{experiment_id}: no shipped policy for {action_space!r} (pass --checkpoint)")
        run = shipped[0]
    variants = select_variants(variant_indices, no_sim)
    poses = start_poses(cfg)[:episodes] if episodes else start_poses(cfg)
    click.echo(f"ablate {experiment_id} {action_space}: {len(variants)} variants x {len(poses)} trials", err=True)
    results = run_ablation(cfg, cfg_path, run, variants, poses, say=lambda m: click.echo(m, err=True))
    report = Path(out) / cfg.id / "report"
    json_path = report / f"ablation-{action_space}.json"
    # the policy file's hash, not only its path: a commit alone does not say which policy ran
    # when a shipped file was replaced in a tree not yet committed
    payload = manifest(cfg, cfg_path, action_space=action_space,
                       policy=display_path(resolve_source(run.checkpoint)), policy_sha256=source_sha256(run.checkpoint),
                       trials=len(poses), variants=results)
    atomic_write_text(json_path, json.dumps(payload, indent=1, default=str) + "\n")
    table = ablation_table(cfg, action_space, [r["summary"] for r in results], manifest=display_path(json_path))
    paths = write_table(table, report)
    md = paths[f"{table.name}.md"]
    click.echo(md.read_text())
    click.echo(f"ablation table: {md} (also .tex, .csv); trials: {json_path}")
    return md
