"""Does this checkout train exactly as an older commit did? A tiny training run at both, compared.

    python benchmarks/probes/training_unchanged.py 110d691 --experiment fig-push-sim
    python benchmarks/probes/training_unchanged.py 110d691 --experiment fig-push-sim --action-space joint_velocity

Why: a record trained at an older commit counts beside new runs of the same config only if
nothing between the two commits changed what training computes (the config hashes cover the
config, not the code). This probe checks out OLD into a git worktree, installs it into a
virtual environment of its own (``pip install -e``, the same pinned dependencies), runs the
same tiny CPU training (4 worlds, 3 epochs, the tests' small PPO settings) at OLD and in this
checkout for each action space, and compares every ``metrics.csv`` column both commits write
(losses, training rewards, evaluations; timings left out), cell by cell. Encoder options that
OLD may predate are pinned to the paper's networks in this checkout
(``ppo.conv1_space_to_depth=false``, ``ppo.encoder_fusion=none``) unless ``--keep-defaults``.
A difference names the epoch, the column and both values. CPU only (about 2 min per action
space on 2 cores after the install); prints a table and saves JSON.
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/_common.py

from _common import PAPER_NETWORKS, TINY_PPO, save, table  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
#: the benchmarks' small PPO, 3 epochs with an evaluation after each (and one at step 0)
TINY = TINY_PPO + ["ppo.num_evals=4", "ppo.eval_episode_steps=5"]
#: columns that measure time, not what was computed
TIMING = ("wall_s", "sps", "training/sps", "training/sps_process", "training/epoch_s", "training/reset_s",
          "eval/sps", "eval/epoch_eval_time")


def compare_metrics(old: Path, new: Path) -> dict:
    """Cell-by-cell comparison of two ``metrics.csv`` files on the columns both have."""
    with old.open(newline="") as f:
        a = list(csv.DictReader(f))
    with new.open(newline="") as f:
        b = list(csv.DictReader(f))
    if not a or not b:
        raise ValueError(f"an empty metrics.csv: {old if not a else new}")
    common = [k for k in a[0] if k in b[0] and k not in TIMING]
    diffs = [{"row": i, "column": k, "old": ra[k], "new": rb[k]}
             for i, (ra, rb) in enumerate(zip(a, b)) for k in common if ra[k] != rb[k]]
    return {"rows": [len(a), len(b)], "common_columns": len(common), "only_old": [k for k in a[0] if k not in b[0]],
            "only_new": [k for k in b[0] if k not in a[0]], "differences": diffs}


def train(actionbench: str, cwd: Path, experiment: str, space: str, out: Path, extra: list[str], cache: Path) -> Path:
    """One tiny seed-0 run of ``space`` by the ``actionbench`` executable given, from scratch."""
    import shutil

    shutil.rmtree(out / experiment / "train" / space, ignore_errors=True)  # a finished run would not train again
    cmd = [actionbench, "train", experiment, "--action-space", space, "--seed", "0", "--num-envs", "4",
           "--steps", "120", "--out", str(out)]
    for s in TINY + extra:
        cmd += ["--set", s]
    env = {**os.environ, "ACTIONBENCH_JAX_CACHE": str(cache), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    if res.returncode:
        raise RuntimeError(f"{' '.join(cmd)} (in {cwd}) failed with {res.returncode}:\n{res.stderr[-2000:]}")
    return next(out.glob(f"{experiment}/train/{space}/seed0/metrics.csv"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("old", help="the older commit (anything git rev-parse takes)")
    ap.add_argument("--experiment", default="fig-push-sim")
    ap.add_argument("--action-space", action="append", default=None,
                    help="repeatable; default: the experiment's action spaces")
    ap.add_argument("--keep-defaults", action="store_true", help="train this checkout with its own encoder defaults")
    ap.add_argument("--work", type=Path, default=None,
                    help="folder for the worktree, venv and runs, kept for the next call (default: a new temp dir)")
    args = ap.parse_args(argv)
    from actionbench.core.experiments import load_experiment
    from actionbench.core.provenance import git_sha

    try:
        sha = subprocess.run(["git", "rev-parse", "--verify", f"{args.old}^{{commit}}"], cwd=ROOT, check=True,
                             capture_output=True, text=True).stdout.strip()
    except subprocess.CalledProcessError:
        ap.error(f"old: {args.old!r} is not a commit of {ROOT}")
    cfg, _ = load_experiment(args.experiment)
    spaces = args.action_space or [a.kind for a in cfg.action_spaces]
    work = args.work or Path(tempfile.mkdtemp(prefix="training-unchanged-"))
    tree, venv = work / f"tree-{sha[:9]}", work / f"venv-{sha[:9]}"
    if not tree.exists():
        subprocess.run(["git", "worktree", "add", "--detach", "-f", str(tree), sha], cwd=ROOT, check=True,
                       capture_output=True)
    if not (venv / "bin" / "actionbench").exists():
        print(f"installing {sha[:9]} into {venv} ...", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        subprocess.run([str(venv / "bin" / "pip"), "install", "-q", "-e", str(tree)], check=True)
    here = str(Path(sys.executable).parent / "actionbench")
    extra = [] if args.keep_defaults else PAPER_NETWORKS
    rows, results = [], {}
    for space in spaces:
        print(f"{args.experiment} {space}: training at {sha[:9]} and here ...", flush=True)
        old = train(str(venv / "bin" / "actionbench"), tree, args.experiment, space, work / "old", [], work / "cache-old")
        new = train(here, ROOT, args.experiment, space, work / "new", extra, work / "cache-new")
        c = compare_metrics(old, new)
        results[space] = c
        first = c["differences"][0] if c["differences"] else None
        rows.append({"action_space": space, "epochs": c["rows"][0] - 1, "columns_compared": c["common_columns"],
                     "differing_cells": len(c["differences"]),
                     "first_difference": f"row {first['row']} {first['column']}: {first['old']} vs {first['new']}" if first else ""})
        print(table(rows[-1:], list(rows[-1])), flush=True)
    print(f"\n# training at {sha[:9]} vs this checkout ({args.experiment}, CPU)\n")
    print(table(rows, list(rows[0])))
    payload = {"device": "cpu", "old": sha, "new": git_sha(), "experiment": args.experiment, "overrides_here": extra,
               "tiny": TINY, "rows": rows, "comparisons": results}
    print("saved", save(f"training_unchanged-{args.experiment}-{sha[:9]}", payload))
    return 0 if all(not r["differing_cells"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
