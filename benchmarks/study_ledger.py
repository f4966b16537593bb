"""The ten-seed study's ledger, rebuilt from the training records' manifests.

    python benchmarks/study_ledger.py            # docs/runs/seed0 -> docs/runs/study.csv and docs/study.md, prints the totals
    python benchmarks/study_ledger.py --next 4   # also prints the train.sh commands: resume what .resume/ holds, then the next batch of 4 seeds
    python benchmarks/study_ledger.py --next 6 --fit-s 1300 --card H100   # as many of those 6 seeds as a 1300-s job on an H100 is projected to finish

One row per finished run: experiment, action space, seed, the seeds it was batched with,
the cards and commits of its segments, env steps, training wall time (the process's, which
batched seeds share), env steps per second of its batch (all the batch's env steps over
that wall time), where that wall time went (from the run's ``metrics.csv``: the start-up
before the first evaluation row, i.e. compilation and the step-0 evaluation, and the batch's
training-only rate, brax's ``sps``, which leaves the evaluations out), the final
evaluation's success rate, and whether it trained under the task's current revision (a pick
run from before the guided-start fix is not part of the study). The page adds one row per
training process ("Batches": each batch once, with its date, card, commit and where its time
went), the totals: device hours per card, and the study projected to one H100 at the H100's
measured batch rates: as trained, without the start-up, and training alone.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

#: the study: (experiment, env steps per run at the paper's length), 10 seeds, 4 spaces each
STUDY = {"fig-pick-sim": 15_114_240, "fig-push-sim": 20_090_880}
SEEDS = range(10)
SPACES = ("joint_velocity", "joint_position_increment", "ee_pose_increment", "ee_pose_velocity")
COLUMNS = ("experiment", "action_space", "seed", "seed_batch", "cards", "commits", "env_steps", "training_wall_s",
           "batch_env_steps_per_s", "startup_s", "batch_train_env_steps_per_s", "final_success", "final_return", "task_revision", "in_study")


def wall_parts(metrics_csv: Path, batch: int) -> tuple[object, object]:
    """(start-up seconds, the batch's training-only env steps/s) from a run's ``metrics.csv``:
    the ``wall_s`` of its step-0 row (compilation and the first evaluation) and ``batch`` x
    the last row's ``sps`` (brax's rate over the training steps alone); "" where the file or
    the column is missing (a record from before they were written)."""
    from actionbench.plugins.training.run import read_metrics_csv

    try:
        recs = read_metrics_csv(metrics_csv)
    except OSError:
        return "", ""
    start = next((r.get("wall_s") for r in recs if r.get("step") == 0), None)
    sps = recs[-1].get("sps") if recs else None
    return ("" if start is None else round(start, 1)), ("" if sps is None else round(batch * sps))


def rows(records: Path) -> list[dict]:
    from actionbench.plugins.report.seed_rank import manifest_revision

    out = []
    for path in sorted(records.glob("*/train/*/seed*/manifest.json")):
        m = json.loads(path.read_text())
        if m.get("status") != "done" or m.get("experiment") not in STUDY:
            continue
        batch = m.get("seed_batch") or [m["seed"]]
        segs = m.get("segments") or [{"card": m.get("card"), "git_sha": m.get("git_sha")}]
        wall = float(m.get("wall_time_s") or 0.0)
        _, revision, current = manifest_revision(m, path)
        fe = m.get("final_evaluation") or {}
        startup, train_rate = wall_parts(path.parent / "metrics.csv", len(batch))
        row = {
            "experiment": m["experiment"], "action_space": m["action_space"], "seed": m["seed"],
            "seed_batch": " ".join(map(str, batch)),
            "cards": " | ".join(dict.fromkeys(str(s.get("card")) for s in segs)),
            "commits": " ".join(dict.fromkeys(str(s.get("git_sha") or "")[:9] for s in segs)),
            "env_steps": int(m.get("env_steps") or 0), "training_wall_s": round(wall, 1),
            "batch_env_steps_per_s": round(len(batch) * int(m.get("env_steps") or 0) / wall) if wall else "",
            "startup_s": startup, "batch_train_env_steps_per_s": train_rate,
            "final_success": "" if fe.get("success_rate") is None else round(float(fe["success_rate"]), 4),
            "final_return": "" if fe.get("return_mean") is None else round(float(fe["return_mean"]), 3), "task_revision": revision,
            "in_study": int(current and int(m.get("env_steps") or 0) >= STUDY[m["experiment"]]),
        }
        out.append({**row, "_device": device_parts(row, segs, wall, str(m.get("created") or ""))})
    return out


def _time_before(created: str, seconds: float) -> str:
    """The ISO time ``seconds`` before the ISO time ``created`` ('' if it is not one)."""
    from datetime import datetime, timedelta

    try:
        return (datetime.fromisoformat(created) - timedelta(seconds=seconds)).isoformat(timespec="seconds")
    except ValueError:
        return ""


def device_parts(row: dict, segs: list[dict], wall: float, created: str = "") -> list[dict]:
    """One part per process that trained the run of ``row`` (its manifest's segments ``segs``):
    ``key`` names the process (experiment, action space, the seeds it trained together, the env
    step it began at), so that seeds batched in one process count its wall time once; a
    segment's ``seconds`` run from its ``from_wall_s`` to the next one's (the last: to the run's
    wall time); with the process's card, commit, the run's env steps in it and the time it
    began (``began``): the segment's ``started``, else for the last segment the manifest's
    ``created`` (written when the run finished) less the segment's wall time, else unknown (''). A record from before
    segments kept their start is one part of the run's whole wall time, under the row's batch,
    cards and commits."""
    exp, space = row["experiment"], row["action_space"]
    if len(segs) < 2 or any("from_wall_s" not in s for s in segs[1:]):
        began = str(segs[0].get("started") or "") if len(segs) == 1 else ""
        return [{"key": (exp, space, row["seed_batch"], 0), "card": row["cards"], "seconds": wall,
                 "commit": row["commits"], "env_steps": row["env_steps"], "began": began or _time_before(created, wall),
                 "first": True}]
    from actionbench.plugins.training.checkpoints import segment_spans

    out = []
    walls, steps = segment_spans(segs, "from_wall_s", wall), segment_spans(segs, "from_env_step", row["env_steps"])
    for i, (seg, (begin, end), (start, stop)) in enumerate(zip(segs, walls, steps)):
        last = i + 1 == len(segs)
        began = str(seg.get("started") or "") or (_time_before(created, wall - begin) if last else "")
        out.append({"key": (exp, space, " ".join(map(str, seg.get("seed_batch") or [row["seed"]])), int(start)),
                    "card": str(seg.get("card")), "seconds": end - begin, "commit": str(seg.get("git_sha") or "")[:9],
                    "env_steps": int(stop - start), "began": began, "first": i == 0})
    return out


def processes(table: list[dict]) -> list[dict]:
    """The study's training processes, each once: when it began, experiment, action space, seeds,
    card, commit, the env steps all its seeds trained in it, its wall time (the longest of its
    seeds': they finish their final evaluations one after another), and for a process that began
    its runs, the start-up and training-only rate of ``metrics.csv``; in the order they ran."""
    out: dict[tuple, dict] = {}
    for r in table:
        if not r["in_study"]:
            continue
        for part in r["_device"]:
            p = out.setdefault(part["key"], {"key": part["key"], "began": part["began"], "card": part["card"],
                                             "commit": part["commit"], "env_steps": 0, "seconds": 0.0,
                                             "startup_s": r["startup_s"] if part["first"] else "",
                                             "train_rate": r["batch_train_env_steps_per_s"] if part["first"] else ""})
            p["env_steps"] += part["env_steps"]
            p["seconds"] = max(p["seconds"], part["seconds"])
            p["began"] = p["began"] or part["began"]
    return sorted(out.values(), key=lambda p: (p["began"], p["key"]))


def totals(table: list[dict]) -> dict:
    """Device seconds per card (each training process counted once, at its wall time as
    ``processes`` has it), runs done and left."""
    per_card = {}
    for p in processes(table):
        per_card[p["card"]] = per_card.get(p["card"], 0.0) + p["seconds"]
    done = {(r["experiment"], r["action_space"], r["seed"]) for r in table if r["in_study"]}
    left = [(e, a, s) for e in STUDY for a in SPACES for s in SEEDS if (e, a, s) not in done]
    return {"device_s_per_card": per_card, "runs_done": len(done), "runs_left": len(left),
            "env_steps_left": sum(STUDY[e] for e, _, _ in left)}


INTRO = """# The ten-seed study

The paper trains 10 seeds per (task, action space) at 1024 envs with its PPO
hyper-parameters: pick for 15M env steps, push for 20M: 80 runs, 1.41 B env steps at the
paper's lengths rounded to whole epochs (15.11M, 20.09M).
actionbench trains them with the exact encoder rewrites (`ppo.conv1_space_to_depth=true`,
`ppo.encoder_fusion=block_diagonal`: the paper's function, each run's manifest records
them under `network`) and several seeds batched in one process (`--batch-seeds K`), never
bfloat16. Every run ends with its final evaluation (`final_eval.json`: deterministic, the
seed's held-out worlds, free starts, 2 x 1024 episodes), by which the two best seeds of
each pair are chosen for the twin and robot tables. Pick runs count only under the
current pick rule (task revision 1: guided starts as the reference code has them).
Push has no guided starts, and its four seed-0 runs count: they were trained with the paper's
networks at commits 110d691 (v), b50098f (dq) and 343c78a (dx, xdot), and a small CPU training
run of each at its commit and at f26da53 (2026-12-22), and again at ffbc62b (2026-12-25), the
paper's networks pinned, writes the same `metrics.csv`, every loss, reward and evaluation equal
to the last digit
(`python benchmarks/probes/training_unchanged.py 110d691 --experiment fig-push-sim`, the same
with `b50098f --action-space joint_position_increment` and `343c78a --action-space
ee_pose_increment --action-space ee_pose_velocity`; JSON `training_unchanged-*` in
`benchmarks/results/`). Between them and the later seeds only the encoders' implementation
differs (the exact rewrites: the same function, other rounding) and a final evaluation follows
training: the seed-0 runs have no `final_eval.json` and are ranked by their last periodic
evaluation.

The ledger `docs/runs/study.csv` (one row per finished run) and this page are written by
`python benchmarks/study_ledger.py` from the records in `docs/runs/seed0/`; with `--next K` it
also prints the `benchmarks/gpu/train.sh` command of the next batch of K seeds (pick before
push, and the action space with the fewest seeds first, so the spaces stay even), after a
`RESUME=...` command for each group of unfinished runs that `ingest.py` parked in `.resume/`
(those seeds are left out of the new batch); with `--fit-s SECONDS --card H100` it keeps only as
many of those K seeds as one job of that length on that card is projected to finish (the card's
shortest measured start-up plus its slowest measured seconds per seed, from the batches below).

## Running it

One batch of K seeds of one (task, action space) is one process; the exact rewrites are the
defaults, so the paper's hyper-parameters need no flag:

```bash
actionbench train fig-pick-sim --action-space joint_velocity --seed 0 --seed 1 --seed 2 --seed 3 --batch-seeds 4
actionbench train fig-push-sim --action-space joint_velocity --seed 1 --seed 2 --seed 3 --batch-seeds 3 --time-limit 1500
```

A batch checkpoints every evaluation (each seed's own checkpoint, 5.6 MB), so a run stopped by
`--time-limit` or a lost host resumes where it stopped when the same command runs again; a run
cut after its last epoch resumes to its final evaluation alone. On a host whose jobs may be
pre-empted, `benchmarks/gpu/bg.sh` runs the training in the background and
`benchmarks/gpu/ingest.py` brings finished runs into `docs/runs/` ([gpu.md](gpu.md)). K trades
speed against the length of one uninterrupted job: on an H200, 1024 envs per seed, float32 with
the rewrites, one seed trains at 50.8k env steps/s and 4 batched seeds at 77.3k
([measurements.md](measurements.md)). The study's processes so far, with where their time went,
are under "Batches" below: a batch of 5 pick seeds took 24 minutes on an H100 (1,441 and 1,473 s)
and 21 on an H200 with the compilation caches of an earlier job carried to the host (1,235 s,
30 s of start-up instead of ~186 s; `benchmarks/gpu/cache.sh`); with the caches a batch of 4 took
18 minutes on an H100 (1,084 s, 26 s of start-up). So on a host whose jobs may last 30 minutes a
batch of 4 or 5 fits with the host's setup, and anything longer resumes from its checkpoints in
the next job.

## The two seeds of the tables

The paper evaluates on the robot "the top two policies with the highest final episodic
return" of each action space and reports the one with the best real success (pick; push:
the one with the highest final return). actionbench ranks the finished runs of each
(experiment, action space) by their final evaluation's mean return, then its success
rate (pick), then the lower seed (`actionbench.plugins.report.seed_rank`); a run from before
`final_eval.json` existed is ranked by its last periodic evaluation's return, which measures
the same on half the episodes, and one trained under an older task revision after every
current one. `python3 benchmarks/gpu/ingest.py results-<tag>.tar.gz --why <why> --ship`
ships the top two of each space it brought runs of, exported float16 as trained:
`plugins/policies/shipped/<Task>/<space>.npz` the best (what `eval`, `final-eval`, `ablate`
use), `<space>.rank2.npz` the runner-up, replacing a seed that fell out of the two; it
refuses when the shipped folder would pass 10 MiB (16 policies are about 7.6 MB).
`actionbench reproduce table-real-pick` (and `table-real-push`) then evaluates every shipped
seed on the twin and reports the one the paper's rule picks, the other beside it in `ID-seeds`:
pick, the better twin success of the two (a tie: the better-ranked); push, whose rule takes
the single best by final return (`evaluation.top_k_seeds = 1`), the better-ranked seed.
"""


#: what a table row of "Batches" cannot say: what ran beside a process, its memory, how it ended;
#: keyed like ``processes``: (experiment, action space, seeds, env step it began at)
NOTES = {
    ("fig-push-sim", "joint_velocity", "0", 0): "the paper's networks; two resumed segments, the row their sum",
    ("fig-push-sim", "joint_position_increment", "0", 0): "the paper's networks; two resumed segments, the row their sum",
    ("fig-push-sim", "ee_pose_increment", "0", 0):
        "the paper's networks; with push xdot after it in the same four resumed jobs, the row the sum of its segments",
    ("fig-push-sim", "ee_pose_velocity", "0", 0): "the paper's networks; after push dx in the same jobs, whose compilation it reused",
    ("fig-pick-sim", "joint_velocity", "0 1 2 3", 0): "about 11 s per evaluation",
    ("fig-pick-sim", "joint_position_increment", "0 1 2 3 4", 0):
        "about 14 s per evaluation; 38,167 MiB of the card's memory in use while training (`nvidia-smi`, "
        "no preallocation); the whole background job, export and packing included, 1,492 s",
    ("fig-pick-sim", "ee_pose_increment", "0 1 2 3 4", 0):
        "`actionbench final-eval fig-pick-sim --action-space joint_position_increment` beside it for its "
        "first 200 s; 38,173 MiB in use while training; the whole job 1,531 s",
    ("fig-pick-sim", "ee_pose_velocity", "0 1 2", 0):
        "`--time-limit 1020`, the dx `final-eval` beside it; all three seeds at 15,114,240 env steps after "
        "976 s, then the limit stopped the job in the final evaluations, after seed 0's",
    ("fig-pick-sim", "ee_pose_velocity", "1 2", 15_114_240):
        "the same command with `--seed 1 --seed 2 --batch-seeds 2`: no epoch left, both final evaluations "
        "within 4 minutes of the job's start, compilation included, beside the next batch",
    ("fig-pick-sim", "ee_pose_velocity", "3 4 5 6 7", 0):
        "XLA and Warp caches carried from the job before (`benchmarks/gpu/cache.sh`): 30 s of start-up "
        "instead of 186 s; the final evaluations of seeds 1 and 2 and `actionbench final-eval fig-pick-sim "
        "--action-space ee_pose_velocity` beside it for its first 5 minutes; the whole job 1,288 s",
    ("fig-pick-sim", "joint_velocity", "4 5 6 7", 0):
        "XLA and Warp caches carried from the xdot job; `actionbench final-eval fig-pick-sim --action-space "
        "ee_pose_velocity` beside it for its first 3 minutes; 17,605 MiB in use while training (`nvidia-smi` "
        "counts what the process holds, not XLA's peak: the batches of 5 held ~38,170 MiB); the whole job 1,133 s",
    ("fig-pick-sim", "joint_position_increment", "5 6 7 8 9", 0):
        "XLA and Warp caches carried from the pick v job (`benchmarks/gpu/cache.sh`); 18,247 MiB in use "
        "while training (`nvidia-smi`); the whole job, export and packing included, 1,227 s",
    ("fig-pick-sim", "ee_pose_increment", "5 6 7 8 9", 0):
        "XLA and Warp caches carried from the H100 job of dx seeds 0-4, 28 s of start-up on the H200; "
        "38,165 MiB in use while training (`nvidia-smi`); the whole job, export and packing included, 1,283 s",
}


def batches_table(table: list[dict]) -> list[str]:
    """The "Batches" section: one row per training process of the study (``processes``)."""
    procs = processes(table)
    if not procs:
        return []
    out = ["## Batches", "",
           "One row per training process of the study (one `train` command, its seeds batched with "
           "`--batch-seeds`), in the order they began; its records' manifests name each "
           "process's card and commit, their `metrics.csv` where the time went. Wall: the process's, "
           "its seeds' final evaluations included; start-up: to the end of the step-0 evaluation "
           "(compilation); training alone: brax's `sps` summed over the seeds; as trained: all the "
           "seeds' env steps over the wall time.", "",
           "| date | experiment | action space | seeds | card | commit | env steps | wall [s] | start-up [s] "
           "| env steps/s, training alone | as trained | notes |",
           "|---|---|---|---|---|---|---:|---:|---:|---:|---:|---|"]
    for p in procs:
        exp, space, seeds, _ = p["key"]
        rate = f"{p['env_steps'] / p['seconds']:,.0f}" if p["seconds"] and p["env_steps"] else "–"
        train = f"{float(p['train_rate']):,.0f}" if p["train_rate"] != "" else "–"
        startup = f"{float(p['startup_s']):.0f}" if p["startup_s"] != "" else "–"
        out.append(f"| {p['began'][:10] or '–'} | {exp} | {space} | {seeds} | {p['card']} | {p['commit'][:7]} "
                   f"| {p['env_steps']:,} | {p['seconds']:,.0f} | {startup} | {train} | {rate} "
                   f"| {NOTES.get(p['key'], '')} |")
    return out + [""]


def study_page(table: list[dict], t: dict) -> str:
    lines = [INTRO, "## Progress", "", "| experiment | action space | seeds done | final success (min-max) | final return (min-max) |",
             "|---|---|---:|---|---|"]
    for e in STUDY:
        for a in SPACES:
            rs = [r for r in table if r["in_study"] and r["experiment"] == e and r["action_space"] == a]
            spans = []
            for col, d in (("final_success", 3), ("final_return", 2)):
                v = [float(r[col]) for r in rs if r[col] != ""]
                spans.append(f"{min(v):.{d}f} to {max(v):.{d}f}" if v else "–")
            seeds = " ".join(str(r["seed"]) for r in sorted(rs, key=lambda r: r["seed"]))
            lines.append(f"| {e} | {a} | {len(rs)} of {len(SEEDS)}" + (f" ({seeds})" if seeds else "") + f" | {spans[0]} | {spans[1]} |")
    lines += ["", f"{t['runs_done']} of {len(STUDY) * len(SPACES) * len(SEEDS)} runs done; "
              f"{t['runs_left']} left ({t['env_steps_left'] / 1e6:,.0f}M env steps).", ""]
    lines += batches_table(table) + ["## Device time", ""]
    if t["device_s_per_card"]:
        lines += ["| card | training wall time of the study's batches [h] |", "|---|---:|"]
        lines += [f"| {card} | {s / 3600:.2f} |" for card, s in t["device_s_per_card"].items()]
    else:
        lines.append("No run of the study has finished yet.")
    h100 = [r for r in table if r["in_study"] and r["cards"].startswith("NVIDIA H100")
            and len(r["seed_batch"].split()) > 1 and r["batch_env_steps_per_s"] != ""]
    lines.append("")
    if h100:
        lines += h100_projection(h100)
    else:
        lines.append("No batched run on an H100 is in the ledger yet, so no H100 projection is made.")
    return "\n".join(lines) + "\n"


#: the study's goal on one H100, hours
GOAL_H100_HOURS = 4.0


def h100_projection(runs: list[dict]) -> list[str]:
    """The study's H100-hours at the median batched H100 run's rates: as trained (wall time),
    without its start-up, and training alone; and what rate the goal needs."""
    run = sorted(runs, key=lambda r: float(r["batch_env_steps_per_s"]))[len(runs) // 2]
    total = sum(STUDY.values()) * len(SPACES) * len(SEEDS)  # env steps of the whole study
    wall, rate = float(run["training_wall_s"]), float(run["batch_env_steps_per_s"])
    steps = int(run["env_steps"]) * len(run["seed_batch"].split())  # the batch's env steps
    need = total / (GOAL_H100_HOURS * 3600)
    out = [f"The median batched H100 run ({run['experiment']} {run['action_space']}, seeds {run['seed_batch']}, "
           f"{wall:,.0f} s of wall time for {steps / 1e6:.1f}M env steps) projects the whole study "
           f"({total / 1e6:,.0f}M env steps) to one H100:", "",
           "| rate of that batch | env steps/s | study on one H100 [h] |", "|---|---:|---:|",
           f"| as trained (wall time: start-up, training, evaluations) | {rate:,.0f} | {total / rate / 3600:.1f} |"]
    if run["startup_s"] != "":
        r2 = steps / (wall - float(run["startup_s"]))
        out.append(f"| without the start-up ({float(run['startup_s']):.0f} s: compilation, step-0 evaluation) "
                   f"| {r2:,.0f} | {total / r2 / 3600:.1f} |")
    r3 = None if run["batch_train_env_steps_per_s"] == "" else float(run["batch_train_env_steps_per_s"])
    if r3 is not None:
        out.append(f"| training alone (brax's `sps`: no start-up, no evaluations) | {r3:,.0f} | {total / r3 / 3600:.1f} |")
    out += ["", f"The goal, {GOAL_H100_HOURS:g} H100-hours, needs {need:,.0f} env steps/s as trained: "
            f"{need / rate:.2f}x this batch's rate."]
    if r3 is not None:
        out[-1] += f" Even with no start-up and no evaluations it would need {need / r3:.2f}x its training rate."
    out += ["", "What moves it: the start-up is paid once per batch, so more seeds per batch (K = 8 or 10 where "
            "the card's memory allows) divide it, and the persistent caches on the training host (XLA's, and "
            "Warp's kernel cache, 170 s of compilation in one fresh process, [gpu.md](gpu.md)) remove most of it "
            "(an H200 batch with both carried in: 30 s of start-up instead of 186 s); the evaluations (every 1.68M env steps and the final one) and the training "
            "step's compilation, which falls in the first interval, are the gap between the last two rows; more seeds "
            "per batch also raise the training rate itself (on an H200: one seed 50.8k, 4 seeds 77.3k env steps/s, "
            "[measurements.md](measurements.md)). The rest is the training step: in its H100 profile "
            "([measurements.md](measurements.md)) the env step (physics, render, randomization) takes 153 ms and "
            "the networks' forward and backward passes 170 ms of 400 ms; bfloat16 would cut the latter but changes "
            "the paper's numerics, so the study does not use it."]
    return out


#: train.sh's STEPS per experiment: the paper's lengths, which the trainer rounds up to whole epochs
PAPER_STEPS = {"fig-pick-sim": 15_000_000, "fig-push-sim": 20_000_000}


def next_batch(table: list[dict], k: int, pending=()) -> tuple[str, str, list[int]] | None:
    """The study's next batch of up to ``k`` seeds: pick before push (the main table needs
    pick), and within an experiment the action space with the fewest finished seeds (ties in
    the order of SPACES), so that every space has as many seeds as the others as soon as
    possible; its lowest missing seeds. ``pending``: (experiment, space, seed) of unfinished
    runs waiting to resume, which no new batch takes. None once the study is complete."""
    if k < 1:
        raise ValueError(f"--next: a batch has at least one seed, not {k}")
    done = {(r["experiment"], r["action_space"], int(r["seed"])) for r in table if r["in_study"]} | set(pending)
    for e in STUDY:
        left = {a: [s for s in SEEDS if (e, a, s) not in done] for a in SPACES}
        open_spaces = [a for a in SPACES if left[a]]
        if open_spaces:
            a = max(open_spaces, key=lambda a: len(left[a]))  # the first of the most seeds left
            return e, a, left[a][:k]
    return None


def batch_command(e: str, a: str, seeds: list[int], resume: str | None = None, budget_s: float | None = None) -> str:
    return ((f"RESUME={resume} " if resume else "") +
            f"EXP={e} SPACES={a} SEEDS=\"{' '.join(map(str, seeds))}\" BATCH_SEEDS={len(seeds)} "
            f"STEPS={PAPER_STEPS[e]} BUDGET_S={'<seconds>' if budget_s is None else f'{budget_s:.0f}'} "
            f"bash benchmarks/gpu/train.sh")


def fit_seeds(procs: list[dict], experiment: str, k: int, seconds: float, card: str) -> dict | None:
    """How many of ``k`` seeds of ``experiment`` one job of ``seconds`` can train on ``card``
    (a substring of the card's name): the largest K whose projected wall time fits, 0 if not
    even one (``projected_s`` is then one seed's). The projection: the card's shortest measured start-up (what the compilation
    caches give) plus K times its slowest measured seconds per seed, training and evaluations,
    scaled to the experiment's length; from the card's processes (``processes``) that trained
    at least 2 seeds from step 0, so a batch that runs slower than any before it (a side job, a
    colder cache) is the risk. None where the card has no such process."""
    measured = []
    for p in procs:
        exp, _, seeds, from_step = p["key"]
        n = len(seeds.split())
        if card not in p["card"] or n < 2 or from_step != 0 or p["startup_s"] == "" or not p["env_steps"]:
            continue
        per_seed = (p["seconds"] - float(p["startup_s"])) / n * STUDY[experiment] / (p["env_steps"] / n)
        measured.append((per_seed, float(p["startup_s"]), exp))
    if not measured:
        return None
    per_seed = max(m[0] for m in measured)
    startup = min(m[1] for m in measured)
    fits = max([j for j in range(1, k + 1) if startup + j * per_seed <= seconds], default=0)
    return {"seeds": fits, "projected_s": startup + max(fits, 1) * per_seed, "per_seed_s": per_seed, "startup_s": startup,
            "batches": len(measured), "experiments": sorted({m[2] for m in measured})}


def pending_runs(resume_root: Path) -> dict[tuple[str, str], list[int]]:
    """The unfinished runs that ``benchmarks/gpu/ingest.py`` parked under
    ``resume_root/<exp>/`` (a checkpoint and no DONE), per (experiment, action space)."""
    out: dict[tuple[str, str], list[int]] = {}
    for ckpts in sorted(resume_root.glob("*/*/train/*/seed*/checkpoints")):
        run = ckpts.parent
        if (run / "DONE").exists() or not any(ckpts.glob("ckpt_*.npz")) or not run.name[4:].isdigit():
            continue
        out.setdefault((run.parts[-4], run.parts[-2]), []).append(int(run.name[4:]))
    return {key: sorted(seeds) for key, seeds in out.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--records", type=Path, default=ROOT / "docs" / "runs" / "seed0")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "runs" / "study.csv")
    ap.add_argument("--page", type=Path, default=ROOT / "docs" / "study.md")
    ap.add_argument("--next", type=int, default=None, metavar="K",
                    help="also print the train.sh command of the study's next batch of up to K seeds, "
                         "after those that resume the unfinished runs under --resume")
    ap.add_argument("--resume", type=Path, default=ROOT / ".resume",
                    help="where ingest.py parks unfinished runs (default: .resume)")
    ap.add_argument("--fit-s", type=float, default=None, metavar="SECONDS",
                    help="with --next: only as many of its K seeds as one job of SECONDS on --card is projected "
                         "to finish, from the ledger's batches on that card")
    ap.add_argument("--card", default=None, help="with --fit-s: the card the job runs on, e.g. H100 or H200")
    args = ap.parse_args(argv)
    if args.next is not None and args.next < 1:
        ap.error(f"--next: a batch has at least one seed, not {args.next}")
    if (args.fit_s is not None or args.card is not None) and (args.next is None or args.fit_s is None or not args.card):
        ap.error("--fit-s and --card go together, with --next K")
    if args.fit_s is not None and args.fit_s <= 0:
        ap.error(f"--fit-s: a job has a positive number of seconds, not {args.fit_s:g}")
    from actionbench.core.provenance import atomic_write_text

    table = rows(args.records)
    buf = io.StringIO()
    w = csv.DictWriter(buf, COLUMNS, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    w.writerows(table)
    atomic_write_text(args.out, buf.getvalue())
    t = totals(table)
    atomic_write_text(args.page, study_page(table, t))
    print(f"{args.out}: {len(table)} finished runs, {t['runs_done']} of {len(STUDY) * len(SPACES) * len(SEEDS)} in the study")
    for card, s in t["device_s_per_card"].items():
        print(f"  training on {card}: {s / 3600:.2f} h")
    print(f"  left: {t['runs_left']} runs, {t['env_steps_left'] / 1e6:.0f}M env steps")
    if args.next is not None:
        from actionbench.plugins.report.results_io import display_path

        pending = pending_runs(args.resume)
        for (e, a), seeds in pending.items():  # first, or the new batch would train them again
            print("resume: " + batch_command(e, a, seeds, resume=f"{display_path(args.resume, ROOT)}/{e}"))
        nxt = next_batch(table, args.next, [(e, a, s) for (e, a), seeds in pending.items() for s in seeds])
        if nxt and args.fit_s is not None:
            e, a, seeds = nxt
            fit = fit_seeds(processes(table), e, len(seeds), args.fit_s, args.card)
            if fit is None:
                print(f"fit: no batch of 2 or more seeds on a card named like {args.card!r} in the ledger to project from")
            else:
                print(f"fit: {fit['seeds']} of {len(seeds)} seeds in {args.fit_s:.0f} s on {args.card} (projected "
                      + ("" if fit["seeds"] else "for one seed ") +
                      f"{fit['projected_s']:.0f} s: start-up {fit['startup_s']:.0f} s + {fit['per_seed_s']:.0f} s per seed, "
                      f"the slowest of {fit['batches']} batches of {', '.join(fit['experiments'])} on that card)")
                if not fit["seeds"]:
                    print("next batch: none fits; a longer job, or a batch that resumes from its checkpoints in the next one")
                    return 0
                nxt = (e, a, seeds[:fit["seeds"]])
        print("next batch: " + (batch_command(*nxt, budget_s=args.fit_s) if nxt else "none, the study is complete"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
