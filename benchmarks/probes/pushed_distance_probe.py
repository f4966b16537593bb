"""Per-world pushed distance of a shipped push policy in batched MJX (a diagnostic).

    python benchmarks/probes/pushed_distance_probe.py --action-space ee_pose_increment --worlds 8 --steps 100
    python3 benchmarks/probes/pushed_distance_probe.py --worlds 1024 --steps 200        # on the GPU

Why it exists: it prints what the training evaluation sums over an episode
(``eval/episode_pushed_distance``), world by world: each world's summed planar cuboid
displacement, its largest single step, its episode length and where the cuboid is now, from
the training evaluation's kind of starts (random draws of the initial-state distribution,
held-out DR worlds) with the policy run deterministically. It was written when the push
records' means (2e-11 to 7e-5 m per episode, read at first as metres because they were cut
to eight characters) looked at odds with protocol trials (0.000 m); they agree. It also
prints each world's net planar displacement (start to end of its episode): the pushed
distance is a path length (the paper's "aggregate displacement"), so a cuboid shaken back
and forth adds to it without going anywhere, and the ratio of the two tells them apart.
Saves JSON under benchmarks/results/.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/_common.py

from _common import device_name, save  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--action-space", default="ee_pose_increment")
    ap.add_argument("--worlds", type=int, default=8)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0, help="training seed whose held-out eval worlds are used")
    a = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp
    import numpy as np

    from actionbench.core.experiments import load_experiment
    from actionbench.plugins.backends.env_spec import make_env_spec
    from actionbench.plugins.backends.mjx_env import MJXEnv
    from actionbench.plugins.backends.sim_eval import act_each
    from actionbench.plugins.randomizers.model_dr import dr_key
    from actionbench.plugins.report.reproduce import make_policy, trained_runs
    from actionbench.plugins.training.run import EVAL_DR_OFFSET

    cfg, _ = load_experiment("fig-push-sim")
    run = next(r for r in trained_runs(load_experiment("table-real-push")[0], "shipped", None)[0]
               if r.action_space == a.action_space)
    spec = make_env_spec(cfg, a.action_space)
    policy = make_policy(run, spec)
    n = a.worlds
    env = MJXEnv(spec, n, render=True, dr_key=dr_key(a.seed + EVAL_DR_OFFSET))  # the trainer's held-out eval worlds
    st = env._reset_jit(jax.random.split(jax.random.PRNGKey(a.seed), n))
    start = np.asarray(env._scene(st.pipeline_state).box_pos)[:, :2].copy()
    end = start.copy()  # each world's cuboid where its first episode ends (the env resets it then)
    total, biggest, steps = np.zeros(n), np.zeros(n), np.zeros(n, int)
    diverged = np.zeros(n)
    active = np.ones(n, bool)
    for _ in range(a.steps):
        act = act_each(policy, st.obs, n)
        st = env._step_jit(st, jnp.asarray(act, jnp.float32))
        step = np.where(active, np.asarray(st.metrics["pushed_distance"]), 0.0)
        total += step
        biggest = np.maximum(biggest, step)
        diverged += np.where(active, np.asarray(st.metrics["physics_diverged"]), 0.0)
        steps += active
        done = np.asarray(st.done) > 0
        # a world that ends is reset inside the step, so its end position is the one before
        if (active & ~done).any():
            now = np.asarray(env._scene(st.pipeline_state).box_pos)[:, :2]
            end = np.where((active & ~done)[:, None], now, end)
        active &= ~done
    print(f"{a.action_space}: {n} worlds, {a.steps} steps on {device_name()}")
    print(f"pushed distance per world (m): mean {total.mean():.4f}, median {np.median(total):.4f}, max {total.max():.4f}")
    print(f"largest single step (m): max {biggest.max():.4f}; worlds with a step > 5 cm: {int((biggest > 0.05).sum())}")
    print(f"episode length: mean {steps.mean():.1f}; diverged worlds: {int(diverged.sum())}")
    net = np.linalg.norm(end - start, axis=1)
    print(f"net displacement per world (m, start to end of its episode): mean {net.mean():.4f}, median {np.median(net):.4f}, "
          f"max {net.max():.4f}; path / net: {total.sum() / max(net.sum(), 1e-12):.1f}")
    for cut in (0.01, 0.1, 1.0):
        print(f"worlds with > {cut:g} m: {int((total > cut).sum())}, holding {total[total > cut].sum() / max(total.sum(), 1e-12):.1%} of the total")
    box = np.asarray(env._scene(st.pipeline_state).box_pos)
    worst = np.argsort(-total)[:5]
    print("largest worlds (index: distance m, net displacement m, largest step m, steps, cuboid position now):")
    for i in worst:
        print(f"  {i}: {total[i]:.4f}, {net[i]:.4f}, {biggest[i]:.4f}, {steps[i]}, {np.round(box[i], 3).tolist()}")
    path = save(f"pushed_distance_probe-{a.action_space}", {
        "device": device_name(), "action_space": a.action_space, "worlds": n, "steps": a.steps, "policy": str(run.checkpoint),
        "per_world_distance_m": total.tolist(), "per_world_largest_step_m": biggest.tolist(),
        "per_world_steps": steps.tolist(), "diverged_worlds": int(diverged.sum()), "per_world_net_displacement_m": net.tolist(),
        "final_box_pos": box.tolist()})
    print("saved", path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
