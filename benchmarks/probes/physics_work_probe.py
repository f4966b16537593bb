"""How much physics work each action space's env step asks for, with zero and uniform actions.

    python benchmarks/probes/physics_work_probe.py                  # 4 worlds, 30 env steps, every space
    python benchmarks/probes/physics_work_probe.py --worlds 8 --steps 40

Why: ``env_throughput.py --compare-action-spaces`` times the env step of each action space,
and the time of MJX-Warp's kernels depends on the state (contacts, constraint rows, solver
iterations), while the action spaces' own code (``plugins/action_spaces/``: closed-form IK,
no loops or control flow that depends on values) costs the same for any action. So a timing
difference between two spaces with the *same* physics work is the action space's compute or noise.
This probe counts that work on the same env (``MJXEnv``, the experiment's randomizers,
seed 0's worlds): after each env step, the solver iterations and constraint rows of its last
physics substep and the contacts, and how far the final ``qpos`` (arm, fingers, cuboid)
is from joint velocity's under the same kind of actions. CPU is enough (about 2.5 min with
the compiles on 2 cores). Prints a table and saves
``benchmarks/results/physics_work_probe-<device>.json``. Never asserts.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/_common.py

from _common import device_name, save, table  # noqa: E402
from env_throughput import make_actions, per_step  # noqa: E402


def probe(env, actions, steps: int) -> dict:
    """Per-step physics work of ``steps`` env steps from seed 0's reset; ``actions`` as
    :func:`env_throughput.make_actions` returns them (the first, the warm-up's, is skipped
    so that the steps are the ones ``env_throughput.timed`` times)."""
    import jax
    import numpy as np

    acts = per_step(actions, steps)
    st = env._reset_jit(jax.random.split(jax.random.PRNGKey(0), env.num_worlds))
    niter, nefc, nacon = [], [], []
    for i in range(steps):
        st = env._step_jit(st, acts[i + 1])
        d = st.pipeline_state
        niter.append(np.asarray(d.solver_niter))
        nefc.append(np.asarray(d.nefc))
        nacon.append(np.asarray(d._impl.nacon))  # MJX-Warp counts contacts over all worlds
    niter, nefc = np.stack(niter), np.stack(nefc)
    return {
        "solver_iterations_mean": float(niter.mean()), "solver_iterations_max": int(niter.max()),
        "constraint_rows_mean": float(nefc.mean()), "constraint_rows_max": int(nefc.max()),
        "contacts_per_world_mean": float(np.mean(nacon)) / env.num_worlds,
        "_qpos": np.asarray(st.pipeline_state.qpos),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", type=int, default=4)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--experiment", default="fig-pick-sim")
    args = ap.parse_args(argv)

    import numpy as np

    from actionbench.core.experiments import load_experiment
    from actionbench.core.provenance import git_sha, package_versions
    from actionbench.plugins.backends.env_spec import make_env_spec
    from actionbench.plugins.backends.mjx_env import MJXEnv

    cfg, _ = load_experiment(args.experiment)
    rows, qpos = [], {}
    for space in [x.kind for x in cfg.action_spaces]:
        env = MJXEnv(make_env_spec(cfg, space), args.worlds, render=False)
        for kind in ("zero", "uniform"):
            r = probe(env, make_actions(kind, args.worlds, env.action_size, args.steps), args.steps)
            qpos[(space, kind)] = r.pop("_qpos")
            rows.append({"action_space": space, "actions": kind, **r})
            print(table(rows[-1:], list(rows[-1])), flush=True)
        del env
    ref = "joint_velocity" if any(r["action_space"] == "joint_velocity" for r in rows) else rows[0]["action_space"]
    for r in rows:
        a = qpos[(r["action_space"], r["actions"])]
        b = qpos[(ref, r["actions"])]
        r[f"qpos_max_abs_diff_vs_{ref}"] = float(np.max(np.abs(a - b)))
    cols = list(rows[0])
    payload = {"device": device_name(), "git_sha": git_sha(), "packages": package_versions(),
               "experiment": args.experiment, "worlds": args.worlds, "steps": args.steps, "rows": rows,
               "note": "per env step: the last physics substep's solver iterations and constraint rows (nefc), "
                       "contacts per world; qpos diff = the final qpos (arm, fingers, cuboid) against the reference "
                       "space's with the same kind of actions"}
    print(f"\n# physics work per env step on {payload['device']} ({args.worlds} worlds, {args.steps} steps)\n")
    print(table(rows, cols))
    print("saved", save("physics_work_probe", payload))


if __name__ == "__main__":
    main()
