"""How far the twin's protocol trials depend on the CPU's floating point, for one policy.

The twin (MuJoCo C physics, rendering, controllers) gives the same trials on any x86-64
machine for a policy without a network (the scripted pick); a learned policy's actions come
from XLA's CPU code, which XLA compiles for the instructions the CPU has (FMA, vector width).
Last-bit differences in the actions then grow over a contact-rich trial, so two CPUs can give
different outcomes for the same shipped policy and start pose. This script runs
``actionbench eval EXP --backend twin --action-space A`` once per instruction-set cap
(``XLA_FLAGS=--xla_cpu_max_isa=...``; ``native`` is no cap), each in its own process, and
prints per cap the successes, the mean jerk, and how many trials end otherwise than under
``native``. Writes ``benchmarks/results/twin_float_sensitivity-<space or policy>-cpu.json``; it asserts
nothing: read it as the spread to expect from one machine to another.

    python benchmarks/probes/twin_float_sensitivity.py --action-space joint_velocity [--isa native AVX2 AVX SSE4_2]
    python benchmarks/probes/twin_float_sensitivity.py --action-space ee_pose_increment --policy scripted_pick   # the control
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/_common.py
from _common import save, table  # noqa: E402
from twin_throughput import cpu_model  # noqa: E402

ISAS = ["native", "AVX2", "AVX", "SSE4_2"]


def xla_flags(existing: str, isa: str) -> str:
    """``existing`` XLA flags with the instruction-set cap set to ``isa`` (none for native)."""
    flags = [f for f in existing.split() if not f.startswith("--xla_cpu_max_isa")]
    if isa != "native":
        flags.append(f"--xla_cpu_max_isa={isa}")
    return " ".join(flags)


def run_eval(experiment: str, space: str, policy: str | None, isa: str, out: Path) -> tuple[dict, float]:
    """One ``actionbench eval`` in its own process: (its episode table as ``read_episodes`` gives it, wall s)."""
    from actionbench.plugins.report.results_io import read_episodes

    env = dict(os.environ)
    env["XLA_FLAGS"] = xla_flags(env.get("XLA_FLAGS", ""), isa)
    env.pop("ACTIONBENCH_JAX_CACHE", None)  # each cap compiles its own code, never a cached one
    cmd = [sys.executable, "-c", "from actionbench.core.cli import main; main()", "eval", experiment,
           "--backend", "twin", "--action-space", space, "--out", str(out)] + (["--policy", policy] if policy else [])
    t = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if r.returncode != 0:
        sys.exit(f"{' '.join(cmd)} (XLA_FLAGS={env['XLA_FLAGS']!r}) failed:\n{r.stderr[-2000:]}")
    [episodes] = list(out.glob(f"{experiment}/eval/twin/*/episodes.csv"))
    return read_episodes(episodes), wall


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--experiment", default="table-real-pick")
    ap.add_argument("--action-space", default="joint_velocity")
    ap.add_argument("--policy", default=None,
                    help="a registered policy instead of the shipped checkpoint (scripted_pick: the control, no network)")
    ap.add_argument("--isa", nargs="+", default=ISAS,
                    help="caps for XLA's CPU code (native = none); the first is the reference")
    args = ap.parse_args(argv)

    name = args.policy or args.action_space
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for isa in args.isa:
            print(f"{name} on the twin, XLA capped at {isa} ...", flush=True)
            runs[isa] = run_eval(args.experiment, args.action_space, args.policy, isa, Path(tmp) / isa)

    def outcomes(eps):
        return list(zip(eps["success"], eps["termination"]))

    ref = outcomes(runs[args.isa[0]][0])
    rows = []
    for isa, (eps, wall) in runs.items():
        mine = outcomes(eps)
        rows.append({
            "XLA CPU cap": isa,
            "successes": f"{int(eps['success'].sum())}/{len(mine)}",
            "mean jerk": f"{eps['jerk_mean'].mean():.3f}",
            f"trials ending otherwise than {args.isa[0]}": sum(a != b for a, b in zip(mine, ref)),
            "wall s": wall,
            "outcomes": " ".join("S" if ok else term[:1] for ok, term in mine),
        })
    cols = list(rows[0])
    print(table(rows, cols))
    print("outcomes per trial: S success, t timeout, f failed grasps, w workspace, ...")
    path = save(f"twin_float_sensitivity-{name}", {
        "device": "cpu", "cpu_model": cpu_model(), "cpu_count": os.cpu_count(),
        "experiment": args.experiment, "action_space": args.action_space, "policy": name, "rows": rows,
        "episodes": {isa: {c: v if isinstance(v, list) else v.tolist() for c, v in eps.items()}
                     for isa, (eps, _) in runs.items()},
    })
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
