"""Where one policy's sim-to-twin gap comes from: the protocol's trials with one difference
between the sim backend and the twin taken away at a time.

    python benchmarks/transfer_gap_ablation.py --experiment table-real-push --action-space ee_pose_velocity
    python benchmarks/transfer_gap_ablation.py --experiment table-real-pick --action-space ee_pose_velocity --episodes 6

The reproduce tables run a policy on the sim backend with its *training* action space, and
on the twin (and the real robot) with the *evaluation's* action scale (the paper's "Real"
column, e.g. xdot 0.05 -> 0.01) and increments added to the *measured* pose, as the
paper's robot code does; the twin also adds a command latency, a camera latency and its
own controllers. So a policy that works on one and not the other may fail for any of those
reasons. The variants, all on the same start poses with the same policy:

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
  sim (training action space)          the `--backend sim` row

Why the actuators: in the reference's sim model a joint velocity command meets the
velocity actuator's gain and the joint's passive damping, so it settles at kv / (kv + d)
of its target (1/3 on joints 1-2, 1/11 on joints 3-4, 1/2 on 5-7); the twin, like the
robot's own controller, tracks the target (docs/deviations.md). What stays different in
the last twin row is the twin itself (1 kHz controllers evaluated in Python, a 640x480
camera image resized by the real pipeline instead of the 64x64 batch render, MuJoCo C
instead of MJX-Warp, blocking gripper calls, torque clipping). Prints a Markdown table per variant and saves JSON (benchmarks/results/, or
$ACTIONBENCH_BENCH_OUT). CPU: ~10 s per twin trial, ~15 s per sim trial (2 cores).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from _common import device_name, save, slug, table  # noqa: E402

REPO = Path(__file__).resolve().parents[1]  # committed JSON names the policy relative to the repo

NO_LATENCY = ["evaluation.backend.command_latency_s=0.0", "evaluation.backend.camera_latency_s=0.0"]
TWIN_VARIANTS = [
    # (name, backend, action space taken from: "protocol" | "scale" | "training", no latencies, sim's actuators)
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
    from actionbench.plugins.report.reproduce import protocol_env_spec

    if which == "scale":
        ev = cfg.evaluation
        scales = {k: v for k, v in ev.action_scales.items() if k != space}
        cfg = cfg.model_copy(update={"evaluation": ev.model_copy(update={"action_scales": scales})})
    elif which not in ("protocol", "training"):
        raise ValueError(f"unknown action space variant {which!r}")
    return protocol_env_spec(cfg, space, "sim" if which == "training" else "twin")


def summarize(rows: list[dict], task_kind: str) -> dict:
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--experiment", default="table-real-push")
    ap.add_argument("--action-space", default="ee_pose_velocity")
    ap.add_argument("--checkpoint", default=None, help="A policy file (default: the shipped policy of the task and space).")
    ap.add_argument("--episodes", type=int, default=None, help="The first N start poses (default: all of the protocol's).")
    ap.add_argument("--no-sim", action="store_true", help="Twin variants only (the sim backend compiles MJX first).")
    ap.add_argument("--variants", type=int, nargs="+", default=None, metavar="I",
                    help="Only these variants, by their 0-based place in the list above.")
    args = ap.parse_args(argv)

    from actionbench.core.config import load_config
    from actionbench.core.experiments import load_experiment
    from actionbench.core.provenance import git_sha, package_versions
    from actionbench.plugins.backends.episode_loop import start_poses
    from actionbench.plugins.report.reproduce import PolicyRun, backend_for, make_policy, trained_runs
    from actionbench.plugins.report.results_io import display_path
    from actionbench.plugins.training.checkpoints import resolve_source, source_sha256

    cfg, cfg_path = load_experiment(args.experiment)
    if args.checkpoint:
        run = PolicyRun(f"{args.action_space}-file", args.action_space, None, Path(args.checkpoint), "checkpoint")
    else:
        shipped = [r for r in trained_runs(cfg, "shipped", None)[0] if r.action_space == args.action_space]
        if not shipped:
            raise SystemExit(f"{args.experiment}: no shipped policy for {args.action_space!r}")
        run = shipped[0]
    episodes = start_poses(cfg)[: args.episodes] if args.episodes else start_poses(cfg)
    variants = TWIN_VARIANTS + ([] if args.no_sim else SIM_VARIANTS)
    if args.variants is not None:
        variants = [v for i, v in enumerate(TWIN_VARIANTS + SIM_VARIANTS) if i in set(args.variants)]
    results = []
    for name, backend_name, which, no_latency, sim_actuators in variants:
        overrides = (NO_LATENCY if no_latency else []) + (sim_actuator_overrides(cfg) if sim_actuators else [])
        vcfg = load_config(cfg_path, overrides) if overrides else cfg
        spec = variant_spec(vcfg, args.action_space, which)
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
        print(table([s], ["variant", "scale", "base", "trials", s["headline"], "net_displacement_m_median",
                          "cube_collision_steps_median", "failed_grasps_mean", "jerk_mean_median", "wall_s"]), flush=True)
    # the file's hash, not only its path: git_sha alone does not say which policy ran when a
    # shipped file was replaced in a tree not yet committed
    payload = {"experiment": args.experiment, "action_space": args.action_space,
               "policy": display_path(resolve_source(run.checkpoint), base=REPO), "policy_sha256": source_sha256(run.checkpoint),
               "trials": len(episodes), "git_sha": git_sha(), "packages": package_versions(), "device": device_name(),
               "variants": results}
    cols = ["variant", "scale", "base", "trials", "success_mean", "pushed_distance_m_median", "net_displacement_m_median",
            "cube_collision_steps_median", "failed_grasps_mean", "jerk_mean_median", "terminations"]
    print(f"\n# {args.experiment}, {args.action_space}: sim-to-twin gap, one difference at a time\n")
    print(table([r["summary"] for r in results], cols))
    print("saved", save(f"transfer_gap_ablation-{args.experiment}-{slug(args.action_space)}", payload))


if __name__ == "__main__":
    main()
