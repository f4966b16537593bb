"""Scripted press-and-push on the randomized push worlds: is the cuboid ever shot away?

    python benchmarks/probes/push_contact_probe.py                       # the randomizers as they are
    python benchmarks/probes/push_contact_probe.py --stale-derived-masses  # as the reference's DR left them

PandaPushCuboid (``fig-push-sim``, every randomizer on, seed 0's worlds), pose-increment
actions on MJX-Warp: the cuboid is placed 8 cm in front of the TCP, the TCP goes down to
3 cm (a proportional step, clipped), then forward at 1.5 cm per step for 18 steps, into the
cuboid. Per world: whether the episode ended (the cuboid out of bounds), the largest
one-step cuboid displacement, the worst step reward and how far the cuboid moved.

``--stale-derived-masses`` puts back the base model's ``body_subtreemass``,
``body_invweight0`` and ``dof_invweight0`` after the cuboid-mass randomizer has scaled the
mass, i.e. the model the reference's (and Playground's) DR produced; the difference is
what ``cuboid_dynamics`` now writes (docs/deviations.md). CPU is enough (8 worlds, 40
steps, about a minute with the compile). Prints a table and saves
``benchmarks/results/push_contact_probe[-stale]-<device>.json``. Never asserts.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # benchmarks/_common.py

DERIVED = ("body_subtreemass", "body_invweight0", "dof_invweight0")


def press_and_push(env, seed: int = 0, steps: int = 40) -> dict:
    """Run the scripted press-and-push on ``env`` (a push ``MJXEnv``, pose-increment actions);
    per world: ``ended`` (bool), ``largest_step_displacement`` [m], ``worst_step_reward``,
    ``lowest_z`` [m], ``moved`` [m] and ``pushed_in_base`` [m] (the displacement the reward
    pays for), each counted until the world's episode ends (then it auto-resets)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    n = env.num_worlds
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    tcp = np.asarray(env._reset_jit(keys).info["prev_tcp"])
    s = env._reset_jit(keys, jnp.asarray(np.stack([tcp[:, 0] + 0.08, tcp[:, 1], np.zeros(n)], axis=1)))
    bid = env.ids["box_body"]
    start = np.asarray(s.pipeline_state.xpos[:, bid])
    alive = np.ones(n, bool)
    worst_disp, worst_r, zmin = np.zeros(n), np.zeros(n), np.full(n, np.inf)
    moved, pushed = np.zeros(n), np.zeros(n)
    for i in range(steps):
        act = np.zeros((n, env.action_size), np.float32)
        act[:, 2] = np.clip((0.03 - np.asarray(s.info["prev_tcp"])[:, 2]) / 0.05, -0.3, 0.3)  # down to 3 cm, hold
        if i >= 22:
            act[:, 0] = 0.3  # then forward, 1.5 cm per step, into the cuboid
        s = env._step_jit(s, jnp.asarray(act))
        box = np.asarray(s.pipeline_state.xpos[:, bid])
        worst_disp = np.where(alive, np.maximum(worst_disp, np.asarray(s.metrics["pushed_distance"])), worst_disp)
        worst_r = np.where(alive, np.minimum(worst_r, np.asarray(s.reward)), worst_r)
        zmin = np.where(alive, np.minimum(zmin, box[:, 2]), zmin)
        moved = np.where(alive, np.linalg.norm(box[:, :2] - start[:, :2], axis=1), moved)
        paid = np.asarray(s.metrics["reward_displacement"]) * np.asarray(s.metrics["in_base"])
        pushed = np.where(alive, pushed + paid, pushed)
        alive &= ~np.asarray(s.done, bool)
    return {"ended": ~alive, "largest_step_displacement": worst_disp, "worst_step_reward": worst_r,
            "lowest_z": zmin, "moved": moved, "pushed_in_base": pushed}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--worlds", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0, help="the run seed whose randomized worlds are used")
    ap.add_argument("--stale-derived-masses", action="store_true")
    ap.add_argument("--no-save", action="store_true")
    a = ap.parse_args(argv)

    from actionbench.plugins.training.run import configure_jax

    configure_jax()
    import jax.numpy as jnp

    from _common import device_name, save, table
    from actionbench.core.experiments import load_experiment
    from actionbench.core.provenance import git_sha
    from actionbench.plugins.backends.env_spec import make_env_spec
    from actionbench.plugins.backends.mjx_env import MJXEnv
    from actionbench.plugins.randomizers.model_dr import dr_key

    cfg, _ = load_experiment("fig-push-sim")
    spec = make_env_spec(cfg, "ee_pose_increment")
    n = a.worlds
    env = MJXEnv(spec, n, render=False, dr_key=dr_key(a.seed))
    if a.stale_derived_masses:  # the worlds' model travels in the state from reset (env.model_fields)
        m = spec.mj_model
        f = env.model_fields
        env.model_fields = {**f, **{k: jnp.broadcast_to(jnp.asarray(getattr(m, k), f[k].dtype), f[k].shape) for k in DERIVED}}
    t = time.perf_counter()
    r = press_and_push(env, a.seed)
    wall = time.perf_counter() - t
    ended = int(r["ended"].sum())
    rows = [{"world": w, "ended": bool(r["ended"][w]), "largest step displacement m": float(r["largest_step_displacement"][w]),
             "worst step reward": float(r["worst_step_reward"][w]), "lowest cuboid z m": float(r["lowest_z"][w]),
             "moved m": float(r["moved"][w])}
            for w in range(n)]
    tag = "stale derived masses (reference DR)" if a.stale_derived_masses else "derived masses consistent"
    print(f"push contact probe, {tag}, seed {a.seed}'s worlds, {device_name()}: "
          f"{ended} of {n} worlds ended ({wall:.0f} s for 40 steps)")
    print(table(rows, list(rows[0])))
    if not a.no_save:
        path = save("push_contact_probe" + ("-stale" if a.stale_derived_masses else ""), {
            "device": device_name(), "seed": a.seed, "worlds": n, "stale_derived_masses": a.stale_derived_masses,
            "ended": ended, "rows": rows, "git_sha": git_sha(),
            "measured": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
        print(f"saved {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
