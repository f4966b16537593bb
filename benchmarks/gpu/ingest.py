"""Bring a GPU job's training results (``results-<tag>.tar.gz`` from train.sh) into the repo.

    python3 benchmarks/gpu/ingest.py /path/to/results-fig-pick-sim.tar.gz --why short --ship   # in the project venv

For every finished run in the tarball (it has ``DONE``), its record (``manifest.json``, ``final_eval.json``,
``metrics.csv``, ``DONE``) replaces the one under ``docs/runs/seed0/<exp>/train/<space>/seed<k>/``;
the record it replaces moves to ``docs/runs/superseded/<why>-<date>/`` (never deleted: the
docs cite them). ``--ship`` then ships, for each (experiment, space) the tarball brought a
finished run of, the two best seeds of its records by final return
(``actionbench.plugins.report.seed_rank``: the final evaluation's mean return): the best as
``plugins/policies/shipped/<Task>/<space>.npz``, the runner-up as ``<space>.rank2.npz``,
each the run's exported policy (``policy.npz``, float16) as it is; a seed that dropped out of
the two is removed. A seed's policy comes from the tarball, or, for a seed ranked in the
top two from an earlier tarball, from the shipped file already holding it (records keep no
policies). It refuses, changing nothing, when a top seed's policy is in neither, or when the
shipped folder would exceed 10 MiB. Unfinished runs (no ``DONE``) go, with the
checkpoint train.sh packed for them (``resume-<tag>.tar.part-NN`` beside the tarball), to ``.resume/<exp>/`` (git-ignored), from where
``RESUME=.resume/<exp> bash benchmarks/gpu/train.sh`` continues them in a later job.

A run that trained fewer env steps than the record it would replace is refused (``--force``
overrides): a shorter rerun is not an improvement. The commands that rebuild the reports from
the new records are printed at the end; tests/test_committed_results.py fails until they ran.
"""

from __future__ import annotations

import argparse
import datetime as dt
import shutil
import sys
import tarfile
import tempfile
from pathlib import Path

from actionbench.core.errors import CheckpointError, ResultsError
from actionbench.core.provenance import atomic_write_bytes
from actionbench.core.results import is_done, train_dir
from actionbench.plugins.report.results_io import SEED_DIR, read_manifest  # a bad manifest: ResultsError naming the file
from actionbench.plugins.report.seed_rank import rank_dirs
from actionbench.plugins.training.checkpoints import (SHIPPED_MAX_BYTES, SHIPPED_SEEDS, checkpoint_env_steps,
                                                      latest_checkpoint, read_meta, shipped_policies, shipped_policy_path)

REPO = Path(__file__).resolve().parents[2]
RECORD = ("manifest.json", "metrics.csv", "final_eval.json", "DONE")
SHIPPED = Path("plugins") / "policies" / "shipped"


def runs_in(tree: Path):
    """(experiment, space, seed, run dir, manifest, record path) for each run folder of a results tree; the record
    path is the run's core.results.train_dir relative to a results root, the same under docs/runs/seed0 and .resume."""
    for path in sorted(tree.glob(str(train_dir(Path(), "*", "*", "*")) + "/manifest.json")):
        run = path.parent
        if not run.name.removeprefix("seed").isdigit():
            continue  # not a run folder
        exp, space, seed = run.parents[2].name, run.parent.name, int(run.name.removeprefix("seed"))
        yield exp, space, seed, run, read_manifest(path), train_dir(Path(), exp, space, seed)


def resume_parts(tarball: Path) -> list[Path]:
    """``resume-<tag>.tar.part-NN`` beside ``results-<tag>.tar.gz``, in order (pack.sh)."""
    tag = tarball.name.removeprefix("results-").removesuffix(".tar.gz")
    return sorted(tarball.parent.glob(f"resume-{tag}.tar.part-*"))


def env_steps(manifest: dict) -> int:
    return int(manifest.get("env_steps") or 0)


def ingest(tarball: Path, why: str, ship: bool, force: bool, repo: Path = REPO, today: str | None = None) -> list[str]:
    today = today or dt.date.today().isoformat()
    records = repo / "docs" / "runs" / "seed0"
    superseded = repo / "docs" / "runs" / "superseded" / f"{why}-{today}"
    done, lines = [], []
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(tarball) as tf:
            tf.extractall(tmp, filter="data")
        parts = resume_parts(tarball)
        if parts:  # unfinished runs' checkpoints, packed apart by pack.sh in 15 MiB parts
            with tempfile.TemporaryFile() as joined:
                for part in parts:
                    joined.write(part.read_bytes())
                joined.seek(0)
                with tarfile.open(fileobj=joined) as tf:
                    tf.extractall(tmp, filter="data")
        try:
            runs = list(runs_in(Path(tmp)))
        except ResultsError as exc:  # name the tarball's member, not the temporary folder it was unpacked to
            raise ResultsError(str(exc).replace(tmp, f"{tarball}:")) from None
        # check every run before touching the repo, so a refusal leaves nothing half-moved
        for exp, space, seed, run, manifest, rel in runs:
            old = records / rel
            if is_done(run) and old.exists() and not force:
                steps, old_steps = env_steps(manifest), env_steps(read_manifest(old / "manifest.json"))
                if steps < old_steps:
                    sys.exit(f"error: {tarball}: {rel} trained {steps:,} env steps, fewer than "
                             f"the record's {old_steps:,} in {old}; nothing was changed (--force replaces it anyway)")
        try:
            plan = ship_plan(runs, records, repo / SHIPPED, tarball) if ship else None
        except ResultsError as exc:  # a tarball run's final_eval.json or metrics.csv: name the tarball's member
            raise ResultsError(str(exc).replace(tmp, f"{tarball}:")) from None
        for exp, space, seed, run, manifest, rel in runs:
            if not is_done(run):
                dest = repo / ".resume" / exp / rel
                shutil.copytree(run, dest, dirs_exist_ok=True)
                # the manifest counts env steps only at the end; the newest checkpoint's name has them
                ckpt = latest_checkpoint(run / "checkpoints")
                at = f"{checkpoint_env_steps(ckpt):,} env steps" if ckpt else "no checkpoint"
                lines.append(f"unfinished {rel} at {at} -> {dest}")
                continue
            old = records / rel
            moved = old.exists()
            if moved:
                (superseded / rel).mkdir(parents=True, exist_ok=True)
                for name in RECORD:
                    if (old / name).exists():
                        shutil.move(str(old / name), superseded / rel / name)
            old.mkdir(parents=True, exist_ok=True)
            for name in RECORD:
                if (run / name).exists():  # final_eval.json: runs trained before it existed have none
                    shutil.copy2(run / name, old / name)
            lines.append(f"record   {rel}: {env_steps(manifest):,} env steps" + (f" (old record -> {superseded / rel})" if moved else ""))
            done.append(exp)
        if plan is not None:
            lines += apply_ship_plan(plan, repo)
    for exp in sorted(set(done)):
        lines.append(f"next: actionbench report {exp} --results docs/runs/seed0 --partial --out docs/reports/{exp}")
    if done:
        lines.append("next: python benchmarks/study_ledger.py   # docs/runs/study.csv and docs/study.md")
        lines.append("next: actionbench report fig-collision-jerk --results docs/runs/seed0 --partial --out docs/reports/fig-collision-jerk")
        if ship:
            lines.append("next: actionbench reproduce table-real-pick --out docs/reports   # and table-real-push for push policies")
    return lines


def _policy_of(seed: int, record: Path, shipped: list[Path]) -> Path | None:
    """The shipped file that holds ``seed``'s policy as its record ends (same config hash and
    env steps: the last evaluation of the record), or None."""
    m = read_manifest(record / "manifest.json")
    for p in shipped:
        src = read_meta(p).get("source") or {}
        if src.get("seed") == seed and src.get("config_hash") == m.get("config_hash") and src.get("env_steps") == m.get("env_steps"):
            return p
    return None


def ship_plan(runs, records: Path, shipped_root: Path, tarball: Path) -> dict:
    """What ``--ship`` will write, worked out before anything in the repo changes (a refusal
    changes nothing): for each (task, space) the tarball brought a finished run of, its top
    ``SHIPPED_SEEDS`` seeds over the records as they will be (the tarball's runs in place of
    the records they replace), each seed's policy bytes, and the notes of the ranking."""
    fresh: dict[tuple, dict[int, Path]] = {}
    tasks = {}
    for exp, space, seed, run, manifest, rel in runs:
        if is_done(run):
            fresh.setdefault((exp, space), {})[seed] = run
            tasks[(exp, space)] = manifest["config"]["task"]["kind"]
    plan = {"spaces": {}, "dropped": {}, "notes": [], "experiment": {}}
    for (exp, space), new in sorted(fresh.items()):
        task = tasks[(exp, space)]
        plan["experiment"][(task, space)] = exp
        base = records / exp / "train" / space
        dirs = {int(m.group(1)): d for d in (sorted(base.iterdir()) if base.is_dir() else [])
                if (m := SEED_DIR.match(d.name)) and d.is_dir()}
        dirs.update(new)
        ranked, notes = rank_dirs(dirs, str(Path(exp) / "train" / space))
        plan["notes"] += notes
        current = shipped_policies(task, space, shipped_root)
        chosen = []
        for score in ranked[:SHIPPED_SEEDS]:
            if score.seed in new:
                src = new[score.seed] / "policy.npz"
                if not src.is_file():
                    sys.exit(f"error: {tarball}: {Path(exp) / 'train' / space / f'seed{score.seed}'} has no policy.npz to ship; "
                             f"nothing was changed")
            else:
                src = _policy_of(score.seed, score.run_dir, current)
                if src is None:
                    sys.exit(f"error: {score.run_dir}: seed {score.seed} ranks {len(chosen) + 1} of {space} ({score.describe()}) "
                             f"but its policy is neither in {tarball} nor shipped in {shipped_root / task}; ingest the "
                             f"tarball it came in with --ship again; nothing was changed")
            chosen.append((score, src.read_bytes(), src))
        plan["spaces"][(task, space)] = chosen
        plan["dropped"][(task, space)] = sorted({(read_meta(p).get("source") or {}).get("seed") for p in current}
                                                - {score.seed for score, _, _ in chosen} - {None})
    # the shipped folder as it will be: the planned spaces' files replaced, every other kept
    planned = {shipped_policy_path(t, a, k, shipped_root) for (t, a) in plan["spaces"]
               for k in range(1, SHIPPED_SEEDS + 1)}
    planned |= {p for (t, a) in plan["spaces"] for p in shipped_policies(t, a, shipped_root)}
    kept = sum(p.stat().st_size for p in shipped_root.glob("*/*.npz") if p not in planned) if shipped_root.is_dir() else 0
    total = kept + sum(len(b) for chosen in plan["spaces"].values() for _, b, _ in chosen)
    if total > SHIPPED_MAX_BYTES:
        sys.exit(f"error: {tarball}: shipping would make {shipped_root} {total:,} bytes, over the limit of "
                 f"{SHIPPED_MAX_BYTES:,} (10 MiB); nothing was changed")
    plan["total"] = total
    return plan


def apply_ship_plan(plan: dict, repo: Path) -> list[str]:
    shipped_root = repo / SHIPPED
    lines = [f"note: {n}" for n in plan["notes"]]
    remeasure = []  # `actionbench final-eval` measures each space's rank-1 file: a new one needs a new row
    for (task, space), chosen in plan["spaces"].items():
        stale = shipped_policies(task, space, shipped_root)
        for rank, (score, data, src) in enumerate(chosen, start=1):
            target = shipped_policy_path(task, space, rank, shipped_root)
            if rank == 1 and (not target.is_file() or target.read_bytes() != data):
                remeasure.append((plan["experiment"][(task, space)], space))
            target.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(target, data)  # the bytes were read before any file was replaced
            lines.append(f"shipped  {target.relative_to(repo)}: rank {rank}, seed {score.seed}, {score.describe()}")
        for p in stale[len(chosen):]:
            p.unlink()
            lines.append(f"removed  {p.relative_to(repo)}")
        for seed in plan["dropped"][(task, space)]:
            lines.append(f"dropped  {task}/{space} seed {seed}: no longer in the top {SHIPPED_SEEDS}")
    n = len(list(shipped_root.glob("*/*.npz")))
    lines.append(f"shipped folder: {plan['total'] / 1e6:.2f} MB in {n} policies (limit {SHIPPED_MAX_BYTES / 1e6:.2f} MB, 10 MiB)")
    for exp, space in remeasure:
        lines.append(f"next (GPU): actionbench final-eval {exp} --action-space {space} --out <dir>   # a new shipped policy; "
                     f"merge <dir>/final-eval.json into docs/reports/{exp}/final-eval with --summaries (docs/gpu.md)")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("tarball", type=Path)
    ap.add_argument("--why", required=True, help="names docs/runs/superseded/<why>-<date>/ (e.g. short, stale-mass-dr)")
    ap.add_argument("--ship", action="store_true",
                    help="ship the two best seeds (by final return) of each space the tarball brought into plugins/policies/shipped/")
    ap.add_argument("--force", action="store_true", help="replace a record even with a shorter run")
    args = ap.parse_args(argv)
    if not args.tarball.is_file():
        sys.exit(f"error: {args.tarball}: no such file")
    try:
        lines = ingest(args.tarball, args.why, args.ship, args.force)
    except (ResultsError, CheckpointError) as exc:
        sys.exit(f"error: {exc}")
    for line in lines:
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
