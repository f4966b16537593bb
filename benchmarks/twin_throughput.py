"""Throughput of the twin backend (MuJoCo C stand-in robot) on CPU.

Rows:

* ``io, no render``: one control period of the twin alone (send a joint target, 40
  physics steps of 1 ms with the emulated impedance controller, read with noise);
* ``io + 640x480 render + pipeline``: the same plus the latency-delayed wrist frame
  rendered by ``mujoco.Renderer`` and ``image_pipeline.preprocess`` to 64x64;
* ``render 640x480 full`` / ``render crop only``: the wrist frame alone, as
  ``Measurement.image`` renders it (the whole 640x480 frame) and as the policy input
  renders it (``TwinMeasurement.policy_pixels``: the 480x480 centre crop, same pixels);
* ``protocol loop, scripted pick``: ``run_protocol_episodes`` with the scripted pick
  under ``ee_pose_increment`` on the 12 start poses of ``table-real-pick`` (rendering
  on), i.e. everything a twin evaluation does per control step: wall time for the 12
  trials and the success count (the scripted pick reads ground truth, so frames are
  rendered only for the low-EE push proxy: see the ``renders`` column);
* ``protocol loop, <space> policy``: the same with a shipped policy (``--policy``,
  default ``joint_velocity``; ``--policy-trials``, default 2), which reads every frame.

Run it with ``LP_NUM_THREADS=1 taskset -c 0`` for per-core numbers (Mesa's llvmpipe
renders on all cores otherwise).

Prints a Markdown table and writes ``benchmarks/results/twin_throughput-cpu.json``.
Timings only; nothing is asserted.

    python benchmarks/twin_throughput.py [--steps 500] [--trials 12]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from _common import save, table  # noqa: E402


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=500, help="control periods per io row")
    ap.add_argument("--trials", type=int, default=12, help="scripted pick trials")
    ap.add_argument("--policy", default="joint_velocity", help="shipped policy of this action space ('' to skip)")
    ap.add_argument("--policy-trials", type=int, default=2)
    ap.add_argument("--frames", type=int, default=100, help="frames per render row")
    args = ap.parse_args(argv)

    from actionbench.core.experiments import load_experiment
    from actionbench.plugins.backends import episode_loop as EL
    from actionbench.plugins.backends.env_spec import make_env_spec
    from actionbench.plugins.backends.image_pipeline import preprocess
    from actionbench.plugins.backends.twin import TwinParams
    from actionbench.plugins.backends.twin_io import TwinRobotIO
    from actionbench.plugins.policies.scripted_pick import ScriptedPick, ScriptedPickParams

    cfg, _ = load_experiment("table-real-pick")
    ev = cfg.evaluation
    spec = make_env_spec(cfg, "ee_pose_increment", scale=ev.action_scales["ee_pose_increment"],
                         ee_x_min=ev.ee_x_min.get("ee_pose_increment"), param_updates={"base": "measured"})
    episodes = EL.start_poses(cfg)
    rows = []

    for render in (False, True):
        io = TwinRobotIO(spec, TwinParams(), render=render)
        try:
            io.reset_scene(episodes[0])
            m = io.read()
            target = m.q.copy()
            t = time.perf_counter()
            for _ in range(args.steps):
                io.send_joint_position(target)
                io.wait_for_next_cycle()
                m = io.read()
                if render:
                    preprocess(m.image, 64)
            dt = time.perf_counter() - t
        finally:
            io.close()
        rows.append({"what": "io + 640x480 render + pipeline" if render else "io, no render",
                     "control steps/s": args.steps / dt, "physics steps/s": args.steps * io.n_sub / dt,
                     "wall s": dt, "steps": args.steps})

    io = TwinRobotIO(spec, TwinParams(), render=True)
    try:
        io.reset_scene(episodes[0])
        q0 = io.read().q.copy()
        for what in ("full", "crop"):
            dt = 0.0
            for k in range(args.frames):
                io.send_joint_position(q0 + 0.002 * (k % 50) * np.ones(7))
                io.wait_for_next_cycle()
                m = io.read()
                t = time.perf_counter()
                _ = m.image if what == "full" else m.policy_pixels(64)
                dt += time.perf_counter() - t
            rows.append({"what": f"render {'640x480 full' if what == 'full' else 'crop only'}", "frames/s": args.frames / dt,
                         "ms/frame": dt / args.frames * 1e3, "wall s": dt, "steps": args.frames})
    finally:
        io.close()

    def protocol_row(name, policy, eps, spec_):
        io = TwinRobotIO(spec_, TwinParams(), render=True)
        recs = []
        try:
            t = time.perf_counter()
            c = time.process_time()
            EL.run_protocol_episodes(spec_, io, policy, eps, recs.append, backend="twin")
            dt, dc = time.perf_counter() - t, time.process_time() - c
        finally:
            io.close()
        steps = sum(r["steps"] for r in recs)
        succ = sum(bool(r["success"]) for r in recs)
        rows.append({"what": name, "control steps/s": steps / dt, "physics steps/s": io.sim_steps / dt, "wall s": dt,
                     "cpu s": dc, "ms/step": dt / steps * 1e3, "steps": steps, "successes": f"{succ}/{len(recs)}",
                     "renders": f"{io.frames_rendered['full']} full + {io.frames_rendered['crop']} crop"})
        return recs

    policy = ScriptedPick(ScriptedPickParams(), task=spec.task, action_space=spec.action_space)
    records = protocol_row("protocol loop, scripted pick", policy, episodes[: args.trials], spec)
    if args.policy:
        from actionbench.plugins.report.reproduce import make_policy, protocol_env_spec, trained_runs

        run = [r for r in trained_runs(cfg, "shipped", None)[0] if r.action_space == args.policy][0]
        pspec = protocol_env_spec(cfg, run.action_space, "twin")
        protocol_row(f"protocol loop, {args.policy} policy", make_policy(run, pspec), episodes[: args.policy_trials], pspec)
    successes = sum(bool(r["success"]) for r in records)

    cols = ["what", "control steps/s", "physics steps/s", "frames/s", "ms/frame", "ms/step", "wall s", "cpu s", "steps",
            "successes", "renders"]
    print(table(rows, cols))
    tts = [r["time_to_success_s"] for r in records if r["success"]]
    print(f"\nscripted pick: {successes}/{len(records)} successes, median time to success "
          f"{np.median(tts):.2f} s, mean jerk {np.mean([r['jerk_mean'] for r in records]):.1f} rad/s^3")
    path = save("twin_throughput", {
        "device": "cpu", "cpu_model": cpu_model(), "cpu_count": os.cpu_count(), "rows": rows,
        "lp_num_threads": os.environ.get("LP_NUM_THREADS"), "affinity": sorted(os.sched_getaffinity(0)),
        "episodes": records,
    })
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
