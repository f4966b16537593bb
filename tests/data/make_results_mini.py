"""Write tests/data/results-mini: a tiny, deterministic, synthetic results tree for the
report tests (``python tests/data/make_results_mini.py [OUT]``). Fixed seeds and no
timestamps: a rerun writes the same bytes (manifests carry the current config hashes).

Layout as actionbench.core.results describes it:

- fig-pick-sim/train/<space>/seed{0,1,2}/   metrics.csv, manifest.json, DONE
- fig-push-sim/train/<space>/seed{0,1}/     metrics.csv, manifest.json, DONE
- table-real-pick/eval/twin/<space>-seed<k>/ (the top 2 seeds by final training return)
  and eval/twin/scripted_pick/               episodes.csv (12 trials), manifest.json, DONE
- table-real-push/eval/twin/<space>-seed<k>/ (the top seed)  episodes.csv (10 trials), ...

The numbers are invented, chosen so that the seed selection has something to decide:
for dx and xdot the second-ranked training seed has the better real success; for dq
both seeds succeed 12/12 and the tie goes to the better training return.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
import sys
from pathlib import Path

import numpy as np

from actionbench.core.config import config_hash
from actionbench.core.experiments import load_experiment
from actionbench.core.provenance import atomic_write_text
from actionbench.core.results import EPISODE_COLUMNS, METRIC_COLUMNS, eval_dir, train_dir, trained_policy_name

OUT = Path(__file__).resolve().parent / "results-mini"
SPACES = ("ee_pose_increment", "ee_pose_velocity", "joint_position_increment", "joint_velocity")

#: final eval/episode_reward per (space, seed) of the synthetic training runs
PICK_FINAL = {
    "ee_pose_increment": (120.0, 95.0, 140.0),  # top 2: seeds 2, 0
    "ee_pose_velocity": (60.0, 80.0, 70.0),  # top 2: seeds 1, 2
    "joint_position_increment": (200.0, 210.0, 190.0),  # top 2: seeds 1, 0
    "joint_velocity": (180.0, 150.0, 175.0),  # top 2: seeds 0, 2
}
PUSH_FINAL = {
    "ee_pose_increment": (40.0, 55.0),
    "ee_pose_velocity": (30.0, 20.0),
    "joint_position_increment": (70.0, 65.0),
    "joint_velocity": (50.0, 62.0),
}
#: real pick successes out of 12 per evaluated (space, seed); scripted_pick: 12
PICK_SUCCESSES = {
    ("ee_pose_increment", 2): 4, ("ee_pose_increment", 0): 5,
    ("ee_pose_velocity", 1): 0, ("ee_pose_velocity", 2): 1,
    ("joint_position_increment", 1): 12, ("joint_position_increment", 0): 12,
    ("joint_velocity", 0): 12, ("joint_velocity", 2): 11,
}
PICK_TIME = {"ee_pose_increment": 14.0, "ee_pose_velocity": 9.0, "joint_position_increment": 2.1, "joint_velocity": 3.6, "scripted_pick": 15.9}
PICK_JERK = {"ee_pose_increment": 27.0, "ee_pose_velocity": 24.5, "joint_position_increment": 52.0, "joint_velocity": 16.0, "scripted_pick": 11.4}
PUSH_DIST = {"ee_pose_increment": 0.05, "ee_pose_velocity": 0.002, "joint_position_increment": 0.10, "joint_velocity": 0.40}
PUSH_JERK = {"ee_pose_increment": 60.0, "ee_pose_velocity": 25.0, "joint_position_increment": 24.0, "joint_velocity": 14.0}


def g(x: float) -> str:
    return f"{x:.6g}"


def write_csv(path: Path, header, rows) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def write_manifest(folder: Path, cfg, path: Path, **extra) -> None:
    data = {"experiment": cfg.id, "config_hash": config_hash(cfg), "config_path": f"schemas/experiments/{path.name}",
            "created": "2026-01-01T00:00:00+00:00", "synthetic": True, "generator": "tests/data/make_results_mini.py", **extra}
    atomic_write_text(folder / "manifest.json", json.dumps(data, indent=2, sort_keys=True) + "\n")


def done(folder: Path) -> None:
    atomic_write_text(folder / "DONE", "synthetic\n")


def training(exp: str, finals: dict, n_evals: int, total_steps: int, pick: bool, salt: int) -> None:
    cfg, path = load_experiment(exp)
    steps = np.linspace(0, total_steps, n_evals).astype(int)
    for si, space in enumerate(SPACES):
        for seed, final in enumerate(finals[space]):
            rng = np.random.default_rng(salt + 100 * si + seed)
            frac = 1.0 - np.exp(-4.0 * steps / total_steps)
            frac = frac / frac[-1]
            reward = final * frac + rng.normal(0, 2.0, n_evals) * (steps < total_steps)
            success = np.clip(frac * (final / 250.0) + rng.normal(0, 0.02, n_evals), 0, 1) if pick else np.zeros(n_evals)
            length = (150 - 90 * success) if pick else np.full(n_evals, 300.0)
            rows = []
            for i, st in enumerate(steps):
                rows.append([int(st), g(30.0 * i), g(40000 + 500 * rng.standard_normal()), g(reward[i]), g(success[i]), g(length[i]),
                             g(max(0.0, 20 * (1 - frac[i]) + rng.normal(0, 1))), g(max(0.0, 3 * (1 - frac[i]))),
                             g(10 + 40 * (1 - frac[i]) + 5 * si + 1.5 * seed + rng.normal(0, 0.5)), g(0.0 if pick else 0.3 * frac[i]), g(0.0)])
            d = train_dir(OUT, exp, space, seed)
            write_csv(d / "metrics.csv", METRIC_COLUMNS, rows)
            write_manifest(d, cfg, path, action_space=space, seed=seed)
            done(d)


def episode_row(cfg, policy, space, seed, i, success, t, jerk, dist, proxy, coll, rng, missing):
    x, y = 0.52 + 0.1 * ((i * 7) % 12) / 11, -0.1 + 0.2 * ((i * 5) % 12) / 11
    steps = int(round((t if success else cfg.evaluation.time_limit_s) / 0.04))
    row = {
        "experiment": cfg.id, "task": cfg.task.kind, "backend": "twin", "policy": policy, "action_space": space,
        "seed": "" if seed is None else seed, "episode": i, "start_x": g(x), "start_y": g(y), "start_yaw": g(0.0),
        "success": int(success), "time_to_success_s": g(t) if success else missing, "duration_s": g(steps * 0.04), "steps": steps,
        "termination": "success" if success else "timeout", "floor_collision_steps": int(rng.integers(0, 3)),
        "cube_collision_steps": coll, "self_collision_steps": 0, "robot_collisions": 0,
        "jerk_mean": g(jerk), "jerk_max": g(jerk * 3.1), "pushed_distance_m": g(dist), "pushed_distance_proxy_m": g(proxy),
        "net_displacement_m": g(0.6 * dist),  # no rng draw: the other columns stay as they were
        "failed_grasps": int(rng.integers(0, 3)), "ik_failures": int(rng.integers(0, 2)) if space.startswith("ee_") else 0,
        "nan_actions": 0, "return": g(100 * success + rng.normal(0, 5)),
    }
    return [row[c] for c in EPISODE_COLUMNS]


def real_pick() -> None:
    cfg, path = load_experiment("table-real-pick")
    runs = [(space, seed) for (space, seed) in PICK_SUCCESSES] + [("scripted_pick", None)]
    for k, (space, seed) in enumerate(runs):
        rng = np.random.default_rng(1000 + k)
        n_succ = 12 if seed is None else PICK_SUCCESSES[(space, seed)]
        succ = np.zeros(12, bool)
        succ[rng.permutation(12)[:n_succ]] = True
        policy = space if seed is None else trained_policy_name(space, seed)
        rows = []
        for i in range(12):
            t = PICK_TIME[space] * float(np.exp(rng.normal(0, 0.25)))
            jerk = PICK_JERK[space] * float(np.exp(rng.normal(0, 0.2)))
            coll = int(rng.integers(0, 4)) if space.startswith("ee_") else 0
            rows.append(episode_row(cfg, policy, "scripted" if seed is None else space, seed, i, succ[i], t, jerk, 0.0, 0.0,
                                    coll, rng, "nan" if k % 2 else ""))
        d = eval_dir(OUT, cfg.id, "twin", policy)
        write_csv(d / "episodes.csv", EPISODE_COLUMNS, rows)
        write_manifest(d, cfg, path, backend="twin", policy=policy, seed=seed)
        done(d)


def real_push() -> None:
    cfg, path = load_experiment("table-real-push")
    for k, space in enumerate(SPACES):
        seed = int(np.argmax(PUSH_FINAL[space]))
        rng = np.random.default_rng(2000 + k)
        policy = trained_policy_name(space, seed)
        rows = []
        for i in range(10):
            dist = max(0.0, PUSH_DIST[space] * float(np.exp(rng.normal(0, 0.5))) - 0.001)
            proxy = dist * float(rng.uniform(0.8, 1.2))
            jerk = PUSH_JERK[space] * float(np.exp(rng.normal(0, 0.15)))
            coll = int(rng.integers(0, 20)) if space.endswith("velocity") else 0
            rows.append(episode_row(cfg, policy, space, seed, i, False, 12.0, jerk, dist, proxy, coll, rng, ""))
        d = eval_dir(OUT, cfg.id, "twin", policy)
        write_csv(d / "episodes.csv", EPISODE_COLUMNS, rows)
        write_manifest(d, cfg, path, backend="twin", policy=policy, seed=seed)
        done(d)


def main(argv: list[str] | None = None) -> int:
    """``make_results_mini.py [OUT]`` (default: tests/data/results-mini, replaced)."""
    global OUT
    argv = sys.argv[1:] if argv is None else argv
    if argv:
        OUT = Path(argv[0]).resolve()
    if OUT.exists():
        shutil.rmtree(OUT)
    training("fig-pick-sim", PICK_FINAL, 6, 15_000_000, True, 10)
    training("fig-push-sim", PUSH_FINAL, 6, 20_000_000, False, 20)
    real_pick()
    real_push()
    size = sum(p.stat().st_size for p in OUT.rglob("*") if p.is_file())
    print(f"wrote {OUT} ({size / 1024:.1f} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
