"""Env throughput of our batched MJX env vs the raw MJX-Warp ceiling, same model.

    python benchmarks/env_throughput.py --worlds 256 1024 4096 --steps 50

For each world count: env steps/s of ``MJXEnv.step`` with the 64x64 render and without
it (state-only), and, in the same process on the same model, the raw ceiling of
``mujoco.mjx.warp.testspeed`` semantics: 10 physics steps + 1 BVH refit + 1 render per
env step, nothing else. Prints a Markdown table and writes JSON to benchmarks/results/.
Never asserts a speed.

Actions: ``--actions zero`` (the default, as in every figure measured before 2026-12-14)
holds the arm still, so the physics is a resting arm's; ``--actions uniform`` feeds each
step fresh uniform actions in [-1, 1] (the same draws for every action space), the moving
arm that ``ppo_step_breakdown.py``'s "env alone" phase times. ``--compare-action-spaces N``
times every action space of the experiment at N worlds with both, which is what splits an
action space's own cost from the cost of moving the arm; ``--repeats R`` times each pair R
times in alternating order and reports the median with the fastest and slowest round (one
40-step round on 2026-12-21 was too noisy to split a few ms: docs/measurements.md). The raw
ceiling always keeps the reset's controls (an arm at rest), so with ``--actions uniform`` its
fraction also holds the cost of moving the arm.

``--graph-modes default none jax warp warp_staged warp_staged_ex`` times the main table once per
MJX-Warp CUDA graph capture mode (``MJXEnv(graph_mode=...)``, ``$ACTIONBENCH_MJX_GRAPH_MODE``
for training) and gives, for each mode after the first, the largest difference of its last
state from the first mode's (the same reset and actions: 0.0 means the same states) and the
state field it is in (``max_diff_leaf``). Naming the first mode twice (``default default ...``)
measures how far two runs of the same mode drift apart, the yardstick for the other modes. A
mode the card or driver refuses (an error while building or running it) is a row with its
``error`` and the next mode runs; ``--out-suffix`` keeps one run's JSON from replacing another's.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from _common import device_name, save, table  # noqa: E402


def per_step(action, steps):
    """``action`` as :func:`make_actions` gives it (one array, or a list of ``steps + 1``),
    as the list of ``steps + 1`` actions fed one per call, the warm-up's first."""
    return action if isinstance(action, list) else [action] * (steps + 1)


def timed(fn, state, action, steps, final: list | None = None):
    """Seconds for ``steps`` calls of ``fn(state, action)`` after one warm-up call.
    ``action`` is one array (every step the same) or a list of ``steps + 1`` arrays (the
    first for the warm-up), already on the device so that no transfer is timed. ``final``
    (a list) receives the last state."""
    import jax

    actions = per_step(action, steps)
    st = fn(state, actions[0])  # compile / warm up
    jax.block_until_ready(st)
    t = time.perf_counter()
    for i in range(steps):
        st = fn(st, actions[i + 1])
    jax.block_until_ready(st)
    dt = time.perf_counter() - t
    if final is not None:
        final.append(st)
    return dt


def state_difference(a, b) -> tuple[float, str]:
    """(largest absolute difference between two env states' array leaves, the path of the
    leaf it is in): (0.0, "") where identical; inf where the trees or shapes differ."""
    import jax
    import numpy as np

    la, lb = jax.tree_util.tree_leaves_with_path(a), jax.tree_util.tree_leaves_with_path(b)
    if len(la) != len(lb):
        return float("inf"), "(different trees)"
    worst, where = 0.0, ""
    for (path, x), (_, y) in zip(la, lb):
        x, y = np.asarray(x), np.asarray(y)
        name = jax.tree_util.keystr(path)
        if x.shape != y.shape:
            return float("inf"), name
        if x.size and x.dtype.kind in "fiub":
            x, y = x.astype(np.float64), y.astype(np.float64)
            d = np.where(np.isnan(x) & np.isnan(y), 0.0, np.abs(x - y))  # NaN on both sides is equal
            m = float(np.where(np.isnan(d), np.inf, d).max())  # NaN on one side is not
            if m > worst:
                worst, where = m, name
    return worst, where


def make_actions(kind: str, n: int, size: int, steps: int, seed: int = 0):
    """The action input of :func:`timed`: zeros, or ``steps + 1`` uniform draws in [-1, 1]
    from a fixed key (an action space with fewer dimensions reads the leading ones of the
    same draws, so every space sees the same numbers)."""
    import jax
    import jax.numpy as jnp

    if kind == "zero":
        return jnp.zeros((n, size))
    if kind != "uniform":
        raise ValueError(f"--actions: unknown kind {kind!r}; valid: zero, uniform")
    draws = jax.random.uniform(jax.random.PRNGKey(seed), (steps + 1, n, max(8, size)), minval=-1.0, maxval=1.0)
    return [jax.block_until_ready(draws[i, :, :size]) for i in range(steps + 1)]


def raw_ceiling(env, steps):
    """10 physics steps + refit + render per env step, on the env's model and data."""
    import jax
    from mujoco import mjx

    mx, rc, n_sub = env.mx, env.rc, env.spec.n_substeps

    @jax.jit
    def raw(d, _):
        step = jax.vmap(mjx.step, in_axes=(env.mx_axes, 0))
        d = jax.lax.fori_loop(0, n_sub, lambda i, dd: step(mx, dd), d)
        if rc is not None:
            p = rc.pytree()
            d = jax.vmap(mjx.refit_bvh, in_axes=(env.mx_axes, 0, None))(mx, d, p)
            _, _, d = jax.vmap(mjx.render, in_axes=(env.mx_axes, 0, None))(mx, d, p)
        return d

    d = env._reset_jit(jax.random.split(jax.random.PRNGKey(0), env.num_worlds)).pipeline_state
    return timed(raw, d, None, steps)


def testspeed(xml: str, nenv: int, nstep: int, render: bool, timeout: float = 240.0) -> dict:
    """Run ``python -m mujoco.mjx.warp.testspeed`` on the same scene (physics step, plus a
    64x64 render each physics step when ``render``) and parse its steps/s."""
    import re
    import subprocess
    import tempfile

    with tempfile.NamedTemporaryFile("w", suffix=".xml", delete=False) as f:
        f.write(xml)
    cmd = [sys.executable, "-m", "mujoco.mjx.warp.testspeed", f"--modelfile={f.name}", "--function=step",
           f"--nenv={nenv}", f"--nstep={nstep}", "--benchmark=jax_warp", f"--naconmax={24 * nenv}", "--njmax=128"]
    import jax

    if jax.default_backend() == "cpu":
        cmd.append("--graph_mode=NONE")  # CUDA-graph capture is GPU only
    if render:
        cmd += ["--render_rgb", "--render_width=64", "--render_height=64", "--norender_depth", "--norender_shadows", "--norender_textures"]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": "timeout"}
    out = r.stdout + r.stderr
    m = re.search(r"Steps per second\s*:\s*([\d.,e+]+)", out, re.I)
    return {"steps_per_s": float(m.group(1).replace(",", "")) if m else None, "tail": out[-600:] if not m else ""}


def compare_order(spaces: list[str], repeats: int) -> list[tuple[int, str, str]]:
    """The (round, action space, actions) timings of ``--compare-action-spaces``: every space
    with zero and with uniform actions, ``repeats`` rounds, each odd round in reverse order,
    so that whatever drifts during a run (clocks, a neighbour on the card) does not always
    fall on the same space or the same kind of actions."""
    if repeats < 1:
        raise ValueError(f"--repeats: must be at least 1, got {repeats}")
    one = [(a, kind) for a in spaces for kind in ("zero", "uniform")]
    return [(r, a, kind) for r in range(repeats) for a, kind in (one if r % 2 == 0 else one[::-1])]


def summarize_per_space(timings: list[dict]) -> list[dict]:
    """One row per (action space, actions) from the rounds' timings: the median ms per step
    (and its env steps/s), the fastest and slowest round, and ``added_ms_vs_fastest``, the
    median over the fastest space's median with the same kind of actions."""
    import statistics

    rows = []
    for key in dict.fromkeys((t["action_space"], t["actions"]) for t in timings):
        mine = [t for t in timings if (t["action_space"], t["actions"]) == key]
        ms = [t["ms_per_step"] for t in mine]
        med = statistics.median(ms)
        rows.append({"action_space": key[0], "worlds": mine[0]["worlds"], "actions": key[1], "repeats": len(ms),
                     "env_steps_per_s": 1e3 * mine[0]["worlds"] / med, "ms_per_step": med,
                     "ms_per_step_min": min(ms), "ms_per_step_max": max(ms), "rounds_ms": ms})
    for kind in ("zero", "uniform"):  # compared within one kind of actions only
        same = [r for r in rows if r["actions"] == kind]
        if same:
            base = min(r["ms_per_step"] for r in same)
            for r in same:
                r["added_ms_vs_fastest"] = r["ms_per_step"] - base
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", type=int, nargs="+", default=[256, 1024, 4096])
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--experiment", default="fig-pick-sim")
    ap.add_argument("--action-space", default="joint_velocity")
    ap.add_argument("--no-raw", action="store_true")
    ap.add_argument("--out-suffix", default="", metavar="TEXT",
                    help="JSON name env_throughput-TEXT-<card>.json (default env_throughput-<card>.json)")
    ap.add_argument("--testspeed", action="store_true", help="Also run mujoco.mjx.warp.testspeed on the scene.")
    ap.add_argument("--compare-action-spaces", type=int, default=0, metavar="N",
                    help="Also time the env step (with render) of every action space of the experiment at N worlds, "
                         "with zero and with uniform actions.")
    ap.add_argument("--repeats", type=int, default=1, metavar="R",
                    help="Time each (action space, actions) pair of --compare-action-spaces R times, the order "
                         "reversed every other round so that no space always runs first; the table gives the median.")
    ap.add_argument("--actions", choices=["zero", "uniform"], default="zero",
                    help="Actions of the main table's env steps (zero: the arm at rest; uniform: a moving arm).")
    ap.add_argument("--graph-modes", nargs="+", default=["default"], metavar="MODE",
                    help="MJX-Warp CUDA graph modes to time for the main table (default: MJX's own; others: "
                         "none jax warp warp_staged warp_staged_ex); each row after the first of a world count says "
                         "whether its last state equals the first mode's (same reset, same actions).")
    args = ap.parse_args(argv)

    import jax

    from actionbench.core.experiments import load_experiment
    from actionbench.plugins.backends.env_spec import make_env_spec
    from actionbench.plugins.backends.mjx_env import MJXEnv

    cfg, _ = load_experiment(args.experiment)
    spaces = [x.kind for x in cfg.action_spaces]
    try:  # before any env is built: a bad --repeats costs nothing
        order = compare_order(spaces, args.repeats)
    except ValueError as e:
        ap.error(str(e))
    from actionbench.plugins.backends.mjx_env import resolve_graph_mode

    try:  # before any env is built: a bad mode costs nothing
        modes = [None if m == "default" else resolve_graph_mode(m) for m in args.graph_modes]
    except ValueError as e:
        ap.error(f"--graph-modes: {e}")
    spec = make_env_spec(cfg, args.action_space)
    rows = []
    first_state = {}  # (worlds, render) -> the first mode's last state
    for n, render, mode in [(n, r, m) for n in args.worlds for r in (True, False) for m in modes]:
        t0 = time.perf_counter()
        row = {"worlds": n, "render": render, "actions": args.actions, "graph_mode": mode or "default"}
        env = st = None
        try:
            env = MJXEnv(spec, n, render=render, graph_mode=mode)
            st = env._reset_jit(jax.random.split(jax.random.PRNGKey(0), n))
            a = make_actions(args.actions, n, env.action_size, args.steps)
            last = []
            dt = timed(env._step_jit, st, a, args.steps, final=last)
        except Exception as e:  # noqa: BLE001 - a mode this card or driver refuses is a result too
            if len(modes) == 1:
                raise
            row["error"] = f"{type(e).__name__}: {str(e).splitlines()[0][:300]}"
            print(f"graph mode {row['graph_mode']} at {n} worlds failed: {row['error']}", flush=True)
            rows.append(row)
            env = st = None  # let the failed mode's buffers go before the next one
            continue
        row.update(env_steps_per_s=n * args.steps / dt, setup_s=time.perf_counter() - t0 - dt)
        if (n, render) not in first_state:
            first_state[(n, render)] = last[0]
        else:  # the same reset and actions: the same kernels should give the same state
            row["max_diff_vs_first_mode"], row["max_diff_leaf"] = state_difference(first_state[(n, render)], last[0])
        if not args.no_raw:
            rdt = raw_ceiling(env, args.steps)
            row["raw_steps_per_s"] = n * args.steps / rdt
            row["fraction_of_raw"] = row["env_steps_per_s"] / row["raw_steps_per_s"]
        try:
            stats = jax.devices()[0].memory_stats() or {}
            row["peak_gib"] = stats.get("peak_bytes_in_use", 0) / 2**30
        except Exception:  # noqa: BLE001 - CPU has no memory stats
            pass
        if args.testspeed:
            ts = testspeed(spec.xml, n, 100, render)
            row["testspeed_physics_steps_per_s"] = ts.get("steps_per_s")
            if ts.get("tail"):
                print(ts["tail"])
        rows.append(row)
        print(table([row], list(row)), flush=True)
        del env, st
    per_space = []
    if args.compare_action_spaces:
        n = args.compare_action_spaces
        envs, starts = {}, {}
        for a in spaces:
            envs[a] = MJXEnv(make_env_spec(cfg, a), n, render=True)
            starts[a] = envs[a]._reset_jit(jax.random.split(jax.random.PRNGKey(0), n))
        for rep, a, kind in order:
            env = envs[a]
            act = make_actions(kind, n, env.action_size, args.steps)
            dt = timed(env._step_jit, starts[a], act, args.steps)
            per_space.append({"action_space": a, "worlds": n, "actions": kind, "repeat": rep,
                              "env_steps_per_s": n * args.steps / dt, "ms_per_step": 1e3 * dt / args.steps})
            print(table(per_space[-1:], list(per_space[-1])), flush=True)
        del envs, starts
        per_space = summarize_per_space(per_space)
    from actionbench.core.provenance import git_sha, package_versions

    payload = {"device": device_name(), "git_sha": git_sha(), "packages": package_versions(), "per_action_space": per_space, "experiment": args.experiment, "action_space": args.action_space, "steps": args.steps,
               "rows": rows, "note": "env step = 10 physics substeps (sim_dt 0.004, ctrl_dt 0.04) + task + IK/action space + 64x64 render"}
    cols = ["worlds", "render", "actions", "graph_mode", "env_steps_per_s", "max_diff_vs_first_mode", "max_diff_leaf",
            "raw_steps_per_s", "fraction_of_raw", "testspeed_physics_steps_per_s", "peak_gib"]
    if any("error" in r for r in rows):
        cols.append("error")
    print(f"\n# env throughput on {payload['device']}\n")
    print(table(rows, cols))
    if per_space:
        print("\n## cost of each action space (env step with render)\n")
        print(table(per_space, ["action_space", "worlds", "actions", "repeats", "env_steps_per_s", "ms_per_step", "ms_per_step_min", "ms_per_step_max", "added_ms_vs_fastest"]))
    print("saved", save("env_throughput" + (f"-{args.out_suffix}" if args.out_suffix else ""), payload))


if __name__ == "__main__":
    main()
