"""Where a twin protocol trial spends its time, by part of the control step.

    LP_NUM_THREADS=1 taskset -c 1 python benchmarks/twin_profile.py --policy ee_pose_increment --trials 1
    LP_NUM_THREADS=1 taskset -c 1 python benchmarks/twin_profile.py --policy scripted_pick --trials 2
    ... --compare results/table-real-pick/eval/twin/<policy>/episodes.csv   # and check the records
    ... --cprofile 20                                                       # and the top functions

Runs the shipped policy of ``--policy`` (an action-space name, or ``scripted_pick``) on the
first ``--trials`` start poses of ``table-real-pick`` on the twin backend and times each part
of a control step with wall-clock timers around the functions behind it:

- ``render``: the wrist camera (``TwinRobotIO._render_full`` / ``_render_crop``: scene update,
  ``mjr_render``, ``mjr_readPixels``);
- ``policy``: the policy's action calls (``act`` / ``act_batch``: input conversion and the
  jitted network);
- ``controller + physics``: the 1 kHz loop (``TwinRobotIO._substep``: impedance law and
  ``mj_step``);
- ``action space``: ``ActionSpace.command`` (IK and FK for the Cartesian spaces);
- ``rest``: everything else of the trial (reads, metrics, proprioception, the loop).

Each part's time is exclusive: a frame that a policy call renders (the observation's pixels
are rendered when first read) counts as render, not policy. ``LP_NUM_THREADS=1 taskset -c N``
gives per-core numbers (Mesa's llvmpipe renders on every core otherwise). ``--compare`` checks
each record against an ``episodes.csv`` of an earlier ``reproduce`` or ``eval`` run of the same
policy (the cells as ``reproduce`` writes them) and prints the differences. Prints a Markdown
table and saves ``benchmarks/results/twin_profile-<policy>-cpu.json``. Timings only; nothing
is asserted.
"""

from __future__ import annotations

import argparse
import cProfile
import io as _io
import csv
import os
import pstats
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # benchmarks/_common.py
os.environ.setdefault("MUJOCO_GL", "egl")

from _common import save, table  # noqa: E402

class PartTimers:
    """Exclusive wall time per part: a timed call inside another timed call is subtracted
    from the outer one (a stack of the running calls' child time)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self._child: list[float] = []

    def wrap(self, owner, attr: str, part: str) -> None:
        fn = getattr(owner, attr)
        self.seconds.setdefault(part, 0.0)
        self.calls.setdefault(part, 0)

        def timed(*args, **kwargs):
            self._child.append(0.0)
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = time.perf_counter() - t
                inner = self._child.pop()
                self.seconds[part] += dt - inner
                self.calls[part] += 1
                if self._child:
                    self._child[-1] += dt

        setattr(owner, attr, timed)


def compare(records: list[dict], csv_path: Path) -> list[str]:
    from actionbench.plugins.report.reproduce import _cell

    before = {int(r["episode"]): r for r in csv.DictReader(csv_path.open())}
    diffs = []
    for rec in records:
        b = before.get(int(rec["episode"]))
        if b is None:
            diffs.append(f"episode {rec['episode']}: not in {csv_path}")
            continue
        for k, v in b.items():
            if k in ("experiment", "backend", "action_space", "policy", "seed") or k not in rec:
                continue
            if str(_cell(rec[k])) != v:
                diffs.append(f"episode {rec['episode']} {k}: {_cell(rec[k])} here, {v} in {csv_path.name}")
    return diffs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="ee_pose_increment", help="a shipped policy's action space, or scripted_pick")
    ap.add_argument("--trials", type=int, default=1, help="the first N start poses of table-real-pick")
    ap.add_argument("--compare", type=Path, help="an episodes.csv of the same policy to check the records against")
    ap.add_argument("--cprofile", type=int, default=0, metavar="N", help="also run under cProfile and print the top N functions by own time")
    a = ap.parse_args(argv)

    from actionbench.core.experiments import load_experiment
    from actionbench.core.provenance import git_sha
    from actionbench.plugins.backends import episode_loop as EL
    from actionbench.plugins.backends.twin import TwinParams
    from actionbench.plugins.backends.twin_io import TwinRobotIO
    from actionbench.plugins.report.reproduce import extra_runs, make_policy, protocol_env_spec, trained_runs

    cfg, _ = load_experiment("table-real-pick")
    runs = trained_runs(cfg, "shipped", None)[0] + extra_runs(cfg)
    matching = [r for r in runs if r.name == a.policy or (r.policy_kind == "checkpoint" and r.action_space == a.policy)]
    if not matching:
        ap.error(f"--policy {a.policy!r}: table-real-pick has no such policy (have {sorted({r.name for r in runs})})")
    run = matching[0]
    spec = protocol_env_spec(cfg, run.action_space, "twin")
    policy = make_policy(run, spec)
    episodes = EL.start_poses(cfg)[: a.trials]
    io = TwinRobotIO(spec, TwinParams())
    timers = PartTimers()
    timers.wrap(io, "_render_full", "render")
    timers.wrap(io, "_render_crop", "render")
    timers.wrap(io, "_substep", "controller + physics")
    for attr in ("act", "act_batch"):
        if hasattr(policy, attr):
            timers.wrap(policy, attr, "policy")
    timers.wrap(spec.action_space, "command", "action space")
    records: list[dict] = []
    prof = cProfile.Profile() if a.cprofile else None
    t, c = time.perf_counter(), time.process_time()
    try:
        if prof:
            prof.enable()
        EL.run_protocol_episodes(spec, io, policy, episodes, records.append, backend="twin")
        if prof:
            prof.disable()
    finally:
        io.close()
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    steps = sum(int(r["steps"]) for r in records)
    parts = dict(timers.seconds)
    parts["rest"] = max(wall - sum(parts.values()), 0.0)
    rows = [{"part": k, "calls": timers.calls.get(k, ""), "s": v, "ms/step": v / steps * 1e3, "share": f"{v / wall:.0%}"}
            for k, v in parts.items()]
    print(f"{run.name}: {len(records)} trial(s), {steps} control steps, {io.sim_steps} physics steps, "
          f"wall {wall:.2f} s ({wall / steps * 1e3:.1f} ms/step{', under cProfile' if prof else ''}), cpu {cpu:.2f} s, "
          f"renders {io.frames_rendered}")
    print(table(rows, ["part", "calls", "s", "ms/step", "share"]))
    if prof:
        buf = _io.StringIO()
        pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(a.cprofile)
        print(buf.getvalue())
    diffs = compare(records, a.compare) if a.compare else None
    if diffs is not None:
        print(f"records vs {a.compare}: " + ("identical" if not diffs else f"{len(diffs)} difference(s)"))
        for d in diffs[:20]:
            print("  " + d)
    save(f"twin_profile-{run.name}", {
        "device": "cpu", "git_sha": git_sha(), "measured": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "policy": run.name, "trials": len(records), "control_steps": steps, "physics_steps": io.sim_steps,
        "wall_s": wall, "cpu_s": cpu, "parts_s": parts, "part_calls": timers.calls, "cprofile": bool(prof), "renders": io.frames_rendered,
        "lp_num_threads": os.environ.get("LP_NUM_THREADS"), "cpu_affinity": sorted(os.sched_getaffinity(0)),
        "compared_with": str(a.compare) if a.compare else None, "differences": diffs,
    })
    return 0


if __name__ == "__main__":
    sys.exit(main())
